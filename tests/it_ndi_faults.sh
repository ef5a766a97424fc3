#!/usr/bin/env bash
# it_ndi_faults.sh BUILD — each fault polaris-sim can inject, survived by the real
# driver (`endocal track`) with its counts matched against the emulator's: corrupted
# CRCs, dropped bytes, garbage, split writes, MISSING tools, too much IR, a stall, late
# replies, a device that hangs until a break, and a hang-up of the port (adapter unplugged) with
# the device coming back. Each run tracks for a few seconds; tracking must resume.
set -u
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_ndi_it.sh"
ndi_setup "${1:-}"
ndi_roms 2
ROMS="--rom $WORK/rom0.rom --rom $WORK/rom1.rom"
# faults that are not about timeouts run with a long reply timeout, so that a loaded
# machine stalling a process for 100s of ms does not add timeouts to the counts
LONG="--reply-timeout-ms 1000"
# the reply faults end --faults-until 2.2 s into tracking, ~0.6 s before the driver stops
# (its set-up takes ~0.2 s of the 3 s): every damaged reply has been read and dealt with
# by then (a reply timeout, a drain and a quiet wait are 220 ms at most), so the counts
# can be equal. Without it a reply damaged in the last few ms is never read.
UNTIL="--faults-until 2.2"
unexplained() { echo $(( $(kv "$WORK/track.cnt" frames_lost) - $(kv "$WORK/track.cnt" frames_lost_stalled) )); }

# tracking resumed: within the last N seconds of frame numbers, >= 75% of the frames
# came and every sample was valid (a loaded machine may still lose a frame in a stall)
tail_ok() { # seconds_of_frames
	awk -F, -v n=$(( $1 * 60 )) 'NR > 1 && $3 == 0 { f[++k] = $1; s[k] = $4 }
		END { if (k < n) { print 0; exit } last = f[k]; got = 0
			for (i = k; i >= 1 && (last - f[i] + 4294967296) % 4294967296 < n; i--) { if (s[i] != "valid") { print 0; exit } got++ }
			print (got >= n * 0.75) ? 1 : 0 }' "$WORK/track.csv"
}

# frames kept coming under a continuing fault: distinct frames >= 80% of the tracking time
alive() { # run_seconds
	awk -F, -v need=$(awk -v d="$1" 'BEGIN { printf "%d", (d - 0.7) * 60 * 0.8 }') 'NR > 1 && $3 == 0 && !($1 in s) { s[$1] = 1; n++ }
		END { print (n >= need) ? 1 : 0 }' "$WORK/track.csv"
}

echo "== corrupted CRCs (5% of tracking replies)"
sim_start --crc-rate 0.05 --seed 11 $UNTIL
track $ROMS $LONG --duration 3
sim_stop
c=$(kv "$WORK/sim.stats" crc_corrupted)
expect_ge "replies corrupted" "$c" 3
expect_eq "CRC errors seen = corrupted" "$(kv "$WORK/track.cnt" crc_errors)" "$c"
expect_eq "requests retried = corrupted" "$(kv "$WORK/track.cnt" retries)" "$c"
expect_eq "reconnects" "$(kv "$WORK/track.cnt" reconnects)" 0
expect_eq "frames lost not explained by a stall or a fault" "$(unexplained)" 0
expect_eq "frames kept coming" "$(alive 3)" 1

echo "== dropped bytes (5% of tracking replies lose one byte)"
sim_start --drop-rate 0.05 --seed 12 $UNTIL
track $ROMS --duration 3
sim_stop
d=$(kv "$WORK/sim.stats" bytes_dropped)
expect_ge "bytes dropped" "$d" 3
# short timeouts here (a damaged BX header leaves nothing to wait for): on a loaded
# machine a stall may add a timeout, so the damaged replies are a lower bound
r=$(kv "$WORK/track.cnt" retries)
expect_ge "requests retried >= replies damaged" "$r" "$d"
f=$(( $(kv "$WORK/track.cnt" crc_errors) + $(kv "$WORK/track.cnt" format_errors) + $(kv "$WORK/track.cnt" timeouts) + $(kv "$WORK/track.cnt" truncated) ))
expect_eq "every retry has a cause (CRC + format + timeout + truncated)" "$f" "$r"
expect_ge "truncated replies detected before the timeout" "$(kv "$WORK/track.cnt" truncated)" 1
expect_eq "reconnects" "$(kv "$WORK/track.cnt" reconnects)" 0
expect_eq "frames kept coming" "$(alive 3)" 1

