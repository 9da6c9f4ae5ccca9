"""Build of the shgrad_native extension (limited API, one abi3 wheel per platform).

The per-ISA kernels (isa_avx2.c, isa_avx512.c) need their own compiler flags
while everything else is built for the x86-64-v2 baseline, so that the wheel
runs on any x86-64 CPU of the last decade and picks the wide paths at run time.
setuptools has no per-file flags, hence the small build_ext subclass.
"""
import os
import platform

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join("src")

IS_X86_64 = platform.machine().lower() in ("x86_64", "amd64")

# Flags per compiler family. -ffp-contract=off: the only fused multiply-adds
# are the explicit v_fma of the AVX paths, so results never depend on what
# the optimiser chose to fuse (SIMD paths agree with scalar to ~1e-15).
UNIX_BASE = ["-std=c11", "-O3", "-funroll-loops", "-fno-math-errno", "-ffp-contract=off", "-fvisibility=hidden",
             "-Wall", "-Wextra", "-Wno-unused-parameter"]
UNIX_ISA = {
    "scalar": ["-march=x86-64-v2"] if IS_X86_64 else [],
    "avx2": ["-march=x86-64-v2", "-mavx2", "-mfma"],
    "avx512": ["-march=x86-64-v2", "-mavx2", "-mfma", "-mavx512f"],
}
MSVC_BASE = ["/O2", "/std:c11", "/fp:precise"]
MSVC_ISA = {"scalar": [], "avx2": ["/arch:AVX2"], "avx512": ["/arch:AVX512"]}

COMMON_SOURCES = ["binding.c", "shgrad.c", "lobes.c", "cpu.c", "threadpool_pthread.c", "isa_scalar.c",
                  "bvh.c", "trace.c"]  # bvh.c, trace.c: the occlusion tracer (baseline build; trace_avx2.c is per ISA)
WIDE_ISAS = ["avx2", "avx512"] if IS_X86_64 else []


class BuildWithIsaFlags(build_ext):
    def build_extension(self, ext):
        # Always rebuild: the kernel lives in a header (kernel_impl.h) included
        # by every isa_*.c, and stale objects from an old header are worse
        # than the few seconds a full build takes.
        self.force = True
        self.compiler.force = True
        msvc = self.compiler.compiler_type == "msvc"
        base = MSVC_BASE if msvc else UNIX_BASE
        isa_flags = MSVC_ISA if msvc else UNIX_ISA
        ext.extra_compile_args = base + isa_flags["scalar"]
        objects = []
        for isa in WIDE_ISAS:
            # trace_<isa>.c: the occlusion traversal for that path (trace_impl.h)
            extra = [f"trace_{isa}.c"] if os.path.exists(os.path.join(HERE, SRC, f"trace_{isa}.c")) else []
            objects += self.compiler.compile(
                [os.path.join(SRC, f) for f in [f"isa_{isa}.c"] + extra],
                output_dir=self.build_temp,
                macros=ext.define_macros,
                include_dirs=ext.include_dirs,
                extra_postargs=base + isa_flags[isa],
            )
        ext.extra_objects = objects
        super().build_extension(ext)


setup(
    ext_modules=[
        Extension(
            "shgrad_native",
            sources=[os.path.join(SRC, f) for f in COMMON_SOURCES],
            include_dirs=["include", SRC],
            define_macros=[("Py_LIMITED_API", "0x030B0000")] + ([("SHG_HAVE_X86_KERNELS", "1")] if IS_X86_64 else []),
            libraries=["m", "pthread"] if os.name == "posix" else [],
            py_limited_api=True,
        )
    ],
    cmdclass={"build_ext": BuildWithIsaFlags},
    options={"bdist_wheel": {"py_limited_api": "cp311"}},
)
