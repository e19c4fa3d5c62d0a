#!/usr/bin/env bash
# The soak (issue 12): an hour of Autocross laps replayed through coneslam-node --replay with no pacing,
# RSS sampled every second, heap calls counted in the loop, the frame latency's p99/max per window and
# the counters checked; a table (out/soak/soak-replay.txt) and a plot (out/soak/soak-replay.png). The
# drive is simulated once and kept in out/soak/. Exit 0 when the bars hold (RSS growth 0 kB after the
# first lap, 0 heap calls in the loop, p99 drift <= 10 %), 1 when not.
#
#   scripts/soak.sh                      the hour, replayed (host; ~2 min of replay after the simulation)
#   scripts/soak.sh --minutes 10         a shorter drive
#   scripts/soak.sh --live [--minutes M] the live node on vcan0 in real time for M minutes (default 10),
#                                        inside the test VM (scripts/vm-run.sh) unless CS_SOAK_NO_VM=1
#                                        (a host with CAN); not in CI. Table and plot: out/soak/live/
# Environment: CS_BUILD_DIR (default build/), as for the other scripts.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
build="${CS_BUILD_DIR:-$root/build}"
if [ ! -x "$build/firmware/coneslam-node" ]; then
  echo "soak: no $build/firmware/coneslam-node: run scripts/setup.sh (or set CS_BUILD_DIR)" >&2
  exit 2
fi
export CS_BUILD_DIR="$build" PYTHONPATH="$root"
live=0
args=()
for a in "$@"; do
  if [ "$a" = "--live" ]; then live=1; else args+=("$a"); fi
done
if [ "$live" -eq 0 ]; then
  exec "$root/.venv/bin/python" -m harness.soak --out "$root/out/soak" "${args[@]}"
fi
minutes=10
for ((i = 0; i < ${#args[@]}; i++)); do
  if [ "${args[$i]}" = "--minutes" ]; then minutes=${args[$((i + 1))]}; fi
done
cmd=(python -m harness.soak --live --out "$root/out/soak/live" "${args[@]}")
[[ " ${args[*]} " == *" --minutes "* ]] || cmd+=(--minutes "$minutes")
if [ "${CS_SOAK_NO_VM:-0}" = 1 ]; then
  exec "$root/.venv/bin/${cmd[0]}" "${cmd[@]:1}"
fi
# The drive is simulated here on the host (the emulated CPU would take many times the drive for it).
"$root/.venv/bin/python" -c "import sys; from pathlib import Path; from harness.soak import make_drive; \
print(make_drive(float(sys.argv[1]), Path(sys.argv[2])))" "$minutes" "$root/out/soak/live"
# The VM: the drive's real time plus start-up on the emulated CPU.
secs=$(awk -v m="$minutes" 'BEGIN { printf "%d", m * 60 * 1.5 + 900 }')
export CS_VM_CMD_TIMEOUT="$secs" CS_VM_TIMEOUT=$((secs + 300))
exec "$root/scripts/vm-run.sh" "${cmd[@]}"
