#!/usr/bin/env bash
# Runs one command inside a virtme-ng VM that boots this machine's filesystem with vcan0 up, for hosts
# whose kernel has no CAN (docs/platform.md, "CAN"). The guest sees the host's root read-only; it writes
# back only into out/ (and a private scratch folder, exported as CS_VM_SCRATCH). Exit status: the
# command's, or 124 when it timed out, or 125 when the VM itself failed (no status came back).
#
#   scripts/vm-run.sh CMD [ARGS...]        e.g. scripts/vm-run.sh ip -d link show vcan0
#
# Environment:
#   CS_VM_KERNEL=/boot/vmlinuz-...   kernel image (default: the newest /boot/vmlinuz-*-amd64)
#   CS_VM_TIMEOUT=900                seconds for the whole VM (boot + command)
#   CS_VM_CMD_TIMEOUT=600            seconds for the command inside the guest
#   CS_VM_MEMORY=2G  CS_VM_CPUS=1        (one vCPU: under TCG on this 2-core machine, 2 were slower)
#   CS_VM_LOG_DIR=out/vm/<stamp>     where console.log, guest.log and timings.json go
# Every CS_* variable of the caller is exported into the guest as it is.
# Installs what is missing: virtme-ng (pinned in harness/requirements.txt) into the project venv, and
# qemu-system-x86, linux-image-amd64, busybox-static with apt.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
if [ $# -eq 0 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
  sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'
  [ $# -eq 0 ] && exit 2 || exit 0
fi

log() { echo "vm-run: $*" >&2; }
venv="$root/.venv"
t_start=$(date +%s.%N)

# ---- what the VM needs ---------------------------------------------------------------------------
apt_pkgs=(qemu-system-x86 linux-image-amd64 busybox-static kmod iproute2)
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  log "installing Debian packages: ${missing[*]}"
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  timeout 300 $sudo_cmd apt-get update -q >&2
  DEBIAN_FRONTEND=noninteractive timeout 900 $sudo_cmd apt-get install -y -q "${missing[@]}" >&2
fi
if [ ! -x "$venv/bin/python" ]; then
  log "no venv in $venv: run scripts/setup.sh first"
  exit 125
fi
if [ ! -x "$venv/bin/vng" ]; then
  pin=$(grep -E '^virtme-ng==' "$root/harness/requirements.txt" || echo "virtme-ng==1.42")
  log "installing $pin into $venv"
  timeout 300 "$venv/bin/pip" install -q --only-binary :all: "$pin" >&2
fi

kernel=${CS_VM_KERNEL:-}
if [ -z "$kernel" ]; then
  kernel=$(ls -1 /boot/vmlinuz-*-amd64 2>/dev/null | sort -V | tail -n 1 || true)
fi
if [ -z "$kernel" ] || [ ! -r "$kernel" ]; then
  log "no kernel image (looked for /boot/vmlinuz-*-amd64; set CS_VM_KERNEL)"
  exit 125
fi
kver=${kernel##*/vmlinuz-}
if ! find "/lib/modules/$kver" -name 'vcan.ko*' 2>/dev/null | grep -q .; then
  log "kernel $kver has no vcan module under /lib/modules/$kver"
  exit 125
fi

# ---- where things go -----------------------------------------------------------------------------
mkdir -p "$root/out"
log_dir=${CS_VM_LOG_DIR:-$root/out/vm/$(date +%Y%m%d-%H%M%S)-$$}
mkdir -p "$log_dir"
log_dir=$(cd "$log_dir" && pwd)
case "$log_dir/" in
  "$root/out/"*) ;;
  *) log "CS_VM_LOG_DIR must be inside $root/out (the guest writes only there)"; exit 2 ;;
esac
scratch=$(mktemp -d /tmp/cs-vm.XXXXXX)
trap 'rm -rf "$scratch"' EXIT
rm -f "$log_dir/rc" "$log_dir/guest.log" "$log_dir/console.log" "$log_dir/uptime" "$log_dir/t_cmd_start" \
      "$log_dir/t_cmd_end" "$log_dir/timings.json"

# The guest's script: environment, vcan0, the command under a timeout, its status into rc.
inner="$log_dir/inner.sh"
{
  echo '#!/bin/bash'
  echo 'set -u'
  echo "export PATH=$(printf %q "$venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin")"
  echo 'export PYTHONDONTWRITEBYTECODE=1 HOME=/tmp'
  echo "export CS_VM=1 CS_VM_SCRATCH=$(printf %q "$scratch") CS_VM_LOG_DIR=$(printf %q "$log_dir")"
  for v in $(compgen -v CS_ || true); do
    case "$v" in CS_VM|CS_VM_SCRATCH|CS_VM_LOG_DIR) continue ;; esac
    echo "export $v=$(printf %q "${!v}")"
  done
  echo "log=$(printf %q "$log_dir/guest.log")"
  echo 'read -r up _ < /proc/uptime; date +%s.%N > "$CS_VM_LOG_DIR/t_cmd_start"; echo "$up" > "$CS_VM_LOG_DIR/uptime"'
  echo 'echo "vm-run(guest): kernel $(uname -r), up ${up}s" | tee -a "$log"'
  echo 'timeout 30 modprobe vcan || { echo "vm-run(guest): modprobe vcan failed"; echo 125 > "$CS_VM_LOG_DIR/rc"; exit 125; }'
  echo 'if ! ip link show vcan0 >/dev/null 2>&1; then timeout 10 ip link add dev vcan0 type vcan || { echo 125 > "$CS_VM_LOG_DIR/rc"; exit 125; }; fi'
  echo 'timeout 10 ip link set up vcan0 || { echo 125 > "$CS_VM_LOG_DIR/rc"; exit 125; }'
  echo "cd $(printf %q "$PWD")"
  printf 'timeout -k 10 %q' "${CS_VM_CMD_TIMEOUT:-600}"
  printf ' %q' "$@"
  echo ' 2>&1 | tee -a "$log"'
  echo 'rc=${PIPESTATUS[0]}'
  echo 'date +%s.%N > "$CS_VM_LOG_DIR/t_cmd_end"'
  echo 'echo "$rc" > "$CS_VM_LOG_DIR/rc"'
  echo 'sync'
  echo 'exit "$rc"'
} > "$inner"
chmod +x "$inner"

