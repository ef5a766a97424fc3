#!/usr/bin/env bash
# it_daemon_faults.sh BUILD — endocald under faults, as separate processes over LCM udpm
# (private network namespace):
#   1. the tracker emulator is killed mid-collection: the daemon reports the tracker
#      lost, keeps the collected pairs, recovers when a new emulator comes up on the
#      same port, collects again, and the calibration over both parts is still within
#      0.5 degrees and 2 mm (the synthetic camera follows the new tracker session);
#   2. the camera stalls (synthetic source held for 8 s): reported lost ("stalled")
#      while the tracker stays up, then up again;
#   3. SIGKILL at random instants while calibrations are being saved: handeye.json is
#      always absent or a complete, valid file, never torn, and a restarted daemon loads it.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: it_daemon_faults.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_daemon_faults
ROT_TOL_DEG=0.5
TRANS_TOL_MM=2.0
dm_setup "$build"
dm_session 1024 23

pairs_now() { dm_status_json | jq -r .pairs_collected; }

echo "== 1. tracker emulator killed and restarted during a collection"
dm_sim_start
dm_daemon_start
dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "not up"
"$BIN/endocal" collect start >/dev/null || fail "collect start"
# pairs waited for, not timed (a loaded machine renders the synthetic camera slowly)
dm_wait '.pairs_collected >= 30' 60 || fail "fewer than 30 pairs collected in 60 s"
dm_sim_kill
dm_wait '.tracker == "LOST" or .tracker == "starting"' 8 || fail "tracker loss not reported"
n_lost=$(pairs_now)
echo "   tracker reported lost with $n_lost pairs collected"
[ "$n_lost" -ge 30 ] || fail "only $n_lost pairs before the loss"
sleep 2
[ "$(pairs_now)" -ge "$n_lost" ] || fail "pairs lost while the tracker was away"
# the device comes back still at 115200 (its power stayed on): the daemon's probe at 9600
# needs a break, and the break's side channel must reach the new emulator, not the pid it
# had at start-up (a lost INIT reply after the reopen needed the same on a loaded CI machine,
# and the daemon sent its breaks to the old pid: "tracker did not recover")
dm_sim_start --boot-baud 115200
dm_wait '.tracker == "up"' 20 || fail "tracker did not recover"
grep -q 'sending a serial break' "$WORK/endocald.log" || fail "the restarted tracker was reached without a break"
echo "   tracker back: $(dm_status_json | jq -r .tracker_message)"
# pairs come again (a loaded machine renders and detects slower: as long as the first 30)
dm_wait ".pairs_collected > $((n_lost + 30))" 60 || fail "collection did not resume: $n_lost -> $(pairs_now) pairs"
n_after=$(pairs_now)
"$BIN/endocal" collect stop >/dev/null
# --force: this checks X against the truth, not the acceptance gate. The synthetic camera
# restarts its session with the emulator's, so the pairs formed around the restart are
# gross outliers: the refinement trims them, but the G spread the gate judges is taken
# over every frame and has been seen at 7.3 mm (> 5 mm) with X within the tolerances
"$BIN/endocal" request calibrate --force --json >"$WORK/r1.json" || fail "calibration after recovery: $(cat "$WORK/r1.json")"
read -r rot trans < <(dm_x_error "$WORK/r1.json" "$WORK/truth.json")
echo "   calibrated on $n_after pairs across the restart: $rot deg, $trans mm"
awk -v r="$rot" -v t="$trans" -v rt=$ROT_TOL_DEG -v tt=$TRANS_TOL_MM 'BEGIN { exit !(r < rt && t < tt) }' ||
	fail "X after a tracker restart off the truth: $rot deg, $trans mm"
dm_daemon_stop
[ "$DM_RC" = 0 ] || fail "exit status $DM_RC"

echo "== 2. the camera stalls for 8 s"
# LOST from 2 s without an image (CAM_STALL_NS) to the end of the stall: 6 s to be seen
# by status samples, which come 1-3 s apart on a loaded machine (a 4 s stall left 2 s)
dm_daemon_start --set synth.stall_at_s=4 --set synth.stall_s=8
dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "not up"
dm_wait '.camera == "LOST"' 16 || fail "camera stall not reported"
s=$(dm_status_json)
echo "   $(echo "$s" | jq -r '"camera " + .camera + ": " + .camera_message + "; tracker " + .tracker')"
echo "$s" | jq -e '.tracker == "up" and (.camera_message | test("stall"))' >/dev/null || fail "stall status: $s"
dm_wait '.camera == "up"' 16 || fail "camera did not come back after the stall"
dm_daemon_stop
[ "$DM_RC" = 0 ] || fail "exit status $DM_RC"

echo "== 3. SIGKILL while calibrations are saved"
rm -f "$WORK/handeye.json" "$WORK/handeye.json.bak"
kills=0 whole=0
for i in 1 2 3; do
	dm_daemon_start
	dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "not up (round $i)"
	if [ -e "$WORK/handeye.json" ]; then
		dm_wait '.has_result == true' 5 || fail "round $i: the saved calibration was not loaded"
	fi
	"$BIN/endocal" collect start >/dev/null
	# pairs waited for, not timed (about 3 s of them on a quiet machine)
	dm_wait '.pairs_collected >= 15' 60 || fail "round $i: fewer than 15 pairs in 60 s"
	# --force: 15 pairs are below the acceptance gate's 60 frames; what is tested here
	# is that a save cut by SIGKILL never leaves a torn file
	for j in 1 2 3; do
		"$BIN/endocal" request calibrate --force --timeout 0.05 >/dev/null 2>&1 || true
		sleep "0.$((RANDOM % 9))$((RANDOM % 10))"
		"$BIN/endocal" request calibrate --force --timeout 0.05 >/dev/null 2>&1 || true
	done
	# the first round is killed after a save has been made (the later requests' saves may
	# still be under way), so that one file at least is there to stay whole; the others
	# at random instants, whatever the machine's speed
	if [ "$i" = 1 ]; then
		dm_wait '.has_result == true' 60 || fail "round 1: no calibration saved in 60 s"
	fi
	sleep "0.$((RANDOM % 10))"
	kill -9 "$DM_PID"
	wait "$DM_PID" 2>/dev/null || true
	DM_PID=
	kills=$((kills + 1))
	if [ -e "$WORK/handeye.json" ]; then
		jq -e '.format == "endocal-handeye-1" and (.X_marker_from_camera | length) == 4 and (.quality | length) >= 8' \
			"$WORK/handeye.json" >/dev/null || fail "torn or invalid handeye.json after SIGKILL $i: $(head -c 300 "$WORK/handeye.json")"
		whole=$((whole + 1))
	fi
	if [ -e "$WORK/handeye.json.bak" ]; then
		jq -e '.format == "endocal-handeye-1"' "$WORK/handeye.json.bak" >/dev/null || fail "torn backup after SIGKILL $i"
	fi
done
[ "$whole" -ge 1 ] || fail "no calibration was ever saved in $kills rounds"
dm_daemon_start
dm_wait '.has_result == true' 10 || fail "the file left by the kills did not load"
dm_daemon_stop
dm_sim_stop
echo "faults: tracker restart kept $n_lost pairs and resumed to $n_after (X $rot deg, $trans mm); camera stall reported and recovered; $kills SIGKILLs, handeye.json whole every time ($whole present)"
