#!/usr/bin/env bash
# it_synth.sh BUILD — `endocal synth`: writes a session CSV and a truth JSON that read
# back (header, rows, keys), is deterministic for a seed, and rejects bad options with
# exit status 2 and a message naming the option.
set -eu
build=${1:?usage: it_synth.sh BUILD}
bin=$build/bin/endocal
tmp=$(mktemp -d /tmp/it_synth.XXXXXX)
trap 'rm -rf "$tmp"' EXIT
fail() { echo "it_synth: $*" >&2; exit 1; }

"$bin" synth --frames 120 --seed 5 --out "$tmp/a.csv" --truth "$tmp/a.json" --outliers 0.05 \
	--time-offset-ms 12.5 --eye-noise-depth-mm 2 >"$tmp/out.txt" || fail "synth failed"
grep -q "120 frames" "$tmp/out.txt" || fail "no summary line"
[ "$(head -n1 "$tmp/a.csv")" = "t,hx,hy,hz,hqw,hqx,hqy,hqz,ex,ey,ez,eqw,eqx,eqy,eqz" ] || fail "wrong header"
[ "$(wc -l <"$tmp/a.csv")" = 121 ] || fail "expected 120 rows"
awk -F, 'NR > 1 && NF != 15 { exit 1 }' "$tmp/a.csv" || fail "a row without 15 fields"
[ ! -e "$tmp/a.csv.tmp" ] && [ ! -e "$tmp/a.json.tmp" ] || fail "temporary files left behind"
jq -e '.X_marker_from_camera | length == 4 and all(length == 4)' "$tmp/a.json" >/dev/null || fail "X not 4x4"
jq -e '.G_tracker_from_grid[3] == [0,0,0,1]' "$tmp/a.json" >/dev/null || fail "G last row"
jq -e '.n_outliers == 6 and (.outliers | length) == 6' "$tmp/a.json" >/dev/null || fail "outliers"
jq -e '.params.frames == 120 and .params.seed == 5 and .params.time_offset_ms == 12.5 and .params.eye_noise_depth_mm == 2' \
	"$tmp/a.json" >/dev/null || fail "params"

# deterministic for a seed, different for another
"$bin" synth --frames 120 --seed 5 --out "$tmp/b.csv" --truth "$tmp/b.json" --outliers 0.05 \
	--time-offset-ms 12.5 --eye-noise-depth-mm 2 >/dev/null
cmp -s "$tmp/a.csv" "$tmp/b.csv" || fail "same seed, different CSV"
cmp -s "$tmp/a.json" "$tmp/b.json" || fail "same seed, different truth"
"$bin" synth --frames=120 --seed=6 --out="$tmp/c.csv" --truth="$tmp/c.json" >/dev/null
cmp -s "$tmp/a.csv" "$tmp/c.csv" && fail "different seeds, same CSV"

# bad options: exit 2, the option named, nothing written
for args in "--frames 1" "--frames 4097" "--frames ten" "--seed -3" "--outliers 0.6" "--rate 0" \
	"--time-offset-ms 2000" "--eye-noise-deg -1" "--hand-noise-mm inf" "--nonsense 3" "--frames"; do
	rm -f "$tmp/x.csv" "$tmp/x.json"
	set +e
	# shellcheck disable=SC2086
	"$bin" synth --out "$tmp/x.csv" --truth "$tmp/x.json" $args 2>"$tmp/err.txt" >/dev/null
	rc=$?
	set -e
	[ $rc = 2 ] || fail "'$args' exited $rc, expected 2"
	opt=${args%% *}
	grep -q -- "$opt" "$tmp/err.txt" || fail "'$args': message does not name $opt: $(cat "$tmp/err.txt")"
	[ ! -e "$tmp/x.csv" ] || fail "'$args' still wrote the CSV"
done
set +e
"$bin" synth --frames 10 --truth "$tmp/x.json" 2>"$tmp/err.txt" >/dev/null; rc=$?
set -e
[ $rc = 2 ] && grep -q -- "--out is required" "$tmp/err.txt" || fail "missing --out not reported"
set +e
"$bin" synth --frames 10 --out "$tmp/no/dir/x.csv" --truth "$tmp/x.json" 2>"$tmp/err.txt" >/dev/null; rc=$?
set -e
[ $rc = 1 ] && grep -q "no/dir" "$tmp/err.txt" || fail "unwritable --out not reported (exit $rc)"
"$bin" synth --help | grep -q -- "--time-offset-ms" || fail "--help"
echo "it_synth: ok"
