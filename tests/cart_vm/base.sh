# tests/cart_vm/base.sh — sourced by tests/it_cart_vm.sh: the cached Debian 12 base image.
#   cv_base DEB   sets BASE_IMG, BASE_KERNEL, BASE_INITRD (built once per package list)
# debootstrap --variant=minbase bookworm from the mirror this host's apt uses, with systemd
# as init, udev, kmod, iproute2, Debian's kernel (vivid is one of its modules) and the
# packages the .deb depends on (so that dpkg -i in the VM, which has no network, finds them
# installed), plus the test's own in-VM needs (jq). Written as an ext4 image (mkfs.ext4 -d,
# no loop mount) that each run copies; the kernel and initramfs are taken out of it.
# Cache: $CV_CACHE (default ${ENDOCAL_CACHE:-/var/cache/endocal}/cart-vm), ~1.2 GB.

CV_RECIPE=4   # bump when the recipe below changes

cv_deb_depends() {   # the first alternative of each Depends entry, without its version
	dpkg-deb -f "$1" Depends | tr ',' '\n' | sed -e 's/|.*//' -e 's/(.*)//' -e 's/[[:space:]]//g' | grep -v '^$' | sort -u
}

cv_base() {
	local deb=$1 pkgs key tmpb mirror t0
	pkgs="systemd systemd-sysv udev dbus kmod iproute2 procps linux-image-amd64 jq $(cv_deb_depends "$deb" | tr '\n' ' ')"
	key=$(echo "$CV_RECIPE $pkgs" | sha256sum | cut -c1-12)
	BASE_DIR=$CV_CACHE/base-$key
	BASE_IMG=$BASE_DIR/root.img
	if [ ! -f "$BASE_DIR/ok" ]; then
		mirror=$(apt-get indextargets --format '$(REPO_URI) $(RELEASE)' 'Created-By: Packages' 2>/dev/null |
			awk '$2 == "bookworm" { print $1; exit }')
		[ -n "$mirror" ] || cv_skip "apt has no bookworm source configured (debootstrap needs a mirror)"
		mkdir -p "$CV_CACHE"
		rm -rf "$CV_CACHE"/base-* "$CV_CACHE"/tmp-*
		tmpb=$(mktemp -d "$CV_CACHE/tmp-XXXXXX")
		cv_log "building the base image (debootstrap bookworm from $mirror; a few minutes, once): $pkgs"
		t0=$SECONDS
		debootstrap --variant=minbase --include="$(echo $pkgs | tr ' ' ,)" bookworm "$tmpb/root" "$mirror" \
			>"$tmpb/debootstrap.log" 2>&1 || { tail -n 20 "$tmpb/debootstrap.log" >&2; cv_fail "debootstrap failed"; }
		local r=$tmpb/root
		rm -rf "$r"/var/cache/apt/archives/*.deb "$r"/var/cache/apt/*.bin "$r"/var/lib/apt/lists/*_Packages
		echo cart >"$r/etc/hostname"
		echo '/dev/vda / ext4 rw,relatime 0 1' >"$r/etc/fstab"
		mkdir -p "$r/mnt/it"
		# the test's hook: runs the script of the test disk (vdb) once the system is up; the
		# script is per run, so changing it does not rebuild this image. The disk is mounted
		# here, not in fstab: its device unit waits for udev's coldplug, which takes longer
		# than any sane device timeout under software emulation; the kernel's node does not
		cat >"$r/etc/systemd/system/endocal-it.service" <<-'UNIT'
		[Unit]
		Description=endocal VM test: the test disk's guest script
		After=multi-user.target endocald.service

		[Service]
		Type=oneshot
		ExecStartPre=/bin/sh -c 'i=0; while [ ! -b /dev/vdb ] && [ $$i -lt 300 ]; do sleep 0.2; i=$$((i + 1)); done; mount -o ro /dev/vdb /mnt/it'
		ExecStart=/bin/sh /mnt/it/guest.sh
		StandardOutput=journal+console
		StandardError=journal+console

		[Install]
		WantedBy=multi-user.target
		UNIT
		chroot "$r" systemctl enable endocal-it.service >/dev/null 2>&1
		# no login prompt interleaving with the report, nothing that runs for minutes at boot
		chroot "$r" systemctl mask serial-getty@ttyS0.service getty@tty1.service apt-daily.timer \
			apt-daily-upgrade.timer e2scrub_all.timer fstrim.timer >/dev/null 2>&1 || true
		# the journal on disk, so that a later boot can read an earlier one
		mkdir -p "$r/var/log/journal"
		ls "$r"/boot/vmlinuz-* "$r"/boot/initrd.img-* >/dev/null 2>&1 || cv_fail "no kernel or initramfs in the base"
		local k
		k=$(ls "$r"/boot/vmlinuz-* | sort -V | tail -n1)
		cp "$k" "$tmpb/vmlinuz"
		cp "$r/boot/initrd.img-${k##*/vmlinuz-}" "$tmpb/initrd.img"
		grep -rqs 'vivid.ko' "$r"/lib/modules/*/modules.dep || cv_fail "no vivid module in the base's kernel"
		local mb=$(( $(du -sm "$r" | cut -f1) + 600 ))
		mkfs.ext4 -q -F -L cart -d "$r" "$tmpb/root.img" "${mb}M" >"$tmpb/mkfs.log" 2>&1 ||
			{ cat "$tmpb/mkfs.log" >&2; cv_fail "mkfs.ext4 of the base failed"; }
		rm -rf "$r"
		touch "$tmpb/ok"
		mv "$tmpb" "$BASE_DIR"
		cv_log "base image built in $((SECONDS - t0)) s: $(du -sh --apparent-size "$BASE_IMG" | cut -f1) ($(du -sh "$BASE_IMG" | cut -f1) used)"
	fi
	BASE_KERNEL=$BASE_DIR/vmlinuz
	BASE_INITRD=$BASE_DIR/initrd.img
}
