"""Soak: many laps through the node, and what must not change over them (issue 12, deliverable 2).

Replay (the default): a drive of `--minutes` of laps of a closed track (Autocross, seed 1) is simulated
once (cached under the output folder) and replayed through `coneslam-node --replay` (no pacing: as fast
as the host runs it) with a probe library preloaded (LD_PRELOAD, built here from PROBE_C with cc):

- heap calls: malloc, calloc, realloc, free (and posix_memalign, aligned_alloc) interposed and counted,
  each with the number of CLOCK_MONOTONIC reads before it. The replay reads CLOCK_MONOTONIC only around
  the core calls (cs_node_loop's timing), so a heap call between the first and the last read is one in
  the loop; the replay's loading is before, the final map.csv and stats.json after.
- latency per window: the probe keeps the length of every pair of MONOTONIC reads (one core call each:
  cs_slam_add_odometry or cs_slam_add_frame). Frame calls are told from odometry calls by length
  (the thread's CPU time in the call at least FRAME_MIN_US: an odometry call is a ring push of a few us,
  a frame update takes 100 us or more; CPU time, so that a preempted odometry call is not counted) and
  checked against the node's own count (stats.json latency_us.count); frame k is poses.csv row k, whose
  stamp puts it in its window.
- RSS: /proc/PID/status VmRSS every `--sample-s` s, with the newest poses.csv stamp (the node's progress).
- counters: stats.json's against what went in (CAN lines, cone frames) and against 2^32 (a counter that
  would wrap on the IDL's 32-bit fields within a year at this rate is reported).

Bars (issue 12): RSS growth 0 kB after the first lap; 0 heap calls in the loop; p99 drift <= 10 %
(the pooled p99 of the last third of the windows after the first lap against the first third's).
Live (`--live`, in the VM: scripts/soak.sh --live): the same drive fed in real time to the live node on
vcan0; RSS sampled the same way, latency from /slam/status over time, heap calls on the loop's thread.

    python -m harness.soak [--minutes 60] [--out out/soak] [--sample-s 1] [--live]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness.node import REPO_ROOT, node_binary

TRACK = REPO_ROOT / "tracks" / "autocross.csv"
SEED = 1
LAP_S = 45.2           # one Autocross lap at the simulator's speed profile (76 laps: 57.2 min)
FRAME_MIN_US = 30.0    # a core call at least this long is a frame update (see the module docstring)
P99_DRIFT_BAR = 0.10
# stats.json sections that hold counters (the rest are estimates: calibration, closure geometry, stamps)
COUNTER_SECTIONS = ("counters", "can", "dds", "loop", "replay", "socketcan", "live", "health")
# The counters stats.json carries that are 32 bits wide in the core or in the IDL (cs_types.h, Status_)
COUNTERS_32 = ("calibration.n_standstill", "calibration.n_moving", "calibration.n_rejected",
               "backend.closures_accepted", "backend.closures_rejected", "backend.adoptions", "backend.keyframes",
               "backend.observations")

PROBE_C = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <errno.h>
#include <sys/mman.h>
#include <sys/syscall.h>

extern void *__libc_malloc(size_t n);
extern void *__libc_calloc(size_t n, size_t m);
extern void *__libc_realloc(void *p, size_t n);
extern void *__libc_memalign(size_t a, size_t n);
extern void __libc_free(void *p);

#define MAX_EVENTS 4096
#define MAX_PAIRS (4u << 20) /* 2 x 16 MB of uint32: touched at load, so the RSS does not grow with it */
static uint64_t g_mono, g_heap, g_heap_main, g_dropped;
static uint64_t ev_mono[MAX_EVENTS], ev_n[MAX_EVENTS];
static uint32_t n_ev;
static uint32_t *g_pairs, *g_cpu_pairs; /* per core call: CLOCK_MONOTONIC and the thread's CPU time, ns */
static uint64_t n_pairs;
static uint64_t g_start_ns, g_cpu_start_ns;
static pid_t g_main;
static volatile int g_lock;
static int (*real_clock_gettime)(clockid_t, struct timespec *);
static int g_mlock = -1; /* -1: not asked; 0: locked; else errno */

static void note(void) {
    while (__atomic_test_and_set(&g_lock, __ATOMIC_ACQUIRE)) {}
    g_heap++;
    if ((pid_t)syscall(SYS_gettid) == g_main) g_heap_main++;
    if (n_ev > 0 && ev_mono[n_ev - 1] == g_mono) ev_n[n_ev - 1]++;
    else if (n_ev < MAX_EVENTS) { ev_mono[n_ev] = g_mono; ev_n[n_ev] = 1; n_ev++; }
    else g_dropped++;
    __atomic_clear(&g_lock, __ATOMIC_RELEASE);
}

void *malloc(size_t n) { note(); return __libc_malloc(n); }
void *calloc(size_t n, size_t m) { note(); return __libc_calloc(n, m); }
void *realloc(void *p, size_t n) { note(); return __libc_realloc(p, n); }
void free(void *p) { if (p) note(); __libc_free(p); }
int posix_memalign(void **p, size_t a, size_t n) { note(); *p = __libc_memalign(a, n); return *p ? 0 : 12; }
void *aligned_alloc(size_t a, size_t n) { note(); return __libc_memalign(a, n); }

int clock_gettime(clockid_t c, struct timespec *ts) {
    int r = real_clock_gettime(c, ts);
    if (c == CLOCK_MONOTONIC && g_pairs != NULL && (pid_t)syscall(SYS_gettid) == g_main) {
        struct timespec cs;
        real_clock_gettime(CLOCK_THREAD_CPUTIME_ID, &cs);
        uint64_t ns = (uint64_t)ts->tv_sec * 1000000000u + (uint64_t)ts->tv_nsec;
        uint64_t cpu = (uint64_t)cs.tv_sec * 1000000000u + (uint64_t)cs.tv_nsec;
        if (g_mono % 2 == 0) { g_start_ns = ns; g_cpu_start_ns = cpu; }
        else if (n_pairs < MAX_PAIRS) {
            g_pairs[n_pairs] = (uint32_t)(ns - g_start_ns > 0xFFFFFFFFu ? 0xFFFFFFFFu : ns - g_start_ns);
            uint64_t d = cpu - g_cpu_start_ns;
            g_cpu_pairs[n_pairs++] = (uint32_t)(d > 0xFFFFFFFFu ? 0xFFFFFFFFu : d);
        }
        __atomic_add_fetch(&g_mono, 1, __ATOMIC_RELAXED);
    }
    return r;
}

__attribute__((constructor)) static void probe_init(void) {
    real_clock_gettime = (int (*)(clockid_t, struct timespec *))dlsym(RTLD_NEXT, "clock_gettime");
    g_main = getpid();
    if (getenv("CS_SOAK_PROBE_MLOCK") != NULL) /* as the live node's [loop] mlock: every page in now */
        g_mlock = mlockall(MCL_CURRENT | MCL_FUTURE) == 0 ? 0 : errno;
    uint32_t *p = __libc_malloc(2 * MAX_PAIRS * sizeof *p);
    if (p) memset(p, 0, 2 * MAX_PAIRS * sizeof *p);
    g_heap = g_heap_main = 0; n_ev = 0; /* the probe's own set-up is not the node's */
    g_cpu_pairs = p ? p + MAX_PAIRS : NULL;
    g_pairs = p;
}

__attribute__((destructor)) static void probe_fini(void) {
    uint64_t mono = g_mono, heap = g_heap, heap_main = g_heap_main, pairs = n_pairs;
    uint32_t nev = n_ev;
    const char *out = getenv("CS_SOAK_PROBE_OUT");
    if (out == NULL || g_pairs == NULL) return;
    char path[4096];
    snprintf(path, sizeof path, "%s.pairs", out);
    FILE *f = fopen(path, "wb");
    if (f) { fwrite(g_pairs, sizeof *g_pairs, (size_t)pairs, f); fclose(f); }
    snprintf(path, sizeof path, "%s.cpupairs", out);
    f = fopen(path, "wb");
    if (f) { fwrite(g_cpu_pairs, sizeof *g_cpu_pairs, (size_t)pairs, f); fclose(f); }
    f = fopen(out, "w");
    if (f == NULL) return;
    fprintf(f, "{\"mlock\": %d, \"mono_reads\": %llu, \"heap_calls\": %llu, \"heap_calls_main\": %llu, "
            "\"pairs\": %llu, \"events_dropped\": %llu, \"events\": [", g_mlock, (unsigned long long)mono,
            (unsigned long long)heap, (unsigned long long)heap_main, (unsigned long long)pairs,
            (unsigned long long)g_dropped);
    for (uint32_t i = 0; i < nev; i++)
        fprintf(f, "%s[%llu, %llu]", i ? ", " : "", (unsigned long long)ev_mono[i], (unsigned long long)ev_n[i]);
    fprintf(f, "]}\n");
    fclose(f);
}
"""


