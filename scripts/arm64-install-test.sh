#!/usr/bin/env bash
# Installs the arm64 .deb into a clean Debian 12 (bookworm) arm64 root and checks that it really works
# there: debootstrap --foreign --variant=minbase, the second stage and everything after it run as aarch64
# binaries under qemu-user-static (binfmt_misc, flag F). In the root (with systemd, as on the car):
#   1. apt-get install ./coneslam_*.deb resolves every dependency from Debian's arm64 packages;
#   2. coneslam-node --help, and replays of the golden run tests/golden/acceleration_s0 (both algorithms)
#      give map.csv and poses.csv byte-identical to the committed expected outputs (= x86's);
#   3. the units pass systemd-analyze verify in the root; the node is enabled at boot (the symlink);
#   4. /etc/coneslam/coneslam.ini is a conffile: a local edit survives a reinstall, an upgrade (a second
#      build with a bumped version), an upgrade whose packaged config changed (--force-confold: kept,
#      the new one beside it as .dpkg-dist), and remove + install;
#   5. remove leaves the package in "config-files" state, and purge after it works and leaves nothing:
#      no file of the package, no /etc/coneslam, no enable symlink, no /var/lib/coneslam.
# Every step is timed. Needs root (chroot, mounts); network only to Debian's package mirror.
#   scripts/arm64-install-test.sh [DEB]    default: the newest build-aarch64/coneslam_*_arm64.deb
#   CS_ARM64_ROOT=DIR (default /tmp/coneslam-arm64-root, wiped first)  CS_KEEP_ROOT=1: leave it
#   CS_DEBIAN_MIRROR=URL (default: the host's own Debian URI, from its apt sources)
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
deb=${1:-$(ls -1t "$repo"/build-aarch64/coneslam_*_arm64.deb 2>/dev/null | head -n 1 || true)}
if [ -z "$deb" ] || [ ! -f "$deb" ]; then
  echo "arm64-install-test: no arm64 .deb (run scripts/cross-build.sh, or pass its path)" >&2
  exit 2
fi
deb=$(readlink -f "$deb")
if [ "$(id -u)" -ne 0 ]; then
  echo "arm64-install-test: needs root (debootstrap, chroot, mounts)" >&2
  exit 2
fi
rootfs=${CS_ARM64_ROOT:-/tmp/coneslam-arm64-root}
golden="$repo/tests/golden/acceleration_s0"
t_start=$SECONDS
step() { echo "== [$((SECONDS - t_start)) s] $*"; }
die() { echo "arm64-install-test: FAILED: $*" >&2; exit 1; }
in_root() { chroot "$rootfs" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin DEBIAN_FRONTEND=noninteractive \
  LANG=C.UTF-8 "$@"; }

# ---- host tools and qemu-aarch64 in binfmt_misc -------------------------------------------------------
need=()
for p in debootstrap qemu-user-static; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  step "installing ${need[*]}"
  apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" >/dev/null
fi
# binfmt_misc is not mounted on this kind of machine, and nothing registers qemu there. Flag F: the
# kernel opens the interpreter now, so it works inside the chroot without a copy of it there.
if [ ! -e /proc/sys/fs/binfmt_misc/register ]; then
  mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
fi
if [ ! -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ]; then
  printf '%s' ':qemu-aarch64:M::\x7fELF\x02\x01\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x02\x00\xb7\x00:\xff\xff\xff\xff\xff\xff\xff\x00\xff\xff\xff\xff\xff\xff\xff\xff\xfe\xff\xff\xff:/usr/bin/qemu-aarch64-static:F' \
    >/proc/sys/fs/binfmt_misc/register
fi
grep -q '^enabled' /proc/sys/fs/binfmt_misc/qemu-aarch64 || die "qemu-aarch64 is registered but not enabled"
grep -q '^flags: .*F' /proc/sys/fs/binfmt_misc/qemu-aarch64 || die "qemu-aarch64 is registered without flag F"

