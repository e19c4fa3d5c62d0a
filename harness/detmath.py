"""Elementary functions that give the same bits on every IEEE 754 machine.

Why: numpy picks its transcendental kernels by CPU at run time (AVX-512/SVML, AVX2, baseline), so
``np.sin`` and friends differ in the last bits between machines. Where a computation branches on such
values (the track generator's corner fitting and rescale loops, a detection's range test), one ulp can
become a different track or a different run. These functions use only +, -, *, / and sqrt, which IEEE
754 rounds correctly, in a fixed order on numpy arrays (no reductions), so x86-64 with or without
AVX-512, and aarch64, give identical results. They are accurate to a few ulp, which is all the harness
needs; they are not meant to be faster than numpy's.

Method: sin/cos reduce x by multiples of pi/2 (Cody-Waite, pi/2 in three parts of 33 bits, so that
n * part is exact for |n| < 2^20) and evaluate Taylor polynomials on |r| <= pi/4 (truncation error below
1e-19 relative); arctan reduces its argument to |u| <= tan(pi/16) with atan(t) = pi/4 + atan((t-1)/(t+1))
and one half-angle step, then a Taylor polynomial. hypot is sqrt(x*x + y*y) (no overflow here: the
harness works in metres).

Every function takes scalars or arrays; a scalar (Python or numpy) gives a Python float back.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# pi/2 = PIO2_1 + PIO2_2 + PIO2_3 (+ ~2^-104): hex floats, so the values are exactly what is written.
_PIO2_1 = float.fromhex("0x1.921fb544p+0")
_PIO2_2 = float.fromhex("0x1.0b4611a6p-34")
_PIO2_3 = float.fromhex("0x1.3198a2e037073p-69")
_INV_PIO2 = float.fromhex("0x1.45f306dc9c883p-1")
_PI = float.fromhex("0x1.921fb54442d18p+1")
_PIO2 = float.fromhex("0x1.921fb54442d18p+0")
_PIO4 = float.fromhex("0x1.921fb54442d18p-1")
_TAN_PIO8 = 0.41421356237309503  # sqrt(2) - 1, the switch point of the atan reduction
_MAX_REDUCIBLE = 2.0 ** 19  # |x| below this: the three-part reduction is exact enough

# Taylor coefficients as exact rationals rounded once: (-1)^k / (2k+1)! and (-1)^k / (2k)!
_SIN_C = [(-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, 9)]  # x^3 .. x^17
_COS_C = [(-1.0) ** k / math.factorial(2 * k) for k in range(2, 10)]  # x^4 .. x^18
_ATAN_C = [(-1.0) ** k / (2 * k + 1) for k in range(1, 14)]  # u^3 .. u^27 (|u| <= 0.199)


def _as_array(x: Any) -> tuple[np.ndarray, bool]:
    a = np.asarray(x, dtype=np.float64)
    return a, a.ndim == 0


def _out(a: np.ndarray, scalar: bool) -> Any:
    return float(a) if scalar else a


def _horner(z: np.ndarray, coeffs: list[float]) -> np.ndarray:
    """c0 + c1 z + c2 z^2 + ... evaluated from the highest term down (a fixed order of operations)."""
    acc = np.full_like(z, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * z + c
    return acc


def _reduce(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x = n pi/2 + r with |r| <= ~pi/4; returns (r, n mod 4 as int)."""
    if x.size and not np.all(np.abs(x) < _MAX_REDUCIBLE):
        bad = x[~(np.abs(x) < _MAX_REDUCIBLE)]
        raise ValueError(f"detmath: argument {bad.flat[0]!r} is not finite or beyond {_MAX_REDUCIBLE:g} rad")
    n = np.rint(x * _INV_PIO2)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    return r, np.mod(n, 4.0).astype(np.int64)


def _sin_kernel(r: np.ndarray) -> np.ndarray:
    z = r * r
    return r + r * (z * _horner(z, _SIN_C))


def _cos_kernel(r: np.ndarray) -> np.ndarray:
    z = r * r
    return (1.0 - 0.5 * z) + z * z * _horner(z, _COS_C)


def _sincos_float(x: float) -> tuple[float, float]:
    """The scalar twin of the array path: the same operations in the same order, on Python floats
    (IEEE doubles), so both give the same bits (a test checks it); ~20x faster for one value."""
    if not abs(x) < _MAX_REDUCIBLE:
        raise ValueError(f"detmath: argument {x!r} is not finite or beyond {_MAX_REDUCIBLE:g} rad")
    n = float(round(x * _INV_PIO2))  # round() is half-to-even, as np.rint
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    z = r * r
    ps = _SIN_C[-1]
    for c in reversed(_SIN_C[:-1]):
        ps = ps * z + c
    pc = _COS_C[-1]
    for c in reversed(_COS_C[:-1]):
        pc = pc * z + c
    s = r + r * (z * ps)
    co = (1.0 - 0.5 * z) + z * z * pc
    q = int(n) % 4
    return ((s, co), (co, -s), (-s, -co), (-co, s))[q]


