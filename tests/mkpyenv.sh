#!/usr/bin/env bash
# tests/mkpyenv.sh DIR REQUIREMENTS — makes DIR a venv of python3 with the pinned wheels of
# REQUIREMENTS (tests/python-requirements.txt), for the integration tests that run a
# Python client (tests/lib_pyenv.sh finds it). Run by `make pyenv`, which `make test` runs.
# Non-interactive; leaves the system Python alone.
#   success: DIR/.ok written (make's stamp: nothing is reinstalled while it is newer than
#            REQUIREMENTS)
#   the registry cannot be reached (an offline machine): DIR/.offline says why, exit 0,
#            and the tests that need DIR skip with that line; the next run tries again
#   any other failure (no python3-venv, no wheel for this Python, a pin that does not
#            exist): exit 1 with pip's last lines, so that `make test` stops rather than
#            skipping the Python clients on a machine that could run them
# DIR.log holds the whole output of the last run.
set -u
dir=${1:?usage: tests/mkpyenv.sh DIR REQUIREMENTS}
req=${2:?usage: tests/mkpyenv.sh DIR REQUIREMENTS}
log=$dir.log
rm -f "$dir/.ok" "$dir/.offline"
mkdir -p "$(dirname "$dir")"
: >"$log"
# a venv left half made (an interrupted run) is made again
if ! "$dir/bin/python" -m pip --version >/dev/null 2>&1; then
	rm -rf "$dir"
	if ! python3 -m venv "$dir" >>"$log" 2>&1; then
		echo "pyenv: python3 -m venv $dir failed (Debian's python3-venv: make deps); $log:" >&2
		tail -n 5 "$log" >&2
		exit 1
	fi
fi
echo "pyenv: installing $(grep -v '^ *#' "$req" | grep . | tr '\n' ' ')into $dir"
if PIP_NO_INPUT=1 "$dir/bin/python" -m pip install --disable-pip-version-check --only-binary :all: \
	--timeout 20 --retries 2 -r "$req" >>"$log" 2>&1; then
	touch "$dir/.ok"
	echo "pyenv: ok: $("$dir/bin/python" -m pip freeze --disable-pip-version-check 2>/dev/null | tr '\n' ' ')"
	exit 0
fi
# pip says the same "No matching distribution" offline and for a missing pin: the
# connection errors before it tell the two apart
offline='NewConnectionError|Failed to establish a new connection|Temporary failure in name resolution|Name or service not known|Network is unreachable|No route to host|ConnectTimeoutError|Connection refused|ProxyError|Max retries exceeded'
if grep -Eq "$offline" "$log"; then
	why=$(grep -Eo "$offline" "$log" | head -n 1)
	echo "the package registry could not be reached when making $dir ($why; see $log)" >"$dir/.offline"
	echo "pyenv: $(cat "$dir/.offline"): the Python client tests will skip"
	exit 0
fi
echo "pyenv: pip install -r $req into $dir failed; $log ends:" >&2
tail -n 8 "$log" >&2
exit 1
