#!/usr/bin/env bash
# it_v4l2_vivid.sh BUILD — our V4L2 source against a real V4L2 driver: boots Debian's own
# kernel under qemu in software emulation (no KVM needed) with a busybox initramfs, loads
# the vivid test driver and runs tests/vivid_capture.c (statically linked with
# src/io/v4l2_source.c and the image-source interface) inside the VM: YUYV, GREY and
# automatic format negotiation, mmap streaming through poll, monotonic time stamps,
# sequence numbers, pixels, a missing device. Then vivid's HDMI video loop: a chessboard
# rendered by `endocal render` is streamed into the output node, captured back by our
# source, compared with the original in the VM, dumped, and `endocal pose` on the host must
# recover the rendered pose from the frame that went through V4L2.
#
# Needs qemu-system-x86_64, busybox (static), cpio, depmod (kmod), zstd or xz — all in the
# Makefile's DEB_PKGS — and the kernel package from Debian's archive, fetched once with
# `apt-get download` into ${ENDOCAL_CACHE:-~/.cache/endocal}/vivid (only the kernel image
# and drivers/media are kept, ~43 MB). Skips (exit 0, "skipped: REASON") only when such a
# VM cannot be booted here: a tool missing, or the kernel package not obtainable.
# BUILD gives endocal (render, pose); the VM's test program is built here from the sources.
set -euo pipefail
build=${1:?usage: it_v4l2_vivid.sh BUILD}
top=$(cd "$(dirname "$0")/.." && pwd)
E=$build/bin/endocal
[ -x "$E" ] || { echo "it_v4l2_vivid: FAILED: no $E" >&2; exit 1; }
skip() { echo "it_v4l2_vivid: skipped: $*"; exit 0; }
fail() { echo "it_v4l2_vivid: FAILED: $*" >&2; exit 1; }

command -v qemu-system-x86_64 >/dev/null || skip "qemu-system-x86_64 not installed (make deps installs qemu-system-x86)"
bb=$(command -v busybox || true)
[ -n "$bb" ] || skip "busybox not installed (busybox-static)"
file -L "$bb" 2>/dev/null | grep -q 'dynamically linked' && skip "busybox is not statically linked (install busybox-static)"
command -v cpio >/dev/null || skip "cpio not installed"
depmod=$(command -v depmod || echo /sbin/depmod)
[ -x "$depmod" ] || skip "depmod not installed (kmod)"
[ -f /usr/lib/x86_64-linux-gnu/libc.a ] || skip "no static C library (libc6-dev) to link the test program"

