#!/usr/bin/env bash
# it_binary_libs.sh BUILD — the binaries map only the shared libraries they use
# (issue 9; the list and the reasons are in docs/architecture.md, "Shared libraries"):
#   - ldd: endocald at most DAEMON_MAX libraries, endocal at most CLI_MAX, polaris-sim
#     at most SIM_MAX (the vDSO not counted, ld.so counted);
#   - none of them maps a shared OpenCV, GDAL, X11/GL, poppler, curl, ODBC or OpenEXR
#     library, nor libsystemd (notify.c speaks the protocol itself);
#   - the running daemon (polaris-sim tracker, synthetic camera, vision worker busy)
#     maps no library beyond ldd's list except libtbbmalloc (TBB loads it itself), read
#     from /proc/PID/maps: nothing is dlopen'ed behind the limit's back.
# A new dependency must raise a limit here and say why in docs/architecture.md.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_daemon_it.sh"
build=$(cd "${1:?usage: it_binary_libs.sh BUILD}" && pwd)
dm_netns "$0" "$build"
DM_NAME=it_binary_libs
DAEMON_MAX=15
CLI_MAX=15
SIM_MAX=5
FORBIDDEN='libopencv_|libsystemd|libgcrypt|libgdal|libX11|libxcb|libGL|libpoppler|libcurl|libodbc|libOpenEXR|libIlm|libavcodec|libgstreamer'

dm_setup "$build"
libs() { ldd "$1" | awk '/=> \// {print $3} /^\t\// {print $1}' | xargs -r -n1 basename | sort -u; }
check_bin() {   # name max
	local n list
	list=$(libs "$BIN/$1")
	n=$(echo "$list" | grep -c .)
	echo "$1: $n shared libraries (limit $2)"
	[ "$n" -le "$2" ] || fail "$1 maps $n shared libraries, more than $2: $(echo "$list" | paste -sd ' ')"
	if echo "$list" | grep -E "$FORBIDDEN" >/dev/null; then
		fail "$1 maps $(echo "$list" | grep -E "$FORBIDDEN" | paste -sd ' ')"
	fi
}
check_bin endocald $DAEMON_MAX
check_bin endocal $CLI_MAX
check_bin polaris-sim $SIM_MAX

# the running daemon
dm_session 200 5
dm_sim_start
dm_daemon_start
dm_wait '.tracker == "up" and .camera == "up"' 30 || fail "tracker and camera not up within 30 s"
dm_wait '.pairs > 0' 30 || fail "no pose pair (vision worker) within 30 s"
mapped=$(awk '$6 ~ /\.so/ {print $6}' "/proc/$DM_PID/maps" | xargs -r -n1 basename | sort -u)
dm_daemon_stop
# maps shows real file names (libz.so.1.2.13), ldd the sonames (libz.so.1): compare
# by the name up to ".so"
stem() { sed 's/\.so.*//' | sort -u; }
extra=$(comm -13 <(libs "$BIN/endocald" | stem) <(echo "$mapped" | stem) | grep -v '^libtbbmalloc' || true)
[ -z "$extra" ] || fail "the running daemon maps libraries ldd does not list: $(echo "$extra" | paste -sd ' ')"
n=$(echo "$mapped" | grep -c .)
echo "running endocald: $n shared libraries mapped"
[ "$n" -le $((DAEMON_MAX + 1)) ] || fail "the running daemon maps $n shared libraries"
echo "it_binary_libs: ok"
