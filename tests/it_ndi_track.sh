#!/usr/bin/env bash
# it_ndi_track.sh BUILD — the real driver (`endocal track`, tty transport) against
# polaris-sim over a pty: full set-up with a baud change, 10 s of BX tracking at 60 Hz
# across a 32-bit frame-number wrap with no lost frame and poses equal to the
# trajectory within float precision; TX (option 0801) within its 4/2 decimals;
# automatic TX for firmware known to return bad BX replies with >= 3 tools; an
# `endocal synth`-style session streamed as tool 0; a wired (active) tool tracked without
# a ROM file (polaris-sim --active 1), alone and after a ROM tool; other rates; stale
# handles freed.
set -u
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_ndi_it.sh"
. "$here/lib_ndi_track.sh"
ndi_setup "${1:-}"
ndi_roms 3

ndi_trajectory "$WORK/traj.csv"

# compare track.csv with the trajectory: tol_q absolute, tol_t relative + tol_t_abs mm
compare_traj() { # first_frame tol_q tol_t_rel tol_t_abs
	awk -F, -v first="$1" -v tq="$2" -v tt="$3" -v ta="$4" '
	function abs(x) { return x < 0 ? -x : x }
	FNR == 1 { next }
	FILENAME == ARGV[1] { key = sprintf("%d:%d", int($1 * 60 + 0.5), $2); T[key] = $0; next }
	{
		k = ($1 - first + 4294967296) % 4294967296
		key = sprintf("%d:%d", k, $3)
		if (!(key in T)) { missing++; next }
		split(T[key], r, ",")
		if ($4 != "valid") { notvalid++; next }
		for (c = 0; c < 4; c++) { e = abs($(5 + c) - r[3 + c]); if (e > mq) mq = e; if (e > tq) bad++ }
		for (c = 0; c < 3; c++) { v = r[7 + c]; e = abs($(9 + c) - v); rel = e / (abs(v) > 1 ? abs(v) : 1)
			if (e > mt) mt = e; if (e > tt * (abs(v) > 1 ? abs(v) : 1) + ta) bad++ }
		n++
	}
	END { printf "%d %d %d %d %.3g %.3g\n", n, bad + 0, missing + 0, notvalid + 0, mq, mt }' "$WORK/traj.csv" "$WORK/track.csv"
}

echo "== BX, 3 tools, 10 s at 60 Hz across the frame-number wrap"
sim_start --trajectory "$WORK/traj.csv" --frame-start 0xFFFFFF00 --seed 1
# a generous reply timeout: a loaded machine may stall a process for 100s of ms, and
# this run is about clean tracking (the fault runs test timeouts)
track --rom "$WORK/rom0.rom" --rom "$WORK/rom1.rom" --rom "$WORK/rom2.rom" --frames 600 --reply-timeout-ms 1000
rc=$?
sim_stop
expect_eq "track exit status" $rc 0
expect_eq "frames" "$(kv "$WORK/track.cnt" frames_printed)" 600
# A frame can only be lost when the machine stalls a process for more than half a period
# (seen under heavy load even at real-time priority); the driver counts those apart.
expect_lost_explained "frames lost not explained by a measured stall"
expect_eq "CRC errors" "$(kv "$WORK/track.cnt" crc_errors)" 0
expect_eq "timeouts" "$(kv "$WORK/track.cnt" timeouts)" 0
expect_eq "reconnects" "$(kv "$WORK/track.cnt" reconnects)" 0
expect_eq "set-ups" "$(kv "$WORK/track.cnt" setups)" 1
expect_eq "host baud" "$(kv "$WORK/track.cnt" baud_final)" 115200
expect_eq "device baud" "$(kv "$WORK/sim.stats" baud)" 115200
expect_eq "COMM switches" "$(kv "$WORK/sim.stats" baud_changes)" 1
expect_eq "bytes at a wrong rate" "$(kv "$WORK/sim.stats" baud_mismatch_bytes)" 0
expect_eq "mode" "$(kv "$WORK/track.cnt" mode)" BX
expect_eq "CSV lines (600 frames x 3 tools)" "$(($(wc -l <"$WORK/track.csv") - 1))" 1800
# frame numbers (mod 2^32): the skips in the CSV are the driver's count, and the wrap was crossed
read -r skipped wraps < <(awk -F, 'NR > 1 && $3 == 0 { if (have) { d = ($1 - prev + 4294967296) % 4294967296; g += d - 1 }
	if (have && $1 < prev) w++; prev = $1; have = 1 } END { print g + 0, w + 0 }' "$WORK/track.csv")
