#!/usr/bin/env bash
# it_cart_vm.sh BUILD — the cart, booted: a Debian 12 VM (qemu, software emulation) with
# systemd as PID 1, the project's .deb installed in it with dpkg, the tracker on the VM's
# 16550 UART /dev/ttyS1 (the host end served by polaris-sim playing an `endocal synth`
# session), LCM on loopback only (no network in the VM: the package's own route). Boots,
# each with several checks (tests/cart_vm/guest.sh runs them in the VM, this script judges
# what it prints on the console):
#   1 install  dpkg -i: user created, unit enabled and started by the maintainer scripts,
#              config kept as the operator's conffile; READY with tracker and camera up; the
#              camera is the daemon's own V4L2 source on vivid (loaded at boot, its HDMI
#              output looped to its capture input), fed by tests/cart_vm/vivid_feed.c with
#              the session's rendered chessboard frames in step with the tracker session;
#              a calibration through the CLI run as another user (cartui; latency measured
#              and applied first) within 0.5 deg and 1.5 mm of the session's truth;
#              watchdog: SIGSTOP of the daemon, restarted by systemd within WatchdogSec +
#              RestartSec, the journal says why
#   2 reboot   (same disk) endocald active and READY at boot, never restarted, as user
#              endocal under its unit's hardening (NoNewPrivs, seccomp, no capabilities), its
#              loop thread at SCHED_FIFO tracker.rt_priority, the others not; the saved
#              calibration loaded and announced; then a loop of saves, and the power cut:
#   3-7 cut    qemu SIGKILLed at a random moment of that loop (disk cache=none), 5 times;
#              after each boot handeye.json is the old or the new file, valid, and the
#              daemon started with it
# Figures (boot to READY, calibration error, each power-cut round and what the file held)
# are printed and kept in $ENDOCAL_CART_VM_LOG (default BUILD/cart-vm.log).
#
# Needs root (debootstrap and chroot for the base image), qemu-system-x86_64, debootstrap,
# mkfs.ext4, the packaging tools of `make deb` (make deps-hil installs them all). The base
# image (~1.2 GB, ~3 min to build) is cached in ${ENDOCAL_CART_VM_CACHE:-/var/cache/endocal/cart-vm}
# and rebuilt only when its package list or recipe changes. Skips (exit 0, "skipped:")
# only when a VM cannot be had here (not root, a tool or the Debian mirror missing).
# ENDOCAL_CART_VM_KEEP=1 keeps the work folder (disk, console logs); ENDOCAL_CART_VM_TOP=1 prints
# the guest's busiest threads every 30 s;
# ENDOCAL_CART_VM_BOOT_TIMEOUT=S the limit for one boot (default 2400 s).
set -euo pipefail
build=$(cd "${1:?usage: it_cart_vm.sh BUILD}" && pwd)
top=$(cd "$(dirname "$0")/.." && pwd)
export PATH=$PATH:/usr/sbin:/sbin LC_ALL=C
t_all=$SECONDS
cv_log() { echo "it_cart_vm: $*" | tee -a "${LOG:-/dev/null}" >&2; }
cv_fail() { echo "it_cart_vm: FAILED: $*" | tee -a "${LOG:-/dev/null}" >&2; exit 1; }
cv_skip() { echo "it_cart_vm: skipped: $*"; exit 0; }
fig() { echo "it_cart_vm: $*" | tee -a "$LOG"; }

[ "$(id -u)" = 0 ] || cv_skip "needs root (debootstrap, chroot)"
for c in qemu-system-x86_64 debootstrap mkfs.ext4 dpkg-buildpackage lintian jq; do
	command -v $c >/dev/null || cv_skip "$c missing (make deps-hil installs it)"
done
LOG=${ENDOCAL_CART_VM_LOG:-$build/cart-vm.log}
: >"$LOG"
CV_CACHE=${ENDOCAL_CART_VM_CACHE:-/var/cache/endocal/cart-vm}
. "$top/tests/cart_vm/base.sh"

