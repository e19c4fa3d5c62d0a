"""The lap-closure back-end's smoother (src/backend/) against an independent scipy reference.

tests/backend_probe fills the back-end's record with a small random problem and runs the C solver
(Levenberg-Marquardt on the profile-stored normal equations, cs_be_solve_slice) to the end; here the
SAME model is written down again from src/backend/cs_be_factors.c and cs_be_solve.c (cs_be_cost) and
solved with scipy.optimize.least_squares:

- between factor i -> j: e = [R(-yaw_i)(p_j - p_i) - (1 + s)(dx, dy) + q dE u ;
  wrap(yaw_j - yaw_i - (dyaw - b t + k dist))], dE = (v_j^2 - v_i^2) / 2, u = (dx, dy) / max(dist, 1e-9),
  t = dt when dist >= 1 m/s * dt, else 0 (cs_be_moving_s); information inv(Q + diag(1e-6, 1e-6, 1e-8))
  / be_odom_var_scale with Q = cs_motion_covariance at yaw 0 (the motion's own frame);
- range-bearing factor: e = R(-yaw)(m - p) - o, information inv(J diag(sr^2, sb^2) J^T + 1e-6 I) with
  J = d(x, y)/d(range, bearing) at max(range, 1e-3), under the Huber kernel on the whitened norm
  (m2 <= k^2: m2, else 2 k sqrt(m2) - k^2), k = be_huber_k;
- priors: keyframe 0 about its initial pose, information diag(1e6, 1e6, 1e8); each calibration
  residual (b, k, s, q) about 0 with sigma be_*_sigma.

The cost is the plain sum (cs_be_cost); scipy minimises half of it, so the whitened, Huber-scaled
residual vector r has sum(r^2) == cs_be_cost exactly (the Huber factor is written into r as
sqrt(rho(m2) / m2) per factor, which is not what loss='huber' would do). Cones seen fewer than twice are
not variables and their detections do not count, as in number_cones. The probe reports any detection
the C solver's re-association moved and any cone its merge pass merged; the reference solves the
problem as the C solver finished it (the cones' "seen" counts stay the recorded ones, as in C).

Problems: a seeded numpy Generator draws a curved, speed-varying path of 30-80 keyframes (about 1 m
apart), 15-40 cones beside it at least 2.5 m apart (so nothing merges at be_merge_radius_m), range-bearing
detections with noise below the model's sigmas, and odometry with noise drawn from the model's own Q
and a known gyro bias, curvature, distance scale and slip (some start from nearly standing, so that
stretches slower than 1 m/s carry no gyro bias). The initial guess is dead reckoning (the C test's
build_lap) or, for the large-error case, a dead reckoning with an extra 0.06 rad/s heading drift.

Tolerances (C vs scipy). The C solver stops once an accepted step lowered the cost C by less than
C_STOP_REL_COST = 1e-4 of it, or moved no keyframe by 1 mm (cs_be_solve.c, decide()), so
its estimate is not scipy's to the last bit, and by how much depends on how well each variable is
determined. In whitened units (cost = |r|^2, covariance (J^T J)^-1) a last step that lowered the cost
by D < 1e-4 C had length about sqrt(D); when the iteration contracts the error by rho per step, the error
left is at most rho / sqrt(1 - rho^2) of that. So each variable is compared in its own posterior sigma:
|C - scipy| <= factor * KAPPA * sigma_i with KAPPA = sqrt(1e-4 C),
- factor 1 on smooth problems (Gauss-Newton, rho <= 1/sqrt(2)); 80 random problems (default and other
  weights) showed <= 0.43;
- factor 10 when range-bearing factors sit beyond the Huber threshold: the C solver re-weights them
  (k / m, iteratively reweighted least squares), which converges only linearly; 80 problems with 5 and
  10 % outliers showed <= 1.4. A cone whose every detection is beyond the threshold is left out: the
  kernel is linear in all of them, the cost nearly flat between them, and its J^T J sigma meaningless.
A fixed 1e-4 m / 1e-5 rad does not hold: the poses' posterior sigmas reach metres along the weakly
determined directions (30-80 m of driving, bearing sigma 0.1 rad), and on smooth problems the C solution
sits up to 9 cm (typically 0.1-5 mm) from scipy's along them, its cost within 2e-5 (relative) of scipy's.
The cost margins follow the same argument: the excess left is at most rho^2 / (1 - rho^2) x D, so
COST_REL_MARGIN 1e-4 (smooth) and COST_REL_MARGIN_HUBER 1e-3 (rho 0.95; 80 problems showed <= 8.4e-4).

test_reassociation_that_orphans_a_cone and test_solve_runs_to_convergence caught two back-end bugs
(fixed): a solve that stopped on a long step gaining little, and a cone left without detections after
re-association staying a variable with no factor.
"""

from __future__ import annotations

import configparser
import dataclasses
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares  # type: ignore[import-untyped]  # scipy 1.14 ships no stubs

# The C solver's stopping rule (cs_be_solve.c, decide()): an accepted step that lowered the cost by less
# than this fraction of it ends the solve (as does one that moved no keyframe by 1 mm).
C_STOP_REL_COST = 1e-4
TOL_FACTOR_SMOOTH = 1.0      # x KAPPA sigma: Gauss-Newton contracting the error at least at rho = 1/sqrt(2)
TOL_FACTOR_HUBER = 10.0      # ... re-weighted (IRLS) steps converge only linearly (rho up to 0.995)
COST_REL_MARGIN = C_STOP_REL_COST              # C cost over scipy's, smooth problems: rho^2 / (1 - rho^2) <= 1
COST_REL_MARGIN_HUBER = 10.0 * C_STOP_REL_COST  # ... under the kernel: rho up to 0.95 (9.3)
COST_MODEL_REL_TOL = 1e-9    # the cost model itself: C and numpy evaluate the same sums in another order
REF_STEP_SIGMA = 1e-5        # scipy's solution: a further Gauss-Newton step moves nothing by more than this x sigma

CAL_N = 4

