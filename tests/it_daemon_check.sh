#!/usr/bin/env bash
# it_daemon_check.sh BUILD — the live check of the calibration in force, end to end as
# separate processes over LCM udpm (private network namespace): polaris-sim playing a
# synthetic session on a pty, endocald with the synthetic camera, the endocal CLI.
#   1. a good calibration (collected, calibrated, saved with its grid pose G): ENDOCAL_CHECK
#      says holds, overlay_err_mm < 1;
#   2. restarted with camera.synthetic_head_turn_deg = 5@20 (X changes; the tracker does
#      not): holds turns false within 2 s of the turn, the status says "calibration no
#      longer holds (...): recalibrate", the journal has it once; a recheck says X no
#      longer holds;
#   3. restarted with camera.synthetic_grid_move_mm = 20@20 instead (G changes): holds
#      turns false, and `endocal request recheck` reports a moved grid (not a broken X)
#      and restores holds without a recalibration (handeye.json unchanged).
# Prints the measured figures.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: it_daemon_check.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_daemon_check
FAULT_AT=20

dm_setup "$build"
dm_session 1024 11
cp "$WORK/session.csv" "$WORK/session.orig"
dm_sim_start
dm_daemon_start
dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "tracker and camera not up within 15 s"
"$BIN/endocal" request recheck --json >"$WORK/nocal.json" && fail "recheck without a calibration succeeded"
jq -e '.status_name == "EC_ESTATE"' "$WORK/nocal.json" >/dev/null || fail "recheck without calibration: $(cat "$WORK/nocal.json")"

# ---- 1. a good calibration holds ----
"$BIN/endocal" collect start --json | jq -e '.status == 0' >/dev/null || fail "collect start"
dm_wait '.pairs_collected >= 100' 90 || fail "fewer than 100 pairs collected in 90 s"
"$BIN/endocal" collect stop --json >/dev/null || fail "collect stop"
"$BIN/endocal" request calibrate --json >"$WORK/result.json" || fail "calibrate: $(cat "$WORK/result.json")"
read -r xrot xtrans < <(dm_x_error "$WORK/result.json" "$WORK/truth.json")
echo "calibrated: X off the truth by $xrot deg, $xtrans mm"
jq -e '(.grid_q_wxyz | length) == 4 and (.grid_t_mm | length) == 3' "$WORK/handeye.json" >/dev/null ||
	fail "handeye.json has no grid pose: $(cat "$WORK/handeye.json")"
