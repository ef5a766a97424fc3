#!/usr/bin/env bash
# tests/bench_timeoffset.sh BUILD — the time-offset targets of issue 11 through the
# command line as a user runs it (endocal synth --hand-out/--eye-out, endocal calibrate
# --hand --eye): synthetic offsets estimated with X, X against the true offset given, a
# constant-angular-speed session refused, and the ethz prime_sense_1 recording against
# every fixed offset on a 1 ms grid over -100..100 ms. Prints the tables and writes them,
# with the machine line from $ENDOCAL_MACHINE, to docs/bench-timeoffset.md.
set -eu -o pipefail
build=${1:?usage: tests/bench_timeoffset.sh BUILD}
top=${ENDOCAL_TOP:-$(cd "$(dirname "$0")/.." && pwd)}
machine=${ENDOCAL_MACHINE:-$(uname -srm); $(nproc) cores}
bin=$build/bin/endocal
[ -x "$bin" ] || { echo "bench_timeoffset: $bin missing (make BUILD=$build first)" >&2; exit 1; }
out=$top/docs/bench-timeoffset.md
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
load=$(cut -d' ' -f1-3 /proc/loadavg)
{
echo "# Time offset between tracker and camera (issue 11)"
echo
echo "Machine: $machine. Load average when the run started: $load (shared machine; times are"
echo "CPU time of the estimator's own steps (the thread's), as endocal calibrate --json reports them in"
echo "time_offset.coarse_cpu_ms and joint_cpu_ms; the calibrations around them not included)."
echo "Written by tests/bench_timeoffset.sh (make bench)."
echo
echo "## Synthetic streams: camera 30 Hz, tracker 60 Hz, default noise, 300 frames"
echo
echo "endocal synth --frames 300 --seed S --time-offset-ms T --hand-out H --eye-out E, then endocal"
echo "calibrate --hand H --eye E --estimate-offset --truth, and the same with --offset-ms T (the truth"
echo "given). Target: |estimate - truth| < 1 ms on every one, X as accurate as with the truth given."
echo
echo "| seed | truth ms | coarse ms | estimate ms | error ms | sd ms | X error deg / mm | truth given: deg / mm | coarse + joint ms |"
echo "|---|---|---|---|---|---|---|---|---|"
worst=0
for seed in 1 2 3; do
	for T in -50 -17 0 8 33 80; do
		"$bin" synth --frames 300 --seed $seed --time-offset-ms $T --out "$tmp/s.csv" --truth "$tmp/t.json" \
			--hand-out "$tmp/h.csv" --eye-out "$tmp/e.csv" >/dev/null
		"$bin" calibrate --hand "$tmp/h.csv" --eye "$tmp/e.csv" --estimate-offset --truth "$tmp/t.json" --json >"$tmp/o.json"
		"$bin" calibrate --hand "$tmp/h.csv" --eye "$tmp/e.csv" --offset-ms $T --truth "$tmp/t.json" --json >"$tmp/g.json"
		jq -r --argjson T $T --argjson seed $seed --slurpfile g "$tmp/g.json" '"| \($seed) | \($T) | \(.time_offset.coarse_ms*100|round/100) | \(.time_offset_ms*1000|round/1000) | \((.time_offset_ms-$T)*1000|round/1000) | \(.time_offset_sd_ms*1000|round/1000) | \(.rot_err_deg*10000|round/10000) / \(.trans_err_mm*1000|round/1000) | \($g[0].rot_err_deg*10000|round/10000) / \($g[0].trans_err_mm*1000|round/1000) | \((.time_offset.coarse_cpu_ms+.time_offset.joint_cpu_ms)*10|round/10) |"' "$tmp/o.json"
		jq -r --argjson T $T '(.time_offset_ms-$T)|fabs' "$tmp/o.json" >>"$tmp/errs"
		jq -r '.time_offset.coarse_cpu_ms+.time_offset.joint_cpu_ms' "$tmp/o.json" >>"$tmp/times"
		jq -r --slurpfile g "$tmp/g.json" '"\(.rot_err_deg) \(.trans_err_mm) \($g[0].rot_err_deg) \($g[0].trans_err_mm)"' "$tmp/o.json" >>"$tmp/xerr"
	done
done
echo
echo "Largest |error|: $(sort -g "$tmp/errs" | tail -1 | xargs printf '%.3f') ms over $(wc -l <"$tmp/errs") sessions;"
echo "time of the offline joint estimate (coarse + joint): median $(sort -g "$tmp/times" | awk '{a[NR]=$1} END {printf "%.1f", a[int((NR+1)/2)]}') ms,"
echo "largest $(sort -g "$tmp/times" | tail -1 | xargs printf '%.1f') ms (target: under 50 ms)."
awk '{ a += $1; b += $2; c += $3; d += $4; w += ($1 > 1.5 * $3 && $1 > $3 + 0.01) } END {
	printf "Mean X error: %.4f deg, %.3f mm with the offset estimated; %.4f deg, %.3f mm with the truth given.\n", a / NR, b / NR, c / NR, d / NR
	printf "Sessions whose X rotation error with the offset estimated is over 1.5 times (and 0.01 deg above) the truth-given one: %d of %d.\n", w, NR }' "$tmp/xerr"