work=$(mktemp -d "${TMPDIR:-/tmp}/it_cart_vm.XXXXXX")
qpid= spid=
cleanup() {
	[ -n "$qpid" ] && kill -9 "$qpid" 2>/dev/null
	[ -n "$spid" ] && kill "$spid" 2>/dev/null
	wait 2>/dev/null
	if [ -n "${ENDOCAL_CART_VM_KEEP:-}" ]; then echo "it_cart_vm: work folder kept: $work" >&2; else rm -rf "$work"; fi
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# ---- the package, the base image, this run's disks ----
make -s -C "$top" deb BUILD="$build" >"$work/deb.log" 2>&1 || { cat "$work/deb.log" >&2; cv_fail "make deb failed"; }
deb=$(ls "$build"/deb/endocal_*_amd64.deb | head -n1)
cv_log "package: $(basename "$deb"), $(grep '^deb: lintian' "$work/deb.log" | sed 's/^deb: //')"
cv_base "$deb"
cp --sparse=always "$BASE_IMG" "$work/disk.img"

seed=7
"$build/bin/endocal" synth --frames 1024 --seed $seed --rate 30 --out "$work/session.csv" --truth "$work/truth.json" >/dev/null
rt_prio=10
t=$work/t
mkdir -p "$t"
cp "$deb" "$t/endocal.deb"
cp "$top/tests/cart_vm/guest.sh" "$t/guest.sh"
cp "$top/tests/vision_k640.yml" "$t/camera.yaml"
printf 'endocal test tool definition (polaris-sim accepts any ROM)\n' >"$t/scope.rom"
# the endoscope: the session's chessboard views, rendered once (cached: minutes on a busy
# machine) and packed as raw grey for the VM's feeder, which streams them into vivid
fkey=$( (echo "frames 1 $seed"; cat "$top/tests/vision_k640.yml") | sha256sum | cut -c1-12)
frames=$CV_CACHE/frames-$fkey.raw
if [ ! -f "$frames" ]; then
	cv_log "rendering the session's 1024 camera frames (once)"
	"$build/bin/endocal" render --session $seed --frames 1024 --rate 30 --intrinsics "$top/tests/vision_k640.yml" \
		--board 9x6 --square 5 --noise 1 --out-dir "$work/render" >/dev/null || cv_fail "endocal render failed"
	gcc -std=c11 -O2 -D_GNU_SOURCE -Wall -Wextra -Werror -I"$top/include" -c "$top/tests/cart_vm/frames_pack.c" -o "$work/fp.o"
	g++ "$work/fp.o" "$build/libendocal.a" $(pkg-config --libs opencv4 libserialport lcm libsystemd) -lpthread -lm -o "$work/frames_pack"
	mkdir -p "$CV_CACHE"
	"$work/frames_pack" "$work/render" "$frames.tmp" >/dev/null && mv "$frames.tmp" "$frames" || cv_fail "frames_pack failed"
	rm -rf "$work/render"
fi
cp "$frames" "$t/frames.raw"
gcc -std=c11 -O2 -D_GNU_SOURCE -Wall -Wextra -Werror -I"$top/include" -static "$top/tests/cart_vm/vivid_feed.c" \
	"$top/src/io/image_source.c" "$top/src/io/jpeg.c" "$top/src/core/ec.c" "$top/src/core/rigid.c" \
	-lturbojpeg -lpthread -lm -o "$t/vivid_feed" ||
	cv_fail "cannot build the feeder"
# the cart's configuration: the packaged example with the VM's devices (vivid's capture node
# is /dev/video0 with node_types=0x101; its output node /dev/video1 is the feeder's; GREY on both
# sides: vivid loops HDMI at 60 Hz, and under software emulation the YUYV copies and conversion
# at that rate starved the guest: endocald's loop thread took 52-67% of a vCPU, commands took minutes)
sed -e 's|^serial\.port *=.*|serial.port = "/dev/ttyS1"|' \
    -e 's|^camera\.source *=.*|camera.source = v4l2|' \
    -e 's|^camera\.device *=.*|camera.device = "/dev/video0"|' \
    -e 's|^camera\.width *=.*|camera.width = 640|' \
    -e 's|^camera\.height *=.*|camera.height = 480|' \
    -e 's|^camera\.format *=.*|camera.format = GREY|' \
    -e "s|^tracker\\.rt_priority *=.*|tracker.rt_priority = $rt_prio|" \
    -e 's|^calib\.n_motions *=.*|calib.n_motions = 300|' "$top/systemd/endocald.conf" >"$t/endocald.conf"
"$build/bin/endocald" --config "$t/endocald.conf" --set tool="$t/scope.rom" --set camera.intrinsics="$t/camera.yaml" \
	--check >"$work/check.log" 2>&1 || { cat "$work/check.log" >&2; cv_fail "the VM's configuration is not valid"; }
mkfs.ext4 -q -F -L it -d "$t" "$work/test.img" 400M >/dev/null 2>&1 || cv_fail "mkfs.ext4 of the test disk failed"

# ---- one boot ----
# software emulation on a loaded machine is slow (a boot takes ~40 s idle, ~6 min at load
# 18 on 2 cores): the limit per boot is generous, and the guest's waits are on pairs, not time
boot_timeout=${ENDOCAL_CART_VM_BOOT_TIMEOUT:-2400}
# boot PHASE [CUT]: boots the VM with endocal_it=PHASE, polaris-sim on ttyS1; with CUT=1,
# SIGKILLs qemu at a random moment of the guest's loop of saves. Sets CON (console, plain).
boot_n=0
boot() {
	local phase=$1 cut=${2:-0} extra=${3:-} con raw t0 deadline killed=0 delay=
	boot_n=$((boot_n + 1))
	raw=$work/console-$boot_n.raw
	CON=$work/console-$boot_n.log
	: >"$raw"
	t0=$(date +%s.%N)
	# mitigations=off: no page-table isolation, whose address-space switch at every system call
	# costs software emulation a flush of its translation cache (a test VM: nothing to protect)
	# qemu itself is $qpid (no wrapper such as timeout(1) in between): SIGKILL to it is the
	# power cut, and a wrapper killed instead left qemu running, holding the disk's lock
	qemu-system-x86_64 -accel tcg -cpu max -m 1024 -smp 2 -display none -nodefaults -no-reboot \
		-kernel "$BASE_KERNEL" -initrd "$BASE_INITRD" \
		-append "root=/dev/vda rw console=ttyS0 quiet loglevel=3 mitigations=off systemd.show_status=0 panic=-1 endocal_it=$phase $extra${ENDOCAL_CART_VM_TOP:+ endocal_it_top=1}" \
		-drive "file=$work/disk.img,format=raw,if=virtio,cache=none" \
		-drive "file=$work/test.img,format=raw,if=virtio,readonly=on" \
		-serial "file:$raw" -serial pty </dev/null >"$work/qemu-$boot_n.out" 2>&1 &
	qpid=$!
	local pts= i
	for i in $(seq 100); do pts=$(grep -o '/dev/pts/[0-9]*' "$work/qemu-$boot_n.out" | head -n1) && [ -n "$pts" ] && break; sleep 0.1; done
	[ -n "$pts" ] || { cat "$work/qemu-$boot_n.out" >&2; cv_fail "qemu did not name the pty of ttyS1"; }
	"$build/bin/polaris-sim" --tty "$pts" --session "$work/session.csv" --quiet >"$work/sim-$boot_n.log" 2>&1 &
	spid=$!
	deadline=$((SECONDS + boot_timeout))
	while kill -0 "$qpid" 2>/dev/null; do
		if [ "$cut" = 1 ] && [ -z "$delay" ] && grep -q 'IT: SAVELOOP start' "$raw"; then
			# a random moment within the first ~2 saves
			delay=$(awk -v s="$RANDOM" 'BEGIN { srand(s); printf "%.2f", 0.3 + rand() * 6 }')
			sleep "$delay"
			kill -9 "$qpid" 2>/dev/null && killed=1
			break
		fi
		if [ $SECONDS -ge $deadline ]; then
			kill -9 "$qpid" 2>/dev/null
			break
		fi
		sleep 0.2
	done
	wait "$qpid" 2>/dev/null || true
	qpid=
	kill "$spid" 2>/dev/null; wait "$spid" 2>/dev/null || true
	spid=
	# journald forwards the guest script's lines to the console as "[  179.38] sh[267]: IT: ..."
	sed -e 's/\x1b\[[0-9;?]*[a-zA-Z]//g' -e 's/\r$//' -e 's/^\[ *[0-9.]*\] [^ :]*: //' "$raw" >"$CON"
	BOOT_S=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.0f", b - a }')
	CUT_DELAY=$delay
	if [ "$cut" = 1 ]; then
		[ $killed = 1 ] || { tail -n 30 "$CON" >&2; cv_fail "boot $boot_n ($phase): the loop of saves never started"; }
	else
		grep -q "IT: DONE phase=$phase" "$CON" || { tail -n 40 "$CON" >&2; cv_fail "boot $boot_n ($phase) did not finish (${BOOT_S} s)"; }
	fi
}
it() { sed -n "s/^IT: $1 //p" "$CON" | head -n1; }
has() { grep -q "^IT: $1" "$CON"; }

check_unit_at_boot() {   # the checks of a boot with the package installed
	local u r
	u=$(it unit)
	r=$(it ready_line)
	case $u in *"active=active enabled=enabled restarts=0 "*) ;; *) cv_fail "boot $boot_n: endocald: $u";; esac
	case $r in "endocald: ready: tracker up, camera up"*) ;; *) cv_fail "boot $boot_n: not READY with tracker and camera up: $r";; esac
	fig "boot $boot_n: READY at $(echo "$u" | sed -n 's/.*ready_at_s=\([0-9.]*\).*/\1/p') s after the kernel started (qemu ran ${BOOT_S} s in all)"
}
check_hardening() {
	local p th
	p=$(it proc)
	for k in "user=endocal groups=endocal,dialout,video" NoNewPrivs=1 Seccomp=2 CapEff=0000000000000000; do
		case $p in *"$k"*) ;; *) cv_fail "process credentials lack $k: $p";; esac
	done
	th=$(sed -n 's/^IT: thread //p' "$CON")
	echo "$th" | grep -q "main=1 policy=1 rt_priority=$rt_prio\$" || cv_fail "loop thread not at SCHED_FIFO $rt_prio: $th"
	! echo "$th" | grep "main=0" | grep -qv 'policy=0 ' || cv_fail "a thread other than the loop is real-time: $th"
	echo "$(it route)" | grep -q 'dev lo src 127.0.0.1' || cv_fail "LCM's group not routed on lo from 127.0.0.1: $(it route)"
	fig "boot $boot_n: $p; $(echo "$th" | wc -l) threads, loop at SCHED_FIFO $rt_prio, others SCHED_OTHER; $(it exposure)"
}
x_error() {   # result JSON, truth JSON -> "rot_deg trans_mm"
	jq -n --argjson r "$1" --slurpfile t "$2" -r '
		($r.X_marker_from_camera) as $a | ($t[0].X_marker_from_camera) as $b |
		([range(0;3) | . as $i | range(0;3) | . as $j | $a[$i][$j] * $b[$i][$j]] | add) as $tr |
		([(($tr - 1) / 2), 1] | min | [., -1] | max | acos * 180 / 3.141592653589793) as $rot |
		([range(0;3) | ($a[.][3] - $b[.][3]) | . * .] | add | sqrt) as $te | "\($rot) \($te)"'
}

