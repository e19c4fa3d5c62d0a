#!/usr/bin/env bash
# Style and static checks (issue 16): clang-format and clang-tidy on the C tree, ruff and mypy on the harness.
# Settings: .clang-format, .clang-tidy, pyproject.toml. scripts/test.sh runs this; scripts/setup.sh installs the
# tools (Debian's clang-format/clang-tidy 14, ruff and mypy pinned in harness/requirements.txt).
#   scripts/lint.sh                  check; exits 1 when any step finds something, naming the step
#   scripts/lint.sh --fix            first apply clang-format (CS_LINT_C=1 only) and ruff's safe fixes, then check
#   scripts/lint.sh --steps ruff,mypy   only these steps (format, tidy, ruff, mypy)
# Environment:
#   CS_LINT_C      1 (default): the C steps (format, tidy) run; 0: skipped (quicker local runs)
#   CS_LINT_ROOT   the tree to check (default: this repository); the lint test points it at a temporary copy
#   CS_BUILD_DIR   the build whose compile_commands.json clang-tidy reads (default ROOT/build; configured
#                  with -DCMAKE_EXPORT_COMPILE_COMMANDS=ON here when it has none)
#   CS_PYTHON      the Python with ruff and mypy (default: this repository's .venv)
set -uo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
: "${CS_LINT_C:=1}"  # the C format/tidy steps (0 skips them)
root=$(cd "${CS_LINT_ROOT:-$repo}" && pwd)
build="${CS_BUILD_DIR:-$root/build}"
python="${CS_PYTHON:-$repo/.venv/bin/python}"
cache="$build/lint-cache"  # ruff's and mypy's caches: in the build tree, never in the source tree

fix=0
steps="format,tidy,ruff,mypy"
while [ $# -gt 0 ]; do
  case "$1" in
    --fix) fix=1 ;;
    --steps) steps="$2"; shift ;;
    -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
    *) echo "lint: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
want() { [[ ",$steps," == *",$1,"* ]]; }

# Files under the given folders with the given endings; generated code (*/gen/*) is never ours to format.
files() {
  local pattern="$1"; shift
  if git -C "$root" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
    (cd "$root" && git ls-files -co --exclude-standard -- "$@")
  else
    (cd "$root" && find "$@" -type f 2>/dev/null)
  fi | grep -E "$pattern" | grep -v '/gen/' | while read -r f; do [ -f "$root/$f" ] && echo "$f"; done | sort
}
c_files() { files '\.(c|h|cpp|hpp)$' src include firmware tests bench fuzz; }
c_sources() { files '\.(c|cpp)$' src firmware; }

failed=()
run_format() {
  local list; list=$(c_files)
  [ -n "$list" ] || { echo "format: no C files"; return 0; }
  if [ "$fix" = 1 ]; then
    (cd "$root" && echo "$list" | xargs clang-format -i --style=file)
  fi
  (cd "$root" && echo "$list" | xargs clang-format --dry-run --Werror --style=file)
}
run_tidy() {
  local list; list=$(c_sources)
  [ -n "$list" ] || { echo "tidy: no C sources"; return 0; }
  if [ ! -f "$build/compile_commands.json" ]; then
    echo "tidy: no $build/compile_commands.json; configuring $build with CMAKE_EXPORT_COMPILE_COMMANDS=ON"
    cmake -S "$root" -B "$build" -G Ninja -DCMAKE_EXPORT_COMPILE_COMMANDS=ON >/dev/null || return 1
  fi
  (cd "$root" && echo "$list" | xargs -P "$(nproc)" -n 1 clang-tidy -p "$build" --quiet)
}
run_ruff() {
  [ "$fix" = 1 ] && (cd "$root" && "$python" -m ruff check --cache-dir "$cache/ruff" --fix --quiet harness)
  (cd "$root" && "$python" -m ruff check --cache-dir "$cache/ruff" harness)
}
run_mypy() {
  (cd "$root" && "$python" -m mypy --cache-dir "$cache/mypy")
}

for step in format tidy ruff mypy; do
  want "$step" || continue
  if [[ "$step" == format || "$step" == tidy ]] && [ "$CS_LINT_C" != 1 ]; then
    echo "== lint: $step skipped (CS_LINT_C=0) =="
    continue
  fi
  echo "== lint: $step =="
  "run_$step" || failed+=("$step")
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "lint: FAILED: ${failed[*]} (scripts/lint.sh --fix applies clang-format and ruff's fixes)" >&2
  exit 1
fi
echo "lint: ok ($steps)"