expect_eq "frame numbers skipped in the CSV = frames lost" "$skipped" "$lost"
expect_eq "frame-number wraps crossed" "$wraps" 1
first=$(kv "$WORK/sim.stats" first_tracking_frame)
read -r n bad missing notvalid mq mt < <(compare_traj "$first" 3e-7 1.2e-7 1e-6)
expect_eq "samples compared with the trajectory" "$n" 1800
expect_eq "samples beyond float precision (max |dq| $mq, |dt| $mt mm)" "$bad" 0
expect_eq "samples without a trajectory row" "$missing" 0
# the frame-number map: t_mono_s steps (reported, not asserted: no timing assertions)
awk -F, 'NR > 1 && $3 == 0 { n++; if (have && n > 60) { k = ($1 - f + 4294967296) % 4294967296
		d = ($2 - p) * 1000 - k * 1000 / 60; if (d < 0) d = -d; if (d > m) m = d }
	p = $2; f = $1; have = 1 } END { printf "  info pose-time step deviation from 1/60 s after the first second: max %.3f ms\n", m }' "$WORK/track.csv"

echo "== TX (option 0801), 2 s"
sim_start --trajectory "$WORK/traj.csv" --seed 2
track --rom "$WORK/rom0.rom" --rom "$WORK/rom1.rom" --tx --frames 120
rc=$?
sim_stop
expect_eq "track exit status" $rc 0
expect_eq "mode" "$(kv "$WORK/track.cnt" mode)" TX
expect_eq "TX replies sent" "$(( $(kv "$WORK/sim.stats" tx_replies) > 0 ))" 1
# TX with 2 tools takes 13 ms of the 16.7 ms period at 115200: a host stall loses a frame
# (seen at load 6); such frames are counted apart, any other lost frame is a failure
expect_lost_explained "frames lost not explained by a measured stall"
first=$(kv "$WORK/sim.stats" first_tracking_frame)
# TX carries 4 decimals of q (then normalized: 1e-4) and 2 of mm (0.005 mm + 1e-6)
read -r n bad missing notvalid mq mt < <(compare_traj "$first" 1e-4 0 0.005001)
expect_eq "TX samples compared" "$n" 240
expect_eq "TX samples beyond 4 / 2 decimals (max |dq| $mq, |dt| $mt mm)" "$bad" 0

echo "== automatic TX for firmware with bad BX replies (>= 3 tools, when the link carries TX)"
sim_start --firmware "AURORA Rev 007"
track --rom "$WORK/rom0.rom" --rom "$WORK/rom1.rom" --rom "$WORK/rom2.rom" --frames 10 --baud 230400
sim_stop
expect_eq "3 tools on 'AURORA Rev 007' at 230400 baud" "$(kv "$WORK/track.cnt" mode)" TX
sim_start --firmware "AURORA Rev 007"
track --rom "$WORK/rom0.rom" --rom "$WORK/rom1.rom" --rom "$WORK/rom2.rom" --frames 10
sim_stop
expect_eq "3 tools on 'AURORA Rev 007' at 115200 baud: TX would not fit a frame" "$(kv "$WORK/track.cnt" mode)" BX
expect_eq "the reason logged" "$(grep -c 'TX with 3 tools takes 20.2 ms at 115200 baud' "$WORK/track.err")" 1
sim_start --firmware "AURORA Rev 007"
track --rom "$WORK/rom0.rom" --rom "$WORK/rom1.rom" --frames 10
sim_stop
expect_eq "2 tools on 'AURORA Rev 007'" "$(kv "$WORK/track.cnt" mode)" BX
sim_start --firmware "AURORA Rev 007"
track --rom "$WORK/rom0.rom" --rom "$WORK/rom1.rom" --rom "$WORK/rom2.rom" --bx --frames 10
sim_stop
expect_eq "--bx forces BX" "$(kv "$WORK/track.cnt" mode)" BX

