#!/usr/bin/env bash
# it_systemd_unit.sh BUILD — `make install` into a scratch prefix, then the installed
# unit must pass `systemd-analyze verify` with no diagnostic at all (verify exits 0 on
# unknown keys and bad values and only prints them, so any output is a failure), and
# the sysusers file must be accepted by systemd-sysusers (dry run in a scratch root).
set -eu
build=${1:?usage: it_systemd_unit.sh BUILD}
top=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d /tmp/it_systemd_unit.XXXXXX)
trap 'rm -rf "$tmp"' EXIT

command -v systemd-analyze >/dev/null || { echo "systemd-analyze missing (package systemd)" >&2; exit 1; }
make -s -C "$top" install BUILD="$build" PREFIX="$tmp/usr" SYSCONFDIR="$tmp/etc" >"$tmp/install.log" 2>&1 ||
	{ cat "$tmp/install.log" >&2; echo "make install failed" >&2; exit 1; }
unit=$tmp/usr/lib/systemd/system/endocald.service
route_unit=$tmp/usr/lib/systemd/system/endocal-lcm-route.service
for f in "$unit" "$route_unit" "$tmp/usr/lib/endocal/endocal-lcm-route" "$tmp/usr/sbin/endocald" "$tmp/usr/lib/sysusers.d/endocal.conf" "$tmp/etc/endocal/endocald.conf" \
	"$tmp/usr/share/doc/endocal/operations.md"; do
	[ -e "$f" ] || { echo "not installed: $f" >&2; exit 1; }
done
grep -q "^ExecStart=$tmp/usr/sbin/endocald --config $tmp/etc/endocal/endocald.conf\$" "$unit" ||
	{ echo "ExecStart not rewritten to the prefix:" >&2; grep ExecStart "$unit" >&2; exit 1; }

# the keys the issue asks for are there
for k in Type=notify WatchdogSec= Restart=on-failure StateDirectory=endocal StateDirectoryMode=0755 \
	ConfigurationDirectory=endocal DevicePolicy=closed 'DeviceAllow=char-ttyS rw' 'DeviceAllow=char-ttyUSB rw' \
	'DeviceAllow=char-video4linux rw' 'SupplementaryGroups=dialout video' User=endocal; do
	grep -q "^$k" "$unit" || { echo "unit lacks $k" >&2; exit 1; }
done

grep -q "^ExecStart=$tmp/usr/lib/endocal/endocal-lcm-route $tmp/etc/endocal/endocald.conf\$" "$route_unit" ||
	{ echo "route unit's ExecStart not rewritten:" >&2; grep ExecStart "$route_unit" >&2; exit 1; }
grep -q "^endocald=$tmp/usr/sbin/endocald\$" "$tmp/usr/lib/endocal/endocal-lcm-route" ||
	{ echo "route script's endocald path not rewritten" >&2; exit 1; }
for k in Wants= After=; do
	grep "^$k" "$unit" | grep -q endocal-lcm-route.service || { echo "unit's $k lacks endocal-lcm-route.service" >&2; exit 1; }
done
# LCM udpm reads /proc/net/route: ProcSubset=pid would hide it
! grep -q '^ProcSubset=pid' "$unit" || { echo "ProcSubset=pid hides /proc/net/route from LCM" >&2; exit 1; }

out=$(systemd-analyze verify "$unit" "$route_unit" 2>&1) || { echo "$out" >&2; echo "verify failed" >&2; exit 1; }
if [ -n "$out" ]; then
	echo "systemd-analyze verify complained:" >&2
	echo "$out" >&2
	exit 1
fi

# a broken copy must be caught by the same check (the check can fail)
sed 's/^DevicePolicy=closed/DevicePolicy=closd/' "$unit" >"$tmp/broken.service"
[ -n "$(systemd-analyze verify "$tmp/broken.service" 2>&1)" ] || { echo "verify did not catch a bad value" >&2; exit 1; }

mkdir -p "$tmp/root/etc"
systemd-sysusers --root="$tmp/root" --dry-run "$tmp/usr/lib/sysusers.d/endocal.conf" >"$tmp/sysusers.log" 2>&1 ||
	{ cat "$tmp/sysusers.log" >&2; exit 1; }
grep -q "Creating user 'endocal'" "$tmp/sysusers.log" || { cat "$tmp/sysusers.log" >&2; exit 1; }

# an existing configuration is not overwritten by a second install
echo "# operator's" >>"$tmp/etc/endocal/endocald.conf"
make -s -C "$top" install BUILD="$build" PREFIX="$tmp/usr" SYSCONFDIR="$tmp/etc" >"$tmp/install2.log" 2>&1
tail -n 1 "$tmp/etc/endocal/endocald.conf" | grep -q "operator's" || { echo "install overwrote the config" >&2; exit 1; }
echo "unit verified, sysusers accepted, config preserved"