log "kernel $kernel; logs in $log_dir"
t_vng=$(date +%s.%N)
set +e
PATH="$venv/bin:$PATH" timeout -k 20 "${CS_VM_TIMEOUT:-900}" \
  vng --disable-kvm -r "$kernel" --memory "${CS_VM_MEMORY:-2G}" --cpus "${CS_VM_CPUS:-1}" --user root \
      --rwdir "$root/out" --rwdir "$scratch" --cwd "$PWD" --exec "$inner" \
      < /dev/null 2>&1 | tee "$log_dir/console.log"
vng_rc=${PIPESTATUS[0]}
set -e
t_end=$(date +%s.%N)

rc=125
if [ -s "$log_dir/rc" ]; then
  rc=$(cat "$log_dir/rc")
elif [ "$vng_rc" -eq 124 ]; then
  log "the VM did not finish within ${CS_VM_TIMEOUT:-900} s"
  rc=124
fi
# Timings (host clock; the guest's clock starts from the host's RTC, good to a few ms here):
# boot = VM start to the command's start; cmd = the command; shutdown = the command's end to vng's exit.
num() { [ -s "$1" ] && cat "$1" || echo null; }
up_s=$(num "$log_dir/uptime"); c0=$(num "$log_dir/t_cmd_start"); c1=$(num "$log_dir/t_cmd_end")
timings=$(awk -v a="$t_start" -v v="$t_vng" -v b="$t_end" -v c0="$c0" -v c1="$c1" -v up="$up_s" 'BEGIN{
  printf "{\"total_s\": %.1f, \"prep_s\": %.1f, \"guest_uptime_at_cmd_s\": %s", b-a, v-a, up;
  if (c0 != "null") printf ", \"boot_s\": %.1f", c0-v;
  if (c0 != "null" && c1 != "null") printf ", \"cmd_s\": %.1f, \"shutdown_s\": %.1f", c1-c0, b-c1;
  printf "}" }')
echo "$timings" > "$log_dir/timings.json"
if [ "$rc" -eq 125 ]; then
  log "the VM failed (vng exit $vng_rc); the console's last lines:"
  tail -n 30 "$log_dir/console.log" >&2 || true
fi
log "exit $rc; timings $timings; logs: $log_dir"
exit "$rc"