echo "== garbage before replies (10%)"
sim_start --garbage-rate 0.1 --seed 13 $UNTIL
track $ROMS $LONG --duration 3
sim_stop
g=$(kv "$WORK/sim.stats" garbage_inserted)
expect_ge "garbage bytes inserted" "$g" 10
expect_eq "garbage bytes skipped = inserted" "$(kv "$WORK/track.cnt" garbage_bytes)" "$g"
expect_eq "retries" "$(kv "$WORK/track.cnt" retries)" 0
expect_eq "frames lost not explained by a stall" "$(unexplained)" 0

echo "== replies split into 2-4 writes"
sim_start --split --seed 14
track $ROMS $LONG --duration 2
sim_stop
expect_ge "split replies" "$(kv "$WORK/sim.stats" split_replies)" 60
expect_eq "CRC errors" "$(kv "$WORK/track.cnt" crc_errors)" 0
expect_eq "retries" "$(kv "$WORK/track.cnt" retries)" 0
expect_eq "frames lost not explained by a stall" "$(unexplained)" 0

echo "== tool 1 MISSING for 1 s"
sim_start --missing 0.5:1:1
track $ROMS $LONG --duration 2.5
sim_stop
m=$(kv "$WORK/sim.stats" missing_tool_frames)
expect_ge "missing frames sent" "$m" 55
expect_eq "missing samples counted = sent" "$(kv "$WORK/track.cnt" tools_missing)" "$m"
expect_eq "missing lines printed = sent" "$(awk -F, '$3 == 1 && $4 == "missing"' "$WORK/track.csv" | wc -l)" "$m"
expect_eq "missing lines have empty pose and rms columns" \
	"$(awk -F, '$4 == "missing" && $5$6$7$8$9$10$11$12 != ""' "$WORK/track.csv" | wc -l)" 0
expect_eq "tool 0 never missing" "$(awk -F, '$3 == 0 && $4 != "valid"' "$WORK/track.csv" | wc -l)" 0
expect_eq "tool 1 tracked again at the end" "$(tail -n 1 "$WORK/track.csv" | cut -d, -f4)" valid

echo "== tool 1 out of the measurement volume for 0.5 s (MISSING with the port's out-of-volume bit)"
sim_start --out-of-volume 0.5:0.5:1
track $ROMS $LONG --duration 1.5
sim_stop
expect_ge "out-of-volume lines" "$(awk -F, '$3 == 1 && $4 == "missing"' "$WORK/track.csv" | wc -l)" 20
expect_eq "out-of-volume lines have empty pose and rms columns" \
	"$(awk -F, 'FNR > 1 && $4 != "valid" && $5$6$7$8$9$10$11$12 != ""' "$WORK/track.csv" | wc -l)" 0

echo "== too much IR for 0.5 s"
sim_start --ir 0.5:0.5
track $ROMS $LONG --duration 2.8
sim_stop
i=$(kv "$WORK/sim.stats" ir_frames)
expect_ge "IR frames sent" "$i" 25
expect_eq "IR frames counted = sent" "$(kv "$WORK/track.cnt" too_much_ir)" "$i"
expect_eq "both tools missing in them" "$(kv "$WORK/track.cnt" tools_missing)" $((2 * i))
expect_eq "tracking at the end" "$(tail_ok 1)" 1

echo "== a 250 ms stall (shorter than the retries)"
sim_start --stall 0.5:250
track $ROMS --duration 2
sim_stop
s=$(kv "$WORK/sim.stats" stall_ignored)
expect_ge "requests ignored" "$s" 2
expect_eq "timeouts = requests ignored" "$(kv "$WORK/track.cnt" timeouts)" "$s"
expect_eq "reconnects" "$(kv "$WORK/track.cnt" reconnects)" 0
expect_ge "frames lost during the stall" "$(kv "$WORK/track.cnt" frames_lost)" 10
expect_eq "tracking at the end" "$(tail_ok 1)" 1