cache=${ENDOCAL_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/endocal}/vivid
mkdir -p "$cache"
if [ ! -f "$cache/ready" ]; then
	pkg=$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/.*Depends: \(linux-image-[0-9].*-amd64\)$/\1/p' | head -n1)
	[ -n "$pkg" ] || skip "Debian's kernel package name is unknown to apt-cache (no package lists: apt-get update)"
	dl=$(mktemp -d)
	(cd "$dl" && apt-get download "$pkg" >/dev/null 2>&1) || { rm -rf "$dl"; skip "cannot download $pkg from the Debian archive"; }
	rm -rf "$cache/root"
	mkdir -p "$cache/root"
	# only the kernel and the media drivers (vivid and all it depends on live there)
	dpkg-deb --fsys-tarfile "$dl"/*.deb | tar -x -C "$cache/root" --wildcards \
		'./boot/vmlinuz-*' './lib/modules/*/kernel/drivers/media/*' './lib/modules/*/modules.order' \
		'./lib/modules/*/modules.builtin*' 2>/dev/null || true
	rm -rf "$dl"
	kver=$(ls "$cache/root/lib/modules" 2>/dev/null | head -n1)
	[ -n "$kver" ] && [ -f "$cache/root/boot/vmlinuz-$kver" ] || fail "the kernel package $pkg did not contain what was expected"
	"$depmod" -b "$cache/root" "$kver"
	echo "$kver" >"$cache/ready"
fi
kver=$(cat "$cache/ready")
mods=$cache/root/lib/modules/$kver
grep -q 'vivid.ko' "$mods/modules.dep" || fail "no vivid module in $kver"

work=$(mktemp -d)
qpid=""
cleanup() {
	[ -n "$qpid" ] && kill "$qpid" 2>/dev/null || true
	rm -rf "$work"
}
trap cleanup EXIT

# the test program: static, so the initramfs needs no shared libraries
gcc -std=c11 -O2 -D_GNU_SOURCE -Wall -Wextra -Werror -I"$top/include" -static \
	"$top/tests/vivid_capture.c" "$top/src/io/image_source.c" "$top/src/io/jpeg.c" \
	"$top/src/core/ec.c" "$top/src/core/rigid.c" -lturbojpeg -lpthread -lm -o "$work/vivid_capture"

# the board to loop through the driver, and its truth
cp "$top/tests/vision_k640.yml" "$work/k.yml"
"$E" render --board 9x6 --square 5 --intrinsics "$work/k.yml" --view 150,25,30,40 --noise 1 --blur 1 \
	--out "$work/board.pgm" >"$work/truth.json"

ird=$work/initrd
mkdir -p "$ird"/{bin,dev,proc,sys,tmp,mods}
cp "$work/board.pgm" "$ird/board.pgm"
cp "$bb" "$ird/bin/busybox"
cp "$work/vivid_capture" "$ird/bin/vivid_capture"
order=""
deps=$(grep '^kernel/drivers/media/test-drivers/vivid/vivid.ko' "$mods/modules.dep" | cut -d: -f2)
for m in $(echo "$deps" | tr ' ' '\n' | tac) $(grep -o '^kernel/drivers/media/test-drivers/vivid/vivid.ko[^:]*' "$mods/modules.dep"); do
	[ -n "$m" ] || continue
	base=$(basename "$m")
	case $m in
	*.xz) xz -dc "$mods/$m" >"$ird/mods/${base%.xz}"; base=${base%.xz} ;;
	*.zst) zstd -qdc "$mods/$m" >"$ird/mods/${base%.zst}"; base=${base%.zst} ;;
	*) cp "$mods/$m" "$ird/mods/$base" ;;
	esac
	order="$order $base"
done
{
	echo '#!/bin/busybox sh'
	echo '/bin/busybox --install -s /bin'
	echo 'echo "it-vm: init"'
	echo 'mount -t proc proc /proc; mount -t sysfs sys /sys; mount -t devtmpfs dev /dev'
	for m in $order; do
		if [ "$m" = vivid.ko ]; then echo "insmod /mods/$m n_devs=1 node_types=0x101 || echo 'it-vm: insmod $m failed'"
		else echo "insmod /mods/$m || echo 'it-vm: insmod $m failed'"; fi
	done
	echo 'for i in 1 2 3 4 5 6 7 8 9 10; do [ -e /dev/video0 ] && break; sleep 0.2; done'
	echo 'for i in 1 2 3 4 5 6 7 8 9 10; do [ -e /dev/video1 ] && break; sleep 0.2; done'
	echo 'echo "it-vm: vivid loaded"'
	echo '/bin/vivid_capture /dev/video0 20; r1=$?'
	echo '/bin/vivid_capture --loop /dev/video0 /dev/video1 /board.pgm; r2=$?'
	echo 'echo "it-vm: exit $((r1 | r2))"'
	echo 'poweroff -f'
} >"$ird/init"
chmod +x "$ird/init"
(cd "$ird" && find . | cpio -o -H newc 2>/dev/null | gzip -1 >"$work/initrd.gz")

# The VM runs as long as it makes progress: it is stopped when its console has printed
# nothing for IDLE_S (the quiet boot up to the init's first line included), or after
# MAX_S in all. Software emulation is slow under load: 16 s in the VM on a quiet
# machine, 54-55 s at load 7 (nice 10, one busy loop beside it), 85 s was the limit.
# loglevel=3 (as the cart VM): the kernel's error messages of a lagging guest stay off
# the console that carries the frame's hex dump.
IDLE_S=${ENDOCAL_VIVID_IDLE_S:-120}
MAX_S=${ENDOCAL_VIVID_MAX_S:-900}
t0=$SECONDS
qemu-system-x86_64 -accel tcg -cpu max -m 512 -smp 1 -display none -no-reboot -nodefaults \
	-kernel "$cache/root/boot/vmlinuz-$kver" -initrd "$work/initrd.gz" \
	-append "console=ttyS0 quiet loglevel=3 panic=-1" -serial stdio </dev/null >"$work/out" 2>"$work/qemu.err" &
qpid=$!
stopped=""
last_size=-1 last_t=$SECONDS
while kill -0 "$qpid" 2>/dev/null; do
	size=$(stat -c %s "$work/out" 2>/dev/null || echo 0)
	[ "$size" != "$last_size" ] && { last_size=$size; last_t=$SECONDS; }
	if [ $((SECONDS - last_t)) -ge "$IDLE_S" ]; then stopped="nothing printed for $IDLE_S s"; break; fi
	if [ $((SECONDS - t0)) -ge "$MAX_S" ]; then stopped="still running after $MAX_S s"; break; fi
	sleep 1
done
[ -n "$stopped" ] && kill "$qpid" 2>/dev/null
wait "$qpid" || true
qpid=""
sed -e 's/\r$//' "$work/out" | grep -e 'vivid_capture:' -e 'vivid_loop:' -e 'it-vm:' || true
rc=$(sed -n 's/.*it-vm: exit \([0-9]*\).*/\1/p' "$work/out" | tail -n1)
if [ -z "$rc" ]; then
	# the VM did not get to run the program: say why, then decide
	if grep -qi -e 'could not' -e 'error' "$work/qemu.err"; then
		skip "qemu could not boot a VM here: $(head -n1 "$work/qemu.err")"
	fi
	tail -n 20 "$work/out" >&2
	fail "the VM did not finish: ${stopped:-qemu exited before the exit line} ($((SECONDS - t0)) s)"
