#!/usr/bin/env bash
# it_calibrate.sh BUILD — `endocal calibrate` as a user runs it: a synthetic session
# with its truth (text and --json output, the error within tolerance), the real viking
# recording, malformed input reported with file, line and field and exit status 1, and
# the acceptance gate: a good session is "accepted" (exit 0), a one-second session is
# "below limits" with its reasons (exit 3, the result still printed), a roll-only
# session (`synth --motion roll`) is degenerate (exit 1, the clear error as before).
set -eu
build=${1:?usage: it_calibrate.sh BUILD}
bin=$build/bin/endocal
top=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d /tmp/it_calibrate.XXXXXX)
trap 'rm -rf "$tmp"' EXIT
fail() { echo "it_calibrate: $*" >&2; exit 1; }

"$bin" synth --frames 270 --seed 42 --out "$tmp/s.csv" --truth "$tmp/t.json" >/dev/null || fail "synth"
"$bin" calibrate "$tmp/s.csv" --truth "$tmp/t.json" >"$tmp/out.txt" || fail "calibrate (text)"
grep -q '^X (T_marker_from_camera, mm):' "$tmp/out.txt" || fail "no X in the text output"
grep -q 'error against the truth' "$tmp/out.txt" || fail "no truth error in the text output"
"$bin" calibrate "$tmp/s.csv" --truth "$tmp/t.json" --json >"$tmp/out.json" || fail "calibrate --json"
jq -e '(.X | length == 4 and all(length == 4)) and .X[3] == [0,0,0,1]' "$tmp/out.json" >/dev/null || fail "X not 4x4"
jq -e '.rot_err_deg < 0.1 and .trans_err_mm < 0.6' "$tmp/out.json" >/dev/null ||
	fail "error too large: $(jq -c '{rot_err_deg, trans_err_mm}' "$tmp/out.json")"
jq -e '.motions_used > 250 and .motions_used <= 500 and .method == "cga" and .select == "vq"' "$tmp/out.json" >/dev/null ||
	fail "motions/method: $(jq -c '{motions_used, method, select}' "$tmp/out.json")"
jq -e '.timing_ms | (.motions >= 0 and .gate >= 0 and .select >= 0 and .solve >= 0 and .total > 0)' "$tmp/out.json" >/dev/null ||
	fail "timing_ms"
jq -e '.quality.trans_err_pct >= 0 and .quality.G_spread_trans_rms_mm > 0' "$tmp/out.json" >/dev/null || fail "quality"
for m in tsai opencv-park; do   # (OpenCV 4.6 HORAUD flips by 180 deg on some sessions: bench shows it)
	"$bin" calibrate "$tmp/s.csv" --truth "$tmp/t.json" --method $m --select all --json >"$tmp/$m.json" || fail "--method $m"
	jq -e '.rot_err_deg < 0.5 and .trans_err_mm < 2' "$tmp/$m.json" >/dev/null || fail "--method $m error too large"
done
# --selection is the daemon verb's old spelling of --select: the same run, the same X
"$bin" calibrate "$tmp/s.csv" --method tsai --selection all --json >"$tmp/alias.json" || fail "--selection"
[ "$(jq -c '[.select, .X]' "$tmp/alias.json")" = "$(jq -c '[.select, .X]' "$tmp/tsai.json")" ] ||
	fail "--selection all differs from --select all"

# the real recording, against its stored reference (inverse of calib.left.handeye.txt)
# 10 frames: computed and printed, but too few for the acceptance gate (exit 3)
set +e
"$bin" calibrate --viking "$top/tests/data/sksurgery-viking-18_36_09" --frames 10 --json >"$tmp/v.json" 2>"$tmp/v.err"
rc=$?
set -e
[ $rc = 3 ] && jq -e '.verdict == "below limits" and (.verdict_reasons | test("inlier frames < 60"))' "$tmp/v.json" >/dev/null ||
	fail "viking: exit $rc, $(jq -c '{verdict, verdict_reasons}' "$tmp/v.json")"
jq -e '.motions_used >= 10 and .frames == 10' "$tmp/v.json" >/dev/null || fail "viking motions"

