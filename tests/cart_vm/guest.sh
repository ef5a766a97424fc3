#!/bin/sh
# tests/cart_vm/guest.sh — what tests/it_cart_vm.sh runs inside the cart VM at each boot
# (endocal-it.service of the base image, after multi-user.target and endocald.service;
# stdout on the console). The phase is on the kernel command line (endocal_it=PHASE):
#   install  dpkg -i the package (its maintainer scripts create the user, enable and start
#            endocald); READY; a calibration through the CLI run as user cartui; the
#            watchdog (SIGSTOP of the daemon); power off
#   boot     the package's unit at boot: active, READY, never restarted, hardening, the RT
#            thread, the saved calibration announced; then a loop of saves (power cut)
#   cut      after a power cut: handeye.json valid, the daemon started with it; again the
#            loop of saves, or (endocal_it_last=1) power off
# Every line for the host starts with "IT:"; the host judges (it_cart_vm.sh).
T=/mnt/it
U=endocald.service
phase=$(sed -n 's/.*endocal_it=\([a-z]*\).*/\1/p' /proc/cmdline)
last=$(sed -n 's/.*endocal_it_last=\([0-9]*\).*/\1/p' /proc/cmdline)
say() { echo "IT: $*"; }
up() { cut -d' ' -f1 /proc/uptime; }
st() { systemctl show -p "$1" --value $U; }
status_json() { runuser -u cartui -- endocal status --json --timeout 3 2>/dev/null; }
wait_status() {   # JQ_EXPR SECONDS (of uptime: each status call may take its 3 s timeout)
	end=$(awk -v u="$(up)" -v s="$2" 'BEGIN { printf "%d", u + s }')
	while [ "$(up | cut -d. -f1)" -lt "$end" ]; do
		status_json | jq -e "$1" >/dev/null 2>&1 && return 0
		sleep 0.5
	done
	return 1
}
file_line() {   # what handeye.json holds, one line
	f=/var/lib/endocal/handeye.json
	if [ ! -e $f ]; then echo "absent"; return; fi
	if jq -e '.X_marker_from_camera | length == 4' $f >/dev/null 2>&1; then
		echo "valid sha=$(sha256sum $f | cut -c1-16) time=$(jq -r .time $f) pairs=$(jq -r .pairs $f)"
	else
		echo "INVALID sha=$(sha256sum $f | cut -c1-16) size=$(stat -c %s $f)"
	fi
}
report_unit() {
	pid=$(st MainPID)
	say "unit active=$(systemctl is-active $U) enabled=$(systemctl is-enabled $U) restarts=$(st NRestarts)" \
		"ready_at_s=$(st ActiveEnterTimestampMonotonic | awk '{ printf "%.1f", $1 / 1e6 }') pid=$pid" \
		"status=\"$(st StatusText)\""
	say "ready_line $(journalctl -b -u $U -o cat | grep -m1 '^endocald: ready' || echo none)"
	if [ "$pid" != 0 ]; then
		say "proc user=$(ps -o user= -p "$pid") groups=$(id -nG endocal | tr ' ' ,)" \
			"$(grep -E '^(NoNewPrivs|Seccomp|CapEff):' /proc/$pid/status | sed 's/:[[:space:]]*/=/' | tr '\n' ' ')"
		# the loop thread is the main thread: field 40 rt_priority, 41 policy (1 = SCHED_FIFO)
		for t in /proc/$pid/task/*; do
			s=$(sed 's/.*) //' $t/stat)
			echo "$(basename $t) $(cat $t/comm) $(echo "$s" | awk '{ print $38, $39 }')"
		done | while read -r tid comm prio pol; do
			say "thread tid=$tid comm=$comm main=$([ "$tid" = "$pid" ] && echo 1 || echo 0) policy=$pol rt_priority=$prio"
		done
		say "route $(ip route get 239.255.76.67 | head -n1)"
		say "exposure $(systemd-analyze security --no-pager $U 2>/dev/null | tail -n1)"
	fi
}
# a loop of saves: a short collection, then calibrations one after the other (each saves
# handeye.json); the host cuts the power at a random moment of it. 20 pairs are below the
# acceptance gate's 60 frames, so each save is forced (handeye.json says so): what is tested
# here is the file surviving the cut, and pairs come at ~1 Hz under software emulation
save_loop() {
	runuser -u cartui -- endocal collect clear >/dev/null 2>&1
	runuser -u cartui -- endocal collect start >/dev/null
	wait_status '.pairs_collected >= 20' 600 || say "WARN fewer than 20 pairs in 600 s"
	runuser -u cartui -- endocal collect stop >/dev/null
	say "SAVELOOP start uptime=$(up) $(file_line)"
	n=0
	while :; do
		n=$((n + 1))
		if runuser -u cartui -- endocal request calibrate --force --json >/tmp/r.json 2>/tmp/r.err; then
			say "SAVED n=$n uptime=$(up) $(file_line)"
		else
			say "SAVE-FAILED n=$n $(head -c 300 /tmp/r.err)"
		fi
	done
}

# the session epoch for the feeder: CLOCK_MONOTONIC of the tracker session's first frame,
# from the daemon's journal (the frame number it started at) and one frame of its stream
set_epoch() {
	f0=$(journalctl -b -u $U -o cat | sed -n 's/.*tracker: session [0-9]* started (frame \([0-9]*\)).*/\1/p' | tail -n1)
	line=$(runuser -u cartui -- endocal watch --channel tracker --count 1 2>/dev/null | grep '^tracker,' | head -n1)
	if [ -z "$f0" ] || [ -z "$line" ]; then say "WARN no tracker session to follow (frame '$f0', '$line')"; return 1; fi
	echo "$line" | awk -F, -v f0="$f0" '{ printf "%.0f\n", $2 * 1e9 - ($3 - f0) * 1e9 / 60 }' >/run/endocal-it.epoch.tmp
	mv /run/endocal-it.epoch.tmp /run/endocal-it.epoch
	say "epoch $(cat /run/endocal-it.epoch) (session from frame $f0; $line)" | cut -c1-160
}

