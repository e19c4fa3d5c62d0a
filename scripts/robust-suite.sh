#!/usr/bin/env bash
# The robustness suite (harness/robust.py): the default node, untuned, on 20 generated closed tracks
# (300-800 m, trackgen seeds 1000+) and the closed public tracks, one randomised car each (run seeds
# 2000+), 3 laps, FastSLAM 2.0 and EKF SLAM, each also replayed as pure dead reckoning; checks the bars
# and writes out/robust/summary.md, runs.csv and plots. Builds first (scripts/setup.sh; CS_BUILD_DIR
# picks the build directory). Extra arguments go to the suite, e.g. --tracks 6, --seeds 2, --jobs 4,
# --out DIR, --no-public, --fail-on-bars (exit 3 when a bar is not met).
#   scripts/robust-suite.sh [suite options]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
cd "$root"
out="$root/out/robust"
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
  [ "${args[$i]}" = "--out" ] && [ $((i + 1)) -lt ${#args[@]} ] && out="${args[$((i + 1))]}"
done
status=0
CS_BUILD_DIR="${CS_BUILD_DIR:-$root/build}" "$root/.venv/bin/python" -m harness suite --robust --out "$out" "$@" \
  || status=$?
echo "robust-suite: summary in $out/summary.md (every run: $out/runs.csv)"
exit "$status"