fi
# the frame that went through the driver: back to an image (kept with ENDOCAL_KEEP=DIR)
sed -e 's/\r$//' "$work/out" | awk '/^FRAME /{on=1; next} /^END$/{on=0} on' | tr -d '\n' | xxd -r -p >"$work/raw"
{ printf 'P5\n640 480\n255\n'; cat "$work/raw"; } >"$work/looped.pgm"
[ -n "${ENDOCAL_KEEP:-}" ] && cp "$work/looped.pgm" "$work/board.pgm" "$ENDOCAL_KEEP/"
[ "$rc" = 0 ] && grep -q 'vivid_capture: ok' "$work/out" && grep -q 'vivid_loop: ok' "$work/out" ||
	fail "the VM's test program exited $rc"
if [ "$(stat -c %s "$work/raw")" != $((640 * 480)) ]; then
	[ -n "${ENDOCAL_KEEP:-}" ] && cp "$work/out" "$ENDOCAL_KEEP/vm-console.txt"
	fail "the dumped frame is $(stat -c %s "$work/raw") bytes: $(sed -e 's/\r$//' "$work/out" |
		awk '/^FRAME /{on=1; next} /^END$/{on=0} on { n++; if (length($0) != 128 || /[^0-9a-f]/) bad++ }
		END { printf "%d lines of 4800, %d not of 128 hex digits", n, bad }')"
fi
"$E" pose "$work/looped.pgm" --intrinsics "$work/k.yml" --board 9x6 --square 5 --json >"$work/pose.json"
jq -e '.found' "$work/pose.json" >/dev/null || fail "no pose in the looped frame: $(cat "$work/pose.json")"
d=$(jq -n --slurpfile t "$work/truth.json" --slurpfile p "$work/pose.json" \
	'[range(3) as $i | ($t[0].T_camera_from_grid[$i][3] - $p[0].T[$i][3])] | map(. * .) | add | sqrt')
awk -v d="$d" 'BEGIN { exit !(d < 0.3) }' || fail "pose through V4L2 off by $d mm"
echo "it_v4l2_vivid: ok ($((SECONDS - t0)) s in the VM, kernel $kver; pose through the vivid loop within $d mm)"
