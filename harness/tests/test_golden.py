"""Golden replays (the change indicator): a committed recorded run and the map and path the node made of
it. Any change to the core's output bits fails here until scripts/update-golden.sh rewrites the expected
files in the same change. The same files are what the aarch64 build must reproduce byte for byte."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.node import REPO_ROOT, node_binary, run_replay

GOLDEN = sorted(p for p in (REPO_ROOT / "tests" / "golden").iterdir() if p.is_dir())


@pytest.mark.parametrize("algorithm", ["fastslam2", "ekf"])
@pytest.mark.parametrize("run", GOLDEN, ids=[p.name for p in GOLDEN])
def test_golden_replay(build_dir: Path, tmp_path: Path, run: Path, algorithm: str) -> None:
    r = run_replay(run, tmp_path, algorithm=algorithm, seed=1, node=node_binary(build_dir))
    for name in ("map.csv", "poses.csv"):
        expected = (run / f"expected_{algorithm}" / name).read_text()
        got = (tmp_path / name).read_text()
        assert got == expected, (f"{run.name}/{algorithm}/{name} drifted from the golden output; if the change is "
                                 f"intended, run scripts/update-golden.sh and commit the result ({r.out_dir})")
