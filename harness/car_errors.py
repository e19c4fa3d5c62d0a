"""Per-seed physical errors of the simulated car: the calibration a real car never quite has.

Without these the simulator flatters the SLAM: the gyro's yaw rate is exactly the kinematic
v·tan(δ)/L, the wheel radius the node assumes is the true one, the steering reads the road-wheel angle
and every run starts with the same standstill and the same perception. A real car differs from its
data sheet, and differently every day (tyre pressure and wear, a re-zeroed rack, a warm gyro). Here
each seed draws one such car (`draw_car_errors`); `apply_car_errors` turns the draw into the true
vehicle and the sensor configs the simulator runs with, while the team's nominal figures (what the node
is configured with, and what meta.json's "vehicle" says) stay as they are.

Everything is off by default (SimConfig.randomise = False, car_errors = None), and then the simulator's
output is bit-identical to a build without this module. `CarErrorRanges` documents each distribution
and why; the draws come from a generator handed in (the simulator spawns a dedicated child of the
run's generator), in a fixed order: changing the order or adding a draw other than at the end changes
every later draw for every seed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .sensors import SensorsConfig
from .vehicle import VehicleParams

STANDARD_GRAVITY_MPS2 = 9.80665
WHEEL_ORDER = ("FL", "FR", "RL", "RR")


def deg_per_g_to_rad_per_mps2(deg_per_g: float) -> float:
    """Understeer gradients are quoted in deg of steer per g of lateral acceleration."""
    return math.radians(deg_per_g) / STANDARD_GRAVITY_MPS2


@dataclass(frozen=True)
class CarErrors:
    """One car's true physical values for a run (SI units; fractions are dimensionless)."""

    steer_offset_rad: float  # the steering sensor reads the true road-wheel angle + this
    wheel_radius_error_frac: float  # e: every wheel's true rolling radius = nominal × (1 + e) × (1 + spread)
    wheel_radius_spread_frac: tuple[float, float, float, float]  # per wheel (FL, FR, RL, RR)
    understeer_rad_per_mps2: float  # K in r = v tan δ / (L + K v²); negative is oversteer
    slip_per_mps2: float  # longitudinal wheel slip ratio per m/s² (WheelSpeedConfig.slip_per_mps2)
    gyro_bias_radps: float  # gyro bias at the first sample
    gyro_bias_walk_radps_per_sqrt_s: float  # then a random walk of this σ per √s
    gyro_noise_std_radps: float  # white noise σ per sample
    standstill_s: float  # at rest before moving off (DriveConfig.pre_roll_s); 0: moving from the first sample
    perception_rate_hz: float
    perception_fov_rad: float  # full angle
    perception_range_max_m: float
    perception_latency_s: float  # capture to delivery (the jitter stays the config's)

    def wheel_radius_scale(self) -> tuple[float, float, float, float]:
        """True over nominal rolling radius per wheel (FL, FR, RL, RR)."""
        common = 1.0 + self.wheel_radius_error_frac
        a, b, c, d = (common * (1.0 + s) for s in self.wheel_radius_spread_frac)
        return a, b, c, d

    def wheel_radius_true_m(self, nominal_radius_m: float) -> tuple[float, float, float, float]:
        a, b, c, d = (nominal_radius_m * s for s in self.wheel_radius_scale())
        return a, b, c, d