# The motion and perception model's parameters (the defaults of src/cs_params.c); every run sends
# them to the probe explicitly, so both sides use the same numbers by construction.
DEFAULT_PARAMS: dict[str, float] = {
    "noise_along_m2_per_m": 4e-5,
    "noise_along_slip_m2_per_m_mps2": 4e-5,
    "noise_cross_m2_per_m": 1e-5,
    "noise_yaw_rad2_per_m": 1e-7,
    "noise_yaw_rad2_per_s": 2e-7,
    "noise_yaw_rad2_per_rad": 1e-6,
    "obs_sigma_range_m": 0.1,
    "obs_sigma_bearing_rad": 0.1,
    "be_odom_var_scale": 1.0,
    "be_heading_fix": 1.0,
    "be_huber_k": 2.0,
    "be_gyro_bias_sigma_radps": 1e-6,
    "be_curvature_sigma_radpm": 1e-6,
    "be_speed_scale_sigma": 0.02,
    "be_slip_sigma_pmps2": 0.01,
    "be_merge_radius_m": 0.5,
    # The iteration cap (default 10) is a real-time budget, not a convergence rule: lifted so that the
    # C solver stops at its convergence criterion, which is what the tolerances are about.
    "be_max_iterations": 100.0,
}

# The generator's truth.
TRUE_CALIB = np.array([0.004, 0.0005, 0.01, 0.005])  # gyro bias rad/s, curvature rad/m, scale 1, slip 1/(m/s^2)
TRUE_RANGE_SIGMA_M = 0.05
TRUE_BEARING_SIGMA_RAD = 0.02
MAX_RANGE_M = 12.0
HALF_FOV_RAD = 1.2


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@dataclasses.dataclass
class Problem:
    pose0: np.ndarray          # (n_kf, 3) initial guess x, y, yaw
    odo: np.ndarray            # (n_kf, 8) dx dy dyaw dist dt turn yaw_var accel (row 0 unused)
    speed_mps: np.ndarray      # (n_kf,)
    cone0: np.ndarray          # (n_lm, 2) initial guess
    colour: np.ndarray         # (n_lm,) 0..4
    obs_kf: np.ndarray         # (n_obs,)
    obs_lm: np.ndarray         # (n_obs,)
    obs_xy: np.ndarray         # (n_obs, 2) in the keyframe's frame
    obs_range_m: np.ndarray
    obs_bearing_rad: np.ndarray
    obs_tag: np.ndarray
    params: dict[str, float]
    prior: np.ndarray | None = None   # keyframe 0's prior centre (None: its initial pose)
    calib0: np.ndarray | None = None  # initial calibration (None: zeros)
    truth_pose: np.ndarray | None = None
    truth_cone: np.ndarray | None = None

    def to_text(self) -> str:
        f = "{:.17g}".format
        out = [f"param {k} {f(v)}" for k, v in self.params.items()]
        if self.prior is not None:
            out.append("prior " + " ".join(f(v) for v in self.prior))
        if self.calib0 is not None:
            out.append("calib " + " ".join(f(v) for v in self.calib0))
        for k in range(len(self.pose0)):
            vals = [*self.pose0[k], *self.odo[k], self.speed_mps[k]]
            out.append("kf " + " ".join(f(v) for v in vals))
        for i in range(len(self.cone0)):
            out.append(f"cone {f(self.cone0[i, 0])} {f(self.cone0[i, 1])} {int(self.colour[i])}")
        for o in range(len(self.obs_kf)):
            out.append(f"obs {int(self.obs_kf[o])} {int(self.obs_lm[o])} {f(self.obs_xy[o, 0])} {f(self.obs_xy[o, 1])} "
                       f"{f(self.obs_range_m[o])} {f(self.obs_bearing_rad[o])} {int(self.obs_tag[o])}")
        out.append("end")
        return "\n".join(out) + "\n"


@dataclasses.dataclass
class ProbeResult:
    pose: np.ndarray
    cones: dict[int, np.ndarray]
    calib: np.ndarray
    iterations: int
    cost_initial: float
    cost_final: float
    moved: dict[int, int]
    merged: dict[int, int]


