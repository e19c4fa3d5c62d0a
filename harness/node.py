"""Where the node runs, in one place: the replay backend runs `coneslam-node --replay` on the host.

Tests and the demo go through `run_replay`; the live backends (vcan, a real bus) join here later so the
same tests can run against them.
"""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_TIMEOUT_S = 300.0


class NodeError(RuntimeError):
    """The node could not run or exited non-zero; the message carries its log."""


@dataclass
class NodeRun:
    out_dir: Path
    returncode: int
    log: str
    stats: dict[str, Any]


def node_binary(build_dir: str | Path | None = None) -> Path:
    build = Path(build_dir or os.environ.get("CS_BUILD_DIR") or REPO_ROOT / "build")
    node = build / "firmware" / "coneslam-node"
    if not node.exists():
        raise NodeError(f"{node} does not exist: build the project first (scripts/setup.sh)")
    return node


def run_replay(run_dir: str | Path, out_dir: str | Path, algorithm: str = "fastslam2", seed: int | None = None,
               config: str | Path | None = None, node: str | Path | None = None, extra_args: list[str] | None = None,
               check: bool = True, timeout_s: float = DEFAULT_TIMEOUT_S) -> NodeRun:
    """Runs `coneslam-node --replay RUN_DIR --out OUT_DIR`; returns its exit code, log and stats.json."""
    exe = Path(node) if node is not None else node_binary()
    cmd = [str(exe), "--replay", str(run_dir), "--out", str(out_dir), "--algorithm", algorithm]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    if config is not None:
        cmd += ["--config", str(config)]
    cmd += extra_args or []
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    log = proc.stdout + proc.stderr
    stats_path = Path(out_dir) / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.exists() and proc.returncode in (0, 3) else {}
    if check and proc.returncode != 0:
        raise NodeError(f"{' '.join(cmd)} exited with {proc.returncode}:\n{log}")
    return NodeRun(Path(out_dir), proc.returncode, log, stats)
