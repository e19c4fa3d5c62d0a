"""ROS 2 bags in and out (harness/bags.py) and the node's wire format against rosbags' CDR (issue 15).

- coneslam_msgs: ros2/coneslam_msgs/msg/*.msg are what the IDL generates, parse as ROS 2 messages, agree
  with harness/dds_types.py (a third, hand-written mirror of the IDL), and the package files build them.
- Wire format, both ways, through tests/test_cdr_wire (a build target and a ctest): eufs_msgs
  ConeArrayWithCovariance samples serialised by rosbags from the upstream field lists (written below, not
  taken from harness/bags.py) go into the node's decoder (cs_dds_decode_cones): empty, one, many,
  over capacity, both endiannesses; and the bytes the node's adapter publishes on /slam/map,
  /slam/map_updates, /slam/pose and /slam/status are deserialised by rosbags and re-serialised to the
  same bytes.
- Round trip: a simulated run -> export-bag -> import-bag -> node replay gives map.csv and poses.csv
  identical to the replay of the same run with its frames' cones in eufs field order (the one stated
  difference: ConeArrayWithCovariance holds one sequence per colour; the live node's DDS decoder yields
  that order too), with can.log, cones.jsonl, truth.csv and track.csv compared file by file.
- Malformed bags and topic maps: truncated MCAP and sqlite3, not a bag, wrong types, a type of the right
  name with other fields, a required topic missing: a BagError naming it (the CLI: exit 2, no traceback);
  bad messages inside a good bag: counted skips.

Logs: the bags, runs and replays of a failing test are left in pytest's tmp_path (printed on failure).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness import bags
from harness import detmath as dm
from harness.node import run_replay

REPO_ROOT = Path(__file__).resolve().parents[2]
PKG_DIR = REPO_ROOT / "ros2" / "coneslam_msgs"
WIRE_C = REPO_ROOT / "tests" / "test_cdr_wire.c"

# eufs_msgs (ROS 2), from the package's .msg files: ConeWithCovariance, ConeArrayWithCovariance,
# WheelSpeeds, WheelSpeedsStamped. Written here independently of harness/bags.py on purpose.
UPSTREAM_EUFS = {
    "eufs_msgs/msg/ConeWithCovariance": "geometry_msgs/Point point\nfloat64[4] covariance\n",
    "eufs_msgs/msg/ConeArrayWithCovariance": "\n".join(
        ["std_msgs/Header header"] + [f"eufs_msgs/ConeWithCovariance[] {n}_cones" for n in
                                      ("blue", "yellow", "orange", "big_orange", "unknown_color")]) + "\n",
    "eufs_msgs/msg/WheelSpeeds": "\n".join(f"float32 {n}" for n in
                                           ("steering", "lf_speed", "rf_speed", "lb_speed", "rb_speed")) + "\n",
    "eufs_msgs/msg/WheelSpeedsStamped": "std_msgs/Header header\neufs_msgs/WheelSpeeds speeds\n",
}
SEQ_TAGS = (("blue_cones", "blue"), ("yellow_cones", "yellow"), ("orange_cones", "orange"),
            ("big_orange_cones", "big_orange"), ("unknown_color_cones", "unknown"))
CONESLAM_TYPES = {"ConeUpdate": "coneslam_msgs/msg/ConeUpdate", "ConeUpdateArray": "coneslam_msgs/msg/ConeUpdateArray",
                  "Status": "coneslam_msgs/msg/Status"}


def upstream_store() -> Any:
    """Humble's standard types + upstream eufs_msgs + coneslam_msgs from the package's .msg files."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in UPSTREAM_EUFS.items():
        types.update(get_types_from_msg(text, name))
    for name, full in CONESLAM_TYPES.items():
        types.update(get_types_from_msg((PKG_DIR / "msg" / f"{name}.msg").read_text(), full))
    store.register(types)
    return store


@pytest.fixture(scope="module")
def store() -> Any:
    return upstream_store()


@pytest.fixture(scope="module")
def wire_probe(build_dir: Path) -> Path:
    exe = build_dir / "tests" / "test_cdr_wire"
    if not exe.exists():
        pytest.fail(f"{exe} does not exist: build it (cmake --build {build_dir} --target test_cdr_wire)")
    return exe


# --- coneslam_msgs ---------------------------------------------------------------------------------------


def test_msg_files_are_what_the_idl_generates() -> None:
    texts = bags.msg_texts_from_idl(bags.CONESLAM_IDL.read_text())
    assert sorted(texts) == sorted(CONESLAM_TYPES)
    for name, text in texts.items():
        assert (PKG_DIR / "msg" / f"{name}.msg").read_text() == text, (
            f"ros2/coneslam_msgs/msg/{name}.msg differs from firmware/dds/idl/coneslam_msgs.idl: run "
            f"`python -m harness.bags gen-msgs`")


def test_generator_follows_an_idl_change_and_refuses_what_it_cannot_map() -> None:
    """The diff above can fail: a field added to the IDL changes the generated text."""
    idl = bags.CONESLAM_IDL.read_text()
    changed = idl.replace("uint32 faults;", "uint32 faults;\n      double spare_m;")
    assert "float64 spare_m" in bags.msg_texts_from_idl(changed)["Status"]
    assert bags.msg_texts_from_idl(changed)["Status"] != (PKG_DIR / "msg" / "Status.msg").read_text()
    snippet = ("module m { module msg {\n  module T_Constants {\n    // group\n    const uint8 A = 1;   // note a\n"
               "                         //   more on a\n    // about b\n    const uint8 B = 2;\n  };\n"
               "  module dds_ {\n    struct T_ {\n      uint8 a;  // field a\n    };\n  };\n}; };\n")
    assert bags.msg_texts_from_idl(snippet, "m")["T"].split("\n")[3:] == [
        "# group", "# note a", "#   more on a", "uint8 A=1", "# about b", "uint8 B=2", "", "# field a", "uint8 a", ""]
    with pytest.raises(bags.BagError, match="long double"):
        bags.msg_texts_from_idl(idl.replace("uint32 faults;", "long double faults;"))
    with pytest.raises(bags.BagError, match="no .msg equivalent"):
        bags.msg_texts_from_idl(idl.replace("uint32 faults;", "wchar faults;"))


