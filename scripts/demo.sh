#!/usr/bin/env bash
# The main job on a fresh machine: installs what is missing, builds, simulates the thesis's Autocross
# track, runs FastSLAM 2.0 and EKF SLAM on it through `coneslam-node --replay`, prints the thesis-style
# tables beside the thesis's figures and writes the plots (out/demo/<algorithm>/*.png).
#   scripts/demo.sh [--track tracks/X.csv] [--seed N] [--out DIR]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
cd "$root"
exec "$root/.venv/bin/python" -m harness demo "$@"