echo "== late replies: 3% of tracking replies 150 ms late (beyond the 100 ms reply timeout)"
# the late reply carries the frame of its own request, and the retry (sent at the
# timeout) is answered right after it: a driver that took the late reply for the
# retry's would time that frame ~80 ms late and stay one reply behind
sim_start --late-reply-ms 150@0.03 --seed 15
track $ROMS --duration 4
sim_stop
l=$(kv "$WORK/sim.stats" late_replies)
expect_ge "late replies sent" "$l" 3
# a loaded machine may add a timeout of its own: the late replies are a lower bound
expect_ge "timeouts >= late replies" "$(kv "$WORK/track.cnt" timeouts)" "$l"
expect_eq "reconnects" "$(kv "$WORK/track.cnt" reconnects)" 0
expect_eq "frames lost not explained by a stall or a fault" "$(unexplained)" 0
# pose time vs the instant the frame became current (the emulator's frame clock in
# its stats, same CLOCK_MONOTONIC), after the first second: the map is a lower bound,
# so never later than that by more than the printed precision (a late reply taken for
# the retry's moved it up to ~100 ms later for good)
read -r emax emin < <(awk -F, 'FILENAME == ARGV[1] { split($0, kv, "="); S[kv[1]] = kv[2]; next }
	FNR > 1 && $3 == 0 && ++n > 60 { k = ($1 - S["frame_base"] + 4294967296) % 4294967296
		e = ($2 - (S["t_boot_ns"] / 1e9 + k / 60)) * 1e6; if (n == 61 || e > mx) mx = e; if (n == 61 || e < mn) mn = e }
	END { printf "%d %d\n", mx, mn }' "$WORK/sim.stats" "$WORK/track.csv")
echo "  info pose time - frame start: max $emax us, min $emin us"
expect_le "pose time after the frame's start (us)" "$emax" 10
# a late reply costs its 150 ms (9 frames) and the next request; no wait after it
lost=$(kv "$WORK/track.cnt" frames_lost)
echo "  info $lost frames lost for $l late replies"
expect_le "frames lost <= 11 per late reply" "$lost" $((11 * l))
expect_eq "tracking at the end" "$(tail -n 1 "$WORK/track.csv" | cut -d, -f4)" valid

echo "== device hangs until a break"
sim_start --hang 0.5
track $ROMS --duration 4
sim_stop
expect_ge "requests ignored while hung" "$(kv "$WORK/sim.stats" hang_ignored)" 4
expect_eq "reconnects" "$(kv "$WORK/track.cnt" reconnects)" 1
expect_eq "breaks sent = breaks seen" "$(kv "$WORK/track.cnt" breaks)" "$(kv "$WORK/sim.stats" breaks)"
expect_ge "breaks" "$(kv "$WORK/track.cnt" breaks)" 1
expect_eq "RESET replies" "$(kv "$WORK/track.cnt" resets)" "$(kv "$WORK/sim.stats" resets_sent)"
expect_eq "set-ups" "$(kv "$WORK/track.cnt" setups)" 2
expect_eq "device back at 115200" "$(kv "$WORK/sim.stats" baud)" 115200
expect_eq "tracking at the end" "$(tail_ok 1)" 1

echo "== hang-up: the port vanishes for 500 ms, the device keeps its state"
sim_start --hangup 0.5:500
track $ROMS --duration 4.5
sim_stop
expect_eq "hang-ups" "$(kv "$WORK/sim.stats" hangups)" 1
expect_eq "port lost" "$(kv "$WORK/track.cnt" port_lost)" 1
expect_ge "reopen attempts that failed" "$(kv "$WORK/track.cnt" open_failures)" 1
expect_ge "breaks (device was at 115200, driver probes at 9600)" "$(kv "$WORK/track.cnt" breaks)" 1
expect_eq "set-ups" "$(kv "$WORK/track.cnt" setups)" 2
expect_eq "tracking at the end" "$(tail_ok 1)" 1

ndi_finish
