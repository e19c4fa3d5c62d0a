"""harness/detmath.py: accurate to a few ulp, the same bits for scalars and arrays, and the same bits on
every machine (digests of fixed inputs, computed once and committed: a CPU whose arithmetic differs fails
here, not somewhere downstream in a generated track)."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from harness import detmath as dm

X = np.concatenate([np.linspace(-400.0, 400.0, 20001), np.arange(-64, 65) * (np.pi / 4), [1e-300, -1e-12, 0.0, 3e5]])
Y = np.linspace(-3.0, 3.0, 20001)


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype="<f8").tobytes()).hexdigest()[:16]


def _ulps(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))))


@pytest.mark.floatsens
def test_bits_are_the_committed_ones():
    """Computed on the machine that wrote this test; IEEE 754's +, -, *, /, sqrt give them everywhere."""
    assert _digest(dm.sin(X)) == "bf521d717bb3228c"
    assert _digest(dm.cos(X)) == "b1b248bd4be67bf2"
    assert _digest(dm.tan(X[:20001] / 300)) == "7d12c5e4ad5867f8"
    assert _digest(dm.arctan(X)) == "9a4da4bcd535490f"
    assert _digest(dm.arctan2(Y, X[:20001] / 100)) == "ca2bd7ce5f7fc45e"
    assert _digest(dm.hypot(X[:20001], Y)) == "d387cb4eb79c81b5"


def test_accuracy_against_libm():
    """A few ulp (relative to the result; near a zero of sin/cos, relative to 1 ulp of the argument's
    scale is what the Cody-Waite reduction keeps)."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-10, 10, 50000), rng.uniform(-1e-3, 1e-3, 5000)])
    s, c = dm.sincos(x)
    assert _ulps(s, np.array([math.sin(v) for v in x])) <= 4
    assert _ulps(c, np.array([math.cos(v) for v in x])) <= 4
    far = rng.uniform(-1e5, 1e5, 20000)
    assert np.max(np.abs(dm.sin(far) - np.array([math.sin(v) for v in far]))) <= 4.5e-16
    t = rng.uniform(-1.5, 1.5, 20000)
    assert _ulps(dm.tan(t), np.array([math.tan(v) for v in t])) <= 6
    u = rng.normal(size=20000) * rng.choice([1e-3, 1.0, 1e3], 20000)
    assert _ulps(dm.arctan(u), np.array([math.atan(v) for v in u])) <= 4
    yy, xx = rng.normal(size=20000), rng.normal(size=20000)
    assert _ulps(dm.arctan2(yy, xx), np.array([math.atan2(a, b) for a, b in zip(yy, xx)])) <= 4


def test_scalars_and_arrays_give_the_same_bits():
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-20, 20, 3000), np.arange(-20, 21) * (np.pi / 4)])
    s, c = dm.sincos(x)
    assert all(dm.sincos(float(v)) == (a, b) for v, a, b in zip(x, s, c))
    assert all(dm.tan(float(v)) == a for v, a in zip(x, dm.tan(x)))
    assert all(dm.arctan(float(v)) == a for v, a in zip(x, dm.arctan(x)))
    yy = rng.normal(size=3000)
    yy[:5] = 0.0
    xx = rng.normal(size=3000)
    xx[:3] = 0.0
    xx[3:5] = -0.0
    assert all(dm.arctan2(float(a), float(b)) == r for a, b, r in zip(yy, xx, dm.arctan2(yy, xx)))
    assert isinstance(dm.sin(np.float64(0.5)), float) and dm.sin(np.float64(0.5)) == dm.sin(0.5)


def test_special_values_and_clear_errors():
    assert dm.arctan2(0.0, 0.0) == 0.0
    assert dm.arctan2(0.0, -1.0) == pytest.approx(math.pi, abs=0)
    assert dm.arctan2(-0.0, -1.0) == -dm.arctan2(0.0, -1.0)
    assert dm.arctan2(1.0, 0.0) == pytest.approx(math.pi / 2, abs=1e-16)
    assert dm.arctan(math.inf) == pytest.approx(math.pi / 2, abs=1e-16)
    assert dm.sin(0.0) == 0.0 and dm.cos(0.0) == 1.0
    with pytest.raises(ValueError, match="not finite or beyond"):
        dm.sin(math.nan)
    with pytest.raises(ValueError, match="not finite or beyond"):
        dm.cos(np.array([0.0, 1e9]))
