#!/usr/bin/env bash
# it_daemon_progress.sh BUILD — the technician's guidance end to end (issue 8, sections
# 1 and 2) as separate processes over LCM udpm in a private network namespace:
# polaris-sim playing a synthetic session, endocald with the synthetic camera, the CLI.
# Default session, collect.auto_stop = on:
#   ENDOCAL_PROGRESS arrives at 1 Hz +- 20% while collecting; its predicted error falls
#   as pairs accumulate; ready turns true within 60 s of the start; the TRUE error of
#   the estimate of X at that moment is under the acceptance limits; the collection
#   stops by itself once ready has held 2 s, and no progress follows; the calibration
#   of the collection is accepted and saved.
# Roll-only session (synth --motion roll, synth.motion = roll), the same state dir:
#   progress never says ready and its advice names a tilt; calibrate is refused
#   (EC_ENUMERIC or EC_EQUALITY) and handeye.json is unchanged byte for byte.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: it_daemon_progress.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_daemon_progress
READY_WITHIN_S=60

dm_setup "$build"
dm_session 1024 11
dm_sim_start
dm_daemon_start --set collect.auto_stop=on
dm_wait '.tracker == "up" and .camera == "up"' 20 || fail "tracker and camera not up within 20 s"

"$BIN/endocal" watch --channel progress --json --duration 100 >"$WORK/prog.jsonl" &
WATCH_PID=$!
sleep 0.5
"$BIN/endocal" collect start --json | jq -e '.status == 0' >/dev/null || fail "collect start"
t_start=$(date +%s.%N)
dm_wait '.calibration == "collecting"' 5 || fail "status does not say collecting"
# auto-stop: the status leaves "collecting" by itself
dm_wait '.calibration != "collecting"' 95 || fail "the collection did not stop by itself within 95 s"
t_stop=$(date +%s.%N)
sleep 3   # any progress after the stop would arrive in this time
kill "$WATCH_PID" 2>/dev/null || true
wait "$WATCH_PID" 2>/dev/null || true
dm_status_json >"$WORK/stopped.json"
jq -e '.calibration_message | test("auto_stop")' "$WORK/stopped.json" >/dev/null ||
	fail "status after the stop does not say auto_stop: $(jq -r .calibration_message "$WORK/stopped.json")"
n=$(wc -l <"$WORK/prog.jsonl")
[ "$n" -ge 4 ] || fail "only $n progress messages"

# the figures: rate, first ready, the falling error, the true error then
jq -s --slurpfile truth "$WORK/truth.json" --argjson t0 "$t_start" --argjson t1 "$t_stop" '
	def rot_err(a; b): ([range(0;3) | . as $i | range(0;3) | . as $j | a[$i][$j] * b[$i][$j]] | add) as $tr |
		((($tr - 1) / 2) | if . > 1 then 1 elif . < -1 then -1 else . end | acos * 180 / 3.141592653589793);
	def trans_err(a; b): [range(0;3) | (a[.][3] - b[.][3]) | . * .] | add | sqrt;
	. as $m | ($m | length) as $n |
	(($m[$n-1].utime - $m[0].utime) / 1e6 / ($n - 1)) as $period |
	([$m[] | select(.ready)] | first) as $r |
	([$m[] | select(.predicted_trans_err_mm != null)] | first) as $e0 |
	{
		n: $n, period_s: $period, rate_hz: (1 / $period),
		max_gap_s: ([range(1;$n) | ($m[.].utime - $m[.-1].utime) / 1e6] | max),
		first_estimate_pairs: $e0.pairs, first_estimate_mm: $e0.predicted_trans_err_mm,
		ready_pairs: $r.pairs, ready_after_s: (($r.utime / 1e6) - $t0),
		ready_predicted_deg: $r.predicted_rot_err_deg, ready_predicted_mm: $r.predicted_trans_err_mm,
		ready_true_deg: rot_err($r.X_marker_from_camera; $truth[0].X_marker_from_camera),
		ready_true_mm: trans_err($r.X_marker_from_camera; $truth[0].X_marker_from_camera),
		limit_deg: $r.accept_rot_deg, limit_mm: $r.accept_trans_mm,
		after_stop: ([$m[] | select(.utime / 1e6 > $t1 + 1)] | length),
		ready_held_s: ((($m | map(select(.ready)) | last | .utime) - $r.utime) / 1e6),
		last_ready: $m[$n-1].ready, coverage_at_ready: $r.coverage, advice_at_ready: $r.advice,
		estimate_ms_max: ([$m[].estimate_ms] | max)
	}' "$WORK/prog.jsonl" >"$WORK/figures.json" || fail "progress messages unreadable: $(head -3 "$WORK/prog.jsonl")"
