#!/usr/bin/env bash
# it_timeoffset.sh BUILD — `endocal calibrate --hand H --eye E` as a user runs it: two
# synthetic unsynchronized streams (30 Hz camera, 60 Hz tracker, 33 ms offset) with the
# offset estimated to within 1 ms and reported in text and --json; the whole ethz
# prime_sense_1 recording (tests/data): the offset found, the G spread with it lower
# than with offset 0, and no fixed offset near it lower on both spreads; bad input named
# by file, line and field; a tracker gap refused with its place; too smooth a motion
# refused.
set -eu
build=${1:?usage: it_timeoffset.sh BUILD}
bin=$build/bin/endocal
top=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d /tmp/it_timeoffset.XXXXXX)
trap 'rm -rf "$tmp"' EXIT
fail() { echo "it_timeoffset: $*" >&2; exit 1; }

"$bin" synth --frames 300 --seed 7 --out "$tmp/s.csv" --truth "$tmp/t.json" --time-offset-ms 33 \
	--hand-out "$tmp/h.csv" --eye-out "$tmp/e.csv" >/dev/null || fail "synth --hand-out"
head -1 "$tmp/h.csv" | grep -qx 't,x,y,z,qw,qx,qy,qz' || fail "stream header"
"$bin" calibrate --hand "$tmp/h.csv" --eye "$tmp/e.csv" --estimate-offset --truth "$tmp/t.json" >"$tmp/out.txt" ||
	fail "calibrate --estimate-offset (text)"
grep -q '^time offset (camera stamp - tracker stamp): 3[23]\.[0-9]* ms, sd' "$tmp/out.txt" || fail "no offset line: $(grep offset "$tmp/out.txt")"
"$bin" calibrate --hand "$tmp/h.csv" --eye "$tmp/e.csv" --estimate-offset --truth "$tmp/t.json" --json >"$tmp/o.json" ||
	fail "calibrate --estimate-offset --json"
jq -e '(.time_offset_ms - 33 | fabs) < 1 and .time_offset_sd_ms > 0 and .time_offset_sd_ms < 2 and .time_offset_estimated' \
	"$tmp/o.json" >/dev/null || fail "offset: $(jq -c '{time_offset_ms, time_offset_sd_ms}' "$tmp/o.json")"
jq -e '.rot_err_deg < 0.1 and .trans_err_mm < 0.6 and .quality.G_spread_trans_rms_mm > 0 and .streams.paired == 300' \
	"$tmp/o.json" >/dev/null || fail "X or quality: $(jq -c '{rot_err_deg, trans_err_mm, quality}' "$tmp/o.json")"
# the offset given: used as given; 0 given on a 33 ms session: X measurably worse
"$bin" calibrate --hand "$tmp/h.csv" --eye "$tmp/e.csv" --offset-ms 33 --truth "$tmp/t.json" --json >"$tmp/g.json" || fail "--offset-ms"
jq -e '.time_offset_ms == 33 and .time_offset_sd_ms == 0 and (.time_offset_estimated | not)' "$tmp/g.json" >/dev/null || fail "given offset"
"$bin" calibrate --hand "$tmp/h.csv" --eye "$tmp/e.csv" --truth "$tmp/t.json" --json >"$tmp/z.json" || fail "offset 0"
jq -e --slurpfile o "$tmp/o.json" '.quality.G_spread_rot_rms_deg > 1.5 * $o[0].quality.G_spread_rot_rms_deg' "$tmp/z.json" >/dev/null ||
	fail "offset 0 not worse: $(jq -c .quality "$tmp/z.json")"

# the real recording: ethz prime_sense_1, whole
d=$top/tests/data/ethz-prime-sense-1
H=$d/2017-04-09-18-13-10_vicon_prime_sense.csv
E=$d/2017-04-09-18-13-10_W_camera_rgb_image_raw.csv
# the recording's G spread (~12 mm: a hand-held RGB camera about a metre from the target)
# is beyond the acceptance gate's 5 mm: exit 3, "below limits", with the figures printed;
# the offset and the spreads are what is judged here
eth() {
	"$bin" calibrate --hand "$H" --eye "$E" --format ethz --eye-inverse --select temporal --json "$@"
	local rc=$?
	[ $rc = 0 ] || [ $rc = 3 ]
}
eth --estimate-offset >"$tmp/eo.json" || fail "ethz --estimate-offset"
eth --offset-ms 0 >"$tmp/e0.json" || fail "ethz --offset-ms 0"
jq -c '{time_offset_ms, time_offset_sd_ms, G: .quality.G_spread_trans_rms_mm, Gr: .quality.G_spread_rot_rms_deg}' "$tmp/eo.json"
jq -e '.time_offset_ms < -10 and .time_offset_ms > -30 and .time_offset_sd_ms < 2 and .streams.hand_repeated_stamps == 5' \
	"$tmp/eo.json" >/dev/null || fail "ethz offset: $(jq -c '{time_offset_ms, time_offset_sd_ms, streams}' "$tmp/eo.json")"
