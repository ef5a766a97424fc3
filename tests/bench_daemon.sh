#!/usr/bin/env bash
# tests/bench_daemon.sh BUILD — endocald at 60 Hz tracking (polaris-sim on a pty) and a
# 30 fps synthetic camera (rendering + chessboard detection in the vision worker), LCM
# udpm in a private network namespace. Measures for BENCH_S seconds after a warm-up:
#   - tracker frame to LCM delivery: a subscriber's CLOCK_MONOTONIC at reception of each
#     ENDOCAL_TRACKER message minus the frame's time (the driver's frame-number map,
#     within 1 ms of the reply's last byte): serial transfer + driver + publish + LCM;
#   - CPU of the daemon (all its threads: loop, vision worker, renderer, LCM) and of
#     the emulator, from /proc/PID/stat, in % of one core;
#   - the rates reached (status message);
# once with ENDOCAL_PROGRESS off (collect.progress_hz = 0), at its default 1 Hz, and at
# 10 Hz (estimates back to back: the worst case for the loop), so that the latency rows
# show what the progress worker costs the loop; and the cost of one progress estimate
# at 100, 500 and 1024 pairs (tests/bench_progress.c: the daemon's progress worker).
# Prints a table and writes it to docs/bench-daemon.md with $ENDOCAL_MACHINE.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: tests/bench_daemon.sh BUILD}" && pwd)
top=$(cd "$here/.." && pwd)
dm_netns "$0" "$build"
DM_NAME=bench_daemon
BENCH_S=${BENCH_S:-15}
dm_setup "$build"
dm_session 1024 5
ticks=$(getconf CLK_TCK)
cpu_of() { awk '{ print $14 + $15 }' "/proc/$1/stat"; }

# one run: $1 = label, then extra --set options; appends a column to the table rows
run() {
	local label=$1
	shift
	dm_sim_start
	dm_daemon_start --set synth.fps=30 "$@"
	dm_wait '.tracker == "up" and .camera == "up"' 15 || fail "not up ($label)"
	sleep 2
	local d0 s0 t0 d1 s1 t1 watch_pid status wall n
	d0=$(cpu_of "$DM_PID") s0=$(cpu_of "$SIM_PID") t0=$(date +%s%N)
	"$BIN/endocal" watch --channel tracker --stamp --duration "$BENCH_S" >"$WORK/tracker.csv" &
	watch_pid=$!
	sleep 1
	"$BIN/endocal" collect start >/dev/null
	wait "$watch_pid"
	d1=$(cpu_of "$DM_PID") s1=$(cpu_of "$SIM_PID") t1=$(date +%s%N)
	status=$(dm_status_json)
	dm_daemon_stop
	dm_sim_stop
	wall=$(awk -v a="$t0" -v b="$t1" 'BEGIN { print (b - a) / 1e9 }')
	# tracker,t_frame,frame,tool,state,qw,qx,qy,qz,x,y,z,rms,t_recv
	awk -F, '$1 == "tracker" { printf "%.3f\n", ($14 - $2) * 1000 }' "$WORK/tracker.csv" | sort -n >"$WORK/lat.txt"
	n=$(wc -l <"$WORK/lat.txt")
	[ "$n" -gt 100 ] || fail "only $n tracker messages received ($label)"
	pct() { awk -v p="$1" -v n="$n" 'NR == int((n - 1) * p) + 1 { print; exit }' "$WORK/lat.txt"; }
	R_label+=" | $label"
	R_med+=" | $(pct 0.5) ms"
	R_p99+=" | $(pct 0.99) ms"
	R_minmax+=" | $(pct 0) / $(pct 1) ms"
	R_n+=" | $n in ${BENCH_S} s"
	R_dcpu+=" | $(awk -v a="$d0" -v b="$d1" -v w="$wall" -v t="$ticks" 'BEGIN { printf "%.1f", 100 * (b - a) / t / w }') %"
	R_scpu+=" | $(awk -v a="$s0" -v b="$s1" -v w="$wall" -v t="$ticks" 'BEGIN { printf "%.1f", 100 * (b - a) / t / w }') %"
	R_rates+=" | $(echo "$status" | jq -r '"\(.tracker_hz) / \(.camera_hz) / \(.pair_hz) Hz"')"
	R_drops+=" | $(echo "$status" | jq -r '"\(.drops_no_tracker) / \(.drops_too_fast) / \(.drops_no_grid)"')"
	R_sep+="|---"
}