def build_probe(out: Path) -> Path:
    """Compiles PROBE_C into out/libcs_soak_probe.so (cc from the build tools scripts/setup.sh installs)."""
    out.mkdir(parents=True, exist_ok=True)
    src, lib = out / "cs_soak_probe.c", out / "libcs_soak_probe.so"
    src.write_text(PROBE_C)
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler (cc) to build the soak probe: apt-get install build-essential")
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(lib), str(src), "-ldl"], check=True, timeout=120)
    return lib


def make_drive(minutes: float, out: Path) -> Path:
    """The soak's drive: enough Autocross laps for `minutes`, simulated once and kept in out/."""
    from harness.suite import make_run

    laps = max(2, int(math.ceil(minutes * 60.0 / LAP_S)))
    run_dir = out / f"drive-autocross-{laps}laps"
    if (run_dir / "meta.json").exists() and (run_dir / "cones.jsonl").exists():
        return run_dir
    tmp = out / f"drive-autocross-{laps}laps.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    make_run(TRACK, SEED, tmp, laps=laps)
    tmp.rename(run_dir)
    return run_dir


@dataclass
class Sample:
    wall_s: float   # since the node started
    sim_s: float    # the node's progress: newest poses.csv stamp minus the drive's start (nan: none yet)
    rss_kb: int


