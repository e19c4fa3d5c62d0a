"""The EKF SLAM covariance work (src/cs_ekf_shim.cpp, Eigen) against an independent numpy reference.

tests/ekf_probe feeds the shim random, well-conditioned states; numpy computes the same step with
the textbook dense formulas (K = P H^T S^-1, the Joseph form (I - K H) P (I - K H)^T + K R K^T,
F P F^T + Q, ...). Agreement within 1e-9 relative: the two sides order their sums differently, so bits
differ, but nothing near that size. Beyond agreement: on ill-conditioned states (a huge prior observed
precisely) the update stays symmetric positive semi-definite, and a failed factorisation of S is
reported and leaves the state exactly as it was (no clamping).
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


PSD_TOL_REL = 1e-12  # smallest eigenvalue of the updated P may dip below zero by this x its largest (rounding)


def _run_raw(probe: Path, op: str, dim: int, x: np.ndarray, p: np.ndarray, *extra: np.ndarray | float) -> list[str]:
    parts = [op, str(dim), " ".join(f"{v:.17g}" for v in x), " ".join(f"{v:.17g}" for v in p.ravel())]
    for e in extra:
        parts.append(" ".join(f"{v:.17g}" for v in np.atleast_1d(np.asarray(e, dtype=float)).ravel()))
    out = subprocess.run([str(probe)], input="\n".join(parts), capture_output=True, text=True, check=True, timeout=30)
    return out.stdout.strip().splitlines()


def _run(probe: Path, op: str, dim: int, x: np.ndarray, p: np.ndarray, *extra: np.ndarray | float) -> list[np.ndarray]:
    lines = _run_raw(probe, op, dim, x, p, *extra)
    assert not lines[0].startswith("FAIL"), f"{op} failed: {lines[0]}"
    return [np.array([float(t) for t in line.split()]) for line in lines]


def _joseph(p: np.ndarray, h: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """K and the Joseph-form update of P, dense."""
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    a = np.eye(p.shape[0]) - k @ h
    return k, a @ p @ a.T + k @ r @ k.T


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
    k, p_joseph = _joseph(p, h, r)
    _close(x_out, x + k @ nu)
    _close(p_out.reshape(dim, dim), p_joseph)
    _close(p_out.reshape(dim, dim), p - k @ s @ k.T)  # the same matrix in exact arithmetic
    (s_out,) = _run(probe, "innov", dim, x, p, j, hx, hm, r)
    _close(s_out.reshape(2, 2), s)


@pytest.mark.parametrize("seed", range(4))
def test_pose_update_matches_numpy(probe: Path, seed: int) -> None:
    """A frozen landmark's observation: H touches the pose only, its covariance is in R."""
    rng = np.random.default_rng(400 + seed)
    n_lm = int(rng.integers(0, 12))
    dim = 3 + 2 * n_lm
    x = rng.normal(size=dim)
    p = _spd(rng, dim)
    hx = rng.normal(size=(2, 3))
    r = _spd(rng, 2) * 0.1
    nu = rng.normal(size=2) * 0.3
    x_out, p_out = _run(probe, "upose", dim, x, p, hx, r, nu)
    h = np.zeros((2, dim))
    h[:, 0:3] = hx
    k, p_joseph = _joseph(p, h, r)
    _close(x_out, x + k @ nu)
    _close(p_out.reshape(dim, dim), p_joseph)


def _ill_conditioned(rng: np.random.Generator, n: int) -> np.ndarray:
    """SPD with eigenvalues from 1e-6 to 1e6: a well-known pose beside landmarks barely known."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * np.logspace(-6, 6, n)) @ q.T


@pytest.mark.parametrize("seed", range(8))
def test_update_stays_psd_when_ill_conditioned(probe: Path, seed: int) -> None:
    """A huge prior observed with a tiny noise: the update that cancels most of P. The result is
    symmetric (only the lower triangle exists) and positive semi-definite to rounding, and it matches
    the dense Joseph form relative to P's scale."""
    rng = np.random.default_rng(500 + seed)
    n_lm = int(rng.integers(1, 10))
    dim = 3 + 2 * n_lm
    x = rng.normal(size=dim)
    p = _ill_conditioned(rng, dim)
    j = 3 + 2 * int(rng.integers(0, n_lm))
    hx = rng.normal(size=(2, 3))
    hm = rng.normal(size=(2, 2))
    r = np.diag([1e-8, 1e-8])
    nu = rng.normal(size=2) * 1e-3
    x_out, p_out = _run(probe, "update", dim, x, p, j, hx, hm, r, nu)
    p_out = p_out.reshape(dim, dim)
    assert np.array_equal(p_out, p_out.T)
    eig = np.linalg.eigvalsh(p_out)
    assert eig.min() >= -PSD_TOL_REL * eig.max(), f"smallest eigenvalue {eig.min():.3g} (largest {eig.max():.3g})"
    assert np.all(np.diag(p_out) >= 0.0)
    _, p_joseph = _joseph(p, _h_matrix(dim, j, hx, hm), r)
    scale = float(np.max(np.abs(p)))
    assert np.max(np.abs(p_out - p_joseph)) <= 1e-9 * scale


@pytest.mark.parametrize("op", ["update", "upose"])
def test_failed_factorisation_changes_nothing(probe: Path, op: str) -> None:
    """An innovation covariance that is not positive definite (here from an indefinite P, which the
    filter never makes but memory corruption could): reported, and x and P come back bit for bit."""
    rng = np.random.default_rng(7)
    dim = 7
    x = rng.normal(size=dim)
    p = _spd(rng, dim)
    p[0, 0] = p[1, 1] = -50.0  # negative pose variances: S = H P H^T + R is indefinite
    p[3, 3] = p[4, 4] = -50.0
    hx = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, -1.0]])
    hm = np.eye(2)
    r = np.diag([0.01, 0.01])
    nu = np.array([0.1, -0.1])
    extra = (3, hx, hm, r, nu) if op == "update" else (hx, r, nu)
    lines = _run_raw(probe, op, dim, x, p, *extra)
    assert lines[0].startswith("FAIL"), lines[0]
    x_out = np.array([float(t) for t in lines[1].split()])
    p_out = np.array([float(t) for t in lines[2].split()]).reshape(dim, dim)
    assert np.array_equal(x_out, x)
    lower = np.tril_indices(dim)
    assert np.array_equal(p_out[lower], p[lower])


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
