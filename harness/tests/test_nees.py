"""EKF pose consistency (harness/nees.py) on one short robustness case: one lap of generated track 0
(trackgen seed 1000, 300 m, run seed 2000: not a tuning or thesis seed), the default config.

The probe (tests/ekf_probe, the core's public API) must replay the run exactly as the node does (its
poses are the node's, bit for bit), or the covariance it reads is not the published one. The NEES bar is
the chi2(3) one: mean NEES within 2x the consistent 3 and at most 15 % of the frames above the 95 % bound
(expected 5 %). Not met today: a strict xfail whose reason carries the measured figures (the run is
deterministic; re-measure with ``python -m harness.nees --tracks 1 --laps 1`` when the core changes).
About 5 s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness import nees

BAR_MEAN_NEES = 6.0  # 2x the mean of chi2(3): a filter overconfident by sqrt(2) in sigma fails
BAR_FRAC_ABOVE_P95 = 0.15  # 3x the 5 % a consistent filter has above the 95 % bound
MEASURED = {"met": False, "figures": "mean NEES 40.97, median 36.60, 100.0 % of frames above 7.815 (pose RMSE "
                                     "1.39 m): the motion noise does not cover the randomised car's odometry "
                                     "errors (6 sigma along-track after 5 s)"}


@pytest.fixture(scope="module")
def short_case(build_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[nees.NeesFigures, np.ndarray]:
    if not (build_dir / "tests" / "ekf_probe").exists():
        pytest.fail(f"{build_dir / 'tests' / 'ekf_probe'} is missing: build the project first")
    out = tmp_path_factory.mktemp("nees")
    (job,) = nees.cases(1, 1, 1, out, build_dir, nees.DEFAULT_CONFIG, check_node=True)
    fig, _ = nees.evaluate_job(job)
    series = np.loadtxt(Path(job.out_dir) / "nees.csv", delimiter=",", skiprows=1)
    print(f"\n{nees.TABLE_HEAD}\n{fig.row()}\n(per-frame NEES in {job.out_dir}/nees.csv)")
    return fig, series


def test_probe_is_the_node(short_case: tuple[nees.NeesFigures, np.ndarray]) -> None:
    fig, series = short_case
    assert fig.node_match == "yes", ("the probe's poses differ from the node's poses.csv: "
                                     "its covariance is not the node's")
    assert fig.frames > 300 and np.isfinite(series[10:, 1]).all()
    assert fig.numeric_failures == 0


@pytest.mark.parametrize("bar", [pytest.param("chi2", marks=[] if MEASURED["met"] else [
    pytest.mark.xfail(strict=True, reason=f"bar not met: {MEASURED['figures']}")])])
def test_pose_nees_is_consistent(short_case: tuple[nees.NeesFigures, np.ndarray], bar: str) -> None:
    fig, _ = short_case
    assert fig.mean_nees <= BAR_MEAN_NEES and fig.frac_above_p95 <= BAR_FRAC_ABOVE_P95, (
        f"mean NEES {fig.mean_nees:.2f} (bar {BAR_MEAN_NEES}), {100 * fig.frac_above_p95:.1f} % of frames above "
        f"{nees.CHI2_3_P95:.3f} (bar {100 * BAR_FRAC_ABOVE_P95:.0f} %)")


def test_seconds_parse_exactly() -> None:
    assert nees.seconds_to_us("1702570000.000050") == 1702570000000050
    assert nees.seconds_to_us("1.5") == 1500000
    assert nees.seconds_to_us("0.0000005") == 1


def test_nees_of_a_known_error() -> None:
    cov = np.array([np.diag([4.0, 1.0, 0.01])])
    truth = np.zeros((1, 3))
    pose = np.array([[2.0, 1.0, 0.1]])
    assert nees.nees(pose, cov, truth)[0] == pytest.approx(3.0, rel=1e-12)  # 1 + 1 + 1