def msg_field_text(node: int, arg: Any) -> str:
    """A rosbags field definition as text comparable with dds_field_text: uint32, array[float64, 4], ..."""
    if node == 1:
        return arg[0]
    if node == 2:
        return arg.split("/")[-1]
    inner = msg_field_text(*arg[0])
    return f"array[{inner}, {arg[1]}]" if node == 3 else f"sequence[{inner}]"


def dds_field_text(tp: Any) -> str:
    import typing

    if tp is str:
        return "string"
    if typing.get_origin(tp) is typing.Annotated:
        meta = str(typing.get_args(tp)[1])
        return re.sub(r"[\w.]+\.(\w+)", r"\1", meta).replace("byte", "uint8")  # byte: the same octet as uint8
    return tp.__name__


def test_msg_files_agree_with_the_python_dds_types(store: Any) -> None:
    """Field names, order and types against harness/dds_types.py, written by hand from the same IDL; the
    constants against its constant classes."""
    import dataclasses

    from harness import dds_types as dt

    for name, cls in (("ConeUpdate", dt.ConeUpdate), ("ConeUpdateArray", dt.ConeUpdateArray), ("Status", dt.Status)):
        consts, fields = store.fielddefs[CONESLAM_TYPES[name]]
        got = [(f, msg_field_text(*d)) for f, d in fields]
        assert got == [(f.name, dds_field_text(f.type)) for f in dataclasses.fields(cls)], name
        want = {"ConeUpdate": dt.ConeUpdateConstants, "Status": dt.StatusConstants}.get(name)
        assert {c[0]: c[2] for c in consts} == ({k: v for k, v in vars(want).items() if k.isupper()} if want else {})


def test_package_builds_every_msg_with_its_dependencies(store: Any) -> None:
    root = ET.parse(PKG_DIR / "package.xml").getroot()
    assert root.get("format") == "3" and root.findtext("name") == "coneslam_msgs"
    tags = {(e.tag, (e.text or "").strip()) for e in root}
    assert {("buildtool_depend", "ament_cmake"), ("buildtool_depend", "rosidl_default_generators"),
            ("exec_depend", "rosidl_default_runtime"), ("member_of_group", "rosidl_interface_packages")} <= tags
    cmake = (PKG_DIR / "CMakeLists.txt").read_text()
    listed = re.findall(r'"msg/(\w+)\.msg"', cmake)
    assert sorted(listed) == sorted(p.stem for p in (PKG_DIR / "msg").glob("*.msg")) == sorted(CONESLAM_TYPES)
    used = {t.split("/")[0] for name in CONESLAM_TYPES.values() for _, (node, arg) in store.fielddefs[name][1]
            for t in [arg if node == 2 else (arg[0][1] if node == 4 and arg[0][0] == 2 else "")] if t}
    deps = used - {"coneslam_msgs"}
    assert deps == {"std_msgs"}
    for dep in deps:
        assert ("depend", dep) in tags and re.search(rf"DEPENDENCIES[^)]*\b{dep}\b", cmake), dep


# --- wire format: rosbags -> the node's decoder -----------------------------------------------------------


def cone_array(store: Any, sec: int, nanosec: int, frame_id: str, cones: list[tuple[float, float, str]]) -> Any:
    t = store.types
    seqs: dict[str, list[Any]] = {f: [] for f, _ in SEQ_TAGS}
    field_of = {tag: f for f, tag in SEQ_TAGS}
    for k, (x, y, tag) in enumerate(cones):
        cov = np.array([0.01 + k, 0.001, 0.001, 0.02], dtype=np.float64)
        seqs[field_of[tag]].append(t["eufs_msgs/msg/ConeWithCovariance"](
            point=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.25 * k), covariance=cov))
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                      frame_id=frame_id)
    return t["eufs_msgs/msg/ConeArrayWithCovariance"](header=header, **seqs)


def decode(probe: Path, files: list[Path], cap: int, frame_id: str = "base_footprint") -> list[dict[str, Any]]:
    """cs_dds_decode_cones' verdict on each file (tests/test_cdr_wire decode)."""
    proc = subprocess.run([str(probe), "decode", str(cap), frame_id, *map(str, files)], capture_output=True,
                          text=True, timeout=30, check=False)
    assert proc.returncode == 0, proc.stderr
    return [json.loads(line) for line in proc.stdout.splitlines()]


def random_cones(rng: np.random.Generator, n: int) -> list[tuple[float, float, str]]:
    tags = [tag for _, tag in SEQ_TAGS]
    return [(float(rng.uniform(-60, 60)), float(rng.uniform(-60, 60)), tags[int(rng.integers(5))]) for _ in range(n)]


def test_rosbags_samples_decode_to_the_same_cones(store: Any, wire_probe: Path, tmp_path: Path) -> None:
    """Same doubles out (nothing is computed), in field order blue, yellow, orange, big orange, unknown;
    the stamp floored to µs; more cones than the capacity rejects the whole sample."""
    rng = np.random.default_rng(15)
    cases = {"empty": [], "one": [(4.5, -1.25, "yellow")], "many": random_cones(rng, 200),
             "over_cap": random_cones(rng, 6), "over_buffer": random_cones(rng, 300)}
    files, expect = [], []
    for name, cones in cases.items():
        for le in (True, False):
            msg = cone_array(store, 1702570001, 987654321, "base_footprint", cones)
            path = tmp_path / f"{name}_{'le' if le else 'be'}.cdr"
            path.write_bytes(bytes(store.serialize_cdr(msg, "eufs_msgs/msg/ConeArrayWithCovariance", little_endian=le)))
            order = [c for _, tag in SEQ_TAGS for c in cones if c[2] == tag]
            files.append(path)
            expect.append((name, order))
    got = decode(wire_probe, [f for f, (n, _) in zip(files, expect) if n != "over_cap"], cap=256)
    got_cap = decode(wire_probe, [f for f, (n, _) in zip(files, expect) if n == "over_cap"], cap=4)
    for g, (name, order) in zip(got, [e for e in expect if e[0] != "over_cap"]):
        if name == "over_buffer":
            assert g["reason"] == "capacity" and g["bytes"] > g["receive_buffer_bytes"], g
            continue
        assert g["reason"] == "none", (name, g)
        assert g["stamp_us"] == 1702570001987654
        assert [tuple(c) for c in g["cones"]] == order, name
    assert [g["reason"] for g in got_cap] == ["capacity", "capacity"]


