#!/usr/bin/env bash
# it_daemon_ethz.sh BUILD — the live time offset on real data: the first half of the ethz
# prime_sense_1 recording (tests/data: Vicon 100 Hz, camera ~22 Hz, unsynchronized)
# replayed through the real processes. polaris-sim plays the recorded Vicon stream as its
# tool's trajectory (--trajectory); endocald's synthetic camera renders a chessboard at
# the recorded camera poses (camera.synthetic_eye_stream) and finds them again with the
# grid detector; `endocal request calibrate --estimate-offset` then estimates the offset
# with X from the daemon's own logs. Checked against the offline path (`endocal
# calibrate --hand --eye --estimate-offset`) on the very streams played: the offset
# within three combined sd (plus DRIFT_MS) of it, the G spread with it lower than the
# same collection's at offset 0 (sync.latency_ms), and within GS_TOL of the offline
# spread. About 45 s (34 s of them the recording played).
#
# The recording's target is not ours: the board (7x4 inner corners, 100 mm squares) is
# placed in the recording's grid plane, flipped to face the camera and centred on the
# mean point the camera looks at, so the camera poses become T_camera_from_board (a
# fixed change of the grid frame: X and the offset are the recording's, G moves). The
# camera model is a wide, small one (f = 150 px at 320x240: cheap to render and search on
# a loaded machine) so the board stays in view over the 0.56-1.44 m the recording spans.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: it_daemon_ethz.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_daemon_ethz
PLAY_S=34      # session seconds played: the recording's first half
DRIFT_MS=2.0   # the recording's offset moves by this much between subsets of the span played
GS_TOL=0.25    # relative difference of the G spreads (the detector misses some of the recorded views,
	       # most often the hard ones: the live spread came out 13% lower)

dm_setup "$build"
d=$here/data/ethz-prime-sense-1
vicon=$d/2017-04-09-18-13-10_vicon_prime_sense.csv
cam=$d/2017-04-09-18-13-10_W_camera_rgb_image_raw.csv
t0=$(head -1 "$vicon" | cut -d, -f1)
# the Vicon stream (t, x, y, z m, qx, qy, qz, qw) as the project's stamped CSV (mm, w
# first) and as polaris-sim's trajectory, session time from its first stamp; a repeated
# stamp (printed to 10 ms) keeps its first pose
awk -F', *' -v t0="$t0" -v h="$WORK/hand.csv" -v tr="$WORK/traj.csv" '
	BEGIN { print "t,x,y,z,qw,qx,qy,qz" >h; print "t,tool,qw,qx,qy,qz,x,y,z" >tr }
	$1 != last { last = $1; t = $1 - t0
		printf "%.6f,%.9f,%.9f,%.9f,%.12f,%.12f,%.12f,%.12f\n", t, $2 * 1000, $3 * 1000, $4 * 1000, $8, $5, $6, $7 >h
		printf "%.6f,0,%.12f,%.12f,%.12f,%.12f,%.9f,%.9f,%.9f\n", t, $8, $5, $6, $7, $2 * 1000, $3 * 1000, $4 * 1000 >tr }' \
	"$vicon"
# the camera poses T_grid_from_camera -> T_camera_from_board, where the board frame B sits
# in the recording's grid frame W as p_W = Rx(180 deg) p_B + (bx, by, 0): the board's
# centre (240, 150) mm lands on (31, 268) mm, where the camera's axis meets the grid
# plane on average. T_BC = (q_x180 q_WC, Rx(180) (t_WC - b)), then inverted.
awk -F', *' -v t0="$t0" -v end="$PLAY_S" -v bx=-269 -v by=418 '
	BEGIN { print "t,x,y,z,qw,qx,qy,qz" }
	{ t = $1 - t0; if (t > end) exit
	  w = -$5; x = $8; y = -$7; z = $6                       # q_BC = (0,1,0,0) (qw,qx,qy,qz)
	  vx = $2 * 1000 - bx; vy = -($3 * 1000 - by); vz = -$4 * 1000   # t_BC
	  x = -x; y = -y; z = -z                                 # q_CB = conj(q_BC)
	  cx = y * vz - z * vy; cy = z * vx - x * vz; cz = x * vy - y * vx   # t_CB = -R(q_CB) t_BC
	  cx *= 2; cy *= 2; cz *= 2
	  rx = vx + w * cx + (y * cz - z * cy); ry = vy + w * cy + (z * cx - x * cz); rz = vz + w * cz + (x * cy - y * cx)
	  printf "%.6f,%.6f,%.6f,%.6f,%.12f,%.12f,%.12f,%.12f\n", t, -rx, -ry, -rz, w, x, y, z }' "$cam" |
	# the poses the camera can show: those with a neighbour within 50 ms (it interpolates
	# across shorter gaps only: camera.synthetic_eye_stream), so both paths see the same
	awk -F, 'NR == 1 { print; next } { t[NR] = $1; l[NR] = $0 } END {
		for (k = 2; k <= NR; k++) if ((k > 2 && t[k] - t[k - 1] <= 0.05) || (k < NR && t[k + 1] - t[k] <= 0.05)) print l[k] }' \
	>"$WORK/eye.csv"
n_eye=$(($(wc -l <"$WORK/eye.csv") - 1))
cat >"$WORK/wide.yml" <<'EOF'
%YAML:1.0
---
image_width: 320
image_height: 240
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 150., 0., 159.5, 0., 150., 119.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
EOF

