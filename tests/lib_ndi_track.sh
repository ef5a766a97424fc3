# tests/lib_ndi_track.sh — what the clean-tracking runs it_ndi_track.sh (pty) and
# it_ndi_tcp.sh (TCP) share (sourced after lib_ndi_it.sh, whose kv and expect_eq it uses):
#   ndi_trajectory FILE        the 3-tool trajectory polaris-sim plays (--trajectory):
#                              one row per frame and tool, t = k/60 exactly, 14 s
#   expect_lost_explained WHAT sets lost to track.cnt's frames_lost; the check WHAT fails
#                              unless each lost frame is one the driver measured as a host
#                              stall (frames_lost_stalled); says the load when any was lost
ndi_trajectory() {
	awk 'BEGIN {
	print "t,tool,qw,qx,qy,qz,x,y,z"
	for (k = 0; k <= 840; k++) for (j = 0; j < 3; j++) {
		t = k / 60; a = 0.7 * sin(0.5 * t + j) + 0.2 * j
		ax = sin(0.3 * t + j); ay = cos(0.2 * t); az = 0.6 + 0.2 * j
		n = sqrt(ax * ax + ay * ay + az * az); s = sin(a / 2)
		printf "%.17g,%d,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n", t, j, cos(a / 2), s * ax / n, s * ay / n, s * az / n,
			150 * cos(0.4 * t + j), 90 * sin(0.6 * t) - 20 * j, -1350 + 80 * sin(0.25 * t + j)
	}
}' >"${1:?usage: ndi_trajectory FILE}"
}

expect_lost_explained() {
	lost=$(kv "$WORK/track.cnt" frames_lost)
	expect_eq "${1:?usage: expect_lost_explained WHAT}" $((lost - $(kv "$WORK/track.cnt" frames_lost_stalled))) 0
	[ "$lost" = 0 ] || echo "  info $lost frame(s) lost during host stalls (load: $(cut -d' ' -f1-3 /proc/loadavg))"
}
