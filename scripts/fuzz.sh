#!/usr/bin/env bash
# Builds the fuzz targets with clang + libFuzzer under ASan+UBSan (build-fuzz/) and runs each on its seed
# corpus (fuzz/corpus/<name>/; new finds go to build-fuzz/corpus/<name>/). A crash fails the script and
# leaves the reproducer in build-fuzz/ (short run) or build-fuzz/artifacts/<name>/ (long run).
#   scripts/fuzz.sh [SECONDS_PER_TARGET]   short run, for CI (default 30 s per target)
#   scripts/fuzz.sh --long [RUNS]          every target to RUNS executions (default 10^7), then the corpus
#                                          minimised (-merge=1) into build-fuzz/corpus-min/<name>/, and a
#                                          table of executions, coverage and crashes per target in
#                                          build-fuzz/long-report.txt, then source line coverage of
#                                          each minimised corpus (llvm-cov, build-fuzz-cov/) appended to
#                                          it. Takes about 45 min on one core.
#   scripts/fuzz.sh --coverage             only the llvm-cov report of build-fuzz/corpus-min/ (after --long)
#   CS_FUZZ_BUILD=DIR                      another build directory (default build-fuzz/)
#   CS_FUZZ_TARGETS="config can_frame"     a subset of the targets
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
mode=short
if [ "${1:-}" = "--long" ]; then
  mode=long
  runs=${2:-10000000}
elif [ "${1:-}" = "--coverage" ]; then
  mode=coverage
else
  secs=${1:-30}
fi
# shellcheck disable=SC2206 # a list of names
targets=(${CS_FUZZ_TARGETS:-can_line cones_line config can_frame dds_cones mapfile})
CS_SKIP_BUILD=1 "$root/scripts/setup.sh"
if ! command -v clang-14 >/dev/null; then
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -q clang-14 libclang-rt-14-dev
fi
build=${CS_FUZZ_BUILD:-$root/build-fuzz}
mkdir -p "$build"

# The whole build is instrumented, not only the fuzz_*.c files: fuzz/CMakeLists.txt adds
# -fsanitize=fuzzer,address,undefined to the targets alone, which left the decoders under test without
# coverage feedback ("cov: 1": the fuzzer was blind) and without ASan checks on their own accesses.
# Two ignore lists keep that affordable:
#  - coverage and sanitizers off in the core's init functions: fixed-bound loops over the static pools
#    (tens of MB), the same every input; instrumented, they were 94 % of fuzz_can_frame's time (1 k exec/s
#    instead of 13 k) and teach the fuzzer nothing;
#  - coverage (only) off in the config reader's edit_distance ("did you mean"): its loop compares are
#    not input structure, and tracing them halved fuzz_config's rate. ASan/UBSan still check it.
cat >"$build/cov-ignore.txt" <<'EOF'
fun:cs_fs_init
fun:cs_grid_init
fun:cs_ekf_init
fun:edit_distance
EOF
cat >"$build/san-ignore.txt" <<'EOF'
fun:cs_fs_init
fun:cs_grid_init
fun:cs_ekf_init
EOF
flags="-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
flags+=" -fsanitize-coverage-ignorelist=$build/cov-ignore.txt -fsanitize-ignorelist=$build/san-ignore.txt"
CC=clang-14 CXX=clang++-14 cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCS_FUZZ=ON \
  -DCS_BUILD_TESTS=OFF -DCS_BUILD_BENCH=OFF "-DCMAKE_C_FLAGS=$flags" "-DCMAKE_CXX_FLAGS=$flags" >/dev/null
cmake --build "$build" -j "$(nproc)" --target "${targets[@]/#/fuzz_}"

if [ "$mode" = short ]; then
  for t in "${targets[@]}"; do
    mkdir -p "$build/corpus/$t"
    echo "== fuzz_$t for ${secs}s =="
    (cd "$build" && "./fuzz/fuzz_$t" -max_total_time="$secs" -print_final_stats=1 "corpus/$t" "$root/fuzz/corpus/$t" 2>&1 \
       | grep -E "^(stat::number_of_executed_units|stat::peak_rss_mb)|ERROR|SUMMARY" || true)
    if ls "$build"/crash-* >/dev/null 2>&1; then echo "fuzz_$t: crash, reproducer in $build"; exit 1; fi
  done
  echo "fuzzing found no crash"
  exit 0
fi

