"""The same bits on another CPU: a generated track and a simulated run made under numpy's default SIMD
dispatch and under each restriction this CPU allows (harness/cpu_features.py) are identical, byte for
byte. numpy picks transcendental kernels by CPU; anything in the harness that would follow those bits
(through a threshold, a retry, a quantiser) would differ here first."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from harness.cpu_features import restrictions
from harness.node import REPO_ROOT

_SCRIPT = r"""
import hashlib, sys, tempfile
from pathlib import Path
import numpy as np
from harness import record, sim, trackgen
from harness.track import save_eufs_csv
track = trackgen.generate(3, length_m=300.0)
cfg = sim.SimConfig(seed=4)
with tempfile.TemporaryDirectory() as d:
    save_eufs_csv(track, Path(d) / "t.csv")
    result = sim.simulate(track, cfg, np.random.default_rng(4))
    out = record.write_run(result, Path(d) / "run")
    h = hashlib.sha256((Path(d) / "t.csv").read_bytes())
    for name in ("can.log", "cones.jsonl", "truth.csv"):
        h.update((out / name).read_bytes())
    print(h.hexdigest())
"""


def _digest(disable: str | None) -> str:
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    env.pop("NPY_DISABLE_CPU_FEATURES", None)
    if disable:
        env["NPY_DISABLE_CPU_FEATURES"] = disable
    r = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, cwd=REPO_ROOT, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, f"NPY_DISABLE_CPU_FEATURES={disable!r}: {r.stderr[-2000:]}"
    return r.stdout.strip()


@pytest.mark.floatsens
def test_track_and_run_are_identical_under_every_dispatch_restriction():
    cases = restrictions()
    if not cases:
        pytest.skip("numpy dispatches nothing beyond its baseline on this CPU: nothing to restrict")
    base = _digest(None)
    for disable in cases:
        assert _digest(disable) == base, f"output differs with NPY_DISABLE_CPU_FEATURES={disable!r}"
