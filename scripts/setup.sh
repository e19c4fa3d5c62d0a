#!/usr/bin/env bash
# Shared set-up for demo.sh and test.sh: installs what is missing (Debian packages, a Python venv with
# pinned packages) and configures + builds the project. Idempotent: a second run only rebuilds.
#   scripts/setup.sh            install + build (build dir: build/)
#   CS_SKIP_BUILD=1 scripts/setup.sh   install only
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

apt_pkgs=(build-essential cmake ninja-build libeigen3-dev libinih-dev cyclonedds-dev cyclonedds-tools
          can-utils python3-venv valgrind chromium chromium-driver
          clang-format clang-tidy)  # scripts/lint.sh: Debian bookworm's 14
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -q
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -q "${missing[@]}"
fi

venv="$root/.venv"
py_reqs="$root/harness/requirements.txt"
stamp="$venv/.reqs-installed"
if [ ! -x "$venv/bin/python" ]; then
  echo "setup: creating Python venv in $venv"
  python3 -m venv "$venv"
fi
if [ ! -f "$stamp" ] || ! cmp -s "$py_reqs" "$stamp"; then
  echo "setup: installing Python packages from $py_reqs"
  "$venv/bin/pip" install -q --upgrade pip
  "$venv/bin/pip" install -q --only-binary :all: -r "$py_reqs"
  cp "$py_reqs" "$stamp"
fi

if [ "${CS_SKIP_BUILD:-0}" != 1 ]; then
  build="${CS_BUILD_DIR:-$root/build}"
  cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE="${CS_BUILD_TYPE:-RelWithDebInfo}" \
        -DPython3_EXECUTABLE="$venv/bin/python" ${CS_CMAKE_ARGS:-} >/dev/null
  cmake --build "$build" -j "$(nproc)"
fi