R_label="| measure" R_med="| tracker frame -> LCM delivery, median" R_p99="| ... p99"
R_minmax="| ... min / max" R_n="| messages measured" R_dcpu="| endocald CPU, all threads (% of one core)"
R_scpu="| polaris-sim CPU" R_rates="| rates at the end: tracker / camera / pairs"
R_drops="| pairs dropped: no tracker / too fast / no grid or worker busy" R_sep="|---"
run "progress off" --set collect.progress_hz=0
run "progress 1 Hz" --set collect.progress_hz=1
run "progress 10 Hz" --set collect.progress_hz=10
if chrt -f 10 true 2>/dev/null; then
	run "progress 1 Hz, loop SCHED_FIFO 10" --set tracker.rt_priority=10
fi
# one progress estimate against the pairs collected
gcc -O2 -g -std=c11 -Wall -Wextra -Werror -I"$top/include" -D_GNU_SOURCE "$top/tests/bench_progress.c" \
	"$build/libendocal.a" $(pkg-config --libs opencv4 lcm libserialport libsystemd) -lstdc++ -lpthread -lm \
	-o "$WORK/bench_progress" || fail "bench_progress does not build"
"$WORK/bench_progress" 100 500 1024 >"$WORK/progress.txt" || fail "bench_progress failed"
ptable="| pairs | motions after gate | CPU per estimate, median (min) | wall, median |
|---|---|---|---|
$(awk '{ printf "| %s | %s | %s ms (%s) | %s ms |\n", $1, $6, $2, $3, $4 }' "$WORK/progress.txt")"
table="$R_label |
$R_sep|
$R_med |
$R_p99 |
$R_minmax |
$R_n |
$R_dcpu |
$R_scpu |
$R_rates |
$R_drops |"
echo "$table"
echo
echo "$ptable"
{
	echo "# endocald: tracker-to-LCM latency and CPU"
	echo
	echo "tests/bench_daemon.sh: polaris-sim at 60 Hz over a pty, synthetic camera asked for 30 fps"
	echo "(640x480 render + chessboard detection + solvePnP in the vision worker), collection on,"
	echo "LCM udpm on loopback in a private network namespace; ${BENCH_S} s measured after warm-up."
	echo "Latency = subscriber's CLOCK_MONOTONIC at reception - the frame's time from the driver's"
	echo "frame-number map. The camera rate is what the 2 cores sustain with rendering included."
	echo "The second column (when the machine allows SCHED_FIFO) raises only the loop thread, which"
	echo "services the tracker (tracker.rt_priority); the workers keep normal scheduling."
	echo
	echo "machine: ${ENDOCAL_MACHINE:-$(uname -srm)}"
	echo
	echo "$table"
	echo
	echo "## One ENDOCAL_PROGRESS estimate"
	echo
	echo "tests/bench_progress.c: the daemon's progress worker (nice 10) on synthetic hand-held sessions"
	echo "at 15 Hz, seed 5, the daemon's default options; 7 estimates per size. CPU = the worker thread's"
	echo "CPU time (what the estimate costs), wall = what it took on the shared machine (load average"
	echo "$(cut -d' ' -f1-3 /proc/loadavg) at the end). An estimate longer than 1 / collect.progress_hz"
	echo "lowers the progress rate (estimates are never queued); it never delays pairing (other thread)."
	echo
	echo "$ptable"
} >"$top/docs/bench-daemon.md"
