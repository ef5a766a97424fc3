# tests/lib_daemon_it.sh — helpers shared by tests/demo.sh and the daemon integration
# scripts it_daemon_*.sh (sourced, not run). The cart as separate processes:
# polaris-sim on a pty playing an `endocal synth` session, endocald with the synthetic
# camera rendering the same session, and the `endocal` CLI, over LCM udpm inside a
# private network namespace (unshare -rn: no root needed, the host's network untouched;
# a multicast route on lo, as the platform notes describe).
#   dm_netns "$0" "$@"     re-executes the calling script inside the namespace (once)
#   dm_setup BUILD         sets BIN, WORK (removed on exit), kills what it started on exit
#   dm_session FRAMES SEED synth session $WORK/session.csv and truth $WORK/truth.json
#   dm_sim_start [ARGS]    polaris-sim playing the session (pty link $WORK/tty); with
#                          DM_SIM_TRAJECTORY=CSV that trajectory instead (polaris-sim --trajectory)
#   dm_sim_stop / dm_sim_kill
#   dm_daemon_start [--set K=V]...  endocald (log $WORK/endocald.log); with DM_CONFIG=FILE it
#                          reads that file (else --no-config)
#   dm_daemon_stop         SIGTERM and wait; DM_STOP_MS = how long it took
#   dm_status_json         one status as JSON (endocal status --json)
#   dm_wait JQ_EXPR SECONDS  waits until the status satisfies the jq expression
#   dm_x_error RESULT_JSON TRUTH_JSON   prints "rot_err_deg trans_err_mm"
#   fail MSG               prints and exits 1

dm_netns() {
	local script=$1
	shift
	if [ -n "${ENDOCAL_NETNS:-}" ]; then
		ip link set lo up 2>/dev/null || true
		ip route add 224.0.0.0/4 dev lo 2>/dev/null || true
		return 0
	fi
	if unshare -rn true 2>/dev/null; then
		exec unshare -rn env ENDOCAL_NETNS=1 bash "$script" "$@"
	fi
	echo "note: no user namespaces here; LCM uses the host's loopback multicast" >&2
}

fail() {
	echo "${DM_NAME:-daemon-it}: FAIL: $*" >&2
	if [ -n "${WORK:-}" ] && [ -f "$WORK/endocald.log" ]; then
		echo "--- last lines of endocald's log:" >&2
		tail -n 25 "$WORK/endocald.log" >&2
	fi
	exit 1
}

dm_cleanup() {
	[ -n "${DM_PID:-}" ] && kill -9 "$DM_PID" 2>/dev/null
	[ -n "${SIM_PID:-}" ] && kill -9 "$SIM_PID" 2>/dev/null
	wait 2>/dev/null
	[ -n "${WORK:-}" ] && [ -z "${DM_KEEP:-}" ] && rm -rf "$WORK"
	return 0
}

dm_setup() {
	BUILD=${1:?usage: $0 BUILD}
	BIN=$BUILD/bin
	for b in endocal endocald polaris-sim; do
		[ -x "$BIN/$b" ] || { echo "missing $BIN/$b (build first)" >&2; exit 1; }
	done
	WORK=$(mktemp -d "${TMPDIR:-/tmp}/endocal-daemon.XXXXXX")
	DM_PID=
	SIM_PID=
	export ENDOCAL_LCM_URL="udpm://239.255.76.67:7667?ttl=0"
	trap dm_cleanup EXIT
	# a signal must go through exit, or bash dies without running the EXIT trap and
	# leaves the emulator and the daemon behind
	trap 'exit 130' INT
	trap 'exit 143' TERM
	printf 'endocal test tool definition (polaris-sim accepts any ROM)\n' >"$WORK/scope.rom"
}

dm_session() {
	DM_FRAMES=$1
	DM_SEED=$2
	"$BIN/endocal" synth --frames "$DM_FRAMES" --seed "$DM_SEED" --rate 30 --out "$WORK/session.csv" \
		--truth "$WORK/truth.json" >"$WORK/synth.out" || fail "endocal synth failed"
}

dm_sim_start() {
	rm -f "$WORK/tty" "$WORK/sim.pid"
	local motion=(--session "$WORK/session.csv")
	[ -n "${DM_SIM_TRAJECTORY:-}" ] && motion=(--trajectory "$DM_SIM_TRAJECTORY")
	"$BIN/polaris-sim" "${motion[@]}" --link "$WORK/tty" --pidfile "$WORK/sim.pid" --quiet "$@" \
		>>"$WORK/sim.log" 2>&1 &
	SIM_PID=$!
	local i
	for i in $(seq 100); do
		[ -e "$WORK/tty" ] && [ -s "$WORK/sim.pid" ] && return 0
		sleep 0.05
	done
	fail "polaris-sim did not create its pty"
}

dm_sim_stop() {
	[ -n "$SIM_PID" ] || return 0
	kill "$SIM_PID" 2>/dev/null
	wait "$SIM_PID" 2>/dev/null || true
	SIM_PID=
}

dm_sim_kill() {
	[ -n "$SIM_PID" ] || return 0
	kill -9 "$SIM_PID" 2>/dev/null
	wait "$SIM_PID" 2>/dev/null || true
	SIM_PID=
}

dm_daemon_start() {
	local cfg=(--no-config)
	[ -n "${DM_CONFIG:-}" ] && cfg=(--config "$DM_CONFIG")
	"$BIN/endocald" "${cfg[@]}" \
		--set serial.port="$WORK/tty" --set serial.transport=tty --set serial.break_pidfile="$WORK/sim.pid" \
		--set tool="$WORK/scope.rom" --set camera.source=synthetic --set synth.seed="$DM_SEED" \
		--set synth.session_frames="$DM_FRAMES" --set synth.session_rate_hz=30 \
		--set state_dir="$WORK" --set lcm.url="$ENDOCAL_LCM_URL" --set startup.degraded_timeout_s=5 \
		"$@" >>"$WORK/endocald.log" 2>&1 &
	DM_PID=$!
}

dm_daemon_stop() {
	[ -n "$DM_PID" ] || return 0
	local t0 t1
	t0=$(date +%s%N)
	kill -TERM "$DM_PID" 2>/dev/null
	DM_RC=0
	wait "$DM_PID" || DM_RC=$?
	t1=$(date +%s%N)
	DM_STOP_MS=$(((t1 - t0) / 1000000))
	DM_PID=
}

dm_status_json() {
	"$BIN/endocal" status --json --timeout 3 2>/dev/null
}

dm_wait() {
	local expr=$1 secs=$2 end s
	end=$(($(date +%s) + secs))
	while [ "$(date +%s)" -le "$end" ]; do
		s=$(dm_status_json) && echo "$s" | jq -e "$expr" >/dev/null 2>&1 && return 0
		sleep 0.3
	done
	return 1
}

# rotation angle of X_truth^-1 X (deg) and |t - t_truth| (mm), from 4x4 matrices
dm_x_error() {
	jq -n --slurpfile r "$1" --slurpfile t "$2" -r '
		($r[0].X_marker_from_camera) as $a | ($t[0].X_marker_from_camera) as $b |
		([range(0;3) | . as $i | range(0;3) | . as $j | $a[$i][$j] * $b[$i][$j]] | add) as $tr |
		(if (($tr - 1) / 2) > 1 then 1 elif (($tr - 1) / 2) < -1 then -1 else (($tr - 1) / 2) end) as $c |
		(($c | acos) * 180 / 3.141592653589793) as $rot |
		([range(0;3) | ($a[.][3] - $b[.][3]) | . * .] | add | sqrt) as $tr_err |
		"\($rot) \($tr_err)"'
}
