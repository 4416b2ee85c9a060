"""The native CPU kernels of `jaxmpc.native` (C++ against XLA's FFI headers, which ship with
jaxlib). The build is optional: where it fails (no C++ compiler), jaxmpc installs and runs on
its pure-JAX path alone (`jaxmpc.native.available()` is False, `jaxmpc.native.status()` says
why) and a message on stderr says so.

Target: `-march=x86-64-v2` on x86-64 (a portable baseline: SSE4.2/POPCNT, any x86-64 CPU of
the last decade), none elsewhere; `JAXMPC_NATIVE_MARCH=native` compiles for the installing
machine (or any other `-march` value). GCC/Clang flags go to GCC and Clang only; MSVC gets
`/O2 /std:c++17`."""

import os
import platform
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

SOURCES = [
    "jaxmpc/native/src/condense.cc",
    "jaxmpc/native/src/dual_active_set_ffi.cc",
    "jaxmpc/native/src/thread_pool.cc",
]
HEADERS = [
    "jaxmpc/native/src/dual_active_set.h",
    "jaxmpc/native/src/qp_check.h",
    "jaxmpc/native/src/qp_status.h",
    "jaxmpc/native/src/thread_pool.h",
]


def _march_flags() -> list[str]:
    march = os.environ.get("JAXMPC_NATIVE_MARCH")
    if march:
        return [f"-march={march}"]
    if platform.machine().lower() in ("x86_64", "amd64"):
        return ["-march=x86-64-v2"]
    return []


def _say(message: str) -> None:
    # stderr, unbuffered: visible without `pip -v` where pip shows the build's output at all.
    print(f"jaxmpc.native: {message}", file=sys.stderr, flush=True)


class BuildNative(build_ext):
    def build_extensions(self):
        compiler = self.compiler.compiler_type  # "unix" (GCC/Clang), "msvc", "mingw32", ...
        if compiler == "msvc":
            flags, link = ["/O2", "/std:c++17", "/EHsc"], []
        else:
            flags = ["-std=c++17", "-O3", *_march_flags(), "-fopenmp-simd", "-ffp-contract=fast"]
            flags += ["-pthread", "-w"]
            link = ["-pthread"]  # std::thread (src/thread_pool.cc)
        try:
            import jax.ffi  # the build environment's jax (pyproject's build-system requires)

            include = jax.ffi.include_dir()
        except Exception as error:  # noqa: BLE001 - any failure: build without the kernels
            _say(f"not built ({error!r}): jaxmpc runs on its pure-JAX path")
            return
        for ext in self.extensions:
            ext.include_dirs.append(include)
            ext.extra_compile_args = list(flags)
            ext.extra_link_args = list(link)
            ext.depends = list(HEADERS)
        super().build_extensions()

    def build_extension(self, ext):
        try:
            super().build_extension(ext)
        except Exception as error:  # noqa: BLE001 - the extension is optional
            _say(
                f"the C++ kernels failed to build ({type(error).__name__}: {error}); jaxmpc "
                "installs without them and runs on its pure-JAX path (jaxmpc.native.status())"
            )


kernels = Extension(
    "jaxmpc.native._kernels",
    sources=SOURCES,
    depends=HEADERS,
    language="c++",
    optional=True,
)
setup(ext_modules=[kernels], cmdclass={"build_ext": BuildNative})
