#!/usr/bin/env bash
# bench_calib.sh BUILD — the calibration table (VQ paper's Table 1 shape) on synthetic
# sessions of 100 to 4096 frames, plus the outlier session (endocal bench), then the
# whole `endocal calibrate --json` process against the frames for ours and OpenCV PARK
# (median of 5 runs, pinned to one core when taskset exists), written to
# docs/bench-calibration.md with the machine it ran on and drawn, log-log, in
# docs/bench-calibration.svg.
set -eu -o pipefail
build=${1:?usage: bench_calib.sh BUILD}
top=${ENDOCAL_TOP:-$(cd "$(dirname "$0")/.." && pwd)}
bin=$build/bin/endocal
md=$top/docs/bench-calibration.md
svg=$top/docs/bench-calibration.svg
if [ "${BENCH_PROC_ONLY:-0}" = 1 ]; then
	# only the whole-process part: the method tables of the last full run stay (run it
	# with the same binary), this part and what followed it are written anew
	sed -i '/^## Whole process/,$d' "$md"
else
	"$bin" bench --frames "${BENCH_FRAMES:-100,270,500,1000,2048,4096}" --seeds "${BENCH_SEEDS:-5}" \
		--outliers 0.05 --md "$md"
fi

ours_sizes=${BENCH_PROC_FRAMES:-100 270 500 1000 2048 4096}
park_max=1000
reps=5
pin=()
command -v taskset >/dev/null && pin=(taskset -c 0)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# median of the arguments (numbers)
median() { printf '%s\n' "$@" | sort -g | awk '{v[NR] = $1} END {print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2}'; }

# wall ms of one run of the command, its JSON to $tmp/out.json (exit 3, below the
# acceptance limits, still writes it: the 100-frame session is)
# and its CPU ms (user + system, bash's time) to $tmp/cpu.txt
wall_ms() {
	local t0=$EPOCHREALTIME rc=0 TIMEFORMAT='%3U %3S'
	{ time "${pin[@]}" "$@" >"$tmp/out.json" 2>"$tmp/err.txt" || rc=$?; } 2>"$tmp/time.txt"
	local t1=$EPOCHREALTIME
	[ "$rc" -eq 0 ] || [ "$rc" -eq 3 ] || { cat "$tmp/err.txt" >&2; return 1; }
	awk '{printf "%.1f", ($1 + $2) * 1000}' "$tmp/time.txt" >"$tmp/cpu.txt"
	awk -v a="$t0" -v b="$t1" 'BEGIN {printf "%.2f", (b - a) * 1000}'
}

# the first (top-level) number of that key in the JSON
json_num() { grep -o "\"$1\":[-0-9.e+]*" "$tmp/out.json" | head -1 | cut -d: -f2; }

# issue 9's targets for the whole process, ms
target() { case $1 in 270) echo 20 ;; 1000) echo 60 ;; 4096) echo 400 ;; *) echo - ;; esac; }
# instructions of one whole process (callgrind: independent of the load), millions
instr_m() {
	command -v valgrind >/dev/null || { echo -; return; }
	{ valgrind --tool=callgrind --dump-instr=no --callgrind-out-file=/dev/null "$@" 2>&1 >/dev/null || :; } |
		awk '/Collected :/ {printf "%.0f", $NF / 1e6}'
}

