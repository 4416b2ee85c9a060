"""The native CPU kernels of `jaxmpc.native` (C++ against XLA's FFI headers, which ship with
jaxlib). The build is optional: where it fails (no C++ compiler), jaxmpc installs and runs on
its pure-JAX path alone (`jaxmpc.native.available()` is False). `JAXMPC_NATIVE_MARCH`
(default `native`: the kernels are compiled on the machine that installs them) sets `-march`."""

import os

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

SOURCES = ["jaxmpc/native/src/condense.cc", "jaxmpc/native/src/dual_active_set.cc"]


class BuildNative(build_ext):
    def build_extensions(self):
        import jax.ffi  # the build environment's jax (pyproject's build-system requires)

        for ext in self.extensions:
            ext.include_dirs.append(jax.ffi.include_dir())
        super().build_extensions()


march = os.environ.get("JAXMPC_NATIVE_MARCH", "native")
kernels = Extension(
    "jaxmpc.native._kernels",
    sources=SOURCES,
    language="c++",
    extra_compile_args=[
        "-std=c++17",
        "-O3",
        f"-march={march}",
        "-fopenmp-simd",
        "-ffp-contract=fast",
        "-w",
    ],
    optional=True,
)
setup(ext_modules=[kernels], cmdclass={"build_ext": BuildNative})