# malformed input: file, line and field named; nothing printed on stdout; exit 1
head -n 20 "$tmp/s.csv" >"$tmp/bad.csv"
sed -i '7s/^\([^,]*\),[^,]*,/\1,abc,/' "$tmp/bad.csv"
set +e
"$bin" calibrate "$tmp/bad.csv" >"$tmp/bad.out" 2>"$tmp/bad.err"
rc=$?
set -e
[ $rc = 1 ] || fail "malformed CSV: exit $rc, expected 1"
[ ! -s "$tmp/bad.out" ] || fail "malformed CSV: something printed on stdout"
grep -q "bad.csv" "$tmp/bad.err" && grep -q "7" "$tmp/bad.err" && grep -q "hx" "$tmp/bad.err" ||
	fail "malformed CSV message does not name file, line 7 and field hx: $(cat "$tmp/bad.err")"
set +e
"$bin" calibrate "$tmp/s.csv" --method nope 2>"$tmp/e1"; rc1=$?
"$bin" calibrate "$tmp/s.csv" --codebook 0 2>"$tmp/e2"; rc2=$?
"$bin" calibrate "$tmp/missing.csv" 2>"$tmp/e3"; rc3=$?
set -e
[ $rc1 = 2 ] && grep -q -- '--method' "$tmp/e1" || fail "--method nope: exit $rc1"
[ $rc2 = 2 ] && grep -q -- '--codebook' "$tmp/e2" || fail "--codebook 0: exit $rc2"
[ $rc3 = 1 ] && grep -q 'missing.csv' "$tmp/e3" || fail "missing file: exit $rc3"
# the acceptance gate
jq -e '.verdict == "accepted" and .verdict_reasons == "" and .acceptance_limits.trans_mm == 1.5' "$tmp/out.json" >/dev/null ||
	fail "verdict of a good session: $(jq -c '{verdict, verdict_reasons}' "$tmp/out.json")"
grep -q '^verdict: accepted: predicted' "$tmp/out.txt" || fail "no verdict line in the text output"
"$bin" synth --frames 30 --seed 3 --out "$tmp/short.csv" --truth "$tmp/short.json" >/dev/null || fail "synth short"
set +e
"$bin" calibrate "$tmp/short.csv" --json >"$tmp/short.out" 2>"$tmp/short.err"; rc4=$?
"$bin" calibrate "$tmp/s.csv" --accept-rot 0.001 >"$tmp/tight.out" 2>"$tmp/tight.err"; rc5=$?
"$bin" synth --frames 300 --seed 3 --motion roll --out "$tmp/roll.csv" --truth "$tmp/roll.json" >/dev/null
"$bin" calibrate "$tmp/roll.csv" >"$tmp/roll.out" 2>"$tmp/roll.err"; rc6=$?
"$bin" synth --frames 30 --motion spin --out "$tmp/x.csv" --truth "$tmp/x.json" 2>"$tmp/e7"; rc7=$?
set -e
[ $rc4 = 3 ] || fail "short session: exit $rc4, expected 3"
jq -e '.verdict == "below limits" and (.verdict_reasons | test("predicted .* mm > 1.5 mm")) and .X' "$tmp/short.out" >/dev/null ||
	fail "short session verdict: $(jq -c '{verdict, verdict_reasons}' "$tmp/short.out")"
grep -q 'below the acceptance limits: predicted .*; collect more motions: ' "$tmp/short.err" || fail "short session message: $(cat "$tmp/short.err")"
[ $rc5 = 3 ] && grep -q '^verdict: below the acceptance limits: predicted .* deg > 0.001 deg' "$tmp/tight.out" ||
	fail "--accept-rot 0.001: exit $rc5: $(grep verdict "$tmp/tight.out")"
# refused either way: degenerate (the axis spread test of the linear solve) or, when noise
# spreads the selected axes past that test, below the acceptance limits
{ [ $rc6 = 1 ] && grep -q 'EC_ENUMERIC' "$tmp/roll.err"; } ||
	{ [ $rc6 = 3 ] && grep -q '^verdict: below the acceptance limits' "$tmp/roll.out"; } ||
	fail "roll session not refused: exit $rc6: $(cat "$tmp/roll.err")"
jq -e '.params.motion == "roll"' "$tmp/roll.json" >/dev/null || fail "roll truth has no params.motion"
[ $rc7 = 2 ] && grep -q -- '--motion' "$tmp/e7" || fail "--motion spin: exit $rc7"
echo "it_calibrate: ok"
