#!/usr/bin/env bash
# it_ndicapi_net.sh BUILD — NDI's own network client reads frames from polaris-sim --tcp:
# ndicapi's ndiOpenNetwork (the PyPI package 'ndicapi', Python module ndicapy; not a
# dependency of endocal, only of this test) sets up a passive tool from a ROM file and
# a wired one (--active 1) and reads BX:0801 for 3 s; every pose it decodes must equal
# the one the emulator logged as sent for that frame and handle, and frames must advance
# at 60 Hz. So the emulator speaks the Combined API over TCP as NDI's library expects,
# not only as our driver does. ndicapy comes from build/pyenv (`make pyenv`, which `make
# test` runs; tests/python-requirements.txt pins it) or $ENDOCAL_PYTHON. Skips (exit 0, a
# 'skip:' line saying why) only when no ndicapy can be had (the registry was offline).
set -u
here=$(cd "$(dirname "$0")" && pwd)
. "$here/lib_ndi_it.sh"
. "$here/lib_pyenv.sh"
ndi_setup "${1:-}"
py_find "$BUILD" ndicapy
case $? in
1) exit 0 ;;
2) exit 1 ;;
esac
echo "ndicapi $("$PY" -c 'import importlib.metadata as m; print(m.version("ndicapi"))' 2>/dev/null || echo '?') ($PY)"
ndi_roms 1

echo "== ndicapi ndiOpenNetwork against polaris-sim --tcp, a ROM tool and a wired tool, 3 s of BX"
sim_start_tcp --active 1 --seed 5
timeout 30 "$PY" "$here/ndicapi_client.py" "${SIM_ADDR%:*}" "${SIM_ADDR##*:}" "$WORK/rom0.rom" 3 "$WORK/ndicapi.csv" \
	>"$WORK/ndicapi.out" 2>&1
rc=$?
sim_stop
cat "$WORK/ndicapi.out"
expect_eq "ndicapi client exit status" $rc 0
expect_eq "ROM chunks written by ndicapi (PVWR, 600 bytes)" "$(kv "$WORK/sim.stats" pvwr_commands)" 16
# handle -> motion tool: the emulator's frame log names tools, ndicapi handles. PHRQ gave
# the passive tool handle 02 (motion tool 0); the wired tool on handle 01 became motion
# tool 1 at its PINIT
read -r n bad missing notvalid frames span < <(awk -F, '
	function abs(x) { return x < 0 ? -x : x }
	FNR == 1 { next }
	FILENAME == ARGV[1] { S[$1 ":" $3] = $0; next }
	{ tool = $2 == 1 ? 1 : 0
	  key = $1 ":" tool
	  if (!(key in S)) { missing++; next }
	  if ($3 != "valid") { notvalid++; next }
	  split(S[key], r, ",")
	  for (c = 0; c < 8; c++) if (abs($(4 + c) - r[5 + c]) > 1e-6 * (abs(r[5 + c]) > 1 ? abs(r[5 + c]) : 1)) bad++
	  if (!(($1) in F)) { F[$1] = 1; nf++ }
	  if (!have || $1 < lo) lo = $1; if (!have || $1 > hi) hi = $1; have = 1
	  n++ }
	END { print n + 0, bad + 0, missing + 0, notvalid + 0, nf + 0, hi - lo }' "$WORK/frames.csv" "$WORK/ndicapi.csv")
expect_ge "samples read by ndicapi" "$n" 200
expect_eq "samples not equal to those sent" "$bad" 0
expect_eq "samples the emulator never sent" "$missing" 0
expect_eq "samples not valid" "$notvalid" 0
expect_ge "distinct frames read (3 s at 60 Hz)" "$frames" 100
expect_ge "frame numbers spanned" "$span" 170
ndi_finish
