#!/usr/bin/env bash
# Builds the fuzz targets with clang + libFuzzer (build-fuzz/) and runs each for a while on its seed
# corpus (fuzz/corpus/<name>/; new finds go to build-fuzz/corpus/<name>/). A crash fails the script and
# leaves the reproducer in build-fuzz/.
#   scripts/fuzz.sh [SECONDS_PER_TARGET]   (default 30)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
secs=${1:-30}
CS_SKIP_BUILD=1 "$root/scripts/setup.sh"
if ! command -v clang-14 >/dev/null; then
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -q clang-14 libclang-rt-14-dev
fi
build="$root/build-fuzz"
CC=clang-14 CXX=clang++-14 cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCS_FUZZ=ON \
  -DCS_BUILD_TESTS=OFF -DCS_BUILD_BENCH=OFF -DPython3_EXECUTABLE="$root/.venv/bin/python" >/dev/null
cmake --build "$build" -j "$(nproc)" --target fuzz_can_line fuzz_cones_line fuzz_config fuzz_can_frame fuzz_dds_cones
for t in can_line cones_line config can_frame dds_cones; do
  mkdir -p "$build/corpus/$t"
  echo "== fuzz_$t for ${secs}s =="
  (cd "$build" && "./fuzz/fuzz_$t" -max_total_time="$secs" -print_final_stats=1 "corpus/$t" "$root/fuzz/corpus/$t" 2>&1 \
     | grep -E "^(stat::number_of_executed_units|stat::peak_rss_mb)|ERROR|SUMMARY" || true)
  if ls "$build"/crash-* >/dev/null 2>&1; then echo "fuzz_$t: crash, reproducer in $build"; exit 1; fi
done
echo "fuzzing found no crash"
