# tests/lib_ndi_it.sh — helpers shared by the tracker integration scripts it_ndi_*.sh
# (sourced, not run: the name does not start with it_). They run `endocal track` (the
# real driver, tty transport) against polaris-sim over a pty in a private directory.
#   ndi_setup BUILD        sets BIN, WORK; kills the emulator on exit
#   ndi_roms N             writes N ROM files rom0.rom.. of different sizes
#   sim_start ARGS...      starts polaris-sim (pty link $WORK/pty, pid, stats, frame log)
#   sim_start_tcp ARGS...  the same over TCP (--tcp 127.0.0.1:0); sets SIM_ADDR to the
#                          address it listens on
#   sim_stop               SIGTERM, waits (stats are final after it); KEEP=1 keeps each
#                          run's files in $WORK/run.N and $WORK itself
#   track ARGS...          endocal track with the test timings; CSV to $WORK/track.csv
#   track_tcp ARGS...      the same with --transport tcp --port $SIM_ADDR
#   kv FILE KEY            value of KEY= in a key=value file
#   expect_eq NAME A B / expect_ge NAME A B / expect_le NAME A B   assertions

# The emulator and the driver run at real-time priority when allowed (as the daemon's
# tracker thread does in production): on a loaded 2-core machine a 17 ms scheduling gap
# would otherwise lose a 60 Hz frame that no driver could have read. Without the right
# to do so they run normally; ENDOCAL_IT_RT=0 runs them normally anyway (a CI machine
# or container without that right, reproduced on one that has it).
RT=
if [ "${ENDOCAL_IT_RT:-1}" != 0 ] && chrt -f 10 true 2>/dev/null; then RT="chrt -f 10"; fi

ndi_setup() {
	BUILD=${1:?usage: $0 BUILD}
	BIN=$BUILD/bin
	[ -x "$BIN/endocal" ] && [ -x "$BIN/polaris-sim" ] || { echo "missing $BIN/endocal or $BIN/polaris-sim"; exit 1; }
	WORK=$(mktemp -d "${TMPDIR:-/tmp}/endocal-ndi.XXXXXX")
	SIM_PID=
	FAILS=0
	trap 'sim_stop; [ -n "${KEEP:-}" ] || rm -rf "$WORK"' EXIT
}

ndi_roms() {
	local i
	for i in $(seq 0 $(($1 - 1))); do
		head -c $((600 + 100 * i)) /dev/urandom >"$WORK/rom$i.rom"
	done
}

sim_start() {
	rm -f "$WORK/pty" "$WORK/sim.pid" "$WORK/sim.stats"
	$RT "$BIN/polaris-sim" --link "$WORK/pty" --pidfile "$WORK/sim.pid" --stats "$WORK/sim.stats" \
		--frame-log "$WORK/frames.csv" "$@" >"$WORK/sim.out" 2>"$WORK/sim.err" &
	SIM_PID=$!
	local i
	for i in $(seq 100); do
		[ -e "$WORK/pty" ] && [ -s "$WORK/sim.pid" ] && return 0
		sleep 0.02
	done
	echo "polaris-sim did not start:"; cat "$WORK/sim.err"; exit 1
}

sim_start_tcp() {
	rm -f "$WORK/sim.pid" "$WORK/sim.stats" "$WORK/sim.out"
	$RT "$BIN/polaris-sim" --tcp 127.0.0.1:0 --pidfile "$WORK/sim.pid" --stats "$WORK/sim.stats" \
		--frame-log "$WORK/frames.csv" "$@" >"$WORK/sim.out" 2>"$WORK/sim.err" &
	SIM_PID=$!
	local i
	for i in $(seq 100); do
		SIM_ADDR=$(sed -n 's/^tcp: //p' "$WORK/sim.out" 2>/dev/null)
		[ -n "$SIM_ADDR" ] && [ -s "$WORK/sim.pid" ] && return 0
		sleep 0.02
	done
	echo "polaris-sim --tcp did not start:"; cat "$WORK/sim.err"; exit 1
}

# with KEEP set, each emulator run's files are kept in $WORK/run.N (N = 1, 2, ... in order)
sim_stop() {
	if [ -n "${SIM_PID:-}" ]; then
		kill "$SIM_PID" 2>/dev/null
		wait "$SIM_PID" 2>/dev/null
		SIM_PID=
		if [ -n "${KEEP:-}" ]; then
			KEEP_N=$((${KEEP_N:-0} + 1))
			mkdir -p "$WORK/run.$KEEP_N"
			cp "$WORK"/sim.* "$WORK"/track.* "$WORK"/frames.csv "$WORK/run.$KEEP_N/" 2>/dev/null
		fi
	fi
}

# test timings: short timeouts so that faults resolve in seconds
TRACK_TIMING="--reply-timeout-ms 100 --long-timeout-ms 500 --reset-timeout-ms 1500 --break-ms 100 --backoff-ms 100:800"

track() {
	timeout 60 $RT "$BIN/endocal" track --port "$WORK/pty" --transport tty --break-pidfile "$WORK/sim.pid" \
		$TRACK_TIMING --counters "$WORK/track.cnt" "$@" >"$WORK/track.csv" 2>"$WORK/track.err"
}

track_tcp() {
	timeout 60 $RT "$BIN/endocal" track --port "$SIM_ADDR" --transport tcp \
		$TRACK_TIMING --counters "$WORK/track.cnt" "$@" >"$WORK/track.csv" 2>"$WORK/track.err"
}

kv() {
	local v
	v=$(grep -m1 "^$2=" "$1" | cut -d= -f2-)
	[ -n "$v" ] || { echo "no $2 in $1" >&2; v=MISSING; }
	echo "$v"
}

expect_eq() {
	if [ "$2" = "$3" ]; then echo "  ok   $1: $2"; else echo "  FAIL $1: $2 != $3"; FAILS=$((FAILS + 1)); fi
}
expect_ge() {
	if [ "$2" -ge "$3" ] 2>/dev/null; then echo "  ok   $1: $2 >= $3"; else echo "  FAIL $1: $2 < $3"; FAILS=$((FAILS + 1)); fi
}
expect_le() {
	if [ "$2" -le "$3" ] 2>/dev/null; then echo "  ok   $1: $2 <= $3"; else echo "  FAIL $1: $2 > $3"; FAILS=$((FAILS + 1)); fi
}

ndi_finish() {
	if [ "$FAILS" -ne 0 ]; then
		echo "--- track.err"; tail -n 40 "$WORK/track.err"
		echo "--- sim.err"; tail -n 20 "$WORK/sim.err"
		echo "$FAILS check(s) failed"
		exit 1
	fi
	echo "all checks passed"
}
