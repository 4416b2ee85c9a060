"""The native CPU kernels of `jaxmpc.native` (C++ against XLA's FFI headers, which ship with
jaxlib). The build is optional: where it fails (no C++ compiler), jaxmpc installs and runs on
its pure-JAX path alone (`jaxmpc.native.available()` is False, `jaxmpc.native.status()` says
why) and a message on stderr says so.

Targets on x86-64 with GCC or Clang: two builds of the same sources, `_kernels` for
`-march=x86-64-v2` (a portable baseline: SSE4.2/POPCNT, any x86-64 CPU of the last decade) and
`_kernels_v3` for `-march=x86-64-v3` (AVX2 and FMA: the kernels' inner loops run about 1.5x
faster); the loader (`jaxmpc.native.library`) picks v3 only where the CPU has its features, so
a wheel or venv moved to an older CPU still runs. `JAXMPC_NATIVE_MARCH=native` (or any other
`-march` value) builds one library for that target instead. Elsewhere one build without
`-march`; MSVC gets `/O2 /std:c++17`."""

import copy
import os
import platform
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

SOURCES = [
    "jaxmpc/native/src/condense.cc",
    "jaxmpc/native/src/qp_check_ffi.cc",
    "jaxmpc/native/src/qp_solve_ffi.cc",
    "jaxmpc/native/src/thread_pool.cc",
]
HEADERS = [
    "jaxmpc/native/src/dense_cholesky.h",
    "jaxmpc/native/src/dual_active_set.h",
    "jaxmpc/native/src/interior_point.h",
    "jaxmpc/native/src/ipm_system.h",
    "jaxmpc/native/src/qp_certificate.h",
    "jaxmpc/native/src/qp_buffers.h",
    "jaxmpc/native/src/qp_check.h",
    "jaxmpc/native/src/qp_status.h",
    "jaxmpc/native/src/ruiz.h",
    "jaxmpc/native/src/thread_pool.h",
]


def _marches() -> dict[str, str | None]:
    """Extension name -> its `-march` value (None: no flag)."""
    march = os.environ.get("JAXMPC_NATIVE_MARCH")
    if march:
        return {"jaxmpc.native._kernels": march}
    if platform.machine().lower() in ("x86_64", "amd64"):
        return {"jaxmpc.native._kernels": "x86-64-v2", "jaxmpc.native._kernels_v3": "x86-64-v3"}
    return {"jaxmpc.native._kernels": None}


def _say(message: str) -> None:
    # stderr, unbuffered: visible without `pip -v` where pip shows the build's output at all.
    print(f"jaxmpc.native: {message}", file=sys.stderr, flush=True)


class BuildNative(build_ext):
    def finalize_options(self):
        super().finalize_options()
        if self.parallel is None:  # the two builds (portable, v3) side by side: one per core
            self.parallel = True

    def build_extensions(self):
        compiler = self.compiler.compiler_type  # "unix" (GCC/Clang), "msvc", "mingw32", ...
        if compiler == "msvc":
            flags, link = ["/O2", "/std:c++17", "/EHsc"], []
        else:
            flags = ["-std=c++17", "-O3", "-fopenmp-simd", "-ffp-contract=fast", "-pthread", "-w"]
            link = ["-pthread"]  # std::thread (src/thread_pool.cc)
        try:
            import jax.ffi  # the build environment's jax (pyproject's build-system requires)

            include = jax.ffi.include_dir()
        except Exception as error:  # noqa: BLE001 - any failure: build without the kernels
            _say(f"not built ({error!r}): jaxmpc runs on its pure-JAX path")
            return
        marches = _marches()
        for ext in self.extensions:
            march = marches.get(ext.name)
            ext.include_dirs.append(include)
            ext.extra_compile_args = list(flags)
            if march and compiler != "msvc":
                ext.extra_compile_args.append(f"-march={march}")
            ext.extra_link_args = list(link)
            ext.depends = list(HEADERS)
        self._failed = {}  # extension name -> error; the builds may run in parallel
        super().build_extensions()
        portable = [e for e in self._failed if not e.endswith("_v3")]
        if portable:  # said once both builds are done, whichever failed first
            error = self._failed[portable[0]]
            _say(
                f"the C++ kernels failed to build ({type(error).__name__}: {error}); jaxmpc "
                "installs without them and runs on its pure-JAX path (jaxmpc.native.status())"
            )
        elif self._failed:
            error = next(iter(self._failed.values()))
            _say(f"the x86-64-v3 build failed ({error}); the portable build serves alone")

    def build_extension(self, ext):
        # The builds compile the same sources with different flags, side by side: each writes
        # its objects under its own directory (a shared one let one build link the other's
        # half-written object file: a library without some kernels).
        own = copy.copy(self)
        own.build_temp = os.path.join(self.build_temp, ext.name.rpartition(".")[2])
        try:
            super(BuildNative, own).build_extension(ext)
        except Exception as error:  # noqa: BLE001 - the extension is optional
            self._failed[ext.name] = error


kernels = [
    Extension(name, sources=SOURCES, depends=HEADERS, language="c++", optional=True)
    for name in _marches()
]
setup(ext_modules=kernels, cmdclass={"build_ext": BuildNative})