# the offline path on the same streams
lift="--accept-g-spread 1000 --accept-trans 1000 --accept-rot 90"
"$BIN/endocal" calibrate --hand "$WORK/hand.csv" --eye "$WORK/eye.csv" --estimate-offset --select temporal --json $lift \
	>"$WORK/off.json" || fail "offline calibrate --estimate-offset: $(cat "$WORK/off.json")"
"$BIN/endocal" calibrate --hand "$WORK/hand.csv" --eye "$WORK/eye.csv" --offset-ms 0 --select temporal --json $lift \
	>"$WORK/off0.json" || fail "offline calibrate --offset-ms 0"
off_ms=$(jq .time_offset_ms "$WORK/off.json")
echo "offline ($n_eye camera poses over $PLAY_S s): $(jq -c '{time_offset_ms, time_offset_sd_ms, G_mm: .quality.G_spread_trans_rms_mm, G_deg: .quality.G_spread_rot_rms_deg}' "$WORK/off.json"); offset 0: G $(jq .quality.G_spread_trans_rms_mm "$WORK/off0.json") mm"

# live: the same streams played
DM_SEED=1
DM_FRAMES=300
DM_SIM_TRAJECTORY=$WORK/traj.csv
dm_sim_start
dm_daemon_start --set camera.synthetic_eye_stream="$WORK/eye.csv" --set camera.intrinsics="$WORK/wide.yml" \
	--set board.size=7x4 --set board.square_mm=100 --set synth.fps=30 --set synth.noise=2 \
	--set calib.accept_g_spread_mm=1000 --set calib.accept_trans_mm=1000 --set calib.accept_rot_deg=90
dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "tracker and camera not up within 15 s"
t_up=$(date +%s)
"$BIN/endocal" collect start --json | jq -e '.status == 0' >/dev/null || fail "collect start"
# the recorded camera poses end at PLAY_S (the board is out of view after): collect until then
left=$((PLAY_S + 1 - ($(date +%s) - t_up)))
[ "$left" -le 0 ] || sleep "$left"
"$BIN/endocal" collect stop --json >"$WORK/stop.json" || fail "collect stop"
echo "camera: $(dm_status_json | jq -c '{camera_frames, drops_no_grid, pairs, drops_too_fast, pairs_collected}')"
"$BIN/endocal" request calibrate --estimate-offset --json >"$WORK/cal.json" ||
	fail "request calibrate --estimate-offset: $(cat "$WORK/cal.json")"
jq -c '{message, latency_ns}' "$WORK/cal.json"
cp "$WORK/handeye.json" "$WORK/handeye-est.json"
# the same collection calibrated at the configured offset 0 (sync.latency_ms)
"$BIN/endocal" request calibrate --json >"$WORK/cal0.json" || fail "request calibrate: $(cat "$WORK/cal0.json")"
jq -e '.latency_ns == 0' "$WORK/cal0.json" >/dev/null || fail "the plain calibration used $(jq .latency_ns "$WORK/cal0.json") ns"
live_ms=$(jq '.latency_ns / 1e6' "$WORK/cal.json")
live_sd=$(jq -r '.message | capture("sd (?<sd>[0-9.]+)").sd' "$WORK/cal.json")
off_sd=$(jq .time_offset_sd_ms "$WORK/off.json")
g_live=$(jq .quality.g_trans_rms_mm "$WORK/handeye-est.json")
g_live0=$(jq .quality.g_trans_rms_mm "$WORK/handeye.json")
g_off=$(jq .quality.G_spread_trans_rms_mm "$WORK/off.json")
g_zero=$(jq .quality.G_spread_trans_rms_mm "$WORK/off0.json")
echo "offset: live $live_ms ms (sd $live_sd), offline $off_ms ms (sd $off_sd)"
echo "G spread: live $g_live mm (offset 0: $g_live0 mm), offline $g_off mm (offset 0: $g_zero mm)"
# the two estimates see the same recording through different frames (the live camera
# renders at its own instants, skips frames under load, and the detector misses some
# views), and the recording's own offset moves within the span played (the clocks drift
# ~120 ppm: offline, 0-17 s gives -23.0 ms, 0-25 s -20.9, 10-34 s -20.1): within three
# of their combined sd plus DRIFT_MS
jq -n -e --argjson a "$live_ms" --argjson b "$off_ms" --argjson sa "$live_sd" --argjson sb "$off_sd" --argjson d $DRIFT_MS \
	'($a - $b | fabs) < 3 * (($sa * $sa + $sb * $sb) | sqrt) + $d' >/dev/null ||
	fail "live offset $live_ms ms (sd $live_sd) against offline $off_ms ms (sd $off_sd)"
jq -n -e --argjson a "$live_ms" '$a < -10 and $a > -30' >/dev/null || fail "live offset $live_ms ms not near the recording's"
jq -n -e --argjson a "$g_live" --argjson z "$g_live0" '$a < $z' >/dev/null ||
	fail "live G spread with the offset estimated $g_live mm is not below offset 0's $g_live0 mm"
jq -n -e --argjson a "$g_live" --argjson b "$g_off" --argjson tol $GS_TOL '($a - $b | fabs) < $tol * $b' >/dev/null ||
	fail "live G spread $g_live mm against offline $g_off mm (tolerance $GS_TOL)"
dm_daemon_stop
echo "$DM_NAME: ok"
