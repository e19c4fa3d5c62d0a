"""The capabilities deploy/coneslam.service gives the node are the ones it needs (marked `vcan`: the live
node needs vcan0, so scripts/vm-test.sh runs this in the VM; it needs root to change user).

systemd is not PID 1 here (nor in the VM), so the unit itself cannot be started; what can be checked is
its promise: an unprivileged user holding only CAP_SYS_NICE and CAP_IPC_LOCK (ambient, bounding set
reduced to those two, no_new_privs: AmbientCapabilities / CapabilityBoundingSet / NoNewPrivileges of the
unit) gets SCHED_FIFO and mlockall, and the same user without them gets neither (the node warns and runs,
as documented). The unit text is checked for the same two capabilities, so the two cannot drift apart.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from harness.dds_io import loopback_config_xml, unique_domain_id
from harness.node import REPO_ROOT, node_binary
from harness.tests.test_socketcan import Vcan, vcan  # noqa: F401 - the vcan0 fixture

pytestmark = pytest.mark.vcan
CONFIG = "[loop]\nrt_priority = 50\nmlock = true\n"
UNIT = REPO_ROOT / "deploy" / "coneslam.service"


def _unit_caps() -> list[str]:
    text = UNIT.read_text()
    amb_line = re.search(r"^AmbientCapabilities=(.*)$", text, re.M)
    bound_line = re.search(r"^CapabilityBoundingSet=(.*)$", text, re.M)
    assert amb_line is not None and bound_line is not None, f"{UNIT}: no capability lines"
    amb, bound = amb_line[1].split(), bound_line[1].split()
    assert amb == bound, "the unit's ambient and bounding sets differ"
    assert "NoNewPrivileges=yes" in text and "DynamicUser=yes" in text
    return [c.lower().removeprefix("cap_") for c in amb]


def _run_node(tmp: Path, iface: str, caps: list[str]) -> str:
    cfg = tmp / "caps.ini"
    cfg.write_text(CONFIG)
    cfg.chmod(0o644)
    want = ",".join(f"+{c}" for c in caps)
    setpriv = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "--no-new-privs"]
    if caps:
        setpriv += [f"--inh-caps=-all,{want}", f"--ambient-caps=-all,{want}", f"--bounding-set=-all,{want}"]
    else:
        setpriv += ["--inh-caps=-all", "--ambient-caps=-all", "--bounding-set=-all"]
    env = dict(os.environ, CYCLONEDDS_URI=loopback_config_xml())
    proc = subprocess.run([*setpriv, str(node_binary()), "--config", str(cfg), "--can", iface, "--dds-loopback",
                           "--domain", str(unique_domain_id("caps" + want)), "--duration", "2"],
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stderr


def test_the_units_capabilities_are_enough_and_needed(vcan: Vcan) -> None:  # noqa: F811
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv (util-linux) to run the node as another user")
    caps = _unit_caps()
    assert sorted(caps) == ["ipc_lock", "sys_nice"]
    # pytest's own temporary directories are 0700: the other user reads its config from one of its own.
    shared = Path(tempfile.mkdtemp(prefix="cs-caps-", dir="/tmp"))
    shared.chmod(0o755)
    try:
        with_caps = _run_node(shared, vcan.iface, caps)
        without = _run_node(shared, vcan.iface, [])
    finally:
        shutil.rmtree(shared, ignore_errors=True)
    assert "warning: SCHED_FIFO" not in with_caps and "warning: mlockall" not in with_caps, with_caps
    assert "warning: SCHED_FIFO" in without and "warning: mlockall" in without, without