def run_probe(probe: Path, text: str) -> ProbeResult:
    out = subprocess.run([str(probe)], input=text, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, f"backend_probe exit {out.returncode}: {out.stderr.strip()} {out.stdout[-400:]}"
    pose: list[list[float]] = []
    cones: dict[int, np.ndarray] = {}
    moved: dict[int, int] = {}
    merged: dict[int, int] = {}
    calib = np.zeros(CAL_N)
    iterations = 0
    cost = (np.nan, np.nan)
    for line in out.stdout.splitlines():
        t = line.split()
        if t[0] == "pose":
            assert int(t[1]) == len(pose)
            pose.append([float(v) for v in t[2:5]])
        elif t[0] == "cone":
            cones[int(t[1])] = np.array([float(t[2]), float(t[3])])
        elif t[0] == "calib":
            calib = np.array([float(v) for v in t[1:]])
        elif t[0] == "iterations":
            iterations = int(t[1])
        elif t[0] == "cost":
            cost = (float(t[1]), float(t[2]))
        elif t[0] == "moved":
            moved[int(t[1])] = int(t[2])
        elif t[0] == "merged":
            merged[int(t[1])] = int(t[2])
    return ProbeResult(np.array(pose), cones, calib, iterations, cost[0], cost[1], moved, merged)


# ---- the problem generator ----------------------------------------------------------------------

def _motion_cov(p: dict[str, float], dist: float, dt: float, turn: float, yaw_var: float, accel: float) -> np.ndarray:
    """cs_motion_covariance at yaw 0: the motion's noise in the frame it starts from."""
    va = (p["noise_along_m2_per_m"] + p["noise_along_slip_m2_per_m_mps2"] * accel) * dist
    vc = p["noise_cross_m2_per_m"] * dist
    vy = (p["noise_yaw_rad2_per_m"] * dist + p["noise_yaw_rad2_per_s"] * dt + p["noise_yaw_rad2_per_rad"] * turn +
          yaw_var)
    vl = vc + vy * dist * dist / 3.0
    cly = vy * dist / 2.0
    return np.array([[va, 0.0, 0.0], [0.0, vl, cly], [0.0, cly, vy]])


def _compose(pose: np.ndarray, d: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.array([pose[0] + c * d[0] - s * d[1], pose[1] + s * d[0] + c * d[1], wrap(pose[2] + d[2])])


def _to_frame(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = pts - pose[:2]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def make_problem(rng: np.random.Generator, *, params: dict[str, float] | None = None, extra_drift_radps: float = 0.0,
                 outlier_frac: float = 0.0, ramp_m: float = 0.0) -> Problem:
    """A curved drive with cones beside it (see the module docstring); ramp_m > 0 starts it from nearly
    standing, the speed growing over the first ramp_m metres (stretches slower than 1 m/s carry no gyro
    bias, cs_be_moving_s)."""
    p = dict(DEFAULT_PARAMS if params is None else params)
    n_kf = int(rng.integers(30, 81))
    n_cones = int(rng.integers(15, 41))
    b_true, k_true, s_true, q_true = TRUE_CALIB
    # Truth: curvature and speed vary smoothly along the path, 10 sub-steps per keyframe.
    sub = 10
    curv_amp = rng.uniform(0.03, 0.08)
    curv_freq = rng.uniform(0.05, 0.15)
    phase = rng.uniform(0, 2 * np.pi)
    truth = np.zeros((n_kf, 3))
    speed = np.zeros(n_kf)
    odo = np.zeros((n_kf, 8))
    x = np.zeros(3)
    s_m = 0.0

    def speed_at_mps(s_along_m: float) -> float:
        ramp = min(1.0, 0.05 + s_along_m / ramp_m) if ramp_m > 0.0 else 1.0
        return ramp * (7.0 + 3.0 * np.sin(0.08 * s_along_m + phase))

    speed[0] = speed_at_mps(0.0)
    for k in range(1, n_kf):
        step_m = rng.uniform(0.8, 1.2)
        ds = step_m / sub
        start = x.copy()
        dt = turn = 0.0
        for _ in range(sub):
            curv_radpm = curv_amp * np.sin(curv_freq * s_m + phase)
            v = speed_at_mps(s_m + 0.5 * ds)
            dyaw = curv_radpm * ds
            if abs(dyaw) < 1e-12:
                d = np.array([ds, 0.0, 0.0])
            else:
                r = ds / dyaw
                d = np.array([r * np.sin(dyaw), r * (1.0 - np.cos(dyaw)), dyaw])
            x = _compose(x, d)
            dt += ds / v
            turn += abs(dyaw)
            s_m += ds
        truth[k] = x
        speed[k] = speed_at_mps(s_m)
        rel = _to_frame(start, x[None, :2])[0]
        dyaw_true = wrap(x[2] - start[2])
        accel = abs(speed[k] - speed[k - 1]) / dt
        yaw_var = rng.uniform(0.0, 1e-7)
        d_e = 0.5 * (speed[k] ** 2 - speed[k - 1] ** 2)
        # Measured distance f x true: with it the C residual is zero at the true calibration.
        f = (1.0 + q_true * d_e / step_m) / (1.0 + s_true)
        dist_meas = f * step_m
        t_moving = dt if dist_meas >= dt else 0.0
        q = _motion_cov(p, dist_meas, dt, turn, yaw_var, accel)
        noise = np.linalg.cholesky(q) @ rng.normal(size=3)
        odo[k] = [f * rel[0] + noise[0], f * rel[1] + noise[1],
                  dyaw_true + b_true * t_moving - k_true * dist_meas + noise[2], dist_meas, dt, turn, yaw_var, accel]
    # Cones: pairs beside the path at random arc positions, at least 2.5 m apart.
    cones: list[np.ndarray] = []
    tries = 0
    while len(cones) < n_cones and tries < 10000:
        tries += 1
        k = int(rng.integers(0, n_kf))
        side = rng.choice([-1.0, 1.0])
        lat = side * rng.uniform(1.5, 3.0)
        c = truth[k, :2] + lat * np.array([-np.sin(truth[k, 2]), np.cos(truth[k, 2])]) + rng.normal(scale=0.3, size=2)
        if all(np.hypot(*(c - o)) >= 2.5 for o in cones) and np.min(np.hypot(*(truth[:, :2] - c).T)) > 1.0:
            cones.append(c)
    cone_truth = np.array(cones)
    colour = np.where(rng.random(len(cone_truth)) < 0.5, 1, 2)
    # Initial guess: dead reckoning from the true start (plus an optional extra heading drift).
    pose0 = np.zeros((n_kf, 3))
    pose0[0] = truth[0]
    for k in range(1, n_kf):
        d = odo[k, :3].copy()
        d[2] += extra_drift_radps * odo[k, 4]
        pose0[k] = _compose(pose0[k - 1], d)
    # Detections.
    obs_kf, obs_lm, obs_xy, obs_r, obs_b, obs_tag = [], [], [], [], [], []
    cone0 = np.full((len(cone_truth), 2), np.nan)
    for k in range(n_kf):
        rel = _to_frame(truth[k], cone_truth)
        r = np.hypot(rel[:, 0], rel[:, 1])
        b = np.arctan2(rel[:, 1], rel[:, 0])
        for i in np.flatnonzero((r < MAX_RANGE_M) & (r > 1.0) & (np.abs(b) < HALF_FOV_RAD)):
            rn = r[i] + rng.normal(scale=TRUE_RANGE_SIGMA_M)
            bn = b[i] + rng.normal(scale=TRUE_BEARING_SIGMA_RAD)
            if rng.random() < outlier_frac:
                off = rng.uniform(0.8, 1.5)
                rn += off if rn - off < 0.5 or rng.random() < 0.5 else -off
            xy = rn * np.array([np.cos(bn), np.sin(bn)])
            obs_kf.append(k)
            obs_lm.append(i)
            obs_xy.append(xy)
            obs_r.append(rn)
            obs_b.append(bn)
            obs_tag.append(colour[i])
            if np.isnan(cone0[i, 0]):
                c, s = np.cos(pose0[k, 2]), np.sin(pose0[k, 2])
                cone0[i] = pose0[k, :2] + np.array([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])
    unseen = np.isnan(cone0[:, 0])
    cone0[unseen] = cone_truth[unseen]  # never observed: not a variable, any position will do
    return Problem(pose0, odo, speed, cone0, colour, np.array(obs_kf, dtype=int), np.array(obs_lm, dtype=int),
                   np.array(obs_xy), np.array(obs_r), np.array(obs_b), np.array(obs_tag, dtype=int), p,
                   truth_pose=truth, truth_cone=cone_truth)


# ---- the reference model ------------------------------------------------------------------------

class Reference:
    """cs_be_cost's model as a least-squares problem: variables are the keyframe poses, the solved cones
    and the calibration; residuals are whitened per factor, the range-bearing ones Huber-scaled."""

    def __init__(self, prob: Problem, moved: dict[int, int] | None = None, merged: dict[int, int] | None = None):
        self.prob = prob
        p = prob.params
        n_lm = len(prob.cone0)
        self.parent = np.full(n_lm, -1)
        for i, into in (merged or {}).items():
            self.parent[i] = into
        obs_lm = prob.obs_lm.copy()
        for o, lm in (moved or {}).items():
            obs_lm[o] = lm
        # number_cones: a root is solved when the detections recorded against it and the cones merged
        # into it number at least two (the recorded counts: re-association does not change them).
        recorded = np.bincount(prob.obs_lm, minlength=n_lm)
        roots = np.array([self.root(i) for i in range(n_lm)])
        total = np.bincount(roots, weights=recorded, minlength=n_lm)
        self.solved = [i for i in range(n_lm) if self.parent[i] < 0 and total[i] >= 2]
        col = {c: j for j, c in enumerate(self.solved)}
        obs_root = roots[obs_lm] if len(obs_lm) else np.zeros(0, dtype=int)
        use = np.array([r in col for r in obs_root], dtype=bool)
        self.o_kf = prob.obs_kf[use]
        self.o_col = np.array([col[r] for r in obs_root[use]], dtype=int)
        self.o_xy = prob.obs_xy[use]
        self.n_kf = len(prob.pose0)
        self.n_cone = len(self.solved)
        self.n_var = 3 * self.n_kf + 2 * self.n_cone + CAL_N
        # Between factors (k-1 -> k for k >= 1).
        odo = prob.odo[1:]
        self.odo = odo
        self.dke = 0.5 * (prob.speed_mps[1:] ** 2 - prob.speed_mps[:-1] ** 2)
        self.t_moving = np.where(odo[:, 3] >= 1.0 * odo[:, 4], odo[:, 4], 0.0)
        lens = np.where(odo[:, 3] > 1e-9, odo[:, 3], 1e-9)
        self.u = odo[:, :2] / lens[:, None]
        sqrt_w = []
        for row in odo:
            # With the heading fix (be_heading_fix, the default) the calibration's heading variance is
            # not white noise of the stretch (cs_be_between_info leaves it out).
            yaw_var = 0.0 if p["be_heading_fix"] else row[6]
            q = _motion_cov(p, row[3], row[4], row[5], yaw_var, row[7]) + np.diag([1e-6, 1e-6, 1e-8])
            w = np.linalg.inv(q) / p["be_odom_var_scale"]
            w = 0.5 * (w + w.T)
            sqrt_w.append(np.linalg.cholesky(w).T)  # W = L L^T, whitened residual L^T e
        self.between_lt = np.array(sqrt_w).reshape(-1, 3, 3)
        # Range-bearing factors.
        rng_m = np.maximum(prob.obs_range_m[use], 1e-3)
        sb, cb = np.sin(prob.obs_bearing_rad[use]), np.cos(prob.obs_bearing_rad[use])
        j = np.stack([np.stack([cb, -rng_m * sb], -1), np.stack([sb, rng_m * cb], -1)], -2)
        r = np.diag([p["obs_sigma_range_m"] ** 2, p["obs_sigma_bearing_rad"] ** 2])
        cov = j @ r @ np.swapaxes(j, -1, -2) + 1e-6 * np.eye(2)
        w = np.linalg.inv(cov)
        w = 0.5 * (w + np.swapaxes(w, -1, -2))
        self.rb_lt = np.swapaxes(np.linalg.cholesky(w), -1, -2).reshape(-1, 2, 2)
        self.huber_k = p["be_huber_k"]
        self.cal_sigma = np.array([p["be_gyro_bias_sigma_radps"], p["be_curvature_sigma_radpm"],
                                   p["be_speed_scale_sigma"], p["be_slip_sigma_pmps2"]])
        self.prior = prob.pose0[0] if prob.prior is None else prob.prior

    def root(self, i: int) -> int:
        guard = 0
        while self.parent[i] >= 0 and guard < len(self.parent):
            i = int(self.parent[i])
            guard += 1
        return i

    # -- packing
    def pack(self, pose: np.ndarray, cones: np.ndarray, calib: np.ndarray) -> np.ndarray:
        return np.concatenate([pose.ravel(), cones.ravel(), calib])

    def unpack(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = 3 * self.n_kf
        b = a + 2 * self.n_cone
        return v[:a].reshape(-1, 3), v[a:b].reshape(-1, 2), v[b:]

    def initial(self) -> np.ndarray:
        c0 = np.zeros(CAL_N) if self.prob.calib0 is None else self.prob.calib0
        return self.pack(self.prob.pose0, self.prob.cone0[self.solved], c0)

    # -- residuals and Jacobian
    def _between(self, pose: np.ndarray, cal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        xi, xj = pose[:-1], pose[1:]
        c, s = np.cos(xi[:, 2]), np.sin(xi[:, 2])
        dx, dy = xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1]
        z = self.odo
        e = np.column_stack([
            c * dx + s * dy - (1.0 + cal[2]) * z[:, 0] + cal[3] * self.dke * self.u[:, 0],
            -s * dx + c * dy - (1.0 + cal[2]) * z[:, 1] + cal[3] * self.dke * self.u[:, 1],
            wrap(xj[:, 2] - xi[:, 2] - (z[:, 2] - cal[0] * self.t_moving + cal[1] * z[:, 3])),
        ])
        n = len(z)
        ji = np.zeros((n, 3, 3))
        ji[:, 0] = np.column_stack([-c, -s, -s * dx + c * dy])
        ji[:, 1] = np.column_stack([s, -c, -c * dx - s * dy])
        ji[:, 2, 2] = -1.0
        jj = np.zeros((n, 3, 3))
        jj[:, 0, 0], jj[:, 0, 1], jj[:, 1, 0], jj[:, 1, 1], jj[:, 2, 2] = c, s, -s, c, 1.0
        jc = np.zeros((n, 3, CAL_N))
        jc[:, 0, 2], jc[:, 0, 3] = -z[:, 0], self.dke * self.u[:, 0]
        jc[:, 1, 2], jc[:, 1, 3] = -z[:, 1], self.dke * self.u[:, 1]
        jc[:, 2, 0], jc[:, 2, 1] = self.t_moving, -z[:, 3]
        return e, ji, jj, jc

    def _rangebearing(self, pose: np.ndarray, cones: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = pose[self.o_kf]
        m = cones[self.o_col]
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        dx, dy = m[:, 0] - x[:, 0], m[:, 1] - x[:, 1]
        e = np.column_stack([c * dx + s * dy, -s * dx + c * dy]) - self.o_xy
        n = len(x)
        jx = np.zeros((n, 2, 3))
        jx[:, 0] = np.column_stack([-c, -s, -s * dx + c * dy])
        jx[:, 1] = np.column_stack([s, -c, -c * dx - s * dy])
        jm = np.zeros((n, 2, 2))
        jm[:, 0, 0], jm[:, 0, 1], jm[:, 1, 0], jm[:, 1, 1] = c, s, -s, c
        return e, jx, jm

    def _huber_scale(self, m2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """s = sqrt(rho(m2) / m2) and ds/dm (m = sqrt(m2)); rho as cs_be_solve.c huber()."""
        k = self.huber_k
        m = np.sqrt(m2)
        out = m2 > k * k
        s = np.ones_like(m2)
        ds = np.zeros_like(m2)
        mo = m[out]
        s[out] = np.sqrt((2.0 * k * mo - k * k) / (mo * mo))
        ds[out] = k * (k - mo) / (s[out] * mo ** 3)
        return s, ds

    def residuals(self, v: np.ndarray) -> np.ndarray:
        pose, cones, cal = self.unpack(v)
        prior = np.array([pose[0, 0] - self.prior[0], pose[0, 1] - self.prior[1], wrap(pose[0, 2] - self.prior[2])])
        r_prior = np.array([1e3, 1e3, 1e4]) * prior
        r_cal = cal / self.cal_sigma
        e, *_ = self._between(pose, cal)
        r_bt = np.einsum("nab,nb->na", self.between_lt, e).ravel()
        e2, *_ = self._rangebearing(pose, cones)
        w = np.einsum("nab,nb->na", self.rb_lt, e2)
        s, _ = self._huber_scale(np.sum(w * w, axis=1))
        return np.concatenate([r_prior, r_cal, r_bt, (w * s[:, None]).ravel()])

    def jacobian(self, v: np.ndarray) -> np.ndarray:
        pose, cones, cal = self.unpack(v)
        n_bt, n_rb = self.n_kf - 1, len(self.o_kf)
        jac = np.zeros((3 + CAL_N + 3 * n_bt + 2 * n_rb, self.n_var))
        cal0 = 3 * self.n_kf + 2 * self.n_cone
        jac[0:3, 0:3] = np.diag([1e3, 1e3, 1e4])
        jac[3:3 + CAL_N, cal0:] = np.diag(1.0 / self.cal_sigma)
        row = 3 + CAL_N
        _, ji, jj, jc = self._between(pose, cal)
        lt = self.between_lt
        a_i, a_j, a_c = lt @ ji, lt @ jj, lt @ jc
        rows = row + 3 * np.arange(n_bt)[:, None] + np.arange(3)            # (n_bt, 3)
        cols = 3 * np.arange(n_bt)[:, None] + np.arange(3)                  # keyframe i's columns
        jac[rows[:, :, None], cols[:, None, :]] = a_i
        jac[rows[:, :, None], cols[:, None, :] + 3] = a_j
        jac[rows[:, :, None], cal0 + np.arange(CAL_N)[None, None, :]] = a_c
        row += 3 * n_bt
        e2, jx, jm = self._rangebearing(pose, cones)
        w = np.einsum("nab,nb->na", self.rb_lt, e2)
        m2 = np.sum(w * w, axis=1)
        s, ds = self._huber_scale(m2)
        m = np.sqrt(np.maximum(m2, 1e-300))
        blk = np.concatenate([self.rb_lt @ jx, self.rb_lt @ jm], axis=2)  # (n, 2, 5): d(w)/d(pose, cone)
        dm = np.einsum("na,nac->nc", w, blk) / m[:, None]                  # d(m)/d(pose, cone)
        full = s[:, None, None] * blk + (ds[:, None] * w)[:, :, None] * dm[:, None, :]
        rows = row + 2 * np.arange(n_rb)[:, None] + np.arange(2)            # (n_rb, 2)
        kf_cols = 3 * self.o_kf[:, None] + np.arange(3)
        cone_cols = 3 * self.n_kf + 2 * self.o_col[:, None] + np.arange(2)
        jac[rows[:, :, None], kf_cols[:, None, :]] = full[:, :, :3]
        jac[rows[:, :, None], cone_cols[:, None, :]] = full[:, :, 3:]
        return jac

    def cost(self, v: np.ndarray) -> float:
        """cs_be_cost: the sum (not half) of the squared whitened, Huber-scaled residuals."""
        r = self.residuals(v)
        return float(r @ r)

    def solve(self, x0: np.ndarray | None = None) -> np.ndarray:
        """MINPACK's Levenberg-Marquardt to the tolerances' floor; then checks that a further Gauss-Newton
        step would move no variable by REF_STEP_SIGMA of its sigma (the reference is converged far beyond
        the comparison's tolerances)."""
        res = least_squares(self.residuals, self.initial() if x0 is None else x0, jac=self.jacobian, method="lm",
                            ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=5000)
        assert res.status > 0, res.message
        j = self.jacobian(res.x)
        step = np.linalg.lstsq(j, -self.residuals(res.x), rcond=None)[0]
        sig = np.sqrt(np.maximum(np.diag(np.linalg.pinv(j.T @ j)), 0.0))  # 0: a variable without a factor
        assert np.all(np.abs(step) <= REF_STEP_SIGMA * sig + 1e-15), "scipy's solution is not converged"
        return res.x

    def sigmas(self, v: np.ndarray) -> np.ndarray:
        """Posterior sigma of every variable: the cost is -2 log-likelihood, so the covariance is (J^T J)^-1."""
        j = self.jacobian(v)
        return np.sqrt(np.diag(np.linalg.inv(j.T @ j)))


# ---- fixtures and comparisons -------------------------------------------------------------------

@pytest.fixture(scope="module")
def probe(build_dir: Path) -> Path:
    p = build_dir / "tests" / "backend_probe"
    if not p.exists():
        pytest.fail(f"{p} is missing: build the project first (cmake --build {build_dir} --target backend_probe)")
    return p


def _c_vector(ref: Reference, got: ProbeResult) -> np.ndarray:
    assert sorted(got.cones) == ref.solved, "the C solver and the reference disagree on which cones are variables"
    return ref.pack(got.pose, np.array([got.cones[i] for i in ref.solved]).reshape(-1, 2), got.calib)


def _huber_active(ref: Reference, v: np.ndarray) -> int:
    """Range-bearing factors beyond the Huber threshold at v."""
    pose, cones, _ = ref.unpack(v)
    w = np.einsum("nab,nb->na", ref.rb_lt, ref._rangebearing(pose, cones)[0])
    return int(np.sum(np.sum(w * w, axis=1) > ref.huber_k ** 2))


def _flat_cones(ref: Reference, v: np.ndarray) -> np.ndarray:
    """Solved cones whose every detection is beyond the Huber threshold at v: the kernel is linear in all
    of them, so the cost hardly changes between the detections and the cone's sigma from J^T J says
    nothing about where a stopped solver may leave it."""
    pose, cones, _ = ref.unpack(v)
    w = np.einsum("nab,nb->na", ref.rb_lt, ref._rangebearing(pose, cones)[0])
    inside = np.sum(w * w, axis=1) <= ref.huber_k ** 2
    return np.flatnonzero(np.bincount(ref.o_col, weights=inside, minlength=ref.n_cone) == 0)


def _compare(ref: Reference, got: ProbeResult, c_v: np.ndarray, py_v: np.ndarray, factor: float, label: str) -> None:
    """Every variable within factor * KAPPA * its posterior sigma, KAPPA = sqrt(C_STOP_REL_COST * cost)
    (module docstring), but the cones of _flat_cones; absolute deviations in the message."""
    d = c_v - py_v
    d[2:3 * ref.n_kf:3] = wrap(d[2:3 * ref.n_kf:3])
    sig = ref.sigmas(py_v)
    kappa = float(np.sqrt(C_STOP_REL_COST * got.cost_final))
    check = np.ones(ref.n_var, dtype=bool)
    flat = _flat_cones(ref, py_v)
    for c in flat:
        check[3 * ref.n_kf + 2 * c:3 * ref.n_kf + 2 * c + 2] = False
    dp, dc, dcal = ref.unpack(d)
    ratio = np.abs(d) / sig / kappa
    info = (f"{label}: max |C - scipy| pose {np.max(np.hypot(dp[:, 0], dp[:, 1])):.2e} m, "
            f"yaw {np.max(np.abs(dp[:, 2])):.2e} rad, cone {np.max(np.hypot(dc[:, 0], dc[:, 1]), initial=0.0):.2e} m, "
            f"calib {np.array2string(np.abs(dcal), precision=2)}; worst {np.max(ratio[check]):.3f} x KAPPA "
            f"{kappa:.2e} sigma (allowed {factor}; {len(flat)} flat cones left out); cost C {got.cost_final:.10g} "
            f"scipy {ref.cost(py_v):.10g}; {got.iterations} C iterations")
    print(info)
    assert np.all(ratio[check] <= factor), info


def _solve_both(probe: Path, prob: Problem) -> tuple[Reference, ProbeResult, np.ndarray, np.ndarray]:
    got = run_probe(probe, prob.to_text())
    ref = Reference(prob, got.moved, got.merged)
    return ref, got, _c_vector(ref, got), ref.solve()


NONDEFAULT_WEIGHTS = dict(be_odom_var_scale=4.0, be_gyro_bias_sigma_radps=0.01, be_curvature_sigma_radpm=0.001,
                          be_speed_scale_sigma=0.05, be_slip_sigma_pmps2=0.02, obs_sigma_range_m=0.2,
                          obs_sigma_bearing_rad=0.05, be_huber_k=1.5)
SEEDS = [11, 12, 13, 14]


@pytest.mark.parametrize("seed", SEEDS)
def test_cost_model_matches_c(probe: Path, seed: int) -> None:
    """The reference's cost equals cs_be_cost at arbitrary points (the probe's cost at its initial guess:
    poses 0.3 m / 0.05 rad off, a shifted prior centre, a non-zero calibration, outliers beyond the kernel),
    so a disagreement of the solutions is the solver's, not the transcription's."""
    rng = np.random.default_rng(seed)
    prob = make_problem(rng, params=dict(DEFAULT_PARAMS, **NONDEFAULT_WEIGHTS) if seed == SEEDS[-1] else None,
                        outlier_frac=0.1, ramp_m=10.0)
    assert np.any(prob.odo[1:, 3] < prob.odo[1:, 4])  # a stretch slower than 1 m/s
    prob.odo[5, [0, 1, 3]] = 0.0  # a stretch standing (the slip direction's 1e-9 floor) ...
    prob.obs_range_m[0] = 0.0     # ... and a detection at range 0 (the information's 1e-3 floor)
    prob.prior = prob.pose0[0] + rng.normal(scale=[0.05, 0.05, 0.01])
    prob.calib0 = rng.normal(scale=[0.003, 0.001, 0.01, 0.005])
    prob.pose0 = prob.pose0 + rng.normal(scale=[0.3, 0.3, 0.05], size=prob.pose0.shape)
    got = run_probe(probe, prob.to_text())
    ref = Reference(prob)  # the initial cost is taken before any re-association
    assert _huber_active(ref, ref.initial()) > 0
    assert got.cost_initial == pytest.approx(ref.cost(ref.initial()), rel=COST_MODEL_REL_TOL)


@pytest.mark.parametrize("seed", SEEDS)
def test_solution_matches_scipy(probe: Path, seed: int) -> None:
    """Smooth problems (detection noise well inside the model's sigmas); the second starts from nearly
    standing, the last weighs every factor differently (odometry variance scale, calibration priors,
    detection sigmas, kernel threshold)."""
    params = dict(DEFAULT_PARAMS, **NONDEFAULT_WEIGHTS) if seed == SEEDS[-1] else None
    prob = make_problem(np.random.default_rng(seed), params=params, ramp_m=10.0 if seed == SEEDS[1] else 0.0)
    ref, got, c_v, py_v = _solve_both(probe, prob)
    assert _huber_active(ref, py_v) == 0
    _compare(ref, got, c_v, py_v, TOL_FACTOR_SMOOTH, f"seed {seed}")
    # The C solver reports the cost of what it returns.
    assert ref.cost(c_v) == pytest.approx(got.cost_final, rel=COST_MODEL_REL_TOL)


@pytest.mark.parametrize("seed,outlier_frac", [(11, 0.0), (12, 0.0), (13, 0.0), (11, 0.05), (12, 0.05), (13, 0.1)])
def test_c_cost_not_worse_than_scipy(probe: Path, seed: int, outlier_frac: float) -> None:
    prob = make_problem(np.random.default_rng(seed), outlier_frac=outlier_frac)
    ref, got, _, py_v = _solve_both(probe, prob)
    margin = COST_REL_MARGIN_HUBER if _huber_active(ref, py_v) else COST_REL_MARGIN
    py_cost = ref.cost(py_v)
    assert got.cost_final <= py_cost * (1.0 + margin), f"C {got.cost_final!r} scipy {py_cost!r} (margin {margin})"
    assert got.cost_final < got.cost_initial


@pytest.mark.parametrize("huber_k", [2.0, 100.0])
def test_outliers_under_huber_and_without(probe: Path, huber_k: float) -> None:
    """Outlying ranges (0.8-1.5 m off, 10 % of detections) under the kernel (k = 2 sigma: many factors beyond
    it) and with the kernel out of reach (k = 100 sigma: plain least squares, large residuals). The
    re-association moves some of these detections to a neighbour: the reference follows it."""
    params = dict(DEFAULT_PARAMS, be_huber_k=huber_k)
    prob = make_problem(np.random.default_rng(21), params=params, outlier_frac=0.1)
    ref, got, c_v, py_v = _solve_both(probe, prob)
    beyond = _huber_active(ref, py_v)
    if huber_k == 2.0:
        assert beyond >= 5, "the kernel is not exercised"
    else:
        assert beyond == 0
    _compare(ref, got, c_v, py_v, TOL_FACTOR_HUBER if beyond else TOL_FACTOR_SMOOTH, f"huber_k {huber_k}")


def test_large_initial_error(probe: Path) -> None:
    """A dead reckoning that drifts metres (0.06 rad/s more heading rate): both solvers reach the solution
    they reach from the good guess."""
    seed = 31
    prob = make_problem(np.random.default_rng(seed), extra_drift_radps=0.06)
    good = make_problem(np.random.default_rng(seed))
    assert prob.truth_pose is not None
    drift_m = float(np.max(np.hypot(*(prob.pose0[:, :2] - prob.truth_pose[:, :2]).T)))
    assert drift_m > 3.0, f"the guess is only {drift_m:.2f} m off"
    ref, got, c_v, py_v = _solve_both(probe, prob)
    assert not got.moved and not got.merged
    _compare(ref, got, c_v, py_v, TOL_FACTOR_SMOOTH, f"drifted guess ({drift_m:.1f} m)")
    ref_good, got_good, c_good, py_good = _solve_both(probe, good)
    assert ref_good.solved == ref.solved
    # scipy lands on the same point from both guesses; the two C solutions each within the bound of it.
    d = py_good - py_v
    d[2:3 * ref.n_kf:3] = wrap(d[2:3 * ref.n_kf:3])
    assert np.max(np.abs(d) / ref.sigmas(py_v)) < 1e-6
    _compare(ref, got_good, c_good, py_v, TOL_FACTOR_SMOOTH, "good guess")
    pose, _, _ = ref.unpack(py_v)
    assert np.max(np.hypot(*(pose[:, :2] - prob.truth_pose[:, :2]).T)) < drift_m / 5.0


@pytest.mark.parametrize("seed,kind", [(29, "drifted guess"), (39, "outliers, k = 100")])
def test_solve_runs_to_convergence(probe: Path, seed: int, kind: str) -> None:
    if kind == "drifted guess":
        prob = make_problem(np.random.default_rng(seed), extra_drift_radps=0.06)
    else:
        prob = make_problem(np.random.default_rng(seed), params=dict(DEFAULT_PARAMS, be_huber_k=100.0),
                            outlier_frac=0.1)
    ref, got, c_v, py_v = _solve_both(probe, prob)
    assert got.cost_final <= ref.cost(py_v) * (1.0 + COST_REL_MARGIN), f"C {got.cost_final} scipy {ref.cost(py_v)}"
    _compare(ref, got, c_v, py_v, TOL_FACTOR_SMOOTH, f"{kind}, seed {seed}")


def _orphaned_cone_problem() -> Problem:
    """Straight along +x, five keyframes 1 m apart, exact odometry and detections. Cones 0 (6, 3) and 1 (6, -3)
    are seen from every keyframe, but keyframe 0's detection of cone 0 and keyframe 1's detection of cone 1 are
    recorded against cone 2 (the filter's wrong association). Cone 2 cannot fit both (6 m apart), so the
    re-association moves both to cones 0 and 1: cone 2 is left without a factor."""
    n = 5
    pose = np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)])
    odo = np.zeros((n, 8))
    odo[1:, 0], odo[1:, 3], odo[1:, 4] = 1.0, 1.0, 0.1
    cones = np.array([[6.0, 3.0], [6.0, -3.0], [6.0, 0.0]])
    kf, lm, xy = [], [], []
    for k in range(n):
        for i in (0, 1):
            kf.append(k)
            lm.append(2 if (k, i) in ((0, 0), (1, 1)) else i)
            xy.append(cones[i] - pose[k, :2])
    xy_a = np.array(xy)
    return Problem(pose, odo, np.full(n, 10.0), cones.copy(), np.array([1, 1, 1]), np.array(kf), np.array(lm), xy_a,
                   np.hypot(xy_a[:, 0], xy_a[:, 1]), np.arctan2(xy_a[:, 1], xy_a[:, 0]), np.ones(n * 2, dtype=int),
                   dict(DEFAULT_PARAMS))


def test_reassociation_that_orphans_a_cone(probe: Path) -> None:
    prob = _orphaned_cone_problem()
    got = run_probe(probe, prob.to_text())
    assert got.moved == {0: 0, 3: 1}
    ref = Reference(prob, got.moved, got.merged)
    py_v = ref.solve()
    py_pose, _, _ = ref.unpack(py_v)
    assert ref.cost(py_v) < 1e-12  # exact data: the re-associated problem has a zero-cost solution (the truth)
    # 1e-4 m: the solver stops once no keyframe moves a millimetre; what is left is second order.
    assert np.max(np.abs(got.pose - py_pose)) < 1e-4, f"C poses {np.max(np.abs(got.pose - py_pose)):.2e} off"
    assert got.cost_final < 1e-4, f"C cost {got.cost_final}"  # of 112 at the start: the same stopping rule


def test_model_parameters_are_the_defaults() -> None:
    """DEFAULT_PARAMS are the shipped defaults (config/coneslam.ini, which tests/test_config_file.c holds to
    cs_params_default), but the iteration cap the comparisons lift."""
    ini = configparser.ConfigParser(inline_comment_prefixes=(" ;",))
    ini.read(Path(__file__).resolve().parents[2] / "config" / "coneslam.ini")
    shipped = {k: v for sec in ini.sections() for k, v in ini[sec].items()}
    for name, value in DEFAULT_PARAMS.items():
        if name != "be_max_iterations":
            assert float(shipped[name]) == pytest.approx(value, rel=1e-12), name


@pytest.mark.parametrize("text,why", [
    ("", "truncated"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\n", "no end"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 nan\nend\n", "non-finite"),
    ("kf 0 0 0 0 0 0 -1 0 0 0 0 0\nend\n", "negative distance"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0\nend\n", "short kf"),
    ("end\n", "no keyframes"),
    ("param no_such_param 1\nend\n", "unknown param"),
    ("param be_huber_k 1e9\nkf 0 0 0 0 0 0 0 0 0 0 0 0\nend\n", "param out of range"),
    ("param be_huber_k inf\nkf 0 0 0 0 0 0 0 0 0 0 0 0\nend\n", "param not finite"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\nobs 0 0 1 1 1 1 1\nend\n", "obs of a missing cone"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\ncone 1 1 1\nobs 3 0 1 1 1 1 1\nend\n", "obs from a missing keyframe"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\ncone 1 1 1\nobs -1 0 1 1 1 1 1\nend\n", "negative index"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\ncone 1 1 1\nobs 0 0 1 1 -1 1 1\nend\n", "negative range"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\ncone 1 1 9\nend\n", "bad colour"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\ncone 1 1 1\nparam be_huber_k 3\nend\n", "out of order"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\nkf 0 0 0 0 0 0 0 0 0 0 0 0\ncone 1 1 1\n"
     "obs 1 0 1 1 1 1 1\nobs 0 0 1 1 1 1 1\nend\n", "obs out of keyframe order"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\n" + "cone 1 1 1\n" * 2049 + "end\n", "over CS_BE_MAX_LANDMARKS (2048)"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\n" * 2049 + "end\n", "over CS_BE_MAX_KEYFRAMES (2048)"),
    ("kf " + "1 " * 2000 + "\nend\n", "line too long"),
    ("kf 0 0 0 0 0 0 0 0 0 0 0 0\nsolve\nend\n", "unknown record"),
])
def test_bad_input_is_refused(probe: Path, text: str, why: str) -> None:
    out = subprocess.run([str(probe)], input=text, capture_output=True, text=True, timeout=30)
    assert out.returncode == 2, f"{why}: exit {out.returncode}"
    assert out.stderr.startswith("backend_probe:"), why
    assert out.stdout == "", why


def test_observations_over_capacity_are_refused(probe: Path) -> None:
    """CS_BE_MAX_OBS (65536) + 1 detections: refused by count, not written past the record."""
    text = "kf 0 0 0 0 0 0 0 0 0 0 0 0\ncone 1 1 1\n" + "obs 0 0 1 1 1.4 0.78 1\n" * 65537 + "end\n"
    out = subprocess.run([str(probe)], input=text, capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "CS_BE_MAX_OBS" in out.stderr
