"""[dds] interfaces: the live node's DDS is bound to the configured interfaces only (marked `vcan`: the
node needs vcan0, so scripts/vm-test.sh runs this in the VM; it needs root for the namespaces).

Two network namespaces made here, each joined to the node's namespace by its own veth pair (addresses
only on those links: nothing leaves the machine). The node is bound to the first link (cs-a0). A
participant in namespace A (on cs-a1) must discover the node and match all four of its writers; a
participant in namespace B (on cs-b1), in the same DDS domain at the same time, must not match any.
Both use Cyclone's default multicast discovery, as a ROS 2 node on the car's network would. The control:
with the node bound to both links ("cs-a0, cs-b0": the list form) the same B participant matches, so
what keeps B out is the binding alone.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from harness.dds_io import unique_domain_id
from harness.faults import LIVE_TEST_CONFIG as CONFIG
from harness.node import REPO_ROOT, node_binary
from harness.tests.test_socketcan import Vcan, vcan  # noqa: F401 - the vcan0 fixture

pytestmark = pytest.mark.vcan

# name in the node's namespace, name in the other namespace, node-side address, other-side address
LINKS = {"a": ("cs-a0", "cs-a1", "10.231.1.1/30", "10.231.1.2/30"),
         "b": ("cs-b0", "cs-b1", "10.231.2.1/30", "10.231.2.2/30")}
PEER = textwrap.dedent("""
    import sys, time
    from harness.dds_io import DdsPeer
    iface, domain, wait_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    xml = ('<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface name="%s"/></Interfaces>'
           '</General></Domain></CycloneDDS>' % iface)
    with DdsPeer(domain, config_xml=xml) as peer:
        try:
            peer.wait_matched(timeout_s=wait_s)
            print("matched")
        except TimeoutError as e:
            print("not matched:", e)
""")


def _ip(*args: str, ns_pid: int | None = None) -> None:
    cmd = ["ip", *args] if ns_pid is None else ["nsenter", "-t", str(ns_pid), "-n", "ip", *args]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=30)


@pytest.fixture()
def namespaces(vcan: Vcan):  # noqa: F811, ANN201
    if not vcan.admin:
        pytest.skip("needs root: network namespaces and veth pairs")
    holders: dict[str, subprocess.Popen] = {}
    try:
        for key, (here, there, addr_here, addr_there) in LINKS.items():
            # A process that only sleeps holds the namespace (no /run/netns needed: the VM's root is read-only).
            holders[key] = subprocess.Popen(["unshare", "--net", "sleep", "600"])
            pid = holders[key].pid
            _ip("link", "add", here, "type", "veth", "peer", "name", there)
            _ip("link", "set", there, "netns", str(pid))
            _ip("addr", "add", addr_here, "dev", here)
            _ip("link", "set", here, "up")
            _ip("link", "set", "lo", "up", ns_pid=pid)
            _ip("addr", "add", addr_there, "dev", there, ns_pid=pid)
            _ip("link", "set", there, "up", ns_pid=pid)
        yield {k: p.pid for k, p in holders.items()}
    except (subprocess.CalledProcessError, FileNotFoundError) as e:
        pytest.skip(f"cannot build the namespaces here: {getattr(e, 'stderr', '') or e}")
    finally:
        for key, (here, _t, _a, _b) in LINKS.items():
            subprocess.run(["ip", "link", "del", here], capture_output=True, timeout=30)
            if key in holders:
                holders[key].kill()
                holders[key].wait(timeout=10)


@pytest.mark.parametrize("bound,b_sees", [("cs-a0", False), ("cs-a0, cs-b0", True)])
def test_a_participant_on_another_interface_does_not_see_the_node(vcan: Vcan, namespaces: dict[str, int],  # noqa: F811
                                                                   tmp_path: Path, bound: str, b_sees: bool) -> None:
    domain = unique_domain_id("bind" + bound)
    cfg = tmp_path / "bind.ini"
    cfg.write_text(CONFIG.replace("[dds]\n", f"[dds]\ninterfaces = {bound}\n", 1))
    log = (tmp_path / "node.log").open("w")
    env = {k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"}  # the config key alone decides
    node = subprocess.Popen([str(node_binary()), "--config", str(cfg), "--can", vcan.iface, "--domain", str(domain)],
                            stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        peers = {}
        for key, pid in namespaces.items():
            peers[key] = subprocess.Popen(
                ["nsenter", "-t", str(pid), "-n", sys.executable, "-c", PEER, LINKS[key][1], str(domain), "40"],
                cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                env=dict(env, PYTHONPATH=str(REPO_ROOT)))
        out = {k: p.communicate(timeout=180)[0] for k, p in peers.items()}
    finally:
        node.send_signal(signal.SIGINT)
        node.wait(timeout=60)
    node_log = (tmp_path / "node.log").read_text()
    assert out["a"].strip().endswith("matched") and "not matched" not in out["a"], (out["a"], node_log)
    if b_sees:
        assert out["b"].strip().endswith("matched") and "not matched" not in out["b"], (out["b"], node_log)
        return
    assert "not matched" in out["b"], (out["b"], node_log)
    # Matching nothing, not merely missing a writer: none of the node's endpoints reached namespace B.
    for topic in ("rt/perception/cones", "rt/slam/map", "rt/slam/map_updates", "rt/slam/pose", "rt/slam/status"):
        assert topic in out["b"], out["b"]
