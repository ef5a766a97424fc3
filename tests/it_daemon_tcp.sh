#!/usr/bin/env bash
# it_daemon_tcp.sh BUILD — the cart with an Ethernet tracker (a Polaris Vega's link):
# endocald with serial.transport = tcp against `polaris-sim --tcp` on loopback (in a
# private network namespace), the synthetic camera rendering the same session, the CLI
# over LCM udpm. The same session is calibrated through the pty first (as
# it_daemon_e2e.sh), then through TCP: the TCP result must be within the tolerance of
# the truth and as accurate as the pty one (within 0.1 deg and 0.5 mm of its error).
# Along the way the emulator drops the connection (--drop-conn), raises "temperature out
# of range" (--sys-bits) and takes the tool out of the volume (--out-of-volume); the
# daemon reconnects by itself and `endocal status` shows the tracker health: transport,
# reconnects, frames lost while down, the system bits and the per-tool counts.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: it_daemon_tcp.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_daemon_tcp
ROT_TOL_DEG=0.5
TRANS_TOL_MM=2.0

dm_setup "$build"
dm_session 1024 11
# the daemon keeps the calibrated pairs in state_dir/session.csv ($WORK): the emulator of
# the second run must play the synthetic session, not those
cp "$WORK/session.csv" "$WORK/synth-session.csv"
cat >"$WORK/endocald.conf" <<CONF
sync.latency_ms = 0
CONF
DM_CONFIG=$WORK/endocald.conf

# one calibration: collect 100 pairs, calibrate; sets ROT, TRANS, PAIRS (no subshell:
# the EXIT trap must stay with the script)
calibrate_once() { # label
	"$BIN/endocal" collect start --json | jq -e '.status == 0' >/dev/null || fail "$1: collect start"
	dm_wait '.pairs_collected >= 100' 90 || fail "$1: fewer than 100 pairs collected in 90 s"
	"$BIN/endocal" collect stop --json >"$WORK/stop.json" || fail "$1: collect stop"
	# the offset taken as configured (0): the synthetic camera follows polaris-sim's motion
	# after the TCP reconnect too (its motion starts at the first frame the driver sees;
	# it started at TSTART's tick before, one frame off here: 0.75 deg)
	"$BIN/endocal" request calibrate --json >"$WORK/result-$1.json" || fail "$1: calibrate: $(cat "$WORK/result-$1.json")"
	read -r ROT TRANS < <(dm_x_error "$WORK/result-$1.json" "$WORK/truth.json")
	PAIRS=$(jq -r .pairs "$WORK/stop.json")
}

echo "== through the pty (reference)"
dm_sim_start
dm_daemon_start
dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "pty: tracker and camera not up within 15 s"
calibrate_once pty
rot_pty=$ROT trans_pty=$TRANS pairs_pty=$PAIRS
echo "pty: $pairs_pty pairs, rotation error $rot_pty deg, translation error $trans_pty mm"
dm_daemon_stop
dm_sim_stop
rm -f "$WORK/handeye.json"
cp "$WORK/synth-session.csv" "$WORK/session.csv"

echo "== through TCP (a Vega's link)"
"$BIN/polaris-sim" --session "$WORK/synth-session.csv" --tcp 127.0.0.1:0 --quiet --drop-conn 4 \
	--sys-bits 6:2:200 --out-of-volume 9:1 >"$WORK/sim.out" 2>>"$WORK/sim.log" &
SIM_PID=$!
for _ in $(seq 100); do addr=$(sed -n 's/^tcp: //p' "$WORK/sim.out"); [ -n "$addr" ] && break; sleep 0.05; done
[ -n "$addr" ] || fail "polaris-sim --tcp did not listen"
dm_daemon_start --set serial.transport=tcp --set serial.port="$addr" --set serial.break_pidfile=
dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "tcp: tracker and camera not up within 15 s"
dm_wait '.tracker_health.transport == "tcp" and .tracker_health.state == "TRACKING"' 5 ||
	fail "tcp: no tracker health saying TRACKING over tcp"
# the dropped connection (at 4 s of tracking): back by itself
dm_wait '.tracker_health.reconnects >= 1 and .tracker_health.state == "TRACKING" and .tracker == "up"' 20 ||
	fail "tcp: no reconnection after --drop-conn: $(dm_status_json | jq -c .tracker_health)"
# temperature out of range for 2 s from 6 s, the tool out of the volume for 1 s from 9 s
dm_wait '.tracker_health.system_bit_frames.temperature_out_of_range > 0 and .tracker_health.tools[0].out_of_volume > 0' 20 ||
	fail "tcp: health did not show the temperature bit and the out-of-volume tool: $(dm_status_json | jq -c .tracker_health)"
h=$(dm_status_json | jq -c .tracker_health)
echo "health: $(echo "$h" | jq -c '{state, transport, port, mode, baud, reconnects, frames_lost, frames_lost_stalled, frames_lost_down, temp: .system_bit_frames.temperature_out_of_range, tool0: .tools[0] | {tool_id, valid, missing, out_of_volume}}')"
# at most the frames of each window (2 s, 1 s at 60 Hz; fewer when the loaded machine
# loses some), the out-of-volume samples MISSING
echo "$h" | jq -e '.frames_lost_down > 0 and .baud == 0 and .tools[0].tool_id == "scope" and
	(.system_bit_frames.temperature_out_of_range | . > 0 and . <= 122) and
	(.tools[0].out_of_volume | . > 0 and . <= 61) and .tools[0].missing >= .tools[0].out_of_volume and
	.system_bit_frames.too_much_infrared == 0' >/dev/null ||
	fail "tcp: health figures: $h"
"$BIN/endocal" status >"$WORK/status.txt" || fail "tcp: endocal status"
grep -q '^tracker link TRACKING, tcp 127.0.0.1:' "$WORK/status.txt" || fail "status text: $(cat "$WORK/status.txt")"
grep -q 'temperature_out_of_range' "$WORK/status.txt" || fail "status text has no temperature line: $(cat "$WORK/status.txt")"
sed -n '/^tracker link/,$p' "$WORK/status.txt"

calibrate_once tcp
rot_tcp=$ROT trans_tcp=$TRANS pairs_tcp=$PAIRS
echo "tcp: $pairs_tcp pairs, rotation error $rot_tcp deg, translation error $trans_tcp mm"
awk -v r="$rot_tcp" -v t="$trans_tcp" -v rt=$ROT_TOL_DEG -v tt=$TRANS_TOL_MM 'BEGIN { exit !(r < rt && t < tt) }' ||
	fail "tcp: X off the truth: $rot_tcp deg, $trans_tcp mm (tolerance $ROT_TOL_DEG deg, $TRANS_TOL_MM mm)"
awk -v r="$rot_tcp" -v t="$trans_tcp" -v rp="$rot_pty" -v tp="$trans_pty" 'BEGIN { exit !(r <= rp + 0.1 && t <= tp + 0.5) }' ||
	fail "tcp less accurate than the pty: $rot_tcp vs $rot_pty deg, $trans_tcp vs $trans_pty mm"
dm_daemon_stop
[ "$DM_RC" = 0 ] || fail "endocald exit status $DM_RC after SIGTERM"
dm_sim_stop
echo "daemon-tcp: pty rot_err_deg=$rot_pty trans_err_mm=$trans_pty; tcp rot_err_deg=$rot_tcp trans_err_mm=$trans_tcp"