# ---- 1: install ----
boot install
has "dpkg rc=0" || { grep '^IT: dpkg' "$CON" >&2; cv_fail "dpkg -i failed"; }
fig "boot 1 (install): $(it dpkg); $(it conffile); operator's config kept: $(it config_kept); endocal-lcm-route: $(it route_unit)"
[ "$(it config_kept)" = yes ] || cv_fail "dpkg replaced the operator's configuration"
[ "$(it route_unit)" = active ] || cv_fail "endocal-lcm-route.service: $(it route_unit)"
check_unit_at_boot
check_hardening
res=$(it RESULT)
[ -n "$res" ] || { grep -e '^IT: FAIL' -e '^IT: WARN' -e '^IT: collected' "$CON" >&2; cv_fail "no calibration result"; }
read -r rot trans < <(x_error "$res" "$work/truth.json")
fig "camera: $(it feed); $(it latency)"
fig "calibration in the VM (CLI as user cartui: $(it cartui | cut -d' ' -f1-2)): $(it collected);" \
	"$(echo "$res" | jq -r '"\(.pairs) pairs, \(.motions_used) motions, \(.calib_ms | floor) ms"'); error $rot deg, $trans mm"
awk -v r="$rot" -v t="$trans" 'BEGIN { exit !(r < 0.5 && t < 1.5) }' || cv_fail "calibration off the truth by $rot deg, $trans mm"
first_x=$(echo "$res" | jq -c .X_marker_from_camera)
sed -n 's/^IT: saved //p' "$CON" | grep -q '^valid .*owner=endocal:endocal' || cv_fail "handeye.json after the calibration: $(it saved)"
w=$(it WATCHDOG)
jw=$(sed -n 's/^IT: journal: //p' "$CON")
read -r t_stop t_new wd_us rs_us < <(echo "$w" | sed -E 's/.*stopped_at=([0-9.]+).*new_start=([0-9.]+).*watchdog_usec=([0-9a-z]+).*restart_usec=([0-9a-z.]+).*/\1 \2 \3 \4/')
fig "watchdog: SIGSTOP at ${t_stop} s, new endocald at ${t_new} s ($(awk -v a="$t_stop" -v b="$t_new" 'BEGIN { printf "%.1f", b - a }') s; WatchdogSec $wd_us + RestartSec $rs_us); journal: $(echo "$jw" | grep -i -m1 watchdog)"
echo "$w" | grep -q 'restarts=1' || cv_fail "watchdog: $w"
echo "$jw" | grep -qi 'watchdog timeout' || cv_fail "the journal does not say the watchdog fired: $jw"
# + 1 s: systemd's own steps (the kill, the restart job, the fork) under software emulation
# (7.4 s measured for 5 + 2)
lim=$(awk -v w="$wd_us" -v r="$rs_us" 'BEGIN { sub(/s$/, "", w); sub(/s$/, "", r); print w + r + 1 }')
awk -v a="$t_stop" -v b="$t_new" -v l="$lim" 'BEGIN { exit !(b - a <= l) }' ||
	cv_fail "restart after the SIGSTOP took longer than WatchdogSec + RestartSec (+1 s): $t_stop -> $t_new"
