"""stats.json, read against the schema the node writes (``cs_outputs_finish`` in firmware/output/cs_outputs.c; the
live node's extra sections from firmware/node/cs_live.c).

The file is one object of named sections. The ones every run writes are required; the ones a mode or a
build adds are optional; any other name is an error, so a section the node starts writing (or stops
writing) fails here, by name, until this schema says what it is, rather than being guessed at. The four
latency sections share one layout (``latency_json``): ``count, median, p99, max, mean`` and the overflow
count ``over_<CS_LAT_MAX_US>_us``, optionally ``max_stamp_us``, and for ``latency_us`` the plotting
``histogram`` (``edges_us`` = len(``counts``) + 1). The evaluator's latency figures are ``latency_us``'s
(the whole frame update); every other number, the other latency sections' included, is kept as a counter
under its dotted path, everything else as an "other" entry.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .inputs import EvaluationError

FRAME_LATENCY_SECTION = "latency_us"
LATENCY_SECTIONS = (FRAME_LATENCY_SECTION, "odom_latency_us", "closing_latency_us", "solve_latency_us")
# Section name -> JSON type of its value; written by every run (cs_outputs_finish).
REQUIRED_SECTIONS: dict[str, type] = {
    "algorithm": str, "seed": int, "map_landmarks": int,
    **{name: dict for name in LATENCY_SECTIONS},
    "counters": dict, "can": dict, "loop": dict,
}
# Written when the mode or the build has them: the core's calibration and back-end status (an algorithm
# without them leaves them out), reloc (a core with known maps), replay (a replay's reader counters),
# health (the fault word), dds / live / persist (the live node, cs_live.c).
OPTIONAL_SECTIONS: dict[str, type] = {
    "calibration": dict, "backend": dict, "reloc": dict, "replay": dict, "health": dict,
    "dds": dict, "live": dict, "persist": dict,
}
LATENCY_FIELDS = ("count", "median", "p99", "max", "mean")
_OVERFLOW_FIELD = re.compile(r"over_\d+_us")
_LATENCY_OPTIONAL_FIELDS = ("max_stamp_us", "histogram")


@dataclass
class LatencyMetrics:
    available: bool
    count: int | None = None
    median_us: float | None = None
    p99_us: float | None = None
    max_us: float | None = None
    histogram_edges_us: list[float] | None = None  # len(counts) + 1
    histogram_counts: list[int] | None = None
    samples_us: list[float] | None = None  # the node writes none (metrics.json keeps the key: always null)


def load_stats_json(path: str | Path) -> dict[str, Any]:
    """stats.json as an object, checked against the schema (:func:`check_stats_schema`)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise EvaluationError(f"{path}: not JSON: {e}") from None
    if not isinstance(data, dict):
        raise EvaluationError(f"{path}: expected a JSON object, got {type(data).__name__}")
    try:
        check_stats_schema(data)
    except EvaluationError as e:
        raise EvaluationError(f"{path}: {e}") from None
    return data


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _type_name(t: type) -> str:
    return {str: "a string", int: "an integer", dict: "an object"}[t]


def check_stats_schema(stats: dict[str, Any]) -> None:
    """Raise :class:`EvaluationError` naming every missing, unknown or mistyped section of stats.json."""
    problems = [f"missing section {name!r}" for name in REQUIRED_SECTIONS if name not in stats]
    known = {**REQUIRED_SECTIONS, **OPTIONAL_SECTIONS}
    for name, value in stats.items():
        want = known.get(name)
        if want is None:
            problems.append(f"unknown section {name!r} (not in the node's schema: harness/evaluate/stats.py)")
        elif not isinstance(value, want) or isinstance(value, bool):
            problems.append(f"section {name!r} should be {_type_name(want)}, got {type(value).__name__}")
        elif name in LATENCY_SECTIONS and isinstance(value, dict):
            problems += [f"section {name!r}: {p}" for p in _latency_problems(value)]
    if problems:
        raise EvaluationError("stats.json does not match the node's schema: " + "; ".join(problems))


def _latency_problems(sec: dict[str, Any]) -> list[str]:
    problems = [f"missing {k!r}" for k in LATENCY_FIELDS if k not in sec]
    problems += [f"{k!r} is not a number" for k in LATENCY_FIELDS if k in sec and not _is_number(sec[k])]
    overflow = [k for k in sec if _OVERFLOW_FIELD.fullmatch(k)]
    if len(overflow) != 1:
        problems.append(f"expected one over_<N>_us overflow count, found {overflow}")
    unknown = [k for k in sec if k not in LATENCY_FIELDS + _LATENCY_OPTIONAL_FIELDS and k not in overflow]
    problems += [f"unknown field {k!r}" for k in unknown]
    if "histogram" in sec:
        problems += _histogram_problems(sec["histogram"])
    return problems


def _histogram_problems(hist: Any) -> list[str]:
    if not isinstance(hist, dict) or set(hist) != {"edges_us", "counts"}:
        return ["'histogram' should be an object of exactly 'edges_us' and 'counts'"]
    edges, counts = hist["edges_us"], hist["counts"]
    if not (isinstance(edges, list) and all(_is_number(e) for e in edges)):
        return ["'histogram.edges_us' should be a list of numbers"]
    if not (isinstance(counts, list) and all(isinstance(c, int) and not isinstance(c, bool) for c in counts)):
        return ["'histogram.counts' should be a list of integers"]
    if len(edges) != len(counts) + 1:
        return [f"'histogram' has {len(edges)} edges for {len(counts)} counts (want counts + 1)"]
    return []


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(float(v)) else None


def frame_latency(sec: dict[str, Any]) -> LatencyMetrics:
    """The evaluator's latency figures from a schema-checked latency section (non-finite figures: None)."""
    latency = LatencyMetrics(available=True, count=int(sec["count"]), median_us=_finite_or_none(sec["median"]),
                             p99_us=_finite_or_none(sec["p99"]), max_us=_finite_or_none(sec["max"]))
    hist = sec.get("histogram")
    if hist is not None:
        latency.histogram_edges_us = [float(e) for e in hist["edges_us"]]
        latency.histogram_counts = [int(c) for c in hist["counts"]]
    return latency


def parse_stats(stats: dict[str, Any]) -> tuple[LatencyMetrics, dict[str, float], dict[str, Any]]:
    """Latency figures, numeric counters (flattened, dotted keys) and the other entries of stats.json.

    Strict: ``stats`` must match the node's schema (:func:`check_stats_schema`, an :class:`EvaluationError`
    naming what does not). The latency figures are ``latency_us``'s; every number outside it is a counter
    (``counters.frames_accepted``, ``odom_latency_us.p99``, ...), every other value an "other" entry.
    """
    check_stats_schema(stats)
    counters: dict[str, float] = {}
    other: dict[str, Any] = {}

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif _is_number(v) and math.isfinite(float(v)):
            counters[prefix] = float(v)
        else:
            other[prefix] = v

    for k, v in stats.items():
        if k != FRAME_LATENCY_SECTION:
            walk(k, v)
    return frame_latency(stats[FRAME_LATENCY_SECTION]), counters, other
