#!/usr/bin/env bash
# Deploys the arm64 package to a Jetson over ssh: copies it, installs it (dependencies from the Jetson's
# apt), reloads systemd and restarts the node, then shows its status.
#   scripts/deploy-jetson.sh [--dry-run] [--deb FILE] [--user USER] HOST
# --dry-run prints every step and runs none (CI runs this). Without --deb it takes the newest
# build-aarch64/coneslam_*_arm64.deb (scripts/cross-build.sh makes it).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
dry=0; deb=""; user="${CONESLAM_DEPLOY_USER:-}"; host=""
while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) dry=1 ;;
    --deb) deb=$2; shift ;;
    --user) user=$2; shift ;;
    -h|--help) sed -n '2,7p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "deploy-jetson: unknown option $1" >&2; exit 2 ;;
    *) host=$1 ;;
  esac
  shift
done
[ -n "$host" ] || { echo "deploy-jetson: usage: scripts/deploy-jetson.sh [--dry-run] [--deb FILE] HOST" >&2; exit 2; }
if [ -z "$deb" ]; then
  deb=$(ls -1t "$root"/build-aarch64/coneslam_*_arm64.deb 2>/dev/null | head -n 1 || true)
fi
if [ -z "$deb" ] || [ ! -f "$deb" ]; then
  if [ $dry = 1 ]; then
    deb="$root/build-aarch64/coneslam_0.1.0_arm64.deb"
    echo "deploy-jetson: (dry run) no package built yet; assuming $deb (scripts/cross-build.sh makes it)"
  else
    echo "deploy-jetson: no arm64 package: run scripts/cross-build.sh first (or pass --deb FILE)" >&2
    exit 2
  fi
fi
target=${user:+$user@}$host
name=$(basename "$deb")
step() {
  echo "+ $*"
  [ $dry = 1 ] || "$@"
}
step scp -q "$deb" "$target:/tmp/$name"
step ssh "$target" "sudo apt-get install -y /tmp/$name"
step ssh "$target" "sudo systemctl daemon-reload"
step ssh "$target" "sudo systemctl enable coneslam.service"
step ssh "$target" "sudo systemctl restart coneslam.service"
step ssh "$target" "systemctl --no-pager --lines=20 status coneslam.service"
[ $dry = 1 ] && echo "deploy-jetson: dry run, nothing was done" || echo "deploy-jetson: deployed $name to $host"