def sincos(x: Any) -> tuple[Any, Any]:
    """(sin x, cos x)."""
    if type(x) is float or type(x) is int:
        return _sincos_float(float(x))
    a, scalar = _as_array(x)
    r, q = _reduce(a)
    s, c = _sin_kernel(r), _cos_kernel(r)
    sin = np.select([q == 0, q == 1, q == 2], [s, c, -s], -c)
    cos = np.select([q == 0, q == 1, q == 2], [c, -s, -c], s)
    return _out(sin, scalar), _out(cos, scalar)


def sin(x: Any) -> Any:
    return sincos(x)[0]


def cos(x: Any) -> Any:
    return sincos(x)[1]


def tan(x: Any) -> Any:
    if type(x) is float or type(x) is int:
        s, c = _sincos_float(float(x))
        return s / c
    a, scalar = _as_array(x)
    s, c = sincos(a.reshape(-1))
    return _out((s / c).reshape(a.shape), scalar)


def _atan_unit(t: np.ndarray) -> np.ndarray:
    """atan(t) for 0 <= t <= 1."""
    big = t > _TAN_PIO8
    u = np.where(big, (t - 1.0) / (t + 1.0), t)  # |u| <= tan(pi/8)
    # half angle: atan(u) = 2 atan(u / (1 + sqrt(1 + u^2))), |v| <= tan(pi/16)
    v = u / (1.0 + np.sqrt(1.0 + u * u))
    z = v * v
    a = 2.0 * (v + v * (z * _horner(z, _ATAN_C)))
    return np.where(big, _PIO4 + a, a)


def _atan_unit_float(t: float) -> float:
    big = t > _TAN_PIO8
    u = (t - 1.0) / (t + 1.0) if big else t
    v = u / (1.0 + math.sqrt(1.0 + u * u))  # math.sqrt is correctly rounded, as np.sqrt
    z = v * v
    p = _ATAN_C[-1]
    for c in reversed(_ATAN_C[:-1]):
        p = p * z + c
    a = 2.0 * (v + v * (z * p))
    return _PIO4 + a if big else a


def arctan(x: Any) -> Any:
    if type(x) is float or type(x) is int:
        ax = abs(float(x))
        r = _PIO2 - _atan_unit_float(1.0 / ax) if ax > 1.0 else _atan_unit_float(ax)
        return math.copysign(r, float(x))
    a, scalar = _as_array(x)
    a_abs = np.abs(a)
    inv = a_abs > 1.0
    with np.errstate(divide="ignore"):
        t = np.where(inv, 1.0 / np.where(inv, a_abs, 1.0), a_abs)
    ra = _atan_unit(t)
    ra = np.where(inv, _PIO2 - ra, ra)
    return _out(np.copysign(ra, a), scalar)


def arctan2(y: Any, x: Any) -> Any:
    """The angle of (x, y) in [-pi, pi]; arctan2(0, 0) = 0 and arctan2(0, -x) = pi (sign of y kept)."""
    if (type(y) is float or type(y) is int) and (type(x) is float or type(x) is int):
        yf, xf = float(y), float(x)
        ay, ax = abs(yf), abs(xf)
        swap = ay > ax
        num, den = (ax, ay) if swap else (ay, ax)
        r = _atan_unit_float(num / den if den > 0.0 else 0.0)
        if swap:
            r = _PIO2 - r
        if math.copysign(1.0, xf) < 0.0:
            r = _PI - r
        return math.copysign(r, yf)
    ya, ys = _as_array(y)
    xa, xs = _as_array(x)
    ya, xa = np.broadcast_arrays(ya, xa)
    ay_a, ax_a = np.abs(ya), np.abs(xa)
    swap_a = ay_a > ax_a
    num_a = np.where(swap_a, ax_a, ay_a)
    den_a = np.where(swap_a, ay_a, ax_a)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(den_a > 0.0, num_a / np.where(den_a > 0.0, den_a, 1.0), 0.0)
    ra = _atan_unit(t)
    ra = np.where(swap_a, _PIO2 - ra, ra)
    ra = np.where(np.signbit(xa), _PI - ra, ra)
    return _out(np.copysign(ra, ya), ys and xs)


def hypot(x: Any, y: Any) -> Any:
    if (type(x) is float or type(x) is int) and (type(y) is float or type(y) is int):
        return math.sqrt(float(x) * float(x) + float(y) * float(y))
    xa, xs = _as_array(x)
    ya, ys = _as_array(y)
    return _out(np.sqrt(xa * xa + ya * ya), xs and ys)


def wrap_angle_rad(a: Any, upper_closed: bool = False) -> np.ndarray:
    """Angles wrapped to [-pi, pi), or with ``upper_closed`` to (-pi, pi] (the simulator's truth yaw).

    Only +, - and a floating-point remainder, all correctly rounded, so the same bits everywhere. The
    (-pi, pi] form is the mirror image -wrap(-a), bit for bit ``pi - mod(pi - a, 2 pi)``; the + 0.0 turns
    the -0.0 a yaw of 0 would give back into +0.0.
    """
    if upper_closed:
        return -wrap_angle_rad(-np.asarray(a, dtype=np.float64)) + 0.0
    return (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi
