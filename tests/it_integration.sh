#!/usr/bin/env bash
# it_integration.sh BUILD — the integrator's kit as a new integrator uses it
# (docs/integration.md), against the demo's daemon (polaris-sim + synthetic camera, LCM
# on loopback in a private network namespace):
#   1. `make install DESTDIR=...` of this tree; examples/lcm_client.c built against the
#      staging tree with nothing but pkg-config (endocal-lcm.pc); the Python package
#      endocal_lcm imported from it
#   2. a collection recorded with lcm-logger (ENDOCAL_PAIR) while the daemon collects
#   3. the C client receives poses and asks for a calibration: X comes back
#   4. the Python client does the same, with the lcm wheel of build/pyenv (`make pyenv`,
#      which `make test` runs) or $ENDOCAL_PYTHON; skipped, with a line saying why, only
#      when no lcm module can be had (the registry was offline when make pyenv ran)
#   5. `endocal calibrate --lcm-log` on the recording gives the daemon's X (to 1e-9)
#   6. the daemon saved handeye-report.svg beside handeye.json; `endocal report` makes
#      one from handeye.json (and its session.csv) and from a session; all render
#      (rsvg-convert to PNG)
# The documented examples are the files that are built: docs/integration.md must hold
# them verbatim.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
top=$(cd "$here/.." && pwd)
. "$here/lib_daemon_it.sh"
. "$here/lib_pyenv.sh"
build=$(cd "${1:?usage: tests/it_integration.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_integration
dm_setup "$build"
LOGGER_PID=
trap 'if [ -n "$LOGGER_PID" ]; then kill "$LOGGER_PID" 2>/dev/null; fi; dm_cleanup' EXIT
ok() { echo "  ok   $*"; }

echo "== 1. make install DESTDIR, the C example built with pkg-config only, endocal_lcm importable"
dest=$WORK/dest
make -s -C "$top" --no-print-directory BUILD="$build" install DESTDIR="$dest" PREFIX=/usr/local \
	SYSCONFDIR=/etc >"$WORK/install.log" 2>&1 || { cat "$WORK/install.log"; fail "make install"; }
for f in share/endocal/lcmtypes/pose_pair.lcm include/endocal-lcm/endocal/endocal_tracker_frame.h \
	lib/libendocal-lcm.a lib/pkgconfig/endocal-lcm.pc lib/python3/dist-packages/endocal_lcm/__init__.py \
	share/doc/endocal/integration.md share/doc/endocal/examples/lcm_client.c; do
	[ -f "$dest/usr/local/$f" ] || fail "not installed: /usr/local/$f"
done
ok "installed: .lcm files, C headers, libendocal-lcm.a, endocal-lcm.pc, endocal_lcm, docs"
export PKG_CONFIG_SYSROOT_DIR=$dest PKG_CONFIG_PATH=$dest/usr/local/lib/pkgconfig
flags=$(pkg-config --cflags --libs endocal-lcm) || fail "pkg-config endocal-lcm"
cc -std=c11 -Wall -Wextra -Werror -o "$WORK/lcm_client" "$dest/usr/local/share/doc/endocal/examples/lcm_client.c" \
	$flags || fail "the C example does not build with pkg-config --cflags --libs endocal-lcm ($flags)"
unset PKG_CONFIG_SYSROOT_DIR PKG_CONFIG_PATH
ok "C example built: cc lcm_client.c \$(pkg-config --cflags --libs endocal-lcm)"
export PYTHONPATH=$dest/usr/local/lib/python3/dist-packages
python3 -c 'import endocal_lcm; assert set(endocal_lcm.CHANNELS) >= {"ENDOCAL_TRACKER", "ENDOCAL_PAIR", "ENDOCAL_RESULT"}' ||
	fail "endocal_lcm does not import from the staging tree"
ok "endocal_lcm imports from the staging tree"
# every channel of bus.h is in endocal_lcm.CHANNELS and in the table of docs/integration.md
for ch in $(sed -n 's/^#define BUS_CH_[A-Z_]* "\(ENDOCAL_[A-Z_]*\)"$/\1/p' "$top/include/endocal/bus.h"); do
	python3 -c "import endocal_lcm, sys; sys.exit('$ch' not in endocal_lcm.CHANNELS)" ||
		fail "channel $ch (bus.h) missing from endocal_lcm.CHANNELS (src/lcmtypes/python/__init__.py)"
	grep -q "^| \`$ch\` |" "$top/docs/integration.md" || fail "channel $ch (bus.h) missing from docs/integration.md's table"
done
ok "every channel of bus.h is in CHANNELS and in the documented table"
# the documentation shows the examples that are built here, byte for byte
for ex in lcm_client.c lcm_client.py; do
	awk -v f="$ex" '$0 ~ "^<!-- example " f " -->$" { on = 1; next } on && /^```/ { if (fence++) exit; next } on' \
		"$top/docs/integration.md" >"$WORK/doc_$ex"
	cmp -s "$WORK/doc_$ex" "$top/examples/$ex" || fail "docs/integration.md does not hold examples/$ex verbatim"
done
ok "docs/integration.md holds both examples verbatim"

echo "== 2. the demo's daemon; lcm-logger records ENDOCAL_PAIR during a collection"
dm_session 1024 42
dm_sim_start
dm_daemon_start
dm_wait '.tracker == "up" and .camera == "up"' 20 || fail "tracker and camera not up within 20 s"
# Debian's lcm-logger 1.3.1 takes the URL only as --lcm-url= (-l is refused)
lcm-logger --lcm-url="$ENDOCAL_LCM_URL" --channel=ENDOCAL_PAIR --flush-interval=50 -f "$WORK/pairs.lcmlog" \
	>"$WORK/logger.log" 2>&1 &
LOGGER_PID=$!
sleep 1
"$BIN/endocal" collect start >/dev/null
sleep "${IT_COLLECT_S:-25}"
"$BIN/endocal" collect stop >"$WORK/stop.txt"
n_collected=$(grep -o '[0-9]* pairs' "$WORK/stop.txt" | grep -o '[0-9]*')
sleep 1
kill -INT "$LOGGER_PID"
wait "$LOGGER_PID" 2>/dev/null || true
LOGGER_PID=
[ "${n_collected:-0}" -ge 70 ] || fail "only ${n_collected:-0} pairs collected, the acceptance gate wants 60 inlier frames (a loaded machine renders slowly: IT_COLLECT_S=40)"
ok "collected $n_collected pairs; recording $(stat -c %s "$WORK/pairs.lcmlog") bytes"

echo "== 3. the C client: poses, then a calibration"
"$WORK/lcm_client" "$ENDOCAL_LCM_URL" 10 >"$WORK/c.out" 2>&1 || { cat "$WORK/c.out"; fail "C client"; }
np=$(grep -c '^pose ' "$WORK/c.out" || true)
[ "$np" -ge 10 ] || fail "C client printed $np poses"
grep -q '^answer EC_OK' "$WORK/c.out" && grep -q '^X q ' "$WORK/c.out" || { cat "$WORK/c.out"; fail "C client: no X"; }
ok "C client: $np poses, $(grep '^X q' "$WORK/c.out")"

echo "== 4. the Python client"
set +e
py_find "$build" lcm
pyrc=$?
set -e
[ $pyrc = 2 ] && fail "the Python client: no lcm module in the venv make pyenv made"
if [ $pyrc = 0 ]; then
	"$PY" "$top/examples/lcm_client.py" "$ENDOCAL_LCM_URL" 10 >"$WORK/py.out" 2>&1 ||
		{ cat "$WORK/py.out"; fail "Python client ($PY)"; }
	np=$(grep -c '^pose ' "$WORK/py.out" || true)
	[ "$np" -ge 10 ] || fail "Python client printed $np poses"
	grep -q '^answer EC_OK' "$WORK/py.out" || { cat "$WORK/py.out"; fail "Python client: no X"; }
	ok "Python client ($PY, lcm $("$PY" -c 'import importlib.metadata as m; print(m.version("lcm"))' 2>/dev/null || echo '?')):" \
		"$np poses, $(grep '^X q' "$WORK/py.out")"
fi

echo "== 5. endocal calibrate --lcm-log: the daemon's X from the recording"
"$BIN/endocal" request calibrate --json >"$WORK/daemon.json" || { cat "$WORK/daemon.json"; fail "daemon calibration"; }
"$BIN/endocal" calibrate --lcm-log "$WORK/pairs.lcmlog" --json >"$WORK/offline.json" 2>"$WORK/offline.err" ||
	{ cat "$WORK/offline.err"; fail "calibrate --lcm-log"; }
"$BIN/endocal" calibrate --lcm-log "$WORK/pairs.lcmlog" --channel ENDOCAL_PAIR >/dev/null ||
	fail "calibrate --lcm-log --channel ENDOCAL_PAIR"
jq -e --argjson n "$n_collected" '.frames == $n' "$WORK/offline.json" >/dev/null ||
	fail "offline used $(jq .frames "$WORK/offline.json") pairs, the daemon collected $n_collected"
d=$(jq -n --slurpfile a "$WORK/daemon.json" --slurpfile b "$WORK/offline.json" '
	[range(0;4) as $i | range(0;4) as $j | ($a[0].X_marker_from_camera[$i][$j] - $b[0].X[$i][$j]) |
	 if . < 0 then -. else . end] | max')
echo "  max |X_daemon - X_offline| over the 16 entries: $d"
jq -n -e --argjson d "$d" '$d <= 1e-9' >/dev/null || fail "X differs by $d (> 1e-9)"
ok "the same X as the daemon (max difference $d <= 1e-9), $(jq -r '.motions_used' "$WORK/offline.json") motions"
# a log without the channel, and a log with a pair missing, are refused with the reason
set +e
"$BIN/endocal" calibrate --lcm-log "$WORK/pairs.lcmlog" --channel NOPE >/dev/null 2>"$WORK/e1"
rc1=$?
set -e
[ $rc1 = 1 ] && grep -q 'no pair of a collection on NOPE' "$WORK/e1" || fail "--channel NOPE: exit $rc1: $(cat "$WORK/e1")"
ok "a channel that is not in the log: $(cat "$WORK/e1")"

echo "== 6. the report page: saved beside handeye.json, and made offline from it; both render"
[ -s "$WORK/handeye-report.svg" ] || fail "no handeye-report.svg beside handeye.json"
[ ! -e "$WORK/.handeye-report.svg.tmp" ] || fail "a temporary report was left behind"
"$BIN/endocal" report "$WORK/handeye.json" --out "$WORK/offline-report.svg" >/dev/null || fail "endocal report handeye.json"
grep -q 'recomputed: equal to the saved X' "$WORK/offline-report.svg" ||
	fail "endocal report: the session beside handeye.json does not give its X"
"$BIN/endocal" report "$WORK/session.csv" --out "$WORK/session-report.svg" >/dev/null || fail "endocal report session.csv"
command -v rsvg-convert >/dev/null || fail "rsvg-convert missing (librsvg2-bin: make deps)"
for f in handeye-report offline-report session-report; do
	rsvg-convert -o "$WORK/$f.png" "$WORK/$f.svg" 2>"$WORK/rsvg.err" || fail "$f.svg does not render: $(cat "$WORK/rsvg.err")"
	[ "$(stat -c %s "$WORK/$f.png")" -gt 20000 ] || fail "$f.png is nearly empty"
done
grep -q 'verdict: accepted: predicted' "$WORK/handeye-report.svg" ||
	fail "handeye-report.svg does not show the acceptance gate's verdict: $(grep -o 'verdict: [^<]*' "$WORK/handeye-report.svg")"
grep -q 'verdict: accepted: .*(default limits)' "$WORK/session-report.svg" || fail "endocal report: no verdict"
for part in 'X = T_marker_from_camera' 'predicted error of X' 'G spread' \
	'rotation axes of the motions' 'per-frame residual: rotation' 'per-frame residual: translation' 'endocal 0' \
	'method cga, selection vq'; do
	grep -q "$part" "$WORK/handeye-report.svg" || fail "handeye-report.svg lacks '$part'"
done
mkdir -p "$build/test-logs" && cp "$WORK/handeye-report.png" "$build/test-logs/it_integration-handeye-report.png"
ok "handeye-report.svg saved by the daemon; endocal report from handeye.json and from session.csv;" \
	"all three render (PNG of the daemon's: $build/test-logs/it_integration-handeye-report.png)"
dm_daemon_stop
dm_sim_stop
echo "it_integration: ok"
exit 0
