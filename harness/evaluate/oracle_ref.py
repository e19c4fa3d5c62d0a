"""The oracle map (harness.oracle) beside the node's: computed when the run has what it needs, else a
record that says what is missing."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from harness.track import Track

from .cones import ClassMetrics
from .inputs import PoseSeries

if TYPE_CHECKING:  # harness.oracle builds on this package, so it is imported where it is used
    from harness.oracle import OracleInputs, OracleMetrics

    from .run import EvalParams


def evaluate_oracle_or_reason(track: Track, truth: PoseSeries | None, inputs: OracleInputs | None,
                              reason: str, node: ClassMetrics, params: EvalParams,
                              corridor: tuple[str | None, np.ndarray] | None = None) -> OracleMetrics:
    """The oracle (harness.oracle) when the run has what it needs, else a record that says what is missing."""
    from harness import oracle  # it builds on this package's loaders and metrics

    if truth is None or len(truth) == 0:
        return oracle.oracle_unavailable("no truth.csv (a real car log?): the oracle needs the true poses")
    if inputs is None:
        return oracle.oracle_unavailable(reason or "no detections given")
    return oracle.evaluate_oracle(track, truth, inputs, node, params.radius_m, params.corridor_weight,
                                  params.oracle_min_obs, corridor)


def oracle_notes(orc: OracleMetrics) -> list[str]:
    if not orc.available:
        return [f"oracle not available: {orc.reason}"]
    out = [f"oracle: true poses and {orc.association} association on the same {orc.n_detections} detections, "
           f"maximum-likelihood position per cone seen >= {orc.min_obs} times: the physical limit of the map"]
    if orc.association != "cones_truth.jsonl":
        from harness.oracle import NEAREST_GATE_CHI2, NEAREST_GATE_MAX_M

        out.append(f"oracle: no cones_truth.jsonl for this track, so each detection went to the true cone "
                   f"nearest in Mahalanobis distance (gate chi^2 {NEAREST_GATE_CHI2:g}, at most "
                   f"{NEAREST_GATE_MAX_M:g} m); "
                   f"false positives near a cone count as that cone")
    if not orc.noise_source.endswith("meta.json"):
        out.append(f"oracle: perception noise from {orc.noise_source}")
    return out
