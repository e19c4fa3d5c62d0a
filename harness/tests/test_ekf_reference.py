"""The EKF SLAM covariance work (src/cs_ekf_shim.cpp, Eigen) against an independent numpy reference.

tests/ekf_probe feeds the shim random, well-conditioned states; numpy computes the same step with
the textbook dense formulas (K = P H^T S^-1, P - K S K^T, F P F^T + Q, ...). Agreement within 1e-9
relative: the two sides order their sums differently, so bits differ, but nothing near that size.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

REL_TOL = 1e-9  # relative, see module docstring


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T / n + 0.1 * np.eye(n)


def _run(probe: Path, op: str, dim: int, x: np.ndarray, p: np.ndarray, *extra: np.ndarray | float) -> list[np.ndarray]:
    parts = [op, str(dim), " ".join(f"{v:.17g}" for v in x), " ".join(f"{v:.17g}" for v in p.ravel())]
    for e in extra:
        parts.append(" ".join(f"{v:.17g}" for v in np.atleast_1d(np.asarray(e, dtype=float)).ravel()))
    out = subprocess.run([str(probe)], input="\n".join(parts), capture_output=True, text=True, check=True, timeout=30)
    return [np.array([float(t) for t in line.split()]) for line in out.stdout.strip().splitlines()]


def _close(a: np.ndarray, b: np.ndarray) -> None:
    scale = max(1.0, float(np.max(np.abs(b))))
    assert np.max(np.abs(a - b)) <= REL_TOL * scale, f"max deviation {np.max(np.abs(a - b)):.3g} (scale {scale:.3g})"


@pytest.fixture(scope="module")
def probe(build_dir: Path) -> Path:
    p = build_dir / "tests" / "ekf_probe"
    if not p.exists():
        pytest.fail(f"{p} is missing: build the project first")
    return p


def _h_matrix(dim: int, j: int, hx: np.ndarray, hm: np.ndarray) -> np.ndarray:
    h = np.zeros((2, dim))
    h[:, 0:3] = hx
    h[:, j:j + 2] = hm
    return h


@pytest.mark.parametrize("seed", range(6))
def test_update_matches_numpy(probe: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_lm = int(rng.integers(1, 12))
    dim = 3 + 2 * n_lm
    x = rng.normal(size=dim)
    p = _spd(rng, dim)
    j = 3 + 2 * int(rng.integers(0, n_lm))
    hx = rng.normal(size=(2, 3))
    hm = rng.normal(size=(2, 2))
    r = np.diag(rng.uniform(0.01, 0.2, size=2))
    nu = rng.normal(size=2) * 0.3
    x_out, p_out = _run(probe, "update", dim, x, p, j, hx, hm, r, nu)
    h = _h_matrix(dim, j, hx, hm)
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    _close(x_out, x + k @ nu)
    _close(p_out.reshape(dim, dim), p - k @ s @ k.T)
    (s_out,) = _run(probe, "innov", dim, x, p, j, hx, hm, r)
    _close(s_out.reshape(2, 2), s)


@pytest.mark.parametrize("seed", range(4))
def test_predict_matches_numpy(probe: Path, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n_lm = int(rng.integers(0, 10))
    dim = 3 + 2 * n_lm
    x = rng.normal(size=dim)
    p = _spd(rng, dim)
    f = np.eye(3)
    f[0:2, 2] = rng.normal(size=2)
    q = _spd(rng, 3) * 0.01
    x_out, p_out = _run(probe, "predict", dim, x, p, f, q)
    ft = np.eye(dim)
    ft[0:3, 0:3] = f
    qt = np.zeros((dim, dim))
    qt[0:3, 0:3] = q
    _close(x_out, x)  # the mean is predicted on the C side, not in the shim
    _close(p_out.reshape(dim, dim), ft @ p @ ft.T + qt)


@pytest.mark.parametrize("seed", range(4))
def test_augment_matches_numpy(probe: Path, seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    n_lm = int(rng.integers(0, 10))
    dim = 3 + 2 * n_lm
    x = rng.normal(size=dim)
    p = _spd(rng, dim)
    gx = rng.normal(size=(2, 3))
    gz = rng.normal(size=(2, 2))
    r = np.diag(rng.uniform(0.01, 0.2, size=2))
    m = rng.normal(size=2)
    x_out, p_out = _run(probe, "augment", dim, x, p, gx, gz, r, m)
    g = np.zeros((2, dim))
    g[:, 0:3] = gx
    new = np.zeros((dim + 2, dim + 2))
    new[:dim, :dim] = p
    new[dim:, :dim] = g @ p
    new[:dim, dim:] = (g @ p).T
    new[dim:, dim:] = gx @ p[0:3, 0:3] @ gx.T + gz @ r @ gz.T
    _close(x_out, np.concatenate([x, m]))
    _close(p_out.reshape(dim + 2, dim + 2), new)


@pytest.mark.parametrize("seed", range(4))
def test_remove_matches_numpy(probe: Path, seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    n_lm = int(rng.integers(1, 10))
    dim = 3 + 2 * n_lm
    x = rng.normal(size=dim)
    p = _spd(rng, dim)
    j = 3 + 2 * int(rng.integers(0, n_lm))
    x_out, p_out = _run(probe, "remove", dim, x, p, j)
    # Reference: the last landmark moves into j's rows and columns, then the last two go.
    order = list(range(dim))
    last = dim - 2
    if j != last:
        order[j], order[j + 1] = last, last + 1
    order = order[: dim - 2]
    _close(x_out, x[order])
    _close(p_out.reshape(dim - 2, dim - 2), p[np.ix_(order, order)])
