#!/usr/bin/env bash
# Runs the live CAN tests (pytest -m vcan) inside a virtme-ng VM with vcan0 up (scripts/vm-run.sh), for
# hosts whose kernel has no CAN. Builds the probe on the host first; the guest runs the project's venv.
# Results: out/vm-test/junit.xml, out/vm-test/pytest.log, the probes' logs under out/socketcan/, the
# VM's console and timings under out/vm/.
#
#   scripts/vm-test.sh                       every test marked vcan in harness/tests
#   scripts/vm-test.sh -k down_up -x         extra pytest arguments go after the selection
#   scripts/vm-test.sh harness/tests/test_socketcan.py   given paths replace the default file list
#   CS_VM_TEST_TARGETS="socketcan_probe" scripts/vm-test.sh   build only these targets (default: all)
#   CS_ASAN_BUILD_DIR=...   the ASan build whose coneslam-node the early-exit leak test runs (default
#                           build-asan/, built by scripts/test.sh; the test skips without one)
#
# On a host where CAN works (ip link add dev vcan0 type vcan succeeds: a normal Linux box, the car),
# no VM is needed: .venv/bin/python -m pytest -m vcan harness/tests (as root for the down/up tests).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
build="${CS_BUILD_DIR:-$root/build}"
if [ ! -f "$build/CMakeCache.txt" ]; then
  echo "vm-test: no CMake build in $build: run scripts/setup.sh (or set CS_BUILD_DIR)" >&2
  exit 2
fi
targets=${CS_VM_TEST_TARGETS:-}
echo "vm-test: building ${targets:-everything} in $build" >&2
if [ -n "$targets" ]; then
  # shellcheck disable=SC2086 # a list of target names
  timeout 900 cmake --build "$build" --target $targets >&2
else
  timeout 900 cmake --build "$build" >&2
fi

# The early-exit leak test (test_live.py) runs the ASan + UBSan node: build it where there is one.
asan="${CS_ASAN_BUILD_DIR:-$root/build-asan}"
if [ -f "$asan/CMakeCache.txt" ]; then
  echo "vm-test: building coneslam-node in $asan (the leak test's)" >&2
  timeout 900 cmake --build "$asan" --target coneslam-node >&2
  export CS_ASAN_BUILD_DIR="$asan"
fi

results="$root/out/vm-test"
mkdir -p "$results"
rm -f "$results/junit.xml" "$results/pytest.log"
export CS_BUILD_DIR="$build"
# The whole vcan suite takes ~11-12 min in the guest since the fault matrix (docs/reliability.md): the
# command gets 1500 s and the VM (boot included) 1700 s.
export CS_VM_CMD_TIMEOUT="${CS_VM_CMD_TIMEOUT:-1500}"
export CS_VM_TIMEOUT="${CS_VM_TIMEOUT:-1700}"
# Only the files that hold vcan tests are collected: importing the whole suite costs ~40 s on the
# emulated CPU. The marker still does the selecting.
user_paths=0
for a in "$@"; do
  case "$a" in -*) continue ;; esac
  if [ -e "${a%%::*}" ]; then user_paths=1; fi
done
files=()
if [ "$user_paths" -eq 0 ]; then
  mapfile -t files < <(grep -l -E '^@pytest\.mark\.vcan|pytestmark.*vcan' harness/tests/test_*.py)
  if [ ${#files[@]} -eq 0 ]; then
    echo "vm-test: no test marked vcan in harness/tests" >&2
    exit 2
  fi
fi
set +e
"$root/scripts/vm-run.sh" bash -c \
  'r=$1; shift; python -m pytest -m vcan -p no:cacheprovider -rs -v --junitxml="$r/junit.xml" "$@" 2>&1 | tee "$r/pytest.log"; exit "${PIPESTATUS[0]}"' \
  vm-test "$results" "${files[@]}" "$@"
rc=$?
set -e
if [ "$rc" -ne 0 ]; then
  echo "vm-test: FAILED (exit $rc); pytest log: $results/pytest.log; per-test logs under $root/out/ (e.g. out/socketcan/)" >&2
else
  echo "vm-test: passed; pytest log: $results/pytest.log; junit: $results/junit.xml" >&2
fi
exit "$rc"
