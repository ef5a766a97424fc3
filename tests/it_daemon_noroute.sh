#!/usr/bin/env bash
# it_daemon_noroute.sh BUILD — endocald on a host without a multicast route (a private
# network namespace with loopback only, as an offline cart before endocal-lcm-route ran):
# LCM udpm cannot be made, and the daemon must not exit: it tracks and pairs, its journal
# (stderr) and its status line say "LCM DOWN: no route to 239.255.76.67" with the command
# that fixes it, it retries; once that very command is run, the bus comes up within the
# back-off (8 s at most) and `endocal status` answers with the tracking that went on.
# Then the route script the package installs (endocal-lcm-route) is run in a second
# namespace: the route it makes carries src 127.0.0.1 on lo and LCM works through it.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
top=$(cd "$here/.." && pwd)
build=$(cd "${1:?usage: it_daemon_noroute.sh BUILD}" && pwd)
if [ -z "${ENDOCAL_NETNS:-}" ]; then
	unshare -rn true 2>/dev/null || { echo "it_daemon_noroute: skipped: no user namespaces here"; exit 0; }
	exec unshare -rn env ENDOCAL_NETNS=1 bash "$0" "$build"
fi
. "$here/lib_daemon_it.sh"
DM_NAME=it_daemon_noroute
ip link set lo up
ip route show table main | grep -q . && fail "the namespace has routes: $(ip route show table main)"
dm_setup "$build"
dm_session 300 5
dm_sim_start
dm_daemon_start
fix="ip route add 239.255.76.67/32 dev lo src 127.0.0.1"

echo "== 1. no route: the daemon starts, tracks and says what is missing"
for _ in $(seq 100); do grep -q 'endocald: ready' "$WORK/endocald.log" && break; sleep 0.1; done
grep -q "endocald: LCM bus DOWN: no route to LCM's multicast group 239.255.76.67 .*run '$fix'" "$WORK/endocald.log" ||
	fail "the journal does not name the missing route and its fix"
grep -q "^endocald: ready: .*LCM DOWN: no route to 239.255.76.67: $fix" "$WORK/endocald.log" ||
	fail "READY (tracker and camera up) without the missing route in the status line"
sleep 3
kill -0 "$DM_PID" 2>/dev/null || fail "endocald exited without a route"
grep -q 'LCM bus not recreated .*no route to LCM' "$WORK/endocald.log" || fail "no retry logged"
echo "   $(grep -c 'LCM bus not recreated' "$WORK/endocald.log") retries in 3 s; status line: $(grep '^endocald: ready' "$WORK/endocald.log" | cut -c1-140)"

echo "== 2. the command the daemon names: the bus comes up by itself"
t0=$(date +%s%N)
$fix
for _ in $(seq 120); do grep -q 'LCM bus recreated' "$WORK/endocald.log" && break; sleep 0.1; done
grep -q 'LCM bus recreated' "$WORK/endocald.log" || fail "bus not recreated within 12 s of the route"
ms=$((($(date +%s%N) - t0) / 1000000))
s=$(dm_status_json) || fail "no status over LCM after the route was added"
echo "$s" | jq -e '.tracker == "up" and .camera == "up" and .tracker_frames > 100' >/dev/null ||
	fail "status after the route: $s"
echo "   bus up ${ms} ms after the route; tracker frames counted meanwhile: $(echo "$s" | jq .tracker_frames)"
dm_daemon_stop
[ "$DM_RC" = 0 ] || fail "endocald exited $DM_RC on SIGTERM"

echo "== 3. the package's route script in a fresh namespace"
script=$WORK/endocal-lcm-route
sed -e "s|^endocald=.*|endocald=$BIN/endocald|" "$top/systemd/endocal-lcm-route" >"$script"
printf 'tool = "%s"\ncamera.source = synthetic\nlcm.url = "udpm://239.255.76.68:7668?ttl=0"\n' "$WORK/scope.rom" >"$WORK/route.conf"
unshare -n sh -c "ip link set lo up; sh '$script' '$WORK/route.conf' && ip route get 239.255.76.68" >"$WORK/route.out" 2>&1 ||
	{ cat "$WORK/route.out" >&2; fail "endocal-lcm-route failed"; }
grep -q 'multicast 239.255.76.68 dev lo src 127.0.0.1' "$WORK/route.out" || { cat "$WORK/route.out" >&2; fail "route not on lo from 127.0.0.1"; }
unshare -n sh -c "ip link set lo up; sh '$script' '$WORK/route.conf' && sh '$script' '$WORK/route.conf'" >/dev/null 2>&1 ||
	fail "endocal-lcm-route is not safe to run twice"
echo 'camera.fps = fast' >>"$WORK/route.conf"
! unshare -n sh "$script" "$WORK/route.conf" >/dev/null 2>&1 || fail "endocal-lcm-route accepted an invalid configuration"
echo "it_daemon_noroute: ok"
