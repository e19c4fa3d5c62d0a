#!/usr/bin/env bash
# Rewrites the expected outputs of the golden replays (tests/golden/<run>/expected_<algorithm>/) from the
# current build. Run it, look at the diff, and commit it in the same change as the behaviour that moved
# them: harness/tests/test_golden.py fails while outputs drift without it.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
node="${CS_BUILD_DIR:-$root/build}/firmware/coneslam-node"
for run in "$root"/tests/golden/*/; do
  for algo in fastslam2 ekf; do
    exp="$run/expected_$algo"
    tmp=$(mktemp -d)
    "$node" --replay "$run" --out "$tmp" --algorithm "$algo" --seed 1 2>/dev/null
    mkdir -p "$exp"
    cp "$tmp/map.csv" "$tmp/poses.csv" "$exp/"
    rm -rf "$tmp"
    echo "updated $exp"
  done
done