def test_golden_bytes_in_the_c_test_are_what_rosbags_writes(store: Any) -> None:
    """tests/test_cdr_wire.c decodes rosbags' bytes without Python (under ctest): they must stay rosbags'."""
    src = WIRE_C.read_text()
    cones = [(1.0, -2.0, "blue"), (1.25, -1.875, "blue"), (3.5, 4.25, "yellow"), (-0.125, 7.0, "big_orange"),
             (99.5, -0.0625, "unknown")]
    t = store.types
    seqs: dict[str, list[Any]] = {f: [] for f, _ in SEQ_TAGS}
    covs = [[0.01, 0, 0, 0.02], [0.04, 0.001, 0.001, 0.09], [0.01, 0, 0, 0.01], [0.02, 0, 0, 0.02], [1, 0, 0, 1]]
    zs = [0.0, 0.5, 0.0, 0.0, 0.0]
    for (x, y, tag), cov, z in zip(cones, covs, zs):
        seqs[dict((tg, f) for f, tg in SEQ_TAGS)[tag]].append(t["eufs_msgs/msg/ConeWithCovariance"](
            point=t["geometry_msgs/msg/Point"](x=x, y=y, z=z), covariance=np.array(cov, dtype=np.float64)))
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1702570000, nanosec=123456789),
                                      frame_id="base_footprint")
    msg = t["eufs_msgs/msg/ConeArrayWithCovariance"](header=header, **seqs)
    for name, le in (("k_rosbags_le", True), ("k_rosbags_be", False)):
        body = re.search(rf"{name}\[\d+\] = \{{(.*?)\}};", src, re.S)
        assert body, name
        in_c = bytes(int(h, 16) for h in re.findall(r"0x([0-9a-f]{2})", body.group(1)))
        assert in_c == bytes(store.serialize_cdr(msg, "eufs_msgs/msg/ConeArrayWithCovariance", little_endian=le)), name


def test_harness_eufs_definitions_are_upstream(store: Any) -> None:
    """import-bag and export-bag use harness/bags.py's eufs_msgs definitions: the same fields as upstream."""
    mine = bags.make_typestore()
    for name in UPSTREAM_EUFS:
        assert mine.fielddefs[name] == store.fielddefs[name], name


# --- wire format: the node's publications -> rosbags ------------------------------------------------------


