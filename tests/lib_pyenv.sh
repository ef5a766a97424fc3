# tests/lib_pyenv.sh — finds a Python for the integration tests that run a Python client
# (sourced). The candidates, in order: $ENDOCAL_PYTHON, BUILD/pyenv/bin/python (the venv
# `make pyenv` makes from tests/python-requirements.txt), python3.
#   py_find BUILD MODULE  sets PY to the first candidate that imports MODULE and returns 0;
#                         otherwise prints one 'skip:' line saying why and returns 1, or,
#                         when BUILD/pyenv was made (its .ok stamp) and still cannot import
#                         MODULE, prints a 'FAIL' line and returns 2: a broken venv must not
#                         pass as a skip
py_find() {
	local build=${1:?usage: py_find BUILD MODULE} mod=${2:?usage: py_find BUILD MODULE} cand
	local venv=$build/pyenv
	PY=
	for cand in ${ENDOCAL_PYTHON:-} "$venv/bin/python" python3; do
		if [ -x "$(command -v "$cand" 2>/dev/null)" ] && "$cand" -c "import $mod" 2>/dev/null; then
			PY=$cand
			return 0
		fi
	done
	if [ -f "$venv/.ok" ]; then
		echo "FAIL $venv was made (make pyenv) but cannot import $mod: $("$venv/bin/python" -c "import $mod" 2>&1 | tail -n 1)"
		return 2
	fi
	if [ -f "$venv/.offline" ]; then
		echo "skip: no Python module $mod: $(cat "$venv/.offline")"
	else
		echo "skip: no Python module $mod for ${ENDOCAL_PYTHON:+$ENDOCAL_PYTHON, }$venv/bin/python or python3" \
			"(make pyenv installs tests/python-requirements.txt in $venv)"
	fi
	return 1
}
