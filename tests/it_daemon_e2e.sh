#!/usr/bin/env bash
# it_daemon_e2e.sh BUILD — the cart end to end as separate processes over LCM udpm (in a
# private network namespace): polaris-sim playing a synthetic session on a pty,
# endocald with the synthetic camera rendering the same session, the endocal CLI.
# Checks: tracker and camera come up; a collection gets pairs; `request calibrate`
# returns X within 0.5 degrees and 2 mm of the truth; handeye.json is valid JSON with
# the same X; a restarted daemon loads and republishes it; SIGTERM stops the daemon
# within 1 s with exit status 0, also while a calibration runs; SIGHUP reloads a live
# key (latency) from the file.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: it_daemon_e2e.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_daemon_e2e
ROT_TOL_DEG=0.5
TRANS_TOL_MM=2.0

dm_setup "$build"
dm_session 1024 11
cat >"$WORK/endocald.conf" <<CONF
# written by it_daemon_e2e.sh
sync.latency_ms = 0
CONF
DM_CONFIG=$WORK/endocald.conf
dm_sim_start
dm_daemon_start
dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "tracker and camera not up within 15 s"
dm_status_json | jq -e '.has_result == false and .pairs_collected == 0' >/dev/null || fail "fresh daemon state"

# a calibration before any pair is refused with a reason
"$BIN/endocal" request calibrate --json >"$WORK/early.json" && fail "calibrate with no pairs succeeded"
jq -e '.status_name == "EC_ESTATE" and (.message | test("pairs"))' "$WORK/early.json" >/dev/null ||
	fail "early calibrate: $(cat "$WORK/early.json")"
"$BIN/endocal" result --json >"$WORK/none.json" && fail "result without calibration succeeded"
jq -e '.status_name == "EC_ENOTFOUND"' "$WORK/none.json" >/dev/null || fail "no-result answer: $(cat "$WORK/none.json")"

"$BIN/endocal" collect start --json | jq -e '.status == 0' >/dev/null || fail "collect start"
# 100 pairs for the accuracy check; waited for, not timed: at load 8 on 2 cores the
# synthetic camera renders and detects 6 images a second instead of 15 (70 pairs in 12 s)
dm_wait '.pairs_collected >= 100' 90 || fail "fewer than 100 pairs collected in 90 s"
"$BIN/endocal" collect stop --json >"$WORK/stop.json" || fail "collect stop"
pairs=$(jq -r .pairs "$WORK/stop.json")
[ "$pairs" -ge 100 ] || fail "only $pairs pairs after collect stop"

"$BIN/endocal" request calibrate --json >"$WORK/result.json" || fail "calibrate: $(cat "$WORK/result.json")"
read -r rot trans < <(dm_x_error "$WORK/result.json" "$WORK/truth.json")
echo "calibrated on $pairs pairs: rotation error $rot deg, translation error $trans mm"
awk -v r="$rot" -v t="$trans" -v rt=$ROT_TOL_DEG -v tt=$TRANS_TOL_MM 'BEGIN { exit !(r < rt && t < tt) }' ||
	fail "X off the truth: $rot deg, $trans mm (tolerance $ROT_TOL_DEG deg, $TRANS_TOL_MM mm)"

# the saved file: valid JSON, the same X, the metadata
jq -e . "$WORK/handeye.json" >/dev/null || fail "handeye.json is not valid JSON"
jq -e '.format == "endocal-handeye-1" and .tool_id == "scope" and .camera_id == "endoscope" and .pairs_used > 0' \
	"$WORK/handeye.json" >/dev/null || fail "handeye.json metadata: $(cat "$WORK/handeye.json")"
jq -n -e --slurpfile a "$WORK/handeye.json" --slurpfile b "$WORK/result.json" \
	'[range(0;4) | ($a[0].q_wxyz[.] - $b[0].q_wxyz[.]) | fabs] | max < 1e-12' >/dev/null ||
	fail "handeye.json X differs from the published X"
[ -s "$WORK/session.csv" ] || fail "the calibrated pairs were not kept in session.csv"

# SIGHUP: a live key from the file
sed -i 's/^sync.latency_ms = 0$/sync.latency_ms = 4.5/' "$WORK/endocald.conf"
kill -HUP "$DM_PID"
dm_wait '.latency_ns == 4500000' 5 || fail "SIGHUP did not apply sync.latency_ms"

# SIGTERM within a second, exit 0
dm_daemon_stop
[ "$DM_RC" = 0 ] || fail "endocald exit status $DM_RC after SIGTERM"
[ "$DM_STOP_MS" -le 1000 ] || fail "SIGTERM took $DM_STOP_MS ms"
stop_ms=$DM_STOP_MS
echo "SIGTERM: stopped in $stop_ms ms"

# a new daemon republishes the saved calibration
dm_daemon_start
dm_wait '.has_result == true' 10 || fail "restarted daemon did not load handeye.json"
"$BIN/endocal" result --json >"$WORK/again.json" || fail "result after restart: $(cat "$WORK/again.json")"
jq -n -e --slurpfile a "$WORK/again.json" --slurpfile b "$WORK/result.json" \
	'$a[0].has_x and ([range(0;4) | ($a[0].q_wxyz[.] - $b[0].q_wxyz[.]) | fabs] | max < 1e-12)' >/dev/null ||
	fail "republished X differs"

# SIGTERM while a calibration runs: the job is abandoned, not waited for; the stop is
# still clean and within a second, and handeye.json is whole (old or new)
"$BIN/endocal" collect start --json >/dev/null || fail "collect start (second daemon)"
# enough pairs that the job (all motions, 1024 cells) outlasts the way to SIGTERM
dm_wait '.pairs_collected >= 100' 90 || fail "second collection: fewer than 100 pairs in 90 s"
log_from=$(($(wc -l <"$WORK/endocald.log") + 1))   # this daemon's lines only (the log is shared)
"$BIN/endocal" request calibrate --select all --motions 1024 --theta-t 0.001 --timeout 30 --json \
	>"$WORK/abandoned.json" 2>/dev/null &
cal_pid=$!
# the status comes at 1 Hz, less often than the job lasts: wait for the log line instead
for _ in $(seq 100); do tail -n +"$log_from" "$WORK/endocald.log" | grep -q 'calibrating on' && break; sleep 0.02; done
dm_daemon_stop
wait "$cal_pid" 2>/dev/null || true
[ "$DM_RC" = 0 ] || fail "endocald exit status $DM_RC after SIGTERM during a calibration"
[ "$DM_STOP_MS" -le 1000 ] || fail "SIGTERM during a calibration took $DM_STOP_MS ms"
if tail -n +"$log_from" "$WORK/endocald.log" | grep -q 'abandoned by the stop'; then
	echo "SIGTERM during a calibration: abandoned, stopped in $DM_STOP_MS ms"
else
	echo "note: the calibration had ended before SIGTERM (stopped in $DM_STOP_MS ms)"
fi
jq -e '.format == "endocal-handeye-1"' "$WORK/handeye.json" >/dev/null || fail "handeye.json after SIGTERM mid-calibration"
dm_sim_stop
echo "e2e: rot_err_deg=$rot trans_err_mm=$trans pairs=$pairs stop_ms=$stop_ms"