echo "== a wired (active) tool: no ROM file, initialized from the device's own description"
sim_start --trajectory "$WORK/traj.csv" --active 1 --seed 3
track --frames 120
rc=$?
sim_stop
expect_eq "track exit status" $rc 0
expect_eq "tools" "$(kv "$WORK/track.cnt" tools)" 1
expect_eq "tool 0" "$(kv "$WORK/track.cnt" tool0)" "wired handle=01 port=01 serial=3A1F0001"
expect_eq "wired tool logged with port and serial" "$(grep -c 'tool 0 (wired, port 01, serial 3A1F0001) on handle 01' "$WORK/track.err")" 1
expect_eq "ROM chunks written to the device (PVWR)" "$(kv "$WORK/sim.stats" pvwr_commands)" 0
first=$(kv "$WORK/sim.stats" first_tracking_frame)
read -r n bad missing notvalid mq mt < <(compare_traj "$first" 3e-7 1.2e-7 1e-6)
expect_eq "wired tool samples compared with the trajectory" "$n" 120
expect_eq "wired tool samples beyond float precision (max |dq| $mq, |dt| $mt mm)" "$bad" 0
expect_eq "wired tool samples not valid" "$notvalid" 0
echo "== a ROM tool and a wired one: the wired tool comes after the ROM files"
sim_start --trajectory "$WORK/traj.csv" --active 1 --seed 4
track --rom "$WORK/rom0.rom" --frames 120
rc=$?
sim_stop
expect_eq "track exit status" $rc 0
expect_eq "tool 0" "$(kv "$WORK/track.cnt" tool0)" "rom handle=02 file=$WORK/rom0.rom"
expect_eq "tool 1" "$(kv "$WORK/track.cnt" tool1)" "wired handle=01 port=01 serial=3A1F0001"
expect_eq "ROM chunks written (600 bytes: 10)" "$(kv "$WORK/sim.stats" pvwr_commands)" 10
first=$(kv "$WORK/sim.stats" first_tracking_frame)
read -r n bad missing notvalid mq mt < <(compare_traj "$first" 3e-7 1.2e-7 1e-6)
expect_eq "samples of both compared with the trajectory" "$n" 240
expect_eq "samples beyond float precision (max |dq| $mq, |dt| $mt mm)" "$bad" 0

echo "== a synth session streamed as tool 0"
awk 'BEGIN { print "t,hx,hy,hz,hqw,hqx,hqy,hqz,ex,ey,ez,eqw,eqx,eqy,eqz"
	for (k = 0; k < 400; k++) { t = k / 60; a = 0.5 * sin(t); s = sin(a / 2)
		printf "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,0,0,500,1,0,0,0\n", t,
			100 * sin(0.7 * t), 50 * cos(0.9 * t), -1200 + 30 * t, cos(a / 2), s * 0.6, 0, s * 0.8 } }' >"$WORK/session.csv"
awk -F, 'NR == 1 { print "t,tool,qw,qx,qy,qz,x,y,z"; next } { printf "%s,0,%s,%s,%s,%s,%s,%s,%s\n", $1, $5, $6, $7, $8, $2, $3, $4 }' \
	"$WORK/session.csv" >"$WORK/traj.csv"
sim_start --session "$WORK/session.csv"
track --rom "$WORK/rom0.rom" --frames 120
rc=$?
sim_stop
expect_eq "track exit status" $rc 0
first=$(kv "$WORK/sim.stats" first_tracking_frame)
read -r n bad missing notvalid mq mt < <(compare_traj "$first" 3e-7 1.2e-7 1e-6)
expect_eq "session samples compared" "$n" 120
expect_eq "session samples beyond float precision (max |dq| $mq, |dt| $mt mm)" "$bad" 0

echo "== other rates"
for b in 230400 921600 9600; do
	sim_start
	track --rom "$WORK/rom0.rom" --baud $b --frames 10
	rc=$?
	sim_stop
	expect_eq "$b baud: exit status" $rc 0
	expect_eq "$b baud: device rate" "$(kv "$WORK/sim.stats" baud)" $b
	expect_eq "$b baud: host rate" "$(kv "$WORK/track.cnt" baud_final)" $b
done

echo "== stale handles freed before loading"
sim_start --stale 2
track --rom "$WORK/rom0.rom" --frames 10
rc=$?
sim_stop
expect_eq "track exit status" $rc 0
expect_eq "stale handles freed" "$(grep -c 'freeing 2 stale handle' "$WORK/track.err")" 1
expect_eq "tool on the first freed handle" "$(grep -c 'tool 0 (.*) on handle 01' "$WORK/track.err")" 1

ndi_finish
