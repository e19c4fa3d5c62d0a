#!/usr/bin/env bash
# Replays Autocross and a 1000-cone procedural track, each driven two laps (so the lap-closure back-end
# closes, smooths and adopts), with the default config; fails when the worst-case update latency exceeds
# [loop] latency_budget_us (config/coneslam.ini) or a run shows no closure and adoption. Prints the worst
# update while the back-end was CLOSING. Host only (not in a VM).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
cd "$root"
exec "$root/.venv/bin/python" -m harness.latency_budget "$@"