@dataclass
class Window:
    t0_s: float
    t1_s: float
    frames: int
    p99_us: float        # CLOCK_MONOTONIC around the call, as the node measures it
    max_us: float
    cpu_p99_us: float = math.nan  # the loop thread's CPU time in the call: what a busy machine adds is not in it
    cpu_max_us: float = math.nan


@dataclass
class SoakResult:
    mode: str
    drive_s: float
    laps: float
    wall_s: float
    samples: list[Sample]
    windows: list[Window]
    rss_first_lap_kb: int
    rss_max_after_kb: int
    heap_calls_total: int
    heap_calls_loop: int
    heap_events_loop: list[tuple[float, int]]  # (sim s of the call, count)
    p99_drift: float
    counter_checks: list[str]
    frames_classified: int
    frames_node: int
    stats: dict[str, Any] = field(repr=False, default_factory=dict)
    mlock: int = -1  # the probe's mlockall: 0 locked, -1 not asked, else its errno

    @property
    def wall_p99_drift(self) -> float:
        return p99_drift(self.windows)

    @property
    def rss_growth_kb(self) -> int:
        return self.rss_max_after_kb - self.rss_first_lap_kb

    def failures(self) -> list[str]:
        f = []
        if self.rss_growth_kb > 0:
            f.append(f"RSS grew {self.rss_growth_kb} kB after the first lap ({self.rss_first_lap_kb} -> "
                     f"{self.rss_max_after_kb} kB)")
        if self.mode == "replay" and self.heap_calls_loop != 0:
            f.append(f"{self.heap_calls_loop} heap calls in the loop (at sim s, count: {self.heap_events_loop[:8]})")
        if not self.p99_drift <= P99_DRIFT_BAR:
            f.append(f"p99 drift {self.p99_drift:+.1%} (bar {P99_DRIFT_BAR:.0%})")
        return f + [c for c in self.counter_checks if c.startswith("FAIL")]


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def _newest_stamp_s(poses_csv: Path) -> float:
    """The last whole row's stamp in poses.csv as far as the node has flushed it (nan: none yet)."""
    try:
        with poses_csv.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return math.nan
    for line in reversed(lines[:-1] if len(lines) > 1 else lines):
        head = line.split(",")[0]
        try:
            return float(head)
        except ValueError:
            continue
    return math.nan


def _drive_span(run_dir: Path) -> tuple[float, float]:
    with (run_dir / "can.log").open() as f:
        first = f.readline()
    last = _tail_line(run_dir / "can.log")
    return float(first.split()[0].strip("()")), float(last.split()[0].strip("()"))


def _tail_line(path: Path) -> str:
    with path.open("rb") as f:
        f.seek(0, os.SEEK_END)
        f.seek(max(0, f.tell() - 1024))
        return f.read().decode().splitlines()[-1]


