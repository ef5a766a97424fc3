#!/usr/bin/env bash
# bench_startup.sh BUILD — what each binary costs before it does anything: the shared
# libraries it maps (ldd; for the running daemon also /proc/PID/maps), the wall and CPU
# time of `endocal version` and `endocald --version` (fork to exit, tests/bench_spawn.c),
# the whole-process `endocal calibrate --json` on a 270-frame synthetic session, and
# endocald's resident memory after start-up with the synthetic camera and polaris-sim
# (inside a private network namespace, as the daemon integration tests run it).
# Written to docs/bench-startup.md, and as a delimited section at the end of
# docs/bench-calibration.md (replaced on each run; bench_calib.sh, run before this one,
# rewrites the rest of that file).
set -eu -o pipefail
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: tests/bench_startup.sh BUILD}" && pwd)
top=${ENDOCAL_TOP:-$(cd "$here/.." && pwd)}
export ENDOCAL_TOP=$top
dm_netns "$0" "$build"
machine=${ENDOCAL_MACHINE:-$(uname -srm); $(nproc) cores}
DM_NAME=bench_startup
dm_setup "$build"
spawn=$WORK/bench_spawn
gcc -std=c11 -O2 -Wall -Wextra -Werror "$top/tests/bench_spawn.c" -o "$spawn"
N=${BENCH_STARTUP_RUNS:-31}

nlibs() { ldd "$1" | grep -c '=> /\|^\s*/'; }
load=$(cut -d' ' -f1-3 /proc/loadavg)

# process start-up: wall median, wall min, CPU median (ms), peak RSS (kB)
read -r v_wall v_min v_cpu v_rss < <("$spawn" "$N" "$BIN/endocal" version)
read -r d_wall d_min d_cpu d_rss < <("$spawn" "$N" "$BIN/endocald" --version)
read -r p_wall p_min p_cpu p_rss < <("$spawn" "$N" "$BIN/polaris-sim" --help)
"$BIN/endocal" synth --frames 270 --seed 1000 --out "$WORK/s270.csv" --truth "$WORK/t270.json" >/dev/null
read -r c_wall c_min c_cpu c_rss < <("$spawn" 5 "$BIN/endocal" calibrate --json "$WORK/s270.csv")

# the daemon after start-up: tracker up, camera streaming, vision worker running
dm_session 300 7
dm_sim_start
dm_daemon_start
dm_wait '.tracker == "up" and .camera == "up"' 30 || fail "tracker and camera not up within 30 s"
sleep 2   # a few frames through the vision worker: its buffers are part of the start-up
rss_kb=$(awk '/^VmRSS:/ {print $2}' "/proc/$DM_PID/status")
hwm_kb=$(awk '/^VmHWM:/ {print $2}' "/proc/$DM_PID/status")
mapped=$(awk '$6 ~ /\.so/ {print $6}' "/proc/$DM_PID/maps" | sort -u)
n_mapped=$(echo "$mapped" | grep -c .)
dm_daemon_stop

row() { printf '| %-28s | %9s | %9s | %9s | %9s | %8s |\n' "$@"; }
table=$(
	echo "Load average when the run started: $load; medians of $N runs (5 for calibrate)."
	echo
	row "process" "libraries" "wall ms" "min ms" "CPU ms" "RSS MB"
	row "----------------------------" "--------:" "--------:" "--------:" "--------:" "-------:"
	row '`endocal version`' "$(nlibs "$BIN/endocal")" "$v_wall" "$v_min" "$v_cpu" "$(awk -v k="$v_rss" 'BEGIN{printf "%.1f", k/1024}')"
	row '`endocald --version`' "$(nlibs "$BIN/endocald")" "$d_wall" "$d_min" "$d_cpu" "$(awk -v k="$d_rss" 'BEGIN{printf "%.1f", k/1024}')"
	row '`polaris-sim --help`' "$(nlibs "$BIN/polaris-sim")" "$p_wall" "$p_min" "$p_cpu" "$(awk -v k="$p_rss" 'BEGIN{printf "%.1f", k/1024}')"
	row '`endocal calibrate --json`, 270 fr' "$(nlibs "$BIN/endocal")" "$c_wall" "$c_min" "$c_cpu" "$(awk -v k="$c_rss" 'BEGIN{printf "%.1f", k/1024}')"
	echo
	echo "endocald running (polaris-sim tracker, synthetic camera, vision worker): VmRSS"
	echo "$(awk -v k="$rss_kb" 'BEGIN{printf "%.1f", k/1024}') MB (peak VmHWM $(awk -v k="$hwm_kb" 'BEGIN{printf "%.1f", k/1024}') MB) 2 s after tracker and camera came up; $n_mapped shared"
	echo "libraries mapped (/proc/PID/maps: ldd's list and libtbbmalloc, which TBB loads itself)."
)
libs_md=$(echo "$mapped" | sed 's|.*/||; s|^|`|; s|$|`|' | paste -sd ' ')
{
	echo "# Process start-up: libraries, time, memory"
	echo
	echo "Machine: $machine"
	echo
	echo "Produced by \`make bench\` (tests/bench_startup.sh); numbers from the last run."
	echo "\"libraries\": shared libraries the binary maps at start (\`ldd\`: ld.so counted, the vDSO not;"
	echo "the list and the reasons: docs/architecture.md, \"Shared libraries\"); wall: fork to exit;"
	echo "CPU: user + system of the process (rusage); RSS: peak resident set. \`endocal version\`"
	echo "and \`endocald --version\` do nothing but start and print: their time is the start-up"
	echo "every command pays (dynamic loading, relocation, static"
	echo "constructors). Targets (issue 9): \`endocal version\` under 10 ms, endocald under 30 MB"
	echo "after start-up, the 270-frame calibrate process approaching 20 ms (its calibration"
	echo "itself is in docs/bench-calibration.md)."
	echo
	echo "$table"
	echo
	echo "Libraries endocald maps while running: $libs_md"
	echo
	echo "For comparison, before issue 9 (main at 28ef108, this machine at load ~1, measured"
	echo "once with tests/bench_spawn.c): endocal 146 and endocald 150 libraries (Debian's"
	echo "shared OpenCV with imgcodecs, libsystemd); \`endocal version\` 94 ms wall, 91 ms CPU,"
	echo "53 MB; \`endocald --version\` 95 ms; \`endocal calibrate --json\` on 270 frames 154 ms."
} >"$top/docs/bench-startup.md"
cal=$top/docs/bench-calibration.md
if [ -f "$cal" ]; then
	sed -i '/^<!-- bench_startup.sh: begin -->$/,/^<!-- bench_startup.sh: end -->$/d' "$cal"
	{
		echo "<!-- bench_startup.sh: begin -->"
		echo "## Process start-up (tests/bench_startup.sh; details in [bench-startup.md](bench-startup.md))"
		echo
		echo "$table"
		echo "<!-- bench_startup.sh: end -->"
	} >>"$cal"
fi
cat "$top/docs/bench-startup.md"
