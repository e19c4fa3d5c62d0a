"""Restrictions of numpy's SIMD dispatch that this CPU can run, for the cross-CPU guard in
scripts/test.sh: the float-sensitive tests (pytest marker ``floatsens``) run again under each, so a
result that depends on which kernels numpy picks (AVX-512/SVML, AVX2, baseline) fails on the
developer's own machine instead of on a newcomer's with another CPU.

``python -m harness.cpu_features`` prints one ``NPY_DISABLE_CPU_FEATURES`` value a line:
  1. the top tier this CPU has: its AVX-512 features, or else AVX2 and FMA3 (or else its newest one);
  2. every dispatchable feature it has: numpy runs its baseline kernels only.
Baseline features cannot be disabled (numpy refuses at import), so they are never listed.
"""

from __future__ import annotations

import sys


def restrictions() -> list[str]:
    # numpy's private C module: no stubs, and none to be had.
    from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__  # type: ignore[import-not-found]

    have = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    if not have:
        return []
    top = [f for f in have if f.startswith("AVX512")] or [f for f in have if f in ("AVX2", "FMA3")] or have[-1:]
    out = [" ".join(top)]
    if set(have) != set(top):
        out.append(" ".join(have))
    return out


def main() -> int:
    for r in restrictions():
        print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