echo "progress figures: $(jq -c . "$WORK/figures.json")"
jq -e '.rate_hz >= 0.8 and .rate_hz <= 1.2' "$WORK/figures.json" >/dev/null || fail "progress rate $(jq .rate_hz "$WORK/figures.json") Hz, not 1 Hz +- 20%"
jq -e '.ready_pairs != null' "$WORK/figures.json" >/dev/null || fail "ready never turned true"
jq -e --argjson s $READY_WITHIN_S '.ready_after_s < $s' "$WORK/figures.json" >/dev/null ||
	fail "ready after $(jq .ready_after_s "$WORK/figures.json") s (limit $READY_WITHIN_S s)"
jq -e '.first_estimate_mm > .ready_predicted_mm' "$WORK/figures.json" >/dev/null || fail "the predicted error did not fall"
jq -e '.ready_true_deg < .limit_deg and .ready_true_mm < .limit_mm' "$WORK/figures.json" >/dev/null ||
	fail "true error at the first ready above the limits"
jq -e '.after_stop == 0 and .ready_held_s >= 2' "$WORK/figures.json" >/dev/null || fail "auto-stop: progress after the stop, or ready held < 2 s"
"$BIN/endocal" request calibrate --json >"$WORK/result.json" || fail "calibrate after auto-stop: $(cat "$WORK/result.json")"
jq -e '.status_name == "EC_OK"' "$WORK/result.json" >/dev/null || fail "calibrate: $(cat "$WORK/result.json")"
jq -e '.acceptance.verdict == "accepted"' "$WORK/handeye.json" >/dev/null || fail "handeye.json verdict: $(jq -c .acceptance "$WORK/handeye.json")"
cp "$WORK/handeye.json" "$WORK/handeye.before"
dm_daemon_stop
dm_sim_stop

# the roll-only session, same state dir (handeye.json from above)
DM_SEED=12
"$BIN/endocal" synth --frames 1024 --seed "$DM_SEED" --rate 30 --motion roll --out "$WORK/session.csv" \
	--truth "$WORK/truth.json" >/dev/null || fail "synth --motion roll"
dm_sim_start
dm_daemon_start --set synth.motion=roll
dm_wait '.tracker == "up" and .camera == "up" and .has_result == true' 20 || fail "roll: daemon not up with the saved result"
"$BIN/endocal" watch --channel progress --json --duration 100 >"$WORK/roll.jsonl" &
WATCH_PID=$!
sleep 0.5
"$BIN/endocal" collect start >/dev/null || fail "roll: collect start"
dm_wait '.pairs_collected >= 150' 60 || fail "roll: fewer than 150 pairs in 60 s"
sleep 2
kill "$WATCH_PID" 2>/dev/null || true
wait "$WATCH_PID" 2>/dev/null || true
"$BIN/endocal" collect stop >/dev/null || fail "roll: collect stop"
jq -s '{n: length, ready: ([.[] | select(.ready)] | length), last: .[-1]}' "$WORK/roll.jsonl" >"$WORK/roll.json"
echo "roll progress: $(jq -c '{n, ready, pairs: .last.pairs, coverage: .last.coverage, advice: .last.advice}' "$WORK/roll.json")"
jq -e '.n >= 5 and .ready == 0' "$WORK/roll.json" >/dev/null || fail "roll: ready reported (or too few messages)"
jq -e '.last.advice | test("tilt")' "$WORK/roll.json" >/dev/null || fail "roll: advice does not name a tilt: $(jq -r .last.advice "$WORK/roll.json")"
echo "roll advice seen: $(jq -r .advice "$WORK/roll.jsonl" | sort | uniq -c | tr '\n' ';')"
set +e
"$BIN/endocal" request calibrate --json >"$WORK/roll_result.json"
rc=$?
set -e
echo "roll calibrate: exit $rc, $(jq -r '.status_name + ": " + .message' "$WORK/roll_result.json")"
[ $rc != 0 ] && jq -e '.status_name == "EC_ENUMERIC" or .status_name == "EC_EQUALITY"' "$WORK/roll_result.json" >/dev/null ||
	fail "roll: calibrate not refused: $(cat "$WORK/roll_result.json")"
cmp -s "$WORK/handeye.before" "$WORK/handeye.json" || fail "roll: handeye.json changed"
"$BIN/endocal" result --json | jq -e '.status == 0 and .has_x' >/dev/null || fail "roll: the previous calibration is not in force"
dm_daemon_stop
echo "it_daemon_progress: ok"
