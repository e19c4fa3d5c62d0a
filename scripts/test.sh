#!/usr/bin/env bash
# Installs what is missing, builds, and runs every test: the C unit tests (ctest) in a normal build and
# in an AddressSanitizer + UndefinedBehaviorSanitizer build, then the harness's pytest suite.
#   scripts/test.sh              everything
#   CS_SKIP_ASAN=1 scripts/test.sh   skip the sanitizer build (quicker local runs)
#   CS_FUZZ_SECONDS=0 scripts/test.sh  skip the short libFuzzer run of every decoder (default 10 s each)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

"$root/scripts/setup.sh"

echo "== lint (scripts/lint.sh) =="
CS_BUILD_DIR="$root/build" "$root/scripts/lint.sh"

echo "== ctest (build/) =="
ctest --test-dir "$root/build" --output-on-failure -j "$(nproc)"

if [ "${CS_SKIP_ASAN:-0}" != 1 ]; then
  echo "== ctest (build-asan/, ASan + UBSan) =="
  CS_BUILD_DIR="$root/build-asan" CS_BUILD_TYPE=Debug CS_CMAKE_ARGS="-DCS_SANITIZE=ON -DCS_BUILD_BENCH=OFF" \
    "$root/scripts/setup.sh"
  ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
    ctest --test-dir "$root/build-asan" --output-on-failure -j "$(nproc)"
fi

if [ "${CS_FUZZ_SECONDS:-10}" != 0 ]; then
  echo "== fuzz (libFuzzer, ${CS_FUZZ_SECONDS:-10} s per target) =="
  "$root/scripts/fuzz.sh" "${CS_FUZZ_SECONDS:-10}"
fi

echo "== pytest (harness/tests) =="
CS_BUILD_DIR="$root/build" "$root/.venv/bin/python" -m pytest "$root/harness/tests" -q -p no:cacheprovider

# Cross-CPU guard: numpy picks SIMD kernels by CPU, so floats in the last bits differ between machines.
# Rerun the float-sensitive tests with numpy's dispatch restricted in each way this CPU allows, so a
# result that hangs on those bits fails here rather than on a newcomer's machine with another CPU.
while IFS= read -r disable; do
  [ -n "$disable" ] || continue
  echo "== pytest -m floatsens (NPY_DISABLE_CPU_FEATURES=\"$disable\") =="
  NPY_DISABLE_CPU_FEATURES="$disable" CS_BUILD_DIR="$root/build" PYTHONPATH="$root" \
    "$root/.venv/bin/python" -m pytest "$root/harness/tests" -q -p no:cacheprovider -m floatsens
done < <(PYTHONPATH="$root" "$root/.venv/bin/python" -m harness.cpu_features)
