#!/usr/bin/env bash
# it_daemon_timeoffset.sh BUILD — the live time offset through the real processes
# (polaris-sim on a pty, endocald with the synthetic camera, the endocal CLI over LCM in
# a private network namespace): after a few seconds of collection, `request latency`
# and `request calibrate --estimate-offset` use the same estimator and agree; the
# calibration's answer and handeye.json carry the offset it used, and X is within
# 0.5 deg and 2 mm of the truth.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: it_daemon_timeoffset.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_daemon_timeoffset
ROT_TOL_DEG=0.5
TRANS_TOL_MM=2.0

dm_setup "$build"
dm_session 1024 11
dm_sim_start
dm_daemon_start
dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "tracker and camera not up within 15 s"
"$BIN/endocal" collect start --json | jq -e '.status == 0' >/dev/null || fail "collect start"
dm_wait '.pairs_collected >= 100' 120 || fail "fewer than 100 pairs collected in 120 s"
"$BIN/endocal" collect stop --json >/dev/null || fail "collect stop"

"$BIN/endocal" request latency --json >"$WORK/lat.json" || fail "request latency: $(cat "$WORK/lat.json")"
"$BIN/endocal" request calibrate --estimate-offset --json >"$WORK/cal.json" ||
	fail "request calibrate --estimate-offset: $(cat "$WORK/cal.json")"
jq -c '{message, latency_ns}' "$WORK/lat.json" "$WORK/cal.json"
jq -e '.message | test("time offset estimated with X")' "$WORK/cal.json" >/dev/null || fail "no offset in the answer"
# the same estimator: the coarse latency and the joint offset agree within a tracker period
jq -n -e --slurpfile l "$WORK/lat.json" --slurpfile c "$WORK/cal.json" \
	'(($l[0].latency_ns - $c[0].latency_ns) | fabs) < 17000000' >/dev/null ||
	fail "latency $(jq .latency_ns "$WORK/lat.json") and calibration offset $(jq .latency_ns "$WORK/cal.json") disagree"
jq -n -e --slurpfile h "$WORK/handeye.json" --slurpfile c "$WORK/cal.json" '$h[0].latency_ns == $c[0].latency_ns' \
	>/dev/null || fail "handeye.json latency_ns $(jq .latency_ns "$WORK/handeye.json") is not the offset used"
read -r rot trans < <(dm_x_error "$WORK/cal.json" "$WORK/truth.json")
echo "calibrated with the offset estimated: rotation error $rot deg, translation error $trans mm"
awk -v r="$rot" -v t="$trans" -v rt=$ROT_TOL_DEG -v tt=$TRANS_TOL_MM 'BEGIN { exit !(r < rt && t < tt) }' ||
	fail "X off the truth: $rot deg, $trans mm"
dm_daemon_stop
echo "$DM_NAME: ok"