def run_replay_soak(run_dir: Path, out: Path, probe: Path, sample_s: float = 1.0, timeout_s: float = 7200.0,
                    mlock: bool = True) -> tuple[list[Sample], dict[str, Any], Path, float]:
    """The replay under the probe, RSS sampled; returns (samples, the probe's summary, out dir, wall s).
    mlock: every page locked in at start, as the live node does ([loop] mlock = true, the default): the
    RSS then grows only with new memory, not with the first touch of the static state (the back-end's
    record, sized by CS_BE_MAX_*, fills over the first minutes and would show as growth)."""
    node_out = out / "replay_out"
    shutil.rmtree(node_out, ignore_errors=True)
    probe_out = out / "probe.json"
    env = dict(os.environ, LD_PRELOAD=str(probe), CS_SOAK_PROBE_OUT=str(probe_out))
    if mlock:
        env["CS_SOAK_PROBE_MLOCK"] = "1"
    t0_drive, _ = _drive_span(run_dir)
    with (out / "node.log").open("w") as log:
        t0 = time.monotonic()
        proc = subprocess.Popen([str(node_binary()), "--replay", str(run_dir), "--out", str(node_out)],
                                stdout=log, stderr=subprocess.STDOUT, env=env)
        samples: list[Sample] = []
        while proc.poll() is None and time.monotonic() - t0 < timeout_s:
            try:
                rss = _rss_kb(proc.pid)
            except OSError:
                break
            samples.append(Sample(time.monotonic() - t0, _newest_stamp_s(node_out / "poses.csv") - t0_drive, rss))
            time.sleep(sample_s)
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        wall = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"the replay exited {proc.returncode}; log: {out / 'node.log'}")
    return samples, json.loads(probe_out.read_text()), node_out, wall


def latency_windows(pairs_ns: np.ndarray, cpu_ns: np.ndarray, poses_t_s: np.ndarray, window_s: float,
                    t_from_s: float) -> tuple[list[Window], int]:
    """Frame calls (pairs at least FRAME_MIN_US long) matched to poses.csv rows in order, in windows of
    window_s of drive time from t_from_s; returns the windows and the number of frame calls found."""
    lat_us = pairs_ns.astype(np.float64) / 1e3
    cpu_us = cpu_ns.astype(np.float64) / 1e3
    is_frame = cpu_us >= FRAME_MIN_US  # by CPU time: a preempted odometry push is long in wall time only
    frames_us, frames_cpu_us = lat_us[is_frame], cpu_us[is_frame]
    n = min(len(frames_us), len(poses_t_s))
    frames_us, frames_cpu_us, t = frames_us[:n], frames_cpu_us[:n], poses_t_s[:n]
    windows = []
    start = t_from_s
    while start < t[-1] if n else False:
        sel = (t >= start) & (t < start + window_s)
        if sel.sum() >= 10:
            v, c = frames_us[sel], frames_cpu_us[sel]
            windows.append(Window(start, start + window_s, int(sel.sum()), float(np.percentile(v, 99)),
                                  float(v.max()), float(np.percentile(c, 99)), float(c.max())))
        start += window_s
    return windows, int(is_frame.sum())


