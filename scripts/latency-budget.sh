#!/usr/bin/env bash
# Replays Autocross and a 1000-cone procedural track with the default config and fails when the
# worst-case update latency exceeds [loop] latency_budget_us (config/coneslam.ini). Host only.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
cd "$root"
exec "$root/.venv/bin/python" -m harness.latency_budget "$@"