[ "$(it after_watchdog)" = "active=active" ] || cv_fail "not active again after the watchdog restart: $(it after_watchdog)"

# ---- 2: reboot on the same disk, then the first power cut ----
boot boot 1
check_unit_at_boot
check_hardening
echo "$(it calib_line)" | grep -q '^endocald: calibration loaded from /var/lib/endocal/handeye.json' ||
	cv_fail "the saved calibration is not announced at boot: $(it calib_line)"
[ "$(it loaded | jq -c .X_marker_from_camera)" = "$first_x" ] || cv_fail "the calibration in force is not the one saved: $(it loaded)"
fig "boot 2 (reboot): $(it calib_line)"
prev=$(it file | sed -n 's/.*sha=\([0-9a-f]*\).*/\1/p')

# ---- 3..7: after each cut ----
for round in 1 2 3 4 5; do
	lastsave=$(sed -n 's/^IT: SAVED .*sha=\([0-9a-f]*\).*/\1/p' "$CON" | tail -n1)
	nsaved=$(grep -c '^IT: SAVED ' "$CON" || true)
	[ -n "$lastsave" ] && prev=$lastsave
	cutinfo="cut ${CUT_DELAY} s into the loop of saves, after $nsaved completed saves"
	if [ $round = 5 ]; then boot cut 0 endocal_it_last=1; else boot cut 1; fi
	check_unit_at_boot
	f=$(it file)
	sha=$(echo "$f" | sed -n 's/.*sha=\([0-9a-f]*\).*/\1/p')
	case $f in valid*) ;; *) cv_fail "round $round: handeye.json after the cut: $f";; esac
	echo "$(it calib_line)" | grep -q '^endocald: calibration loaded from' || cv_fail "round $round: daemon did not start with it: $(it calib_line)"
	if [ "$sha" = "$prev" ]; then held=old; else held=new; fi
	fig "power cut $round: $cutinfo; after boot handeye.json = $held ($f); $(it calib_line | cut -c1-80)"
	prev=$sha
done
fig "all checks passed: $boot_n boots in $((SECONDS - t_all)) s"
