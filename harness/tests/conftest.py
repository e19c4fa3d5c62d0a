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
