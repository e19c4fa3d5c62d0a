"""Shared pytest fixtures: where the build lives (CS_BUILD_DIR, default ./build)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def build_dir() -> Path:
    d = Path(os.environ.get("CS_BUILD_DIR", REPO_ROOT / "build"))
    if not (d / "CMakeCache.txt").exists():
        pytest.fail(f"no CMake build in {d}: run scripts/setup.sh (or set CS_BUILD_DIR)")
    return d


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ANN001 - pytest hook
    """Print the accuracy table (harness/tests/test_accuracy.py) when it ran."""
    table = REPO_ROOT / "out" / "accuracy" / "summary.md"
    if table.exists() and any("test_accuracy" in str(i.nodeid) for i in terminalreporter.stats.get("passed", []) +
                              terminalreporter.stats.get("failed", []) + terminalreporter.stats.get("xfailed", [])):
        terminalreporter.write_sep("=", "accuracy bars (out/accuracy/summary.md)")
        terminalreporter.write_line(table.read_text())


def pytest_configure(config):  # noqa: ANN001 - pytest hook
    """Markers (no pytest.ini / pyproject at the repo root: registered here)."""
    config.addinivalue_line("markers", "floatsens: compares floats computed here with committed data or across "
                                       "perturbations; scripts/test.sh reruns these with numpy's SIMD dispatch "
                                       "restricted (harness/cpu_features.py)")
    config.addinivalue_line("markers", "vcan: needs a live SocketCAN interface vcan0 (scripts/vm-test.sh runs these "
                                       "in a VM on hosts without CAN; on Linux with CAN: pytest -m vcan)")


@pytest.fixture(scope="session")
def closed_lap_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Autocross driven two laps (seed 1): a run in which the lap-closure back-end closes the lap, smooths
    it and adopts the corrected map (then re-solves about once per 100 m). Simulated once per session."""
    from harness.suite import make_run

    return make_run(REPO_ROOT / "tracks" / "autocross.csv", 1, tmp_path_factory.mktemp("closed_lap") / "run", laps=2)


# The studio's browser tests: Debian's chromium driven by Playwright (its own browser download cannot work
# here). Missing, the tests fail rather than skip: scripts/setup.sh installs it.
CHROMIUM = Path("/usr/bin/chromium")


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium and chromium-driver (scripts/setup.sh)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=["--no-sandbox"])
        yield b
        b.close()