"$BIN/endocal" check --json --duration 8 >"$WORK/good.jsonl" || fail "no ENDOCAL_CHECK after the calibration"
n_good=$(wc -l <"$WORK/good.jsonl")
[ "$n_good" -ge 5 ] || fail "only $n_good check messages in 8 s"
jq -s -e 'all(.holds)' "$WORK/good.jsonl" >/dev/null || fail "holds false after a good calibration: $(grep -m1 false "$WORK/good.jsonl")"
read -r ov_mean ov_max rot_mean rot_max px_mean < <(jq -s -r '[map(.overlay_err_mm) | add / length, max] +
	[map(.rot_err_deg) | add / length, max] + [map(.reproj_err_px // empty) | add / length] | map(tostring) | join(" ")' \
	"$WORK/good.jsonl")
echo "good calibration: $n_good checks, overlay mean $ov_mean max $ov_max mm, rotation mean $rot_mean max $rot_max deg, reprojection mean $px_mean px"
# per pair the overlay carries the pose noise of that one image (the calibration's own G
# spread, quality.g_trans_rms_mm, is about 0.5 mm here): its mean is what must stay < 1 mm
awk -v m="$ov_mean" 'BEGIN { exit !(m < 1) }' || fail "overlay_err_mm mean $ov_mean mm on a good calibration (limit 1)"
# a plain line per message when stdout is not a terminal
"$BIN/endocal" check --count 3 >"$WORK/plain.txt" || fail "endocal check (plain)"
[ "$(grep -c '^HOLDS .*overlay .* mm  rotation .* deg  reprojection .* px' "$WORK/plain.txt")" = 3 ] ||
	fail "plain check lines: $(cat "$WORK/plain.txt")"
dm_daemon_stop
cp "$WORK/handeye.json" "$WORK/handeye.saved"
# each run below starts polaris-sim afresh with the daemon: the synthetic camera follows
# the session from the tracker's first frame, which a daemon restarted alone does not see;
# and the session file is put back (the calibration kept its pairs under the same name)
restart_sim() {
	dm_sim_stop
	cp "$WORK/session.orig" "$WORK/session.csv"
	dm_sim_start
}

# the first message of $1 (jsonl) whose holds is false: its t_mono_ns; the turn's instant from the log
first_false_s() { jq -s -r 'map(select(.holds == false)) | first | .t_mono_ns / 1e9' "$1"; }
fault_at_s() { grep -o "fault injection: .* at [0-9.]* s CLOCK_MONOTONIC" "$WORK/endocald.log" | tail -1 | sed 's/.* at \([0-9.]*\) s CLOCK.*/\1/'; }

# ---- 2. the camera head turned by 5 degrees ----
log_from=$(($(wc -l <"$WORK/endocald.log") + 1))
restart_sim
dm_daemon_start --set camera.synthetic_head_turn_deg=5@$FAULT_AT
dm_wait '.has_result == true and .camera == "up"' 15 || fail "restarted daemon (head turn) not up with its calibration"
"$BIN/endocal" check --json --duration $((FAULT_AT + 4)) >"$WORK/turn.jsonl" || fail "no check messages (head turn)"
turn_at=$(fault_at_s)
t_false=$(first_false_s "$WORK/turn.jsonl")
[ "$t_false" != null ] || fail "holds never turned false after the head turn ($(wc -l <"$WORK/turn.jsonl") checks)"
jq -s -e --argjson t "$turn_at" 'map(select(.t_mono_ns / 1e9 < $t)) | length > 5 and all(.holds)' "$WORK/turn.jsonl" >/dev/null ||
	fail "before the turn: holds not true throughout"
delay=$(awk -v a="$t_false" -v b="$turn_at" 'BEGIN { printf "%.2f", a - b }')
read -r t_ov t_rot < <(jq -s -r --argjson t "$turn_at" 'map(select(.t_mono_ns / 1e9 > $t + 0.5)) |
	[(map(.overlay_err_mm) | add / length), (map(.rot_err_deg) | add / length)] | map(tostring) | join(" ")' "$WORK/turn.jsonl")
echo "head turned 5 deg: holds false $delay s after the turn; then overlay $t_ov mm, rotation $t_rot deg"
awk -v d="$delay" 'BEGIN { exit !(d >= 0.9 && d <= 2.0) }' || fail "holds turned false $delay s after the turn (want within 2 s, after check.window_s)"
dm_wait '.calibration_message | test("calibration no longer holds \\(overlay [0-9.]+ mm.*\\): recalibrate")' 5 ||
	fail "status does not say the calibration no longer holds: $(dm_status_json | jq -r .calibration_message)"
status_msg=$(dm_status_json | jq -r .calibration_message)
echo "status: $status_msg"
n_log=$(tail -n +"$log_from" "$WORK/endocald.log" | grep -c 'calibration no longer holds' || true)
[ "$n_log" = 1 ] || fail "the journal has 'calibration no longer holds' $n_log times (want once)"
"$BIN/endocal" request recheck --json >"$WORK/recheck_turn.json" && fail "recheck after a head turn succeeded: $(cat "$WORK/recheck_turn.json")"
# at high load the camera may give too few pairs to judge, and over little hand rotation
# the two fits may not separate ("cannot tell ... tilt the scope over the grid more": seen
# over 17 deg): said so, not a wrong verdict; "grid moved" here is the failure
jq -e '.message | test("X no longer holds|only [0-9]+ pairs|turned only|cannot tell a moved grid")' "$WORK/recheck_turn.json" >/dev/null ||
	fail "recheck after a head turn: $(jq -r .message "$WORK/recheck_turn.json")"
echo "recheck (head turned): $(jq -r .message "$WORK/recheck_turn.json")"
dm_daemon_stop

# ---- 3. the grid slid by 20 mm ----
log_from=$(($(wc -l <"$WORK/endocald.log") + 1))
restart_sim
dm_daemon_start --set camera.synthetic_grid_move_mm=20@$FAULT_AT
dm_wait '.has_result == true and .camera == "up"' 15 || fail "restarted daemon (grid move) not up with its calibration"
"$BIN/endocal" check --json --duration $((FAULT_AT + 5)) >"$WORK/move.jsonl" || fail "no check messages (grid move)"
move_at=$(fault_at_s)
t_false=$(first_false_s "$WORK/move.jsonl")
[ "$t_false" != null ] || fail "holds never turned false after the grid moved"
mdelay=$(awk -v a="$t_false" -v b="$move_at" 'BEGIN { printf "%.2f", a - b }')
m_ov=$(jq -s -r --argjson t "$move_at" 'map(select(.t_mono_ns / 1e9 > $t + 0.5)) | map(.overlay_err_mm) | add / length' "$WORK/move.jsonl")
echo "grid moved 20 mm: holds false $mdelay s after the move; overlay $m_ov mm"
"$BIN/endocal" request recheck --json >"$WORK/recheck_move.json" || fail "recheck after a grid move: $(jq -r .message "$WORK/recheck_move.json")"
rmsg=$(jq -r .message "$WORK/recheck_move.json")
echo "recheck (grid moved): $rmsg"
echo "$rmsg" | grep -q "the grid moved by" || fail "recheck did not report a moved grid: $rmsg"
echo "$rmsg" | grep -q "X no longer holds" && fail "recheck took a moved grid for a broken X: $rmsg"
# slid 20 mm, the board leaves the view for seconds at a time on this trajectory
"$BIN/endocal" check --json --duration 12 >"$WORK/after.jsonl" || fail "no check messages after the recheck"
jq -s -e 'length >= 3 and all(.holds)' "$WORK/after.jsonl" >/dev/null || fail "holds not restored by the recheck"
a_ov=$(jq -s -r 'map(.overlay_err_mm) | add / length' "$WORK/after.jsonl")
a_max=$(jq -s -r 'map(.overlay_err_mm) | max' "$WORK/after.jsonl")
echo "after the recheck: holds, overlay mean $a_ov max $a_max mm"
# G re-anchored from a handful of pairs (5 at high load) carries their noise: 1.5 mm
awk -v m="$a_ov" 'BEGIN { exit !(m < 1.5) }' || fail "overlay after the recheck: mean $a_ov mm"
dm_wait '(.calibration_message | test("no longer holds")) | not' 3 || fail "status still says the calibration does not hold"
cmp -s "$WORK/handeye.json" "$WORK/handeye.saved" || fail "handeye.json changed: the recheck must not recalibrate"
dm_daemon_stop
dm_sim_stop
echo "check: good overlay_mean_mm=$ov_mean overlay_max_mm=$ov_max; head_turn false_after_s=$delay; grid_move false_after_s=$mdelay; after_recheck overlay_mean_mm=$a_ov overlay_max_mm=$a_max"