jq -e --slurpfile z "$tmp/e0.json" '.quality.G_spread_trans_rms_mm < $z[0].quality.G_spread_trans_rms_mm and
	.quality.G_spread_rot_rms_deg < $z[0].quality.G_spread_rot_rms_deg' "$tmp/eo.json" >/dev/null ||
	fail "ethz: G spread not lower with the offset: $(jq -c .quality "$tmp/eo.json") vs $(jq -c .quality "$tmp/e0.json")"
# the translation and the rotation spread prefer different fixed offsets (-22 and -16 ms,
# docs/calibration.md): no fixed offset may beat the estimate on both
for o in -26 -23 -21 -19 -17 -15 -12; do
	eth --offset-ms $o >"$tmp/eg.json" || fail "ethz --offset-ms $o"
	jq -e --slurpfile e "$tmp/eo.json" '.quality.G_spread_trans_rms_mm < $e[0].quality.G_spread_trans_rms_mm and
		.quality.G_spread_rot_rms_deg < $e[0].quality.G_spread_rot_rms_deg' "$tmp/eg.json" >/dev/null &&
		fail "ethz: offset $o ms beats the estimate on both spreads: $(jq -c .quality "$tmp/eg.json") vs $(jq -c .quality "$tmp/eo.json")"
done

# bad input: file, line, field
printf 't,x,y,z,qw,qx,qy,qz\n0,1,2,3,1,0,0,0\n0.1,1,2,abc,1,0,0,0\n' >"$tmp/bad.csv"
if "$bin" calibrate --hand "$tmp/bad.csv" --eye "$tmp/e.csv" 2>"$tmp/err.txt"; then fail "bad field accepted"; fi
grep -q "bad.csv:3: field 'z'" "$tmp/err.txt" || fail "bad field not named: $(cat "$tmp/err.txt")"
printf 't,x,y,z,qx,qy,qz,qw\n' >"$tmp/hdr.csv"
if "$bin" calibrate --hand "$tmp/hdr.csv" --eye "$tmp/e.csv" 2>"$tmp/err.txt"; then fail "bad header accepted"; fi
grep -q "hdr.csv:1: header" "$tmp/err.txt" || fail "bad header not named: $(cat "$tmp/err.txt")"
if "$bin" calibrate --hand "$tmp/h.csv" --eye "$tmp/e.csv" --offset-ms 3 --estimate-offset 2>/dev/null; then
	fail "--offset-ms with --estimate-offset accepted"
fi
# a tracker gap of 100 ms (six samples removed) under the camera: refused with its place
awk 'NR < 200 || NR > 205' "$tmp/h.csv" >"$tmp/gap.csv"
if "$bin" calibrate --hand "$tmp/gap.csv" --eye "$tmp/e.csv" --offset-ms 33 2>"$tmp/err.txt"; then fail "gap accepted"; fi
grep -q 'gap.csv: gap of 116.7 ms between line 199 .* and line 200 .*exceeds --max-gap-ms 50; the camera pose at .*e.csv line' \
	"$tmp/err.txt" || fail "gap not named: $(cat "$tmp/err.txt")"
"$bin" calibrate --hand "$tmp/gap.csv" --eye "$tmp/e.csv" --offset-ms 33 --max-gap-ms 150 >/dev/null || fail "--max-gap-ms 150"
# too smooth: the tracker at a constant angular speed about one axis, the camera the same
awk -F, 'BEGIN { print "t,x,y,z,qw,qx,qy,qz"; for (j = 0; j < 600; j++) { t = j / 60; a = 0.35 * t;
	printf "%.6f,10,20,30,%.12f,0,0,%.12f\n", t, cos(a / 2), sin(a / 2) } }' /dev/null >"$tmp/sh.csv"
awk -F, 'BEGIN { print "t,x,y,z,qw,qx,qy,qz"; for (k = 0; k < 280; k++) { t = 0.3 + k / 30; a = -0.35 * t;
	printf "%.6f,0,0,100,%.12f,0,0,%.12f\n", t, cos(a / 2), sin(a / 2) } }' /dev/null >"$tmp/se.csv"
if "$bin" calibrate --hand "$tmp/sh.csv" --eye "$tmp/se.csv" --estimate-offset 2>"$tmp/err.txt"; then fail "smooth accepted"; fi
grep -q 'no time offset: the motion is too smooth' "$tmp/err.txt" || fail "smooth: $(cat "$tmp/err.txt")"
echo "it_timeoffset: ok"
