"""Print the NPY_DISABLE_CPU_FEATURES value that moves numpy to its next-lower SIMD dispatch path here.

numpy 2.x computes float64 log2 / power / exp with different SIMD code on AVX-512 (X86_V4) and on
AVX2 (X86_V3) CPUs, so results can differ in the last bit between machines. Running the numeric tests
once more with the top path switched off checks the other path on any machine: AVX-512 groups off on
an AVX-512 CPU (numpy then runs what an AVX2-only CPU runs), X86_V3 off on an AVX2-only one (the
baseline path). Prints nothing when numpy already runs its baseline only.

    NPY_DISABLE_CPU_FEATURES="$(python scripts/npy_other_simd.py)" python -m pytest test/sim test/learning

(`make test-simd` runs the Makefile's SIMD_TESTS so.)
"""
from __future__ import annotations

import os
import sys

#: numpy's dispatch groups above the x86-64 baseline, highest first (numpy.show_runtime() names).
AVX512_GROUPS = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
AVX2_GROUP = "X86_V3"


def other_path_features(found: list[str]) -> list[str]:
    """The groups to disable, given the groups numpy found on this CPU."""
    avx512 = [group for group in AVX512_GROUPS if group in found]
    if avx512:
        return avx512
    return [AVX2_GROUP] if AVX2_GROUP in found else []


def found_features() -> list[str]:
    os.environ.pop("NPY_DISABLE_CPU_FEATURES", None)  # what this CPU offers, not what a caller disabled
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]


if __name__ == "__main__":
    if os.environ.get("NPY_DISABLE_CPU_FEATURES"):
        sys.exit("scripts/npy_other_simd.py: run it without NPY_DISABLE_CPU_FEATURES set (it reports this CPU's paths)")
    print(" ".join(other_path_features(found_features())))