@pytest.fixture(scope="module")
def published(wire_probe: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("published")
    proc = subprocess.run([str(wire_probe), "publish", str(out)], capture_output=True, text=True, timeout=60,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


def deserialise_exactly(store: Any, raw: bytes, msgtype: str) -> Any:
    """rosbags' reading of the node's bytes, and its own serialisation of that reading: byte for byte the
    node's (every field, every alignment pad, nothing left over)."""
    msg = store.deserialize_cdr(raw, msgtype)
    assert bytes(store.serialize_cdr(msg, msgtype)) == raw, msgtype
    return msg


def check_header(msg: Any, stamp_us: int) -> None:
    assert msg.header.frame_id == "map"
    assert msg.header.stamp.sec * 1_000_000 + msg.header.stamp.nanosec // 1000 == stamp_us
    assert msg.header.stamp.nanosec % 1000 == 0


def test_node_samples_are_plain_cdr_and_the_map_reads_back(published: tuple[Path, dict[str, Any]],
                                                          wire_probe: Path) -> None:
    """Every publication is XCDR1 little-endian with no options (what rmw_cyclonedds and rosbags read);
    the node's map, fed to its own input decoder, gives the landmarks in eufs field order."""
    out, inputs = published
    for name in ("map", "updates", "pose", "status"):
        assert (out / f"{name}.cdr").read_bytes()[:4] == b"\x00\x01\x00\x00", name
    (got,) = decode(wire_probe, [out / "map.cdr"], cap=8, frame_id="map")
    assert got["reason"] == "none" and got["stamp_us"] == inputs["stamp_us"]
    want = [(lm[2], lm[3], tag) for _, tag in SEQ_TAGS for lm in inputs["landmarks"] if lm[1] == tag]
    assert [tuple(c) for c in got["cones"]] == want
    (wrong_frame,) = decode(wire_probe, [out / "map.cdr"], cap=8, frame_id="base_footprint")
    assert wrong_frame["reason"] == "frame_id"


def test_node_map_and_updates_read_by_rosbags(store: Any, published: tuple[Path, dict[str, Any]]) -> None:
    out, inputs = published
    lms = {lm[0]: lm for lm in inputs["landmarks"]}
    m = deserialise_exactly(store, (out / "map.cdr").read_bytes(), "eufs_msgs/msg/ConeArrayWithCovariance")
    check_header(m, inputs["stamp_us"])
    for field_name, tag in SEQ_TAGS:
        want = [lm for lm in inputs["landmarks"] if lm[1] == tag]
        got = getattr(m, field_name)
        assert [(c.point.x, c.point.y, c.point.z) for c in got] == [(lm[2], lm[3], 0.0) for lm in want], tag
        assert [list(c.covariance) for c in got] == [[lm[4], lm[5], lm[5], lm[6]] for lm in want], tag
    u = deserialise_exactly(store, (out / "updates.cdr").read_bytes(), "coneslam_msgs/msg/ConeUpdateArray")
    check_header(u, inputs["stamp_us"])
    cu = store.types["coneslam_msgs/msg/ConeUpdate"]
    tag_code = {"unknown": cu.TAG_UNKNOWN, "blue": cu.TAG_BLUE, "yellow": cu.TAG_YELLOW, "orange": cu.TAG_ORANGE,
                "big_orange": cu.TAG_BIG_ORANGE}
    flags = [cu.NEW, cu.UPDATED, cu.REMOVED]
    assert [(x.id, x.x, x.y, x.tag, x.flag, list(x.covariance)) for x in u.updates] == [
        (i, lms[i][2], lms[i][3], tag_code[lms[i][1]], flags[kind], [lms[i][4], lms[i][5], lms[i][5], lms[i][6]])
        for i, kind in inputs["updates"]]


def test_node_pose_read_by_rosbags_as_nav_msgs_odometry(store: Any, published: tuple[Path, dict[str, Any]]) -> None:
    """nav_msgs/Odometry from Humble's own definitions: position, yaw quaternion, the 3x3 (x, y, yaw)
    covariance symmetrised into rows/columns 0, 1, 5 with the 1e-6 floor, and the twist."""
    out, inputs = published
    p = inputs["pose"]
    o = deserialise_exactly(store, (out / "pose.cdr").read_bytes(), "nav_msgs/msg/Odometry")
    check_header(o, inputs["stamp_us"])
    assert o.child_frame_id == "base_footprint"
    assert (o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z) == (p["x"], p["y"], 0.0)
    q = o.pose.pose.orientation
    s, c = dm.sincos(0.5 * p["yaw"])
    # The node uses libm's sin/cos, the harness its own: a few ulp apart, no more.
    assert (q.x, q.y) == (0.0, 0.0) and abs(q.z - s) < 1e-15 and abs(q.w - c) < 1e-15
    cov3 = np.array(p["cov"]).reshape(3, 3)
    want = np.zeros((6, 6))
    idx = [0, 1, 5]
    for i in range(3):
        for j in range(3):
            want[idx[i], idx[j]] = cov3[i, i] if i == j else 0.5 * (cov3[i, j] + cov3[j, i])
    assert np.array_equal(np.asarray(o.pose.covariance).reshape(6, 6), want)
    tw = o.twist
    assert (tw.twist.linear.x, tw.twist.angular.z) == (p["speed_mps"], p["yaw_rate_radps"])
    want_tw = np.zeros(36)
    want_tw[0], want_tw[35] = p["speed_var"], p["yaw_rate_var"]
    assert np.array_equal(np.asarray(tw.covariance), want_tw)


def test_node_status_read_by_rosbags(store: Any, published: tuple[Path, dict[str, Any]]) -> None:
    """Every Status field carries a distinct value (64-bit counters above 2^32): a swapped, dropped or
    narrowed field shows here."""
    out, inputs = published
    st = deserialise_exactly(store, (out / "status.cdr").read_bytes(), "coneslam_msgs/msg/Status")
    check_header(st, inputs["stamp_us"])
    fields = [f for f, _ in store.fielddefs["coneslam_msgs/msg/Status"][1] if f != "header"]
    assert sorted(fields) == sorted(inputs["status"])
    for name in fields:
        assert getattr(st, name) == inputs["status"][name], name
    # The other way: rosbags serialises the same values, built from the inputs (not from its reading of
    # the node's bytes), into exactly the node's bytes.
    t = store.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
        sec=inputs["stamp_us"] // 1_000_000, nanosec=inputs["stamp_us"] % 1_000_000 * 1000), frame_id="map")
    ours = t["coneslam_msgs/msg/Status"](header=header, **inputs["status"])
    assert bytes(store.serialize_cdr(ours, "coneslam_msgs/msg/Status")) == (out / "status.cdr").read_bytes()
    c = t["coneslam_msgs/msg/Status"]
    assert st.backend_mode == c.BACKEND_CLOSING and st.mode == c.MODE_LOCALISATION  # not swapped
    assert st.closure_stamp_us < 0 < st.adopted_stamp_us  # int64: signed, both ways


# --- round trip -----------------------------------------------------------------------------------------


def eufs_order(cones_jsonl: Path, out: Path) -> None:
    """A copy of cones.jsonl with each frame's cones in eufs field order (blue, yellow, orange, big_orange,
    unknown; stable), each cone's text untouched: what the live node's --record writes."""
    rank = {tag: k for k, (_, tag) in enumerate(SEQ_TAGS)}
    lines = []
    for line in cones_jsonl.read_text().splitlines():
        head, body = line.split('"cones": [', 1)
        parts = re.findall(r"\{[^{}]*\}", body)
        parts.sort(key=lambda p: rank[json.loads(p)["tag"]])
        lines.append(head + '"cones": [' + ", ".join(parts) + "]}")
    out.write_text("\n".join(lines) + "\n")


def parsed_cones(path: Path) -> list[tuple[Any, ...]]:
    """(t_us, t_rx_us, ((x, y, tag), ...)) per line: stamps exact, coordinates as the doubles strtod gives."""
    from decimal import Decimal

    out = []
    for line in path.read_text().splitlines():
        o = json.loads(line, parse_float=Decimal)
        rx = int(o["t_rx"] * 1_000_000) if "t_rx" in o else None
        out.append((int(o["t"] * 1_000_000), rx, tuple((float(c["x"]), float(c["y"]), c["tag"]) for c in o["cones"])))
    return out


def can_frames(path: Path) -> list[tuple[str, str, str]]:
    return [tuple(line.split()[:3]) for line in path.read_text().splitlines()]  # type: ignore[misc]


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory: pytest.TempPathFactory, build_dir: Path) -> dict[str, Path]:
    from harness import record, sim
    from harness.track import load_eufs_csv

    base = tmp_path_factory.mktemp("round_trip")
    track = load_eufs_csv(REPO_ROOT / "tracks" / "skidpad.csv")
    result = sim.simulate(track, sim.SimConfig(seed=3), np.random.default_rng(3))
    run = record.write_run(result, base / "run")
    grouped = base / "run_eufs_order"
    shutil.copytree(run, grouped)
    eufs_order(run / "cones.jsonl", grouped / "cones.jsonl")
    p = {"run": run, "grouped": grouped, "bag": base / "bag", "bag_sqlite": base / "bag_sqlite",
         "imported": base / "imported", "imported_sqlite": base / "imported_sqlite", "base": base}
    for algo in ("fastslam2", "ekf"):
        run_replay(run, base / f"out_run_{algo}", algorithm=algo, seed=3)
        run_replay(grouped, base / f"out_grouped_{algo}", algorithm=algo, seed=3)
    bags.export_bag(run, p["bag"], node_out=base / "out_run_fastslam2", storage="mcap")
    bags.export_bag(run, p["bag_sqlite"], storage="sqlite3")
    bags.import_bag(p["bag"], p["imported"])
    bags.import_bag(p["bag_sqlite"], p["imported_sqlite"])
    for algo in ("fastslam2", "ekf"):
        run_replay(p["imported"], base / f"out_imported_{algo}", algorithm=algo, seed=3)
    return p


@pytest.mark.parametrize("algo", ["fastslam2", "ekf"])
def test_round_trip_replay_is_bit_identical(round_trip: dict[str, Path], algo: str) -> None:
    base = round_trip["base"]
    for name in ("map.csv", "poses.csv"):
        want = (base / f"out_grouped_{algo}" / name).read_bytes()
        assert (base / f"out_imported_{algo}" / name).read_bytes() == want, f"{name} ({base})"
    # The stated difference is real: the simulator's own order gives other bits (same map to float noise).
    grouped = (base / f"out_grouped_{algo}" / "poses.csv").read_bytes()
    assert (base / f"out_run_{algo}" / "poses.csv").read_bytes() != grouped


def test_round_trip_files(round_trip: dict[str, Path]) -> None:
    run, grouped, imp = round_trip["run"], round_trip["grouped"], round_trip["imported"]
    assert parsed_cones(imp / "cones.jsonl") == parsed_cones(grouped / "cones.jsonl")
    a, b = can_frames(run / "can.log"), can_frames(imp / "can.log")
    assert [f[:2] for f in a] == [f[:2] for f in b]  # stamps and order
    for fa, fb in zip(a, b):
        ida, da = fa[2].split("#")
        assert fb[2].split("#")[0] == ida
        # 0x523: ANGLE and ANGLE_MAX (bytes 0-3) exact; ANGLE_REQUEST (4-5) is not in a bag.
        assert fb[2].split("#")[1][:8 if ida == "523" else None] == da[:8 if ida == "523" else None], fa
    truth_a = [line.split(",") for line in (run / "truth.csv").read_text().splitlines()]
    truth_b = [line.split(",") for line in (imp / "truth.csv").read_text().splitlines()]
    assert [r[:5] for r in truth_a] == [r[:5] for r in truth_b] and all(r[5] == "nan" for r in truth_b[1:])
    assert sorted((run / "track.csv").read_text().splitlines()) == sorted((imp / "track.csv").read_text().splitlines())
    meta_a, meta_b = (json.loads((d / "meta.json").read_text()) for d in (run, imp))
    assert meta_b["vehicle"] == meta_a["vehicle"] and meta_b["seed"] == meta_a["seed"]
    assert meta_b["import"]["streams"]["cones"]["skipped"] == {}


def test_sqlite3_round_trip_matches_mcap(round_trip: dict[str, Path]) -> None:
    for name in ("can.log", "cones.jsonl", "truth.csv", "track.csv"):
        assert (round_trip["imported_sqlite"] / name).read_bytes() == (round_trip["imported"] / name).read_bytes()


def test_exported_node_outputs(round_trip: dict[str, Path], store: Any) -> None:
    """/slam/pose is poses.csv, the last /slam/map is map.csv, /slam/status carries stats.json's counts,
    map updates start with every first-snapshot cone NEW; read with rosbags and the upstream types."""
    from rosbags.highlevel import AnyReader

    out = round_trip["base"] / "out_run_fastslam2"
    with AnyReader([round_trip["bag"]], default_typestore=store) as reader:
        by_topic: dict[str, list[Any]] = {}
        for conn, _t, raw in reader.messages():
            if conn.topic.startswith("/slam/"):
                by_topic.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    poses = [line.split(",") for line in (out / "poses.csv").read_text().splitlines()[1:]]
    got = by_topic["/slam/pose"]
    assert len(got) == len(poses)
    assert all(o.pose.pose.position.x == float(p[1]) and o.pose.pose.position.y == float(p[2])
               for o, p in zip(got, poses))
    final = {int(r.split(",")[0]): r.split(",") for r in (out / "map.csv").read_text().splitlines()[1:]}
    last = by_topic["/slam/map"][-1]
    xs = sorted(c.point.x for f, _ in SEQ_TAGS for c in getattr(last, f))
    assert xs == sorted(float(r[2]) for r in final.values())
    first_updates = by_topic["/slam/map_updates"][0].updates
    assert first_updates and all(u.flag == 0 for u in first_updates)
    stats = json.loads((out / "stats.json").read_text())
    status = by_topic["/slam/status"][-1]
    assert status.cones_in_map == stats["map_landmarks"] == len(final)
    assert status.cones_frames_accepted == stats["counters"]["frames_accepted"] and status.mode == 3
    be = stats["backend"]
    assert status.backend_mode == {"MAPPING": 0, "CLOSING": 1, "LOCALISING": 2, "RELOCALISING": 3}[be["mode"]]
    assert (status.closures_accepted, status.closures_rejected, status.adoptions, status.closure_stamp_us,
            status.closure_shift_m) == (be["closures_accepted"], be["closures_rejected"], be["adoptions"],
                                        be["closure_stamp_us"], be["closure_shift_m"])


def test_status_export_names_every_backend_mode(store: Any) -> None:
    """A known-map run that never found its pose ends RELOCALISING: the exported status says so (a fixed
    name table used to fold it into 0, MAPPING). Every mode the core names maps to its BACKEND_* value."""
    from harness.bags import _status_values, backend_modes
    st = store.types["coneslam_msgs/msg/Status"]
    modes = backend_modes(st)
    assert modes == {"MAPPING": 0, "CLOSING": 1, "LOCALISING": 2, "RELOCALISING": 3}
    for name, value in modes.items():
        assert _status_values({"backend": {"mode": name}}, st.MODE_REPLAY, modes)["backend_mode"] == value


def test_default_topic_map_reads_what_export_writes() -> None:
    tm = bags.load_topic_map(None)
    for role in bags.ROLES:
        first = tm.sources[role][0]
        assert (first.topic, first.msgtype) == bags.EXPORT_TOPICS[role], role


# --- malformed bags, topic maps, bad messages ---------------------------------------------------------------


def write_bag(path: Path, store: Any, messages: list[tuple[str, str, int, Any]], storage: str = "mcap") -> Path:
    """A bag from (topic, type, bag time ns, message or raw bytes)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Writer(path, version=8, storage_plugin=plugin) as w:
        conns: dict[str, Any] = {}
        for topic, msgtype, t_ns, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], t_ns, msg if isinstance(msg, bytes) else bytes(store.serialize_cdr(msg, msgtype)))
    return path


def header(store: Any, t_us: int, frame: str = "base_footprint") -> Any:
    t = store.types
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=t_us // 1_000_000,
                                                                           nanosec=t_us % 1_000_000 * 1000),
                                    frame_id=frame)


def eufs_messages(store: Any, n: int, t0_us: int = 1_700_000_000_000_000,
                  cone_frame: str = "base_footprint") -> list[tuple[str, str, int, Any]]:
    """n eufs wheel-speed messages at 100 Hz and a cone frame every 10th, in receive order."""
    t = store.types
    out = []
    for k in range(n):
        t_us = t0_us + 10_000 * k
        speeds = t["eufs_msgs/msg/WheelSpeeds"](steering=0.05, lf_speed=100.0, rf_speed=100.0, lb_speed=101.0,
                                                rb_speed=99.0)
        out.append(("/ros_can/wheel_speeds", "eufs_msgs/msg/WheelSpeedsStamped", t_us * 1000,
                    t["eufs_msgs/msg/WheelSpeedsStamped"](header=header(store, t_us), speeds=speeds)))
        if k % 10 == 5:
            msg = cone_array(store, t_us // 1_000_000, t_us % 1_000_000 * 1000, cone_frame,
                             [(5.0, 1.5, "blue"), (5.0, -1.5, "yellow")])
            out.append(("/perception/cones", "eufs_msgs/msg/ConeArrayWithCovariance", (t_us + 30_000) * 1000, msg))
    return out


def test_eufs_bag_imports_and_replays(store: Any, tmp_path: Path, build_dir: Path) -> None:
    """The default topic map on a plain eufs_msgs bag (steering inside WheelSpeedsStamped, no IMU): rpm and
    rad arrive in can.log as the DBC encodes them, and the node replays the result."""
    from harness.record import load_run

    bag = write_bag(tmp_path / "eufs", store, eufs_messages(store, 300), storage="sqlite3")
    res = bags.import_bag(bag, tmp_path / "run")
    assert res.streams["wheel_speeds"].used == 300 and res.streams["steer"].used == 300
    assert res.cone_frames == 30 and "yaw_rate" in res.absent
    run = load_run(tmp_path / "run")
    assert np.allclose(run.wheel_radps[0], np.array([100, 100, 101, 99]) * bags.RADPS_PER_RPM, rtol=0, atol=1e-12)
    assert abs(run.steer_rad[0] - 0.05) <= 0.5 * 0.1 * np.pi / 180  # the DBC's 0.1 deg step
    node = run_replay(tmp_path / "run", tmp_path / "out", algorithm="ekf")
    assert node.stats["counters"]["frames_accepted"] == 30, node.log


def test_bag_without_message_definitions(store: Any, tmp_path: Path) -> None:
    """A Humble sqlite3 bag stores no definitions: coneslam's own types (Humble + eufs_msgs + coneslam_msgs)
    read it; a type neither the bag nor coneslam defines is a clear error."""
    import sqlite3

    bag = write_bag(tmp_path / "humble", store, eufs_messages(store, 40), storage="sqlite3")
    with sqlite3.connect(next(bag.glob("*.db3"))) as db:
        db.execute("DELETE FROM message_definitions")
    res = bags.import_bag(bag, tmp_path / "run")
    assert res.streams["wheel_speeds"].used == 40 and res.cone_frames == 4
    meta = bag / "metadata.yaml"  # a team's own type on the wheel-speed topic
    meta.write_text(meta.read_text().replace("type: eufs_msgs/msg/WheelSpeedsStamped", "type: team_msgs/msg/Wheels"))
    (tmp_path / "map.yaml").write_text(bags.DEFAULT_MAPPING_YAML.replace(
        "type: eufs_msgs/msg/WheelSpeedsStamped, stamp: header, unit: rpm",
        "type: team_msgs/msg/Wheels, stamp: log, unit: rpm"))
    with pytest.raises(bags.BagError, match="carries no definition of team_msgs/msg/Wheels and coneslam knows none"):
        bags.import_bag(bag, tmp_path / "run2", bags.load_topic_map(tmp_path / "map.yaml"))


def test_bad_messages_are_counted_skips(store: Any, tmp_path: Path) -> None:
    msgs = eufs_messages(store, 100)
    t = store.types
    ws = msgs[0][3]
    bad_stamp = t["eufs_msgs/msg/WheelSpeedsStamped"](header=header(store, 1_600_000_000_000_000), speeds=ws.speeds)
    zero = t["eufs_msgs/msg/WheelSpeedsStamped"](header=header(store, 0), speeds=ws.speeds)
    nan_speeds = t["eufs_msgs/msg/WheelSpeeds"](steering=0.0, lf_speed=float("nan"), rf_speed=1.0, lb_speed=1.0,
                                                rb_speed=1.0)
    nan_msg = t["eufs_msgs/msg/WheelSpeedsStamped"](header=header(store, 1_700_000_000_995_000), speeds=nan_speeds)
    odom_frame = cone_array(store, 1_700_000_000, 995_000_000, "odom", [(5.0, 1.0, "blue")])
    late = cone_array(store, 1_700_000_000, 996_000_000, "base_footprint", [(5.0, 1.0, "blue")])
    gap = msgs[-2][3]
    t_end = 1_700_000_000_000_000 + 3_000_000  # 2.01 s after the last usable one (t0 + 0.99 s): a gap
    msgs += [("/ros_can/wheel_speeds", "eufs_msgs/msg/WheelSpeedsStamped", 1_700_000_000_991_000_000, bad_stamp),
             ("/ros_can/wheel_speeds", "eufs_msgs/msg/WheelSpeedsStamped", 1_700_000_000_992_000_000, zero),
             ("/ros_can/wheel_speeds", "eufs_msgs/msg/WheelSpeedsStamped", 1_700_000_000_993_000_000, b"\x00\x01\x00"),
             ("/ros_can/wheel_speeds", "eufs_msgs/msg/WheelSpeedsStamped", 1_700_000_000_995_000_000, nan_msg),
             ("/perception/cones", "eufs_msgs/msg/ConeArrayWithCovariance", 1_700_000_000_996_000_000, odom_frame),
             ("/perception/cones", "eufs_msgs/msg/ConeArrayWithCovariance", 1_700_000_005_000_000_000, late),
             ("/ros_can/wheel_speeds", "eufs_msgs/msg/WheelSpeedsStamped", t_end * 1000,
              t["eufs_msgs/msg/WheelSpeedsStamped"](header=header(store, t_end), speeds=gap.speeds))]
    msgs.sort(key=lambda m: m[2])
    res = bags.import_bag(write_bag(tmp_path / "bag", store, msgs), tmp_path / "run")
    ws_stats, cones = res.streams["wheel_speeds"], res.streams["cones"]
    assert ws_stats.skipped == {"stamp_backwards": 1, "zero_stamp": 1, "undecodable": 1, "nonfinite": 1}, ws_stats
    assert ws_stats.used == 101 and ws_stats.gaps == 1 and ws_stats.max_gap_s == pytest.approx(2.01)
    assert res.streams["steer"].skipped == {"stamp_backwards": 1, "zero_stamp": 1, "undecodable": 1}
    assert cones.skipped == {"frame_id": 1} and cones.adjusted == {"t_rx_dropped": 1} and cones.used == 11
    text = res.report_text()
    for word in ("stamp_backwards 1", "zero_stamp 1", "undecodable 1", "frame_id 1", "t_rx_dropped 1", "gap"):
        assert word in text, text
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["import"]["streams"]["wheel_speeds"]["skipped"]["undecodable"] == 1
    last = (tmp_path / "run" / "cones.jsonl").read_text().splitlines()[-1]
    assert '"t_rx"' not in last  # received 4 s after capture: another clock, so capture time only


def test_custom_topic_map_units_and_scale(store: Any, tmp_path: Path) -> None:
    """A team's own layout: wheels as JointState velocities in rad/s, a steering-wheel angle in deg with a
    ratio, receive-time stamps."""
    from harness.record import load_run

    t = store.types
    msgs = []
    for k in range(50):
        t_us = 1_700_000_000_000_000 + 20_000 * k
        js = t["sensor_msgs/msg/JointState"](header=header(store, 0), name=["rl", "rr", "fl", "fr", "steer_wheel"],
                                             position=np.array([0, 0, 0, 0, 60.0]),
                                             velocity=np.array([30.0, 31, 32, 33, 0]), effort=np.zeros(0))
        msgs.append(("/car/joints", "sensor_msgs/msg/JointState", t_us * 1000, js))
        if k % 5 == 0:
            msgs.append(("/cones", "eufs_msgs/msg/ConeArrayWithCovariance", t_us * 1000,
                         cone_array(store, t_us // 1_000_000, t_us % 1_000_000 * 1000, "lidar", [(5.0, 1.0, "blue")])))
    bag = write_bag(tmp_path / "bag", store, msgs)
    (tmp_path / "map.yaml").write_text("""
wheel_speeds: [{topic: /car/joints, type: sensor_msgs/msg/JointState, stamp: log, unit: rad/s,
                fields: ["velocity[fl]", "velocity[fr]", "velocity[rl]", "velocity[rr]"]}]
steer: [{topic: /car/joints, type: sensor_msgs/msg/JointState, stamp: log, field: "position[steer_wheel]",
         unit: deg, scale: 0.25}]
cones: [{topic: /cones, type: eufs_msgs/msg/ConeArrayWithCovariance, frame_id: "", t_rx: none}]
vehicle: {wheel_radius_m: 0.26}
""")
    res = bags.import_bag(bag, tmp_path / "run", bags.load_topic_map(tmp_path / "map.yaml"))
    assert res.streams["wheel_speeds"].used == 50 and res.cone_frames == 10
    run = load_run(tmp_path / "run")
    rpm = np.array([32.0, 33, 30, 31]) / bags.RADPS_PER_RPM
    assert np.array_equal(run.wheel_radps[0], np.round(rpm) * bags.RADPS_PER_RPM)  # 1 rpm DBC steps
    assert run.steer_rad[0] == pytest.approx(np.radians(15.0), abs=1e-12)
    assert json.loads((tmp_path / "run" / "meta.json").read_text())["vehicle"] == {"wheel_radius_m": 0.26}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_truncated_bag_is_a_clear_error(store: Any, tmp_path: Path, storage: str) -> None:
    bag = write_bag(tmp_path / "bag", store, eufs_messages(store, 200), storage=storage)
    data_file = next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    data_file.write_bytes(data_file.read_bytes()[: data_file.stat().st_size // 2])
    with pytest.raises(bags.BagError, match="cannot read the bag") as e:
        bags.import_bag(bag, tmp_path / "run")
    assert ("mcap recover" if storage == "mcap" else "sqlite3") in str(e.value)
    assert not (tmp_path / "run").exists() and not (tmp_path / "run.partial").exists()


def test_not_a_bag_and_wrong_types_are_clear_errors(store: Any, tmp_path: Path) -> None:
    (tmp_path / "junk.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    (tmp_path / "empty_dir").mkdir()
    (tmp_path / "notes.txt").write_text("hello")
    t = store.types
    no_cones = cone_array(store, 1, 0, "base_footprint", [])
    wrong = write_bag(tmp_path / "wrong", store, [
        ("/ros_can/wheel_speeds", "std_msgs/msg/String", 1, t["std_msgs/msg/String"](data="x")),
        ("/perception/cones", "eufs_msgs/msg/ConeArrayWithCovariance", 2, no_cones)])
    only_cones = write_bag(tmp_path / "only_cones", store, [
        ("/perception/cones", "eufs_msgs/msg/ConeArrayWithCovariance", 2, no_cones)])
    cases = {tmp_path / "junk.mcap": "cannot read the bag", tmp_path / "empty_dir": "not a rosbag2 bag",
             tmp_path / "notes.txt": "not a rosbag2 bag", tmp_path / "missing": "no such file",
             wrong: "is std_msgs/msg/String, but the topic map's wheel_speeds reads eufs_msgs/msg/WheelSpeedsStamped",
             only_cones: "no wheel_speeds topic",
             write_bag(tmp_path / "base_link", store, eufs_messages(store, 30, cone_frame="base_link")):
                 "frame_id 'base_link', the topic map expects 'base_footprint')"}
    for bag, text in cases.items():
        with pytest.raises(bags.BagError, match=re.escape(text)):
            bags.import_bag(bag, tmp_path / "run")


def test_same_type_name_other_fields_is_a_clear_error(tmp_path: Path) -> None:
    """A team fork of eufs_msgs with WheelSpeedsStamped flattened (no `speeds`): the bag's own definition
    is used, and the missing field is named with the fields that exist."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    fork = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    types.update(get_types_from_msg("std_msgs/Header header\nfloat32 steering\nfloat32 lf_speed\nfloat32 rf_speed\n"
                                    "float32 lb_speed\nfloat32 rb_speed\n", "eufs_msgs/msg/WheelSpeedsStamped"))
    for name in ("eufs_msgs/msg/ConeWithCovariance", "eufs_msgs/msg/ConeArrayWithCovariance"):
        types.update(get_types_from_msg(UPSTREAM_EUFS[name], name))
    fork.register(types)
    ws = fork.types["eufs_msgs/msg/WheelSpeedsStamped"](header=header(fork, 1_000_000), steering=0.0, lf_speed=1.0,
                                                        rf_speed=1.0, lb_speed=1.0, rb_speed=1.0)
    bag = write_bag(tmp_path / "fork", fork, [
        ("/ros_can/wheel_speeds", "eufs_msgs/msg/WheelSpeedsStamped", 1, ws),
        ("/perception/cones", "eufs_msgs/msg/ConeArrayWithCovariance", 2,
         cone_array(fork, 1, 0, "base_footprint", []))])
    with pytest.raises(bags.BagError, match=r"has no field 'speeds' \(fields: header, steering, lf_speed"):
        bags.import_bag(bag, tmp_path / "run")


