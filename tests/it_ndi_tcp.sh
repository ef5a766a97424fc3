#!/usr/bin/env bash
# it_ndi_tcp.sh BUILD — the driver over TCP (`endocal track --transport tcp`, a Polaris
# Vega/Lyra's link) against `polaris-sim --tcp` on loopback: 10 s of BX tracking at 60 Hz
# with 3 tools across a dropped connection (--drop-conn) and the reconnection; every
# pose equal to the one the emulator sent (its frame log), no frame lost within a
# session, the frames lost while the link was down counted, no break and no COMM on a
# link without a line; a connection refused and then served (back-off, CONNECT).
set -u
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_ndi_it.sh"
. "$here/lib_ndi_track.sh"
ndi_setup "${1:-}"
ndi_roms 3

ndi_trajectory "$WORK/traj.csv"

# track.csv against the emulator's frame log: a session ends where the frame number goes
# back (the device restarts its counter for each client); key = session, frame, tool.
# Prints: compared, beyond tolerance, without a sent sample, not valid, max |dq|, max |dt|
compare_sent() { # tol_q tol_t_mm
	awk -F, -v tq="$1" -v tt="$2" '
	function abs(x) { return x < 0 ? -x : x }
	FNR == 1 { next }
	FILENAME == ARGV[1] { if (have1 && $1 + 0 < prev1) s1++; prev1 = $1 + 0; have1 = 1
		S[s1 ":" $1 ":" $3] = $0; next }
	{ if (have2 && $1 + 0 < prev2) s2++; prev2 = $1 + 0; have2 = 1
		key = s2 ":" $1 ":" $3
		if (!(key in S)) { missing++; next }
		split(S[key], r, ",")
		if ($4 != "valid" || r[4] != "valid") { notvalid++; next }
		for (c = 0; c < 4; c++) { e = abs($(5 + c) - r[5 + c]); if (e > mq) mq = e; if (e > tq) bad++ }
		for (c = 0; c < 3; c++) { e = abs($(9 + c) - r[9 + c]); if (e > mt) mt = e; if (e > tt) bad++ }
		n++ }
	END { printf "%d %d %d %d %.3g %.3g\n", n, bad + 0, missing + 0, notvalid + 0, mq, mt }' "$WORK/frames.csv" "$WORK/track.csv"
}

echo "== BX, 3 tools, 10 s at 60 Hz over TCP, the connection dropped at 4 s"
sim_start_tcp --trajectory "$WORK/traj.csv" --drop-conn 4 --seed 1
track_tcp --rom "$WORK/rom0.rom" --rom "$WORK/rom1.rom" --rom "$WORK/rom2.rom" --duration 10 --reply-timeout-ms 1000
rc=$?
sim_stop
expect_eq "track exit status" $rc 0
expect_eq "connections accepted by the emulator" "$(kv "$WORK/sim.stats" connections)" 2
expect_eq "connections dropped (--drop-conn)" "$(kv "$WORK/sim.stats" conn_dropped)" 1
expect_eq "set-ups" "$(kv "$WORK/track.cnt" setups)" 2
expect_eq "reconnects" "$(kv "$WORK/track.cnt" reconnects)" 1
expect_eq "breaks (none on a network link)" "$(kv "$WORK/track.cnt" breaks)" 0
expect_eq "COMM rate switches (none on a network link)" "$(kv "$WORK/sim.stats" baud_changes)" 0
expect_eq "breaks seen by the emulator" "$(kv "$WORK/sim.stats" breaks)" 0
expect_eq "CRC errors" "$(kv "$WORK/track.cnt" crc_errors)" 0
expect_eq "mode" "$(kv "$WORK/track.cnt" mode)" BX
expect_eq "final state" "$(kv "$WORK/track.cnt" state_final)" TRACKING
expect_lost_explained "frames lost within a session not explained by a measured stall"
down=$(kv "$WORK/track.cnt" frames_lost_down)
printed=$(kv "$WORK/track.cnt" frames_printed)
expect_ge "frames lost while the link was down (counted)" "$down" 1
echo "  info down for $down frame(s) = $(awk -v d="$down" 'BEGIN { printf "%.0f", d * 1000 / 60 }') ms (back-off 100 ms + connect + set-up)"
# every frame period from the first frame to the last: printed, lost in a session or lost down
span=$(awk -F, 'NR > 1 && $3 == 0 { if (!have) { a = $2; have = 1 } b = $2 } END { printf "%.0f", (b - a) * 60 + 1 }' "$WORK/track.csv")
acc=$((printed + lost + down))
expect_le "frame periods unaccounted for (|$span - $acc|, printed $printed)" $(( span > acc ? span - acc : acc - span )) 2
# after the reconnection: the frames of the second session, none lost
read -r s2 s2lost < <(awk -F, 'NR > 1 && $3 == 0 { if (have && $1 + 0 < prev) s++; if (s == 1) { if (n && $1 - prev > 1) l += $1 - prev - 1; n++ }
	prev = $1 + 0; have = 1 } END { print n + 0, l + 0 }' "$WORK/track.csv")
expect_ge "frames after the reconnection" "$s2" 300
expect_eq "frame numbers skipped after the reconnection" "$s2lost" "$(( lost > 0 ? s2lost : 0 ))"
read -r n bad missing notvalid mq mt < <(compare_sent 3e-7 1e-4)
expect_eq "samples compared with those sent" "$n" $((printed * 3))
expect_eq "samples not equal to those sent (max |dq| $mq, |dt| $mt mm)" "$bad" 0
expect_eq "samples the emulator never sent" "$missing" 0
expect_eq "samples not valid" "$notvalid" 0

echo "== automatic TX over TCP for firmware with bad BX replies (3 tools: the link carries it)"
sim_start_tcp --firmware "AURORA Rev 007"
track_tcp --rom "$WORK/rom0.rom" --rom "$WORK/rom1.rom" --rom "$WORK/rom2.rom" --frames 30
sim_stop
expect_eq "mode" "$(kv "$WORK/track.cnt" mode)" TX

echo "== nobody listening yet: refused, back-off, connected when the emulator comes up"
port=$(awk 'BEGIN { srand(); print 20000 + int(rand() * 20000) }')
SIM_ADDR=127.0.0.1:$port
( sleep 1.2; exec $RT "$BIN/polaris-sim" --tcp "$SIM_ADDR" --stats "$WORK/sim.stats" --duration 8 >"$WORK/sim.out" 2>"$WORK/sim.err" ) &
SIM_PID=$!
track_tcp --rom "$WORK/rom0.rom" --frames 30
rc=$?
sim_stop
expect_eq "track exit status" $rc 0
expect_ge "connects refused before the emulator listened" "$(kv "$WORK/track.cnt" open_failures)" 2
expect_eq "set-ups" "$(kv "$WORK/track.cnt" setups)" 1
expect_eq "refusal named" "$(grep -c "127.0.0.1:$port': connect failed (Connection refused)" "$WORK/track.err" | awk '{ print ($1 > 0) }')" 1

ndi_finish
