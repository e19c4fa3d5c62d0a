#!/usr/bin/env bash
# Sets up and cross-builds coneslam for aarch64 (NVIDIA Jetson) with Debian's aarch64-linux-gnu toolchain
# and arm64 Cyclone DDS / inih from Debian multiarch, into build-aarch64/. Then (unless --build-only):
#  - runs the C tests as aarch64 binaries under qemu-aarch64-static (ctest with CMAKE_CROSSCOMPILING_EMULATOR),
#  - checks that the aarch64 replays give byte-identical map.csv and poses.csv to the x86 ones (both
#    algorithms, the golden runs and a fresh simulated Autocross run),
#  - builds the arm64 .deb with CPack and checks its contents.
#   scripts/cross-build.sh [--build-only]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
"$root/scripts/setup.sh"     # host build (x86 reference binaries) + venv

sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
need=()
for p in gcc-aarch64-linux-gnu g++-aarch64-linux-gnu qemu-user-static; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need+=("$p")
done
if ! dpkg --print-foreign-architectures | grep -qx arm64; then
  echo "cross-build: adding the arm64 architecture (Debian multiarch)"
  $sudo_cmd dpkg --add-architecture arm64
  $sudo_cmd apt-get update -q
fi
for p in cyclonedds-dev:arm64 libinih-dev:arm64; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  echo "cross-build: installing ${need[*]}"
  $sudo_cmd apt-get update -q
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -q "${need[@]}"
fi

build="$root/build-aarch64"
cmake -S "$root" -B "$build" -G Ninja -DCMAKE_TOOLCHAIN_FILE="$root/toolchain-aarch64.cmake" \
  -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCS_BUILD_BENCH=ON >/dev/null
cmake --build "$build" -j "$(nproc)"
file "$build/firmware/coneslam-node" | grep -q "ARM aarch64" || { echo "cross-build: not an aarch64 binary" >&2; exit 1; }
[ "${1:-}" = "--build-only" ] && exit 0

echo "== ctest (aarch64 under qemu) =="
# test_dds and test_checkpoint (the map-file writer thread) are left out under qemu-user: threads spin there (seen: 12 CPU-minutes without
# progress); the DDS adapter is tested natively, and its decoder is plain C covered by fuzz_corpus_dds_cones.
# test_contract too: its last case aborts a forked child (CS_ASSERT), and qemu-user blocks in that child for good
# (seen: 5 min, 0.06 s of CPU); every other case of it is plain C, and the whole test runs natively and under ASan.
ctest --test-dir "$build" --output-on-failure -j "$(nproc)" --timeout 600 -E '^(test_dds|test_checkpoint|test_contract)$'

echo "== x86 vs aarch64 replays, byte for byte =="
"$root/.venv/bin/python" -m harness.cross_check --x86 "$root/build" --aarch64 "$build" --out "$root/out/cross"

echo "== arm64 package =="
(cd "$build" && cpack -G DEB >/dev/null)
deb=$(ls -1 "$build"/coneslam_*_arm64.deb | tail -n 1)
"$root/.venv/bin/python" -m harness.cross_check --check-deb "$deb"
echo "cross-build: $deb"