# ---- long run --------------------------------------------------------------------------------------
# long_one T: fuzz T to $runs executions into build-fuzz/corpus/T, then minimise. One line of the table.
long_one() {
  local t=$1 log="$build/long-$1.log" art="$build/artifacts/$1/"
  mkdir -p "$build/corpus/$t" "$art"
  rm -f "$art"crash-* "$art"leak-* "$art"timeout-* "$art"oom-*
  local t0=$SECONDS rc=0
  # -timeout/-rss_limit_mb: a hang or a runaway allocation is a finding too (timeout-*/oom-* artifacts).
  (cd "$build" && "./fuzz/fuzz_$t" -runs="$runs" -print_final_stats=1 -timeout=10 -rss_limit_mb=2048 \
     -artifact_prefix="$art" "corpus/$t" "$root/fuzz/corpus/$t") >"$log" 2>&1 || rc=$?
  local secs_used=$((SECONDS - t0))
  local execs cov ft crashes
  execs=$(sed -n 's/^stat::number_of_executed_units: //p' "$log" | tail -n 1)
  # The last status line (DONE, or the last pulse before a crash) carries the edge and feature coverage.
  cov=$(grep -oE 'cov: [0-9]+' "$log" | tail -n 1 | cut -d' ' -f2)
  ft=$(grep -oE 'ft: [0-9]+' "$log" | tail -n 1 | cut -d' ' -f2)
  crashes=$(find "$art" -type f | wc -l)
  [ "$rc" -ne 0 ] && [ "$crashes" -eq 0 ] && crashes="rc=$rc"
  # Corpus minimisation: the smallest set of inputs with the same coverage, from this run's corpus and the
  # seeds; build-fuzz/corpus-min/T is what to copy into fuzz/corpus/T when refreshing the seeds.
  local before after
  before=$(find "$build/corpus/$t" -type f | wc -l)
  rm -rf "$build/corpus-min/$t" && mkdir -p "$build/corpus-min/$t"
  (cd "$build" && "./fuzz/fuzz_$t" -merge=1 "corpus-min/$t" "corpus/$t" "$root/fuzz/corpus/$t") \
    >"$build/merge-$t.log" 2>&1 || { echo "fuzz_$t: corpus merge failed, see $build/merge-$t.log" >&2; return 1; }
  after=$(find "$build/corpus-min/$t" -type f | wc -l)
  printf '%-16s %12s %8s %8s %10s %9s %7s %7s\n' "fuzz_$t" "${execs:-?}" "${cov:-?}" "${ft:-?}" \
    "$before" "$after" "$crashes" "${secs_used}s" | tee -a "$build/long-report.txt"
  [ "$crashes" = 0 ] && [ "${execs:-0}" -ge "$runs" ]
}

# Source line coverage of the minimised corpora: libFuzzer's "cov" counts instrumented edges (UBSan's
# checks among them), not lines of our code, so each corpus is also replayed through a clang
# source-coverage build of the standalone targets and llvm-cov reports the files each target exists for.
coverage_report() {
  local cov="${build}-cov" t files
  CC=clang-14 CXX=clang++-14 cmake -S "$root" -B "$cov" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCS_BUILD_TESTS=OFF \
    -DCS_BUILD_BENCH=OFF "-DCMAKE_C_FLAGS=-fprofile-instr-generate -fcoverage-mapping" \
    "-DCMAKE_CXX_FLAGS=-fprofile-instr-generate -fcoverage-mapping" >/dev/null
  cmake --build "$cov" -j "$(nproc)" --target "${targets[@]/#/fuzz_}" >/dev/null
  echo "== source line coverage of the minimised corpora (llvm-cov) ==" | tee -a "$build/long-report.txt"
  for t in "${targets[@]}"; do
    # The files each target is for, and (regex) the functions in them that it exists to exercise.
    case $t in
      can_line) files="firmware/replay/cs_replay.c"; funcs="cs_replay_parse_can_line|hexval" ;;
      cones_line) files="firmware/replay/cs_replay.c firmware/replay/cs_json.c"; funcs="cs_replay_parse_cones_line|tag_of|json" ;;
      config) files="firmware/config/cs_config_file.c src/cs_params.c"; funcs="." ;;
      can_frame) files="firmware/can/cs_can_odom.c firmware/can/gen/adsdv_2021_vcu_ai_interface_v2.c src/cs_slam.c"
                 funcs="cs_can_odom|_frame$|vcu2_ai_speeds_unpack|vcu2_ai_steer_unpack|ai2_log_dynamics2_unpack|cs_slam_add_odometry" ;;
      dds_cones) files="firmware/dds/cs_dds.c"; funcs="cs_dds_decode_cones|rd_" ;;
      mapfile) files="firmware/persist/cs_mapfile.c"; funcs="." ;;
    esac
    rm -f "$cov/$t.profraw"
    LLVM_PROFILE_FILE="$cov/$t.profraw" "$cov/fuzz/fuzz_$t" "$build/corpus-min/$t" >/dev/null
    llvm-profdata-14 merge -sparse "$cov/$t.profraw" -o "$cov/$t.profdata"
    echo "-- fuzz_$t: functions it exercises (regions, missed, cover; lines, missed, cover)" | tee -a "$build/long-report.txt"
    # shellcheck disable=SC2086 # a list of files
    (cd "$root" && llvm-cov-14 report "$cov/fuzz/fuzz_$t" -instr-profile="$cov/$t.profdata" -show-functions $files) \
      | awk -v re="$funcs" '$1 ~ re && $2 ~ /^[0-9]+$/ && $2 > 0 {printf "   %-40s %5s %5s %8s %5s %5s %8s\n", $1, $2, $3, $4, $5, $6, $7}' \
      | tee -a "$build/long-report.txt"
  done
}

if [ "$mode" = coverage ]; then
  coverage_report
  exit 0
fi

echo "== long fuzzing: every target to $runs executions under ASan+UBSan =="
printf '%-16s %12s %8s %8s %10s %9s %7s %7s\n' target executions cov ft corpus minimised crashes time \
  | tee "$build/long-report.txt"
failed=()
for t in "${targets[@]}"; do
  long_one "$t" || failed+=("$t")
done
coverage_report || echo "long fuzzing: the coverage report failed (the fuzzing result stands)" >&2
if [ ${#failed[@]} -gt 0 ]; then
  echo "long fuzzing: ${failed[*]} crashed or fell short of $runs executions (logs: $build/long-*.log," \
       "reproducers: $build/artifacts/)" >&2
  exit 1
fi
echo "long fuzzing: every target ran $runs executions with no crash (report: $build/long-report.txt)"
