"""x86 vs aarch64: the same run directories replayed by both builds must give byte-identical map.csv and
poses.csv (both algorithms); and the arm64 .deb must hold what the car needs.

    python -m harness.cross_check --x86 build --aarch64 build-aarch64 [--out out/cross]
    python -m harness.cross_check --check-deb build-aarch64/coneslam_0.1.0_arm64.deb

The aarch64 node runs under qemu-aarch64-static (no binfmt here: the emulator is named explicitly).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from harness.node import REPO_ROOT

QEMU = ["qemu-aarch64-static", "-L", "/usr/aarch64-linux-gnu"]
OUTPUTS = ("map.csv", "poses.csv")


def _replay(cmd_prefix: list[str], node: Path, run_dir: Path, out: Path, algorithm: str) -> None:
    cmd = [*cmd_prefix, str(node), "--replay", str(run_dir), "--out", str(out), "--algorithm", algorithm,
           "--seed", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, check=False)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {r.returncode}:\n{r.stderr}")


def _first_difference(a: str, b: str) -> str:
    la, lb = a.splitlines(), b.splitlines()
    for i, (x, y) in enumerate(zip(la, lb)):
        if x != y:
            return f"line {i + 1}: x86 {x!r} vs aarch64 {y!r}"
    return f"lengths differ: {len(la)} vs {len(lb)} lines"


def compare(x86_build: Path, arm_build: Path, out: Path) -> int:
    from harness.suite import make_run

    runs = sorted(p for p in (REPO_ROOT / "tests" / "golden").iterdir() if p.is_dir())
    sim = out / "autocross_s1"
    if not (sim / "meta.json").exists():
        make_run(REPO_ROOT / "tracks" / "autocross.csv", 1, sim)
    runs.append(sim)
    bad = 0
    print(f"{'run':<18} {'algorithm':<10} {'file':<10} result")
    for run in runs:
        for algo in ("fastslam2", "ekf"):
            ox, oa = out / run.name / f"{algo}_x86", out / run.name / f"{algo}_aarch64"
            _replay([], x86_build / "firmware" / "coneslam-node", run, ox, algo)
            _replay(QEMU, arm_build / "firmware" / "coneslam-node", run, oa, algo)
            for name in OUTPUTS:
                a, b = (ox / name).read_text(), (oa / name).read_text()
                same = a == b
                bad += not same
                print(f"{run.name:<18} {algo:<10} {name:<10} "
                      f"{'identical (' + str(len(a)) + ' bytes)' if same else 'DIFFERS: ' + _first_difference(a, b)}")
    print("x86 and aarch64 agree byte for byte" if bad == 0 else f"{bad} output(s) differ")
    return 1 if bad else 0


REQUIRED_FILES = ("./usr/bin/coneslam-node", "./etc/coneslam/coneslam.ini", "./lib/systemd/system/coneslam.service",
                  "./lib/systemd/system/coneslam-can.service",
                  "./usr/lib/coneslam/can-up", "./usr/share/coneslam/can/ADSDV_2021_VCU_AI_interface_v2.dbc",
                  "./usr/share/coneslam/can/LICENSE", "./usr/share/doc/coneslam/README.md")
UNIT_MUST_HAVE = ("Restart=on-failure", "LimitRTPRIO=", "LimitMEMLOCK=infinity", "Wants=coneslam-can.service",
                  "DynamicUser=yes", "AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK",
                  "ExecStart=/usr/bin/coneslam-node --config /etc/coneslam/coneslam.ini")


def check_deb(deb: Path) -> int:
    info = subprocess.run(["dpkg-deb", "-I", str(deb)], capture_output=True, text=True, check=True).stdout
    files = subprocess.run(["dpkg-deb", "-c", str(deb)], capture_output=True, text=True, check=True).stdout
    print(info)
    print(files)
    problems = []
    fields = {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in info.splitlines()) if _}
    if fields.get("Architecture") != "arm64":
        problems.append(f"Architecture is {fields.get('Architecture')!r}, not arm64")
    if fields.get("Package") != "coneslam":
        problems.append(f"Package is {fields.get('Package')!r}")
    for f in REQUIRED_FILES:
        if f not in files:
            problems.append(f"missing {f}")
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(["dpkg-deb", "-x", str(deb), tmp], check=True)
        unit = (Path(tmp) / "lib/systemd/system/coneslam.service").read_text()
        can_path = Path(tmp) / "lib/systemd/system/coneslam-can.service"
        can_unit = can_path.read_text() if can_path.exists() else ""  # its absence is reported above
        ctrl = Path(tmp) / "DEBIAN"
        subprocess.run(["dpkg-deb", "-e", str(deb), str(ctrl)], check=True)
        conffiles = (ctrl / "conffiles").read_text().split() if (ctrl / "conffiles").exists() else []
        scripts = {p.name for p in ctrl.iterdir()}
        node = subprocess.run(["file", str(Path(tmp) / "usr/bin/coneslam-node")], capture_output=True, text=True).stdout
    problems += [f"unit lacks {m}" for m in UNIT_MUST_HAVE if m not in unit]
    if "ExecStart=/usr/lib/coneslam/can-up" not in can_unit or "CapabilityBoundingSet=CAP_NET_ADMIN" not in can_unit:
        problems.append("coneslam-can.service does not run can-up with CAP_NET_ADMIN alone")
    if conffiles != ["/etc/coneslam/coneslam.ini"]:
        problems.append(f"conffiles is {conffiles}, not /etc/coneslam/coneslam.ini")
    problems += [f"no {s} maintainer script" for s in ("postinst", "prerm", "postrm") if s not in scripts]
    if "ARM aarch64" not in node:
        problems.append(f"coneslam-node is not an aarch64 binary: {node.strip()}")
    for p in problems:
        print(f"check-deb: {p}")
    print("package contents ok" if not problems else f"{len(problems)} problem(s) in {deb}")
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.cross_check", description=__doc__.split("\n")[0])
    ap.add_argument("--x86", type=Path)
    ap.add_argument("--aarch64", type=Path)
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "cross")
    ap.add_argument("--check-deb", type=Path)
    args = ap.parse_args(argv)
    if args.check_deb:
        return check_deb(args.check_deb)
    if not (args.x86 and args.aarch64):
        ap.error("--x86 and --aarch64 build directories are needed (or --check-deb)")
    return compare(args.x86, args.aarch64, args.out)


if __name__ == "__main__":
    sys.exit(main())