mirror=${CS_DEBIAN_MIRROR:-$(grep -hoE '^URIs: *http[^ ]*/debian$' /etc/apt/sources.list.d/*.sources 2>/dev/null \
  | head -n 1 | sed 's/^URIs: *//' || true)}
if [ -z "$mirror" ]; then
  mirror=$(grep -hoE '^deb +http[^ ]*/debian ' /etc/apt/sources.list 2>/dev/null | head -n 1 | awk '{print $2}' || true)
fi
[ -n "$mirror" ] || die "no Debian mirror in this host's apt sources: set CS_DEBIAN_MIRROR=URL"

# ---- the clean root --------------------------------------------------------------------------------
cleanup() {
  for m in dev/pts dev proc sys; do
    mountpoint -q "$rootfs/$m" 2>/dev/null && umount -l "$rootfs/$m" || true
  done
  if [ "${CS_KEEP_ROOT:-0}" != 1 ]; then rm -rf "$rootfs"; fi
}
trap cleanup EXIT
cleanup
mkdir -p "$rootfs"
step "debootstrap --arch=arm64 --foreign --variant=minbase bookworm ($mirror)"
debootstrap --arch=arm64 --foreign --variant=minbase bookworm "$rootfs" "$mirror" >"$rootfs.debootstrap.log" 2>&1 \
  || { tail -n 20 "$rootfs.debootstrap.log" >&2; die "debootstrap (first stage)"; }
step "second stage under qemu-aarch64"
chroot "$rootfs" /debootstrap/debootstrap --second-stage >"$rootfs.debootstrap2.log" 2>&1 \
  || { tail -n 20 "$rootfs.debootstrap2.log" >&2; die "debootstrap --second-stage"; }
[ "$(in_root uname -m)" = aarch64 ] || die "the root does not run aarch64 binaries"
mount -t proc proc "$rootfs/proc"
mount -t sysfs sysfs "$rootfs/sys"
mount --bind /dev "$rootfs/dev"
mount --bind /dev/pts "$rootfs/dev/pts"
printf 'deb %s bookworm main\n' "$mirror" >"$rootfs/etc/apt/sources.list"
step "apt-get update; systemd (JetPack boots systemd; the package's scripts use systemctl)"
in_root apt-get update -q >/dev/null
in_root apt-get install -y -q --no-install-recommends systemd >/dev/null

# ---- the packages: the build, a version bump, a bump whose packaged config differs ------------------
# repack SRC DST VERSION [CONFIG_LINE]: the same payload under another version (and, with CONFIG_LINE,
# that line added to the packaged coneslam.ini), the way a next release reaches the car.
repack() {
  local src=$1 dst=$2 version=$3 line=${4:-} tmp
  tmp=$(mktemp -d)
  dpkg-deb -R "$src" "$tmp/pkg"
  sed -i "s/^Version: .*/Version: $version/" "$tmp/pkg/DEBIAN/control"
  if [ -n "$line" ]; then
    printf '%s\n' "$line" >>"$tmp/pkg/etc/coneslam/coneslam.ini"
    (cd "$tmp/pkg" && find . -type f ! -path './DEBIAN/*' -printf '%P\0' | sort -z | xargs -0 md5sum >DEBIAN/md5sums)
  fi
  dpkg-deb --root-owner-group -b "$tmp/pkg" "$dst" >/dev/null
  rm -rf "$tmp"
}
version=$(dpkg-deb -f "$deb" Version)
mkdir -p "$rootfs/tmp/debs"
cp "$deb" "$rootfs/tmp/debs/v1.deb"
repack "$deb" "$rootfs/tmp/debs/v2.deb" "$version+ci2"
repack "$deb" "$rootfs/tmp/debs/v3.deb" "$version+ci3" "# a setting the next release added"
ini="$rootfs/etc/coneslam/coneslam.ini"
wants="$rootfs/etc/systemd/system/multi-user.target.wants/coneslam.service"
state() { in_root dpkg-query -W -f='${db:Status-Abbrev}${Version}' coneslam 2>/dev/null || true; }

step "apt-get install ./$(basename "$deb")"
in_root apt-get install -y -q /tmp/debs/v1.deb >"$rootfs.apt.log" 2>&1 || { tail -n 30 "$rootfs.apt.log" >&2; die "install"; }
[ "$(state)" = "ii $version" ] || die "state after install: $(state)"
[ "$(in_root dpkg-query -W -f='${Conffiles}' coneslam | awk 'NF {print $1}')" = /etc/coneslam/coneslam.ini ] \
  || die "coneslam.ini is not a conffile"
[ -L "$wants" ] || die "postinst did not enable coneslam.service ($wants)"
in_root ldd /usr/bin/coneslam-node | grep -q "not found" && die "unresolved libraries: $(in_root ldd /usr/bin/coneslam-node)"

step "coneslam-node --help"
in_root /usr/bin/coneslam-node --help >"$rootfs.help" 2>&1 || die "--help exited $?"
grep -q "usage: coneslam-node" "$rootfs.help" || die "--help printed no usage"

step "golden replays in the root (both algorithms) against the committed expected outputs"
cp -r "$golden" "$rootfs/tmp/golden"
for algo in fastslam2 ekf; do
  in_root /usr/bin/coneslam-node --replay /tmp/golden --out "/tmp/out-$algo" --algorithm "$algo" >/dev/null 2>&1 \
    || die "replay $algo exited $?"
  for f in map.csv poses.csv; do
    cmp -s "$rootfs/tmp/out-$algo/$f" "$golden/expected_$algo/$f" || die "$algo $f differs from tests/golden"
    echo "   $algo $f: identical to tests/golden/acceleration_s0/expected_$algo ($(wc -c <"$golden/expected_$algo/$f") bytes)"
  done
done

step "systemd-analyze verify in the root"
out=$(in_root systemd-analyze verify coneslam.service coneslam-can.service 2>&1) || die "verify: $out"
[ -z "$out" ] || die "systemd-analyze verify: $out"

step "conffile: a local edit survives reinstall and upgrade"
echo "# local edit $$" >>"$ini"
in_root apt-get install -y -q --reinstall /tmp/debs/v1.deb >/dev/null 2>&1 || die "reinstall"
grep -q "# local edit $$" "$ini" || die "reinstall overwrote the edited coneslam.ini"
in_root apt-get install -y -q /tmp/debs/v2.deb >/dev/null 2>&1 || die "upgrade to $version+ci2"
[ "$(state)" = "ii $version+ci2" ] || die "state after upgrade: $(state)"
grep -q "# local edit $$" "$ini" || die "the upgrade overwrote the edited coneslam.ini"
[ -L "$wants" ] || die "the upgrade lost the enable symlink"
in_root /usr/bin/coneslam-node --help >/dev/null 2>&1 || die "--help after the upgrade"
in_root apt-get install -y -q -o Dpkg::Options::=--force-confold /tmp/debs/v3.deb >/dev/null 2>&1 \
  || die "upgrade to $version+ci3 (changed config)"
grep -q "# local edit $$" "$ini" || die "--force-confold did not keep the edited coneslam.ini"
grep -q "a setting the next release added" "$ini.dpkg-dist" 2>/dev/null || die "no coneslam.ini.dpkg-dist with the new config"
rm -f "$ini.dpkg-dist"

step "remove: the config stays (config-files state), a reinstall keeps it"
in_root apt-get remove -y -q coneslam >/dev/null 2>&1 || die "remove"
[ "$(state)" = "rc $version+ci3" ] || die "state after remove: '$(state)' (wanted rc: config-files)"
[ ! -e "$rootfs/usr/bin/coneslam-node" ] || die "remove left /usr/bin/coneslam-node"
grep -q "# local edit $$" "$ini" || die "remove deleted the edited coneslam.ini"
in_root apt-get install -y -q -o Dpkg::Options::=--force-confold /tmp/debs/v3.deb >/dev/null 2>&1 || die "install after remove"
grep -q "# local edit $$" "$ini" || die "install after remove overwrote coneslam.ini"
in_root apt-get remove -y -q coneslam >/dev/null 2>&1 || die "second remove"

step "purge after remove leaves nothing"
# What the running service would have left: its state directory (DynamicUser: under /var/lib/private).
mkdir -p "$rootfs/var/lib/private/coneslam/last"
echo "id,tag,x,y" >"$rootfs/var/lib/private/coneslam/last/map.csv"
ln -sfn private/coneslam "$rootfs/var/lib/coneslam"
in_root apt-get purge -y -q coneslam >"$rootfs.purge.log" 2>&1 || { cat "$rootfs.purge.log" >&2; die "purge after remove"; }
[ -z "$(state)" ] || [ "$(state)" = "un " ] || die "state after purge: $(state)"
left=()
while read -r path; do
  p="$rootfs/${path#./}"
  if [ -e "$p" ] && [ ! -d "$p" ]; then left+=("${path#.}"); fi
done < <(dpkg-deb --fsys-tarfile "$deb" | tar -t)
for p in /etc/coneslam /var/lib/coneslam /var/lib/private/coneslam /usr/lib/coneslam /usr/share/coneslam; do
  if [ -e "$rootfs$p" ] || [ -L "$rootfs$p" ]; then left+=("$p"); fi
done
if [ -e "$wants" ] || [ -L "$wants" ]; then left+=("${wants#$rootfs}"); fi
[ ${#left[@]} -eq 0 ] || die "purge left: ${left[*]}"

step "arm64 install test passed: $(basename "$deb") installs, runs, upgrades, keeps its config, purges clean"
echo "arm64-install-test: total $((SECONDS - t_start)) s"