load=$(cut -d' ' -f1-3 /proc/loadavg)
{
	echo "## Whole process: \`endocal calibrate --json\` against the frames"
	echo
	echo "One session per size (\`endocal synth\` defaults, seed 1000); median (and fastest) of $reps runs of"
	echo "the whole process (start, reading the CSV, calibration, JSON), ${pin[*]:-not pinned}; load average"
	echo "when this part started: $load (2 cores shared, so wall times are inflated by the load;"
	echo "the fastest run is the least disturbed). \"calibration ms\" is the calibration's own"
	echo "timing_ms.total (median); \"CPU ms\": user + system time of the process (median; less"
	echo "disturbed by the load than the wall time); \"M instr.\": instructions of one whole process under callgrind"
	echo "(independent of the load). Targets: issue 9. Plot: [bench-calibration.svg](bench-calibration.svg) (log-log)."
	echo
	echo "| frames | ours: process wall ms (fastest) | ours: process CPU ms | ours: calibration ms | ours: M instr. | target ms | deg / mm vs truth | OpenCV PARK: process wall ms | PARK deg / mm |"
	echo "|---:|---:|---:|---:|---:|---:|---|---:|---|"
} >>"$md"
: >"$tmp/ours.dat"
: >"$tmp/park.dat"
: >"$tmp/targets.txt"
for n in $ours_sizes; do
	"$bin" synth --frames "$n" --seed 1000 --out "$tmp/s.csv" --truth "$tmp/t.json" >/dev/null
	w=() c=() u=()
	for r in $(seq $reps); do
		w+=("$(wall_ms "$bin" calibrate --json --truth "$tmp/t.json" "$tmp/s.csv")")
		c+=("$(json_num total)")
		u+=("$(cat "$tmp/cpu.txt")")
	done
	mu=$(median "${u[@]}")
	acc="$(printf '%.4f / %.3f' "$(json_num rot_err_deg)" "$(json_num trans_err_mm)")"
	mw=$(median "${w[@]}")
	fw=$(printf '%s\n' "${w[@]}" | sort -g | head -1)
	echo "$n $mw" >>"$tmp/ours.dat"
	ins=$(instr_m "$bin" calibrate --json --truth "$tmp/t.json" "$tmp/s.csv")
	tg=$(target "$n")
	if [ "$tg" != - ]; then
		awk -v n="$n" -v t="$tg" -v m="$mw" -v f="$fw" -v u="$mu" 'BEGIN {
			if (f + 0 < t + 0) v = "met by the fastest run"; else v = sprintf("missed: fastest run %.0f ms, %.1f times the target", f, f / t)
			if (m + 0 < t + 0) v = "met (median)"
			printf "- %s frames, target %s ms: median %.1f ms, %s; CPU %.0f ms (%.1f times the target).\n", n, t, m, v, u, u / t }' >>"$tmp/targets.txt"
	fi
	pw="-" pacc="-"
	if [ "$n" -le "$park_max" ]; then
		p=()
		for r in $(seq $reps); do
			p+=("$(wall_ms "$bin" calibrate --json --method opencv-park --truth "$tmp/t.json" "$tmp/s.csv")")
		done
		pw=$(median "${p[@]}")
		pacc="$(printf '%.4f / %.3f' "$(json_num rot_err_deg)" "$(json_num trans_err_mm)")"
		echo "$n $pw" >>"$tmp/park.dat"
	fi
	row="| $n | $mw ($fw) | $mu | $(printf '%.2f' "$(median "${c[@]}")") | $ins | $tg | $acc | $pw | $pacc |"
	echo "$row"
	echo "$row" >>"$md"
done
{
	echo
	echo "Targets (issue 9), at load $load:"
	echo
	cat "$tmp/targets.txt"
} >>"$md"
cat "$tmp/targets.txt"
echo >>"$md"