echo
echo "## Too smooth: a constant angular speed"
echo
awk 'BEGIN { print "t,x,y,z,qw,qx,qy,qz"; for (j = 0; j < 600; j++) { t = j / 60; a = 0.35 * t;
	printf "%.6f,10,20,30,%.12f,0,0,%.12f\n", t, cos(a / 2), sin(a / 2) } }' >"$tmp/sh.csv"
awk 'BEGIN { print "t,x,y,z,qw,qx,qy,qz"; for (k = 0; k < 280; k++) { t = 0.3 + k / 30; a = -0.35 * t;
	printf "%.6f,0,0,100,%.12f,0,0,%.12f\n", t, cos(a / 2), sin(a / 2) } }' >"$tmp/se.csv"
set +e
"$bin" calibrate --hand "$tmp/sh.csv" --eye "$tmp/se.csv" --estimate-offset >/dev/null 2>"$tmp/err.txt"
st=$?
set -e
echo "Tracker 60 Hz and camera 30 Hz turning at a constant 20 deg/s about one axis for 10 s:"
echo "exit status $st, and:"
echo
echo '```'
sed "s|$tmp/||g" "$tmp/err.txt"
echo '```'
echo
echo "## ethz prime_sense_1 (tests/data, whole: 1533 camera poses, 7093 Vicon poses at 100 Hz)"
echo
d=$top/tests/data/ethz-prime-sense-1
H=$d/2017-04-09-18-13-10_vicon_prime_sense.csv
E=$d/2017-04-09-18-13-10_W_camera_rgb_image_raw.csv
# the recording's G spread (~12 mm: a hand-held RGB camera about a metre from the target)
# is beyond the acceptance gate's limits (exit 3): the limits are lifted, the figures judged here
lift="--accept-g-spread 1000 --accept-trans 1000 --accept-rot 90"
eth() { "$bin" calibrate --hand "$H" --eye "$E" --format ethz --eye-inverse --json $lift "$@"; }
eth --estimate-offset --select temporal >"$tmp/eo.json"
eth --estimate-offset >"$tmp/ev.json"
for o in $(seq -100 100); do
	eth --offset-ms $o --select temporal | jq -r --argjson o $o '"\($o) \(.quality.G_spread_trans_rms_mm) \(.quality.G_spread_rot_rms_deg)"'