@dataclass(frozen=True)
class CarErrorRanges:
    """The distributions `draw_car_errors` samples, and why these.

    - Steering offset N(0, 0.3°) clipped to ±1°: a rack zeroed by eye after a toe adjustment sits a few
      tenths of a degree off; beyond a degree the car visibly crabs and someone re-zeroes it.
    - Wheel radius N(0, 1 %) clipped ±3 %: the rolling radius moves ~1 % with tyre pressure, load and wear
      (and a nominal figure is often the unloaded one); per wheel a further N(0, 0.2 %) (clipped ±0.6 %)
      for pressure differences, so left and right differ a little and a straight reads as a faint curve.
    - Understeer gradient uniform 0–2.5 deg/g, but 15 % of cars oversteer (uniform −0.5–0 deg/g): a FS
      car is set up near neutral with mild understeer; a stiff rear bar or worn rears tip it over.
    - Longitudinal slip uniform 0.002–0.008 per m/s² (the default 0.004 in the middle): slip stiffness
      varies with tyre, temperature and surface.
    - Gyro bias N(0, 0.2 deg/s) at the start, random walk σ 0.005 deg/s/√s, white noise σ uniform
      0.2–0.4 deg/s: an uncalibrated L3GD20-class MEMS gyro's turn-on bias, its in-run bias instability
      as it warms, and its noise density over a 100 Hz band across parts.
    - Standstill uniform 0–3 s, 25 % of runs none: sometimes the logger starts well before the launch,
      sometimes the car is already rolling (a node that needs a standstill to calibrate must cope).
    - Perception 10–15 Hz, full FOV 110–130°, max range 10–15 m, latency 0–80 ms: the spread of FS
      camera/lidar pipelines (the default 15 Hz / 110° / 15 m / 50 ms sits at the friendly end).
    """

    steer_offset_std_rad: float = math.radians(0.3)
    steer_offset_max_rad: float = math.radians(1.0)
    wheel_radius_error_std_frac: float = 0.01
    wheel_radius_error_max_frac: float = 0.03
    wheel_radius_spread_std_frac: float = 0.002
    wheel_radius_spread_max_frac: float = 0.006
    understeer_range_rad_per_mps2: tuple[float, float] = (0.0, deg_per_g_to_rad_per_mps2(2.5))
    oversteer_probability: float = 0.15
    oversteer_range_rad_per_mps2: tuple[float, float] = (deg_per_g_to_rad_per_mps2(-0.5), 0.0)
    slip_range_per_mps2: tuple[float, float] = (0.002, 0.008)
    gyro_bias_std_radps: float = math.radians(0.2)
    gyro_bias_walk_radps_per_sqrt_s: float = math.radians(0.005)
    gyro_noise_std_range_radps: tuple[float, float] = (math.radians(0.2), math.radians(0.4))
    standstill_range_s: tuple[float, float] = (0.0, 3.0)
    no_standstill_probability: float = 0.25
    perception_rate_range_hz: tuple[float, float] = (10.0, 15.0)
    perception_fov_range_rad: tuple[float, float] = (math.radians(110.0), math.radians(130.0))
    perception_range_max_range_m: tuple[float, float] = (10.0, 15.0)
    perception_latency_range_s: tuple[float, float] = (0.0, 0.08)


def _clipped_normal(rng: np.random.Generator, std: float, limit: float) -> float:
    return float(np.clip(rng.normal(0.0, std), -limit, limit))


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def draw_car_errors(rng: np.random.Generator, ranges: CarErrorRanges = CarErrorRanges()) -> CarErrors:
    """One car's errors. Every draw is made whatever the earlier ones were (e.g. both understeer and
    oversteer values are drawn, one kept), so each quantity's stream is stable across the ranges."""
    r = ranges
    steer = _clipped_normal(rng, r.steer_offset_std_rad, r.steer_offset_max_rad)
    radius = _clipped_normal(rng, r.wheel_radius_error_std_frac, r.wheel_radius_error_max_frac)
    sa, sb, sc, sd = (float(v) for v in np.clip(rng.normal(0.0, r.wheel_radius_spread_std_frac, 4),
                                                 -r.wheel_radius_spread_max_frac, r.wheel_radius_spread_max_frac))
    is_oversteer = bool(rng.random() < r.oversteer_probability)
    under = _uniform(rng, r.understeer_range_rad_per_mps2)
    over = _uniform(rng, r.oversteer_range_rad_per_mps2)
    slip = _uniform(rng, r.slip_range_per_mps2)
    bias = float(rng.normal(0.0, r.gyro_bias_std_radps))
    gyro_noise = _uniform(rng, r.gyro_noise_std_range_radps)
    no_standstill = bool(rng.random() < r.no_standstill_probability)
    standstill = _uniform(rng, r.standstill_range_s)
    return CarErrors(
        steer_offset_rad=steer, wheel_radius_error_frac=radius, wheel_radius_spread_frac=(sa, sb, sc, sd),
        understeer_rad_per_mps2=over if is_oversteer else under, slip_per_mps2=slip, gyro_bias_radps=bias,
        gyro_bias_walk_radps_per_sqrt_s=r.gyro_bias_walk_radps_per_sqrt_s, gyro_noise_std_radps=gyro_noise,
        standstill_s=0.0 if no_standstill else standstill,
        perception_rate_hz=_uniform(rng, r.perception_rate_range_hz),
        perception_fov_rad=_uniform(rng, r.perception_fov_range_rad),
        perception_range_max_m=_uniform(rng, r.perception_range_max_range_m),
        perception_latency_s=_uniform(rng, r.perception_latency_range_s))