id cartui >/dev/null 2>&1 || useradd -m -s /bin/sh cartui
# ENDOCAL_CART_VM_TOP=1 on the host: every 30 s the busiest threads and what the CPUs run
# (sysrq l), straight to the console at a real-time priority above the daemon's, to see
# what a slow boot waits on even when the journal cannot keep up
if grep -q 'endocal_it_top=1' /proc/cmdline; then
	(while :; do
		sleep 30
		{ echo "IT: top up $(up) load $(cut -d' ' -f1-3 /proc/loadavg)"
		  ps -eLo tid,cls,rtprio,pcpu,stat,wchan:24,comm --sort=-pcpu | head -n 10 | sed 's/^/IT: top /'
		  for t in /proc/$(pidof endocald 2>/dev/null | cut -d' ' -f1)/task/*; do
			[ -r "$t/stat" ] && echo "IT: cpu up=$(up) tid=${t##*/} $(sed 's/.*) //' "$t/stat" | awk '{ print "utime=" $12, "stime=" $13 }')"
		  done
		  echo "IT: top status $(status_json | jq -c '{pairs_collected, camera_hz, tracker_hz, pair_hz, drops_no_grid, drops_too_fast, drops_no_tracker}' 2>&1)"
		  echo l >/proc/sysrq-trigger; sleep 1
		  dmesg | tail -n 80 | grep -A14 'NMI backtrace for cpu' | grep -e 'Comm:' -e 'RIP:' -e '^ *\[[ 0-9.]*\]  [a-z_]' | tail -n 24 | sed 's/^/IT: bt /'
		} >/dev/console 2>&1
	done) &
	chrt -f -p 50 $! >/dev/null 2>&1 || true