done >"$tmp/grid"
echo "endocal calibrate --hand ... --eye ... --format ethz --eye-inverse, selection temporal (the grid of"
echo "201 calibrations with the default VQ selection take minutes); all 1533 camera poses"
echo "(1532 paired); the acceptance limits lifted (the recording's ~12 mm G spread is beyond them)."
echo
jq -r '"Estimated offset: \(.time_offset_ms*1000|round/1000) ms, sd \(.time_offset_sd_ms*1000|round/1000) ms (coarse \(.time_offset.coarse_ms) ms, contrast \(.time_offset.coarse_contrast*10|round/10)); G spread \(.quality.G_spread_trans_rms_mm*1000|round/1000) mm, \(.quality.G_spread_rot_rms_deg*10000|round/10000) deg; coarse + joint \((.time_offset.coarse_cpu_ms+.time_offset.joint_cpu_ms)*10|round/10) ms."' "$tmp/eo.json"
jq -r '"With the default VQ selection: \(.time_offset_ms*1000|round/1000) ms, sd \(.time_offset_sd_ms*1000|round/1000) ms; G spread \(.quality.G_spread_trans_rms_mm*1000|round/1000) mm, \(.quality.G_spread_rot_rms_deg*10000|round/10000) deg."' "$tmp/ev.json"
echo
awk '$1 == 0 { printf "Offset 0: G spread %.3f mm, %.4f deg.\n", $2, $3 }' "$tmp/grid"
# the minima by awk, not sort | head -1: under pipefail a sort killed by head's early
# exit (SIGPIPE) stopped the script now and then
awk 'NR == 1 || $2 < t { t = $2; o = $1; r = $3 } END {
	printf "Grid minimum of the translation spread: %.3f mm at %d ms (%.4f deg there).\n", t, o, r }' "$tmp/grid"
awk 'NR == 1 || $3 < r { r = $3; o = $1; t = $2 } END {
	printf "Grid minimum of the rotation spread: %.4f deg at %d ms (%.3f mm there).\n", r, o, t }' "$tmp/grid"
est_t=$(jq .quality.G_spread_trans_rms_mm "$tmp/eo.json")
est_r=$(jq .quality.G_spread_rot_rms_deg "$tmp/eo.json")
awk -v t="$est_t" -v r="$est_r" '{ bt += ($2 < t); br += ($3 < r); bb += ($2 < t && $3 < r) } END {
	printf "Grid offsets with a lower spread than the estimate: %d of %d (translation), %d of %d (rotation), %d of %d on both (target 0).\n", bt, NR, br, NR, bb, NR }' "$tmp/grid"
echo
echo "The two spreads prefer different offsets, so no offset can be at or below both grid"
echo "minima: the target is that no fixed offset beats the estimate on both. The estimate minimizes"
echo "the joint refinement's own objective (the residuals weighted by the noise model fitted to"
echo "them), which weighs both (test_timeoffset: its profile over fixed offsets has its minimum"
echo "within 0.5 ms of the estimate)."
echo
# the recording's halves (by camera poses): the two clocks drift
n_e=$(wc -l <"$E")
head -n $((n_e / 2)) "$E" >"$tmp/e1.csv"
tail -n +$((n_e / 2 + 1)) "$E" >"$tmp/e2.csv"
for half in 1 2; do
	"$bin" calibrate --hand "$H" --eye "$tmp/e$half.csv" --format ethz --eye-inverse --json $lift --estimate-offset --select temporal |
		jq -r --arg h $half '"Half \($h) of the camera poses: \(.time_offset_ms*1000|round/1000) ms, sd \(.time_offset_sd_ms*1000|round/1000) ms."'
done
echo
echo "| offset ms | G spread mm | G spread deg |"
echo "|---|---|---|"
awk '$1 % 10 == 0 || ($1 > -30 && $1 < -10) { printf "| %d | %.3f | %.4f |\n", $1, $2, $3 }' "$tmp/grid"
} | tee "$tmp/md"
cp "$tmp/md" "$out"
echo "bench_timeoffset: wrote $out"