def test_bad_topic_maps_are_clear_errors(tmp_path: Path) -> None:
    default = bags.DEFAULT_MAPPING_YAML
    cases = {
        default.replace("unit: rpm", "unit: rpms"): "unit 'rpms' not one of",
        default.replace("t_rx: log}", "t_rx: log, colour: x}", 1): "unknown key(s) ['colour']",
        default.replace("stamp: header, unit: rpm", "stamp: header, unit: rpm, scale: 0"): "scale must be",
        default.replace("fields: [speeds.lf_speed, ", "fields: ["): "expected a list of 4 field paths",
        default.replace("cones:\n", "conez:\n"): "unknown key(s) ['conez']",
        default.replace("truth:\n  - {topic: /ground_truth/odom, type: nav_msgs/msg/Odometry",
                        "truth:\n  - {topic: /ground_truth/odom, type: geometry_msgs/msg/PoseStamped"): "truth reads",
        "wheel_speeds: [": "not valid YAML",
    }
    for k, (text, err) in enumerate(cases.items()):
        path = tmp_path / f"map{k}.yaml"
        path.write_text(text)
        with pytest.raises(bags.BagError, match=re.escape(err)):
            bags.load_topic_map(path)


def test_bad_field_path_is_named(store: Any, tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", store, eufs_messages(store, 20))
    text = bags.DEFAULT_MAPPING_YAML.replace("speeds.rb_speed", "speeds.rear_right")
    (tmp_path / "map.yaml").write_text(text)
    with pytest.raises(bags.BagError, match=r"has no field 'rear_right' \(fields: steering, lf_speed"):
        bags.import_bag(bag, tmp_path / "run", bags.load_topic_map(tmp_path / "map.yaml"))


def test_cli_errors_without_traceback(store: Any, tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", store, eufs_messages(store, 50))
    data_file = next(bag.glob("*.mcap"))
    data_file.write_bytes(data_file.read_bytes()[:300])
    runs = [
        [sys.executable, "-m", "harness", "import-bag", str(bag), str(tmp_path / "run")],
        [sys.executable, "-m", "harness", "export-bag", str(tmp_path / "no_run"), str(tmp_path / "out_bag")],
    ]
    for cmd in runs:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO_ROOT, timeout=60, check=False)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert "cannot read the bag" in subprocess.run(runs[0], capture_output=True, text=True, cwd=REPO_ROOT,
                                                    timeout=60, check=False).stderr
    proc = subprocess.run([sys.executable, "-m", "harness", "import-bag", "--print-default-map"],
                          capture_output=True, text=True, cwd=REPO_ROOT, timeout=60, check=False)
    assert proc.returncode == 0 and proc.stdout == bags.DEFAULT_MAPPING_YAML