# the plot: log10 frames against log10 ms, decade grid, one polyline per series
awk -v ours="$tmp/ours.dat" -v park="$tmp/park.dat" -v load="$load" -v targets="270 20 1000 60 4096 400" '
function lg(v) { return log(v) / log(10) }
function X(f) { return 70 + (lg(f) - lx0) / (lx1 - lx0) * 560 }
function Y(ms) { return 370 - (lg(ms) - ly0) / (ly1 - ly0) * 320 }
BEGIN {
	n = 0; m = 0; lo = 1e9; hi = 0
	while ((getline line < ours) > 0) { split(line, a, " "); of[++n] = a[1]; ov[n] = a[2]; lo = a[2] < lo ? a[2] : lo; hi = a[2] > hi ? a[2] : hi }
	while ((getline line < park) > 0) { split(line, a, " "); pf[++m] = a[1]; pv[m] = a[2]; lo = a[2] < lo ? a[2] : lo; hi = a[2] > hi ? a[2] : hi }
	nt = split(targets, tv, " ") / 2
	for (k = 1; k <= nt; k++) { tf[k] = tv[2 * k - 1]; tm[k] = tv[2 * k]; lo = tm[k] < lo ? tm[k] : lo }
	lx0 = lg(80); lx1 = lg(5000)
	ly0 = int(lg(lo)) - (lg(lo) < 0 ? 1 : 0); ly1 = int(lg(hi)) + 1
	printf "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"680\" height=\"430\" font-family=\"sans-serif\" font-size=\"12\">\n"
	printf "<rect width=\"680\" height=\"430\" fill=\"white\"/>\n"
	printf "<text x=\"340\" y=\"24\" text-anchor=\"middle\" font-size=\"15\">endocal calibrate --json, whole process: wall time against frames (log-log)</text>\n"
	for (d = ly0; d <= ly1; d++) {
		y = Y(10 ^ d)
		printf "<line x1=\"70\" y1=\"%.1f\" x2=\"630\" y2=\"%.1f\" stroke=\"#ddd\"/>\n", y, y
		printf "<text x=\"64\" y=\"%.1f\" text-anchor=\"end\">%g ms</text>\n", y + 4, 10 ^ d
	}
	split("100 200 500 1000 2000 4096", ticks, " ")
	for (t = 1; t <= 6; t++) {
		x = X(ticks[t])
		printf "<line x1=\"%.1f\" y1=\"50\" x2=\"%.1f\" y2=\"370\" stroke=\"#eee\"/>\n", x, x
		printf "<text x=\"%.1f\" y=\"388\" text-anchor=\"middle\">%s</text>\n", x, ticks[t]
	}
	printf "<text x=\"350\" y=\"408\" text-anchor=\"middle\">frames in the session</text>\n"
	printf "<rect x=\"70\" y=\"50\" width=\"560\" height=\"320\" fill=\"none\" stroke=\"#444\"/>\n"
	pts = ""; for (k = 1; k <= n; k++) pts = pts sprintf("%.1f,%.1f ", X(of[k]), Y(ov[k]))
	printf "<polyline points=\"%s\" fill=\"none\" stroke=\"#1f6fb4\" stroke-width=\"2.5\"/>\n", pts
	for (k = 1; k <= n; k++) printf "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"4\" fill=\"#1f6fb4\"><title>%d frames: %.1f ms</title></circle>\n", X(of[k]), Y(ov[k]), of[k], ov[k]
	pts = ""; for (k = 1; k <= m; k++) pts = pts sprintf("%.1f,%.1f ", X(pf[k]), Y(pv[k]))
	if (m) printf "<polyline points=\"%s\" fill=\"none\" stroke=\"#d1495b\" stroke-width=\"2.5\" stroke-dasharray=\"6 4\"/>\n", pts
	for (k = 1; k <= m; k++) printf "<rect x=\"%.1f\" y=\"%.1f\" width=\"8\" height=\"8\" fill=\"#d1495b\"><title>%d frames: %.1f ms</title></rect>\n", X(pf[k]) - 4, Y(pv[k]) - 4, pf[k], pv[k]
	for (k = 1; k <= nt; k++) {
		x = X(tf[k]); y = Y(tm[k])
		printf "<path d=\"M%.1f %.1fl10 10m0 -10l-10 10\" stroke=\"#2a9d3f\" stroke-width=\"2.5\"><title>target: %d frames under %d ms</title></path>\n", x - 5, y - 5, tf[k], tm[k]
	}
	printf "<path d=\"M100 101l10 10m0 -10l-10 10\" stroke=\"#2a9d3f\" stroke-width=\"2.5\"/><text x=\"126\" y=\"110\">targets (issue 9)</text>\n"
	printf "<line x1=\"90\" y1=\"66\" x2=\"120\" y2=\"66\" stroke=\"#1f6fb4\" stroke-width=\"2.5\"/><text x=\"126\" y=\"70\">ours (CGA + VQ, default)</text>\n"
	printf "<line x1=\"90\" y1=\"86\" x2=\"120\" y2=\"86\" stroke=\"#d1495b\" stroke-width=\"2.5\" stroke-dasharray=\"6 4\"/><text x=\"126\" y=\"90\">OpenCV PARK, all frames (to 1000)</text>\n"
	printf "<text x=\"626\" y=\"364\" text-anchor=\"end\" fill=\"#777\" font-size=\"10\">median of 5; load average %s</text>\n", load
	printf "</svg>\n"
}' >"$svg"
echo "plot: $svg"