def p99_drift(windows: list[Window], cpu: bool = False) -> float:
    """The last third of the windows' p99 against the first third's (each pooled as the median of its
    windows' p99: one window slowed by another process does not make a trend). cpu: the thread CPU
    time's p99 (what the node itself spends; on a shared machine the wall p99 is mostly the neighbours')."""
    if len(windows) < 3:
        return math.nan
    k = max(1, len(windows) // 3)
    p99 = [w.cpu_p99_us if cpu else w.p99_us for w in windows]
    first = float(np.median(p99[:k]))
    last = float(np.median(p99[-k:]))
    return last / first - 1.0


def check_counters(stats: dict[str, Any], run_dir: Path, n_poses: int, drive_s: float) -> list[str]:
    """Counters against what went in, and their headroom on 32 bits."""
    n_can = sum(1 for _ in (run_dir / "can.log").open())
    n_cones = sum(1 for _ in (run_dir / "cones.jsonl").open())
    can, lat, c = stats.get("can", {}), stats.get("latency_us", {}), stats.get("counters", {})
    out = []

    def eq(name: str, got: Any, want: int) -> None:
        out.append(f"{'ok  ' if got == want else 'FAIL'} {name}: {got} (expected {want})")
    eq("can.frames = CAN lines", can.get("frames"), n_can)
    eq("latency_us.count = poses.csv rows", lat.get("count"), n_poses)
    eq("counters.frames_accepted = poses.csv rows", c.get("frames_accepted"), n_poses)
    frames_in = c.get("frames_accepted", 0) + sum(v for k, v in c.items() if k.startswith("frames_rejected"))
    out.append(f"{'ok  ' if frames_in <= n_cones else 'FAIL'} frames accepted + rejected {frames_in} <= cone lines "
               f"{n_cones}")
    counters = {k: v for k, v in _flatten(stats).items() if k.split(".")[0] in COUNTER_SECTIONS}
    neg = [k for k, v in counters.items() if v < 0]
    out.append(f"{'ok  ' if not neg else 'FAIL'} no negative counter" + (f": {neg[:5]}" if neg else ""))
    for bits, keys in ((32, [k for k in _flatten(stats) if k in COUNTERS_32]), (64, list(counters))):
        k_max = max(keys, key=lambda k: _flatten(stats)[k], default="")
        v = _flatten(stats).get(k_max, 0.0)
        if v > 0 and drive_s > 0:
            days = 2.0 ** bits / (v / drive_s) / 86400
            out.append(f"{'ok  ' if days > 365 else 'FAIL'} fastest {bits}-bit counter {k_max} = {v:.0f} "
                       f"({v / drive_s:.1f}/s): wraps after {days:.3g} days")
    return out


def _flatten(d: Any, prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    elif isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d):
        out[prefix[:-1]] = float(d)
    return out


def analyse_replay(run_dir: Path, out: Path, samples: list[Sample], probe: dict[str, Any], node_out: Path,
                   wall_s: float, window_s: float) -> SoakResult:
    t0_drive, t1_drive = _drive_span(run_dir)
    drive_s = t1_drive - t0_drive
    stats = json.loads((node_out / "stats.json").read_text())
    poses_t = np.loadtxt(node_out / "poses.csv", delimiter=",", skiprows=1, usecols=0, ndmin=1) - t0_drive
    pairs = np.fromfile(out / "probe.json.pairs", dtype=np.uint32)
    cpu_pairs = np.fromfile(out / "probe.json.cpupairs", dtype=np.uint32)
    lap_s = min(LAP_S, drive_s / 2)
    windows, n_frames = latency_windows(pairs, cpu_pairs, poses_t, window_s, lap_s)
    after = [s for s in samples if s.sim_s >= lap_s]
    rss_lap = after[0].rss_kb if after else -1
    rss_max = max((s.rss_kb for s in after), default=-1)
    mono = int(probe["mono_reads"])
    loop_events = [(int(k), int(n)) for k, n in probe["events"] if 0 < int(k) < mono]

    def drive_time_s(k: int) -> float:
        """A MONOTONIC read index (2 per core call) as drive time, through the frame rows' share."""
        return float(poses_t[min(len(poses_t) - 1, int(k / max(1, mono) * len(poses_t)))]) if len(poses_t) else 0.0
    return SoakResult("replay", drive_s, drive_s / LAP_S, wall_s, samples, windows, rss_lap, rss_max,
                      int(probe["heap_calls"]), sum(n for _k, n in loop_events),
                      [(drive_time_s(k), n) for k, n in loop_events], p99_drift(windows, cpu=True),
                      check_counters(stats, run_dir, len(poses_t), drive_s), n_frames,
                      int(stats.get("latency_us", {}).get("count", -1)), stats, int(probe.get("mlock", -1)))


def table(r: SoakResult) -> str:
    lines = [f"soak ({r.mode}): {r.drive_s / 60:.1f} min of driving ({r.laps:.1f} laps of Autocross) "
             f"in {r.wall_s:.0f} s",
             f"  RSS after the first lap {r.rss_first_lap_kb} kB, max after {r.rss_max_after_kb} kB: growth "
             f"{r.rss_growth_kb} kB (bar 0; pages locked at start: "
             + ("by the node, [loop] mlock = true)" if r.mode == "live" else
                f"{ {0: 'yes', -1: 'no'}.get(r.mlock, f'no, mlockall errno {r.mlock}') })"),
             f"  heap calls: {r.heap_calls_total} in all, {r.heap_calls_loop} "
             + ("on the loop's thread (reported, not judged: Cyclone's dds_write allocates)" if r.mode == "live"
                else "in the loop (bar 0)")
             + (f" at (sim s, n) {r.heap_events_loop[:6]}" if r.heap_events_loop else ""),
             f"  frame calls found {r.frames_classified}, node's count {r.frames_node}",
             (f"  p99 drift {r.p99_drift:+.1%} of /slam/status's cumulative p99 (wall time; bar {P99_DRIFT_BAR:.0%}: "
              "the last third's windows against the first's)" if r.mode == "live" else
              f"  p99 drift {r.p99_drift:+.1%} of the thread CPU time in a frame update (bar {P99_DRIFT_BAR:.0%}: "
              f"the last third's windows against the first's); of the wall time {r.wall_p99_drift:+.1%}"),
             "  window [s]      frames  p99 [us]  max [us]  CPU p99 [us]  CPU max [us]"]
    lines += [f"  {w.t0_s:6.0f}-{w.t1_s:<6.0f} {w.frames:8d} {w.p99_us:9.0f} {w.max_us:9.0f} {w.cpu_p99_us:13.0f} "
              f"{w.cpu_max_us:13.0f}" for w in r.windows]
    lines += ["  counters:"] + ["    " + c for c in r.counter_checks]
    return "\n".join(lines)


def plot(r: SoakResult, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    t = [s.sim_s / 60 for s in r.samples if math.isfinite(s.sim_s)]
    rss = [s.rss_kb / 1024 for s in r.samples if math.isfinite(s.sim_s)]
    axes[0].plot(t, rss, ".-", ms=3)
    axes[0].axvline(min(LAP_S, r.drive_s / 2) / 60, color="grey", ls="--", lw=1, label="end of the first lap")
    axes[0].set_ylabel("RSS [MiB]")
    axes[0].set_title(f"soak ({r.mode}): RSS growth after lap 1 {r.rss_growth_kb} kB, heap calls in the loop "
                      f"{r.heap_calls_loop}, p99 drift {r.p99_drift:+.1%}")
    axes[0].legend(loc="lower right")
    mid = [(w.t0_s + w.t1_s) / 120 for w in r.windows]
    axes[1].plot(mid, [w.p99_us for w in r.windows], "o-", label="p99 (wall)")
    axes[1].plot(mid, [w.max_us for w in r.windows], "s-", label="max (wall)")
    if any(math.isfinite(w.cpu_p99_us) for w in r.windows):
        axes[1].plot(mid, [w.cpu_p99_us for w in r.windows], "o--", label="p99 (thread CPU)")
        axes[1].plot(mid, [w.cpu_max_us for w in r.windows], "s--", label="max (thread CPU)")
    axes[1].set_yscale("log")
    axes[1].set_ylabel("frame update latency [µs]")
    axes[1].set_xlabel("drive time [min]")
    axes[1].legend()
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def soak_replay(minutes: float, out: Path, sample_s: float, window_s: float, mlock: bool = True) -> SoakResult:
    out.mkdir(parents=True, exist_ok=True)
    probe = build_probe(out)
    run_dir = make_drive(minutes, out)
    samples, summary, node_out, wall = run_replay_soak(run_dir, out, probe, sample_s, mlock=mlock)
    return analyse_replay(run_dir, out, samples, summary, node_out, wall, window_s)


class _RssSampler:
    """/proc/PID/status VmRSS every period_s from a thread, with progress() as the drive time."""

    def __init__(self, pid: int, period_s: float, progress: Any) -> None:
        import threading

        self.pid, self.period_s, self.progress = pid, period_s, progress
        self.samples: list[Sample] = []
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.samples.append(Sample(time.monotonic() - self._t0, self.progress(), _rss_kb(self.pid)))
            except OSError:
                return
            self._stop.wait(self.period_s)

    def close(self) -> list[Sample]:
        self._stop.set()
        self._thread.join(timeout=10)
        return self.samples


# The live soak's node: the car's mlock (every page in at start, as the replay soak's probe does), no
# SCHED_FIFO (the VM's one vCPU is shared with the feeder), stamp limits relaxed for an emulated CPU.
LIVE_CONFIG = """[dds]
max_stamp_age_ms = 5000
max_stamp_lead_ms = 1000
[loop]
rt_priority = 0
mlock = true
"""


def soak_live(minutes: float, out: Path, sample_s: float, window_s: float) -> SoakResult:
    """The drive in real time through the live node on vcan0 (CS_VCAN_IFACE), RSS sampled, /slam/status
    logged: its latency figures are cumulative, so a window's p99 here is the status's at the window's end."""
    from harness import dds_types as dt
    from harness.dds_io import DdsPeer, unique_domain_id
    from harness.faults import Feeder, ReaderLog, deep_reader, start_node, stop_node

    out.mkdir(parents=True, exist_ok=True)
    probe = build_probe(out)
    run_dir = make_drive(minutes, out)
    iface = os.environ.get("CS_VCAN_IFACE", "vcan0")
    domain = unique_domain_id("soak")
    with DdsPeer(domain) as peer:
        env = {"LD_PRELOAD": str(probe), "CS_SOAK_PROBE_OUT": str(out / "probe.json")}
        proc, _cfg, node_out, _rec = start_node(out, iface, domain, LIVE_CONFIG, record=False, env=env,
                                                nice=10 if os.environ.get("CS_VM") == "1" else 0)
        statuses = ReaderLog(deep_reader(peer, dt.TOPIC_STATUS, dt.Status))
        peer.wait_matched(timeout_s=120.0)
        feeder = Feeder(run_dir, iface, peer)
        sampler = _RssSampler(proc.pid, sample_s, feeder.elapsed_s)
        t0 = time.monotonic()
        feeder.run()
        wall = time.monotonic() - t0
        samples = sampler.close()
        st = statuses.close()
        stop_node(proc, out)
    probe_sum = json.loads((out / "probe.json").read_text())
    stats = json.loads((node_out / "stats.json").read_text())
    t_st = np.array(statuses.arrivals) - t0
    windows = []
    for k in range(int(wall // window_s)):
        t1 = (k + 1) * window_s
        done = [s for s, t in zip(st, t_st) if t <= t1]
        if done and t1 > LAP_S:
            windows.append(Window(t1 - window_s, t1, int(done[-1].latency_count), float(done[-1].latency_p99_us),
                                  float(done[-1].latency_max_us)))
    after = [s for s in samples if s.sim_s >= LAP_S]
    return SoakResult("live", wall, wall / LAP_S, wall, samples, windows, after[0].rss_kb if after else -1,
                      max((s.rss_kb for s in after), default=-1), int(probe_sum["heap_calls"]),
                      int(probe_sum["heap_calls_main"]), [], p99_drift(windows),
                      [f"info statuses {len(st)}, feeder at most {feeder.late_s * 1e3:.0f} ms late, "
                       f"{feeder.dropped_late}/{feeder.n_can} CAN frames dropped for lateness",
                       "info live: 'in the loop' is the loop thread's heap calls, start-up included, Cyclone's "
                       "dds_write among them (firmware/dds/cs_dds.h, 'What allocates'): reported, not judged; the "
                       "latency windows are /slam/status's cumulative figures at each window's end"],
                      0, int(stats.get("latency_us", {}).get("count", -1)), stats)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="drive length (default 60)")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "soak")
    ap.add_argument("--sample-s", type=float, default=1.0, help="RSS sampling period (default 1 s)")
    ap.add_argument("--window-s", type=float, default=0.0, help="latency window (default: drive / 12, >= 30 s)")
    ap.add_argument("--live", action="store_true", help="the live node on vcan0 in real time (VM or CAN host)")
    ap.add_argument("--no-mlock", action="store_true", help="replay: do not lock the pages in at start (the RSS "
                                                            "then shows the static state's first touch)")
    a = ap.parse_args(argv)
    window_s = a.window_s or max(30.0, a.minutes * 60.0 / 12)
    if a.live:
        r = soak_live(a.minutes, a.out, a.sample_s, window_s)
    else:
        r = soak_replay(a.minutes, a.out, a.sample_s, window_s, mlock=not a.no_mlock)
    print(table(r))
    png = plot(r, a.out / f"soak-{r.mode}.png")
    (a.out / f"soak-{r.mode}.txt").write_text(table(r) + "\n")
    fails = r.failures()
    print(f"plot: {png}\n" + ("bars met" if not fails else "bars NOT met:\n  " + "\n  ".join(fails)))
    return 0 if not fails else 1


if __name__ == "__main__":
    sys.exit(main())