fi
say "phase=$phase begins uptime=$(up)"
case $phase in
install)
	dpkg -s endocal >/dev/null 2>&1 && say "FAIL endocal already installed in the base image"
	# the camera: vivid at every boot, and its feeder before endocald
	echo vivid >/etc/modules-load.d/endocal-it-vivid.conf
	echo 'options vivid n_devs=1 node_types=0x101' >/etc/modprobe.d/endocal-it-vivid.conf
	cat >/etc/systemd/system/endocal-it-feed.service <<-UNIT
	[Unit]
	Description=endocal VM test: the endoscope (rendered frames into vivid's loop)
	After=systemd-modules-load.service
	Before=endocald.service

	[Service]
	# the test disk, mounted here too: this runs before endocal-it.service mounts it
	ExecStartPre=/bin/sh -c 'i=0; while { [ ! -c /dev/video1 ] || [ ! -b /dev/vdb ]; } && [ \$\$i -lt 300 ]; do sleep 0.2; i=\$\$((i + 1)); done; mkdir -p /run/it-feed; mountpoint -q /run/it-feed || mount -o ro /dev/vdb /run/it-feed'
	ExecStart=/run/it-feed/vivid_feed /dev/video0 /dev/video1 /run/it-feed/frames.raw 640 480 30 /run/endocal-it.epoch GREY
	ExecStartPost=/bin/sh -c 'i=0; while ! grep -q streaming /run/endocal-it-feed.log && [ \$\$i -lt 300 ]; do sleep 0.2; i=\$\$((i + 1)); done'
	StandardOutput=file:/run/endocal-it-feed.log

	[Install]
	WantedBy=multi-user.target
	UNIT
	modprobe vivid
	systemctl daemon-reload
	systemctl enable --now endocal-it-feed.service 2>&1 | sed 's/^/IT: feed: /'
	say "feed $(head -n1 /run/endocal-it-feed.log); $(ls -l /dev/video0 | awk '{ print $1, $3, $4 }')"
	# the operator's configuration first (as a cart's provisioning does), kept by dpkg
	mkdir -p /etc/endocal
	cp $T/endocald.conf $T/scope.rom $T/camera.yaml /etc/endocal/
	t0=$(up)
	dpkg -i --force-confold $T/endocal.deb >/tmp/dpkg.log 2>&1
	rc=$?
	say "dpkg rc=$rc seconds=$(awk -v a="$t0" -v b="$(up)" 'BEGIN { printf "%.1f", b - a }')"
	[ $rc = 0 ] || sed 's/^/IT: dpkg: /' /tmp/dpkg.log
	say "conffile $(dpkg-query -W -f='${Conffiles}' endocal | tr -s ' \n' ' ')"
	say "config_kept $(cmp -s $T/endocald.conf /etc/endocal/endocald.conf && echo yes || echo no)"
	say "route_unit $(systemctl is-active endocal-lcm-route.service)"
	report_unit
	wait_status '.tracker == "up" and .camera == "up"' 300 || say "WARN tracker/camera not up over LCM"
	set_epoch
	sleep 2
	# the calibration, as the cart's UI would make it: another user, over LCM
	say "cartui $(id cartui)"
	runuser -u cartui -- endocal collect start >/dev/null || say "FAIL collect start"
	t0=$(up)
	wait_status '.pairs_collected >= 150' 1200 || say "WARN fewer than 150 pairs in 1200 s"
	runuser -u cartui -- endocal collect stop >/dev/null
	say "collected $(status_json | jq -c '{pairs_collected, camera_hz, tracker_hz, pair_hz, drops_no_grid, drops_too_fast, drops_no_tracker}') in $(awk -v a="$t0" -v b="$(up)" 'BEGIN { printf "%.0f", b - a }') s"
	say "latency $(runuser -u cartui -- endocal request latency --apply 2>&1 | tr '\n' ' ' | cut -c1-200)"
	# the offset refined with X (issue 11): with the coarse latency alone (183.5 ms measured
	# through vivid's loop under software emulation) the gate refused a G spread of 5.3 mm
	runuser -u cartui -- endocal request calibrate --estimate-offset --json >/tmp/r.json 2>/tmp/r.err
	rc=$?
	if [ $rc = 0 ]; then
		say "RESULT $(jq -c . /tmp/r.json)"
	else
		say "FAIL calibrate: exit $rc: $(cat /tmp/r.err) $(jq -c '{status, message, verdict, verdict_reasons, pairs, motions_used, predicted_rot_err_deg, predicted_trans_err_mm, quality}' /tmp/r.json 2>/dev/null || head -c 600 /tmp/r.json)"
	fi
	say "saved $(file_line) owner=$(stat -c %U:%G /var/lib/endocal/handeye.json 2>/dev/null)"
	# the watchdog: the daemon's loop stopped
	pid=$(st MainPID)
	t0=$(up)
	kill -STOP "$pid"
	i=0
	while [ $i -lt 300 ]; do
		p2=$(st MainPID)
		[ "$p2" != 0 ] && [ "$p2" != "$pid" ] && break
		sleep 0.1
		i=$((i + 1))
	done
	say "WATCHDOG stopped_at=$t0 old_pid=$pid new_pid=$p2 new_start=$(st ExecMainStartTimestampMonotonic | awk '{ printf "%.2f", $1 / 1e6 }')" \
		"restarts=$(st NRestarts) watchdog_usec=$(st WatchdogUSec) restart_usec=$(st RestartUSec)"
	journalctl -b -u $U -o cat --no-pager | grep -i -E 'watchdog|killing|scheduled restart|signal' | sed 's/^/IT: journal: /'
	i=0
	while [ $i -lt 120 ] && [ "$(systemctl is-active $U)" != active ]; do sleep 0.5; i=$((i + 1)); done
	say "after_watchdog active=$(systemctl is-active $U)"
	;;
boot | cut)
	report_unit
	say "feed $(systemctl is-active endocal-it-feed.service) $(head -n1 /run/endocal-it-feed.log)"
	set_epoch
	say "calib_line $(journalctl -b -u $U -o cat | grep -m1 -E '^endocald: (calibration loaded|saved calibration NOT|no saved calibration)' || echo none)"
	say "file $(file_line)"
	say "loaded $(runuser -u cartui -- endocal result --json 2>/dev/null | jq -c '{X_marker_from_camera, message}')"
	if [ "$last" != 1 ]; then
		save_loop
	fi
	;;
*)
	say "FAIL unknown phase '$phase'"
	;;
esac
say "DONE phase=$phase uptime=$(up)"
sync
systemctl poweroff