def nominal_car_errors(vehicle: VehicleParams, sensors: SensorsConfig, pre_roll_s: float) -> CarErrors:
    """The car a plain (not randomised) config describes, as a CarErrors: what meta.json's calibration
    records for such a run, so an evaluator reads the truth from one place either way."""
    p = sensors.perception
    return CarErrors(
        steer_offset_rad=sensors.steer.bias_rad, wheel_radius_error_frac=0.0,
        wheel_radius_spread_frac=(0.0, 0.0, 0.0, 0.0), understeer_rad_per_mps2=vehicle.understeer_rad_per_mps2,
        slip_per_mps2=sensors.wheel_speeds.slip_per_mps2, gyro_bias_radps=sensors.yaw_rate.bias_radps,
        gyro_bias_walk_radps_per_sqrt_s=sensors.yaw_rate.bias_walk_radps_per_sqrt_s,
        gyro_noise_std_radps=sensors.yaw_rate.noise_std_radps, standstill_s=pre_roll_s,
        perception_rate_hz=p.rate_hz, perception_fov_rad=p.fov_rad, perception_range_max_m=p.range_max_m,
        perception_latency_s=p.latency_s)


def apply_car_errors(vehicle: VehicleParams, sensors: SensorsConfig,
                     errors: CarErrors) -> tuple[VehicleParams, SensorsConfig]:
    """The true vehicle (nominal geometry plus the understeer gradient) and the sensor configs the
    simulator runs with. The inputs are not modified: they stay the team's nominal figures. The true
    wheel radii are `errors.wheel_radius_true_m(vehicle.wheel_radius_m)` (the wheel-speed model takes
    them separately, so VehicleParams.wheel_radius_m stays nominal everywhere)."""
    true_vehicle = dataclasses.replace(vehicle, understeer_rad_per_mps2=errors.understeer_rad_per_mps2)
    replace = dataclasses.replace
    true_sensors = replace(
        sensors,
        wheel_speeds=replace(sensors.wheel_speeds, slip_per_mps2=errors.slip_per_mps2),
        steer=replace(sensors.steer, bias_rad=errors.steer_offset_rad),
        yaw_rate=replace(sensors.yaw_rate, bias_radps=errors.gyro_bias_radps,
                         bias_walk_radps_per_sqrt_s=errors.gyro_bias_walk_radps_per_sqrt_s,
                         noise_std_radps=errors.gyro_noise_std_radps),
        perception=replace(sensors.perception, rate_hz=errors.perception_rate_hz, fov_rad=errors.perception_fov_rad,
                           range_max_m=errors.perception_range_max_m, latency_s=errors.perception_latency_s))
    return true_vehicle, true_sensors


def calibration_record(errors: CarErrors, nominal_radius_m: float) -> dict[str, Any]:
    """meta.json's "calibration": every true value, units in the key names, plus the derived true wheel
    radii and the understeer gradient in the deg/g engineers quote."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(errors):
        value = getattr(errors, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    out["wheel_order"] = list(WHEEL_ORDER)
    out["wheel_radius_nominal_m"] = nominal_radius_m
    out["wheel_radius_true_m"] = list(errors.wheel_radius_true_m(nominal_radius_m))
    out["understeer_deg_per_g"] = math.degrees(errors.understeer_rad_per_mps2) * STANDARD_GRAVITY_MPS2
    return out
