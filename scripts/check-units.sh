#!/usr/bin/env bash
# Checks the systemd units in deploy/ on this host (fast, no build needed): `systemd-analyze verify` must
# print nothing (it exits 0 on "ignoring" parse warnings, so its output is what is judged), and
# `systemd-analyze security --offline=yes` must rate each unit at or below the bar (3.0, "OK").
# Verify needs the executables the units name and systemd's own targets: both are laid out in a scratch
# root (the host's unit directory, the node and can-up as stand-ins), never on the host itself.
#   scripts/check-units.sh [MAX_EXPOSURE]    (default 3.0)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
bar=${1:-3.0}
units=(coneslam.service coneslam-can.service)
if ! command -v systemd-analyze >/dev/null; then
  echo "check-units: systemd-analyze not found (apt-get install systemd)" >&2
  exit 2
fi
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
mkdir -p "$scratch/usr/lib/systemd" "$scratch/usr/bin" "$scratch/usr/lib/coneslam" "$scratch/etc"
cp -a /usr/lib/systemd/system "$scratch/usr/lib/systemd/"
ln -s usr/lib "$scratch/lib"
for u in "${units[@]}"; do cp "$root/deploy/$u" "$scratch/usr/lib/systemd/system/$u"; done
printf '#!/bin/sh\n' >"$scratch/usr/bin/coneslam-node"
cp "$root/deploy/can-up" "$scratch/usr/lib/coneslam/can-up"
chmod 755 "$scratch/usr/bin/coneslam-node" "$scratch/usr/lib/coneslam/can-up"
fail=0
out=$(cd "$scratch" && systemd-analyze verify --root="$scratch" "${units[@]/#//lib/systemd/system/}" 2>&1) || fail=1
if [ -n "$out" ] || [ "$fail" -ne 0 ]; then
  echo "check-units: systemd-analyze verify:" >&2
  echo "$out" >&2
  fail=1
else
  echo "check-units: systemd-analyze verify: ${units[*]} clean"
fi
for u in "${units[@]}"; do
  line=$(systemd-analyze security --offline=yes "$root/deploy/$u" 2>&1 | grep -F "Overall exposure level" || true)
  score=$(echo "$line" | grep -oE '[0-9]+\.[0-9]+' | head -n 1)
  if [ -z "$score" ]; then
    echo "check-units: $u: no exposure score from systemd-analyze security" >&2
    fail=1
  elif awk -v s="$score" -v b="$bar" 'BEGIN { exit !(s > b) }'; then
    echo "check-units: $u: exposure $score is above $bar" >&2
    fail=1
  else
    echo "check-units: $u: exposure $score (bar $bar)"
  fi
done
exit "$fail"
