#!/usr/bin/env bash
# tests/run.sh [--unit-only] BUILD [ASAN_BUILD]
# Runs every unit test binary of BUILD (and of ASAN_BUILD under ASan+UBSan), then, unless
# --unit-only, every integration script tests/it_*.sh with BUILD's binaries.
# Prints one line per test program and ends with "tests: N passed, N failed".
set -u
unit_only=0
[ "${1:-}" = --unit-only ] && { unit_only=1; shift; }
build=${1:?usage: tests/run.sh [--unit-only] BUILD [ASAN_BUILD]}
asan=${2:-}
here=$(cd "$(dirname "$0")" && pwd)
top=$(cd "$here/.." && pwd)
pass=0 fail=0 failed=()
logdir=$build/test-logs
mkdir -p "$logdir"
export CMOCKA_MESSAGE_OUTPUT=stdout
export ENDOCAL_TOP=$top
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
export ASAN_OPTIONS=detect_leaks=1:abort_on_error=0

run_one() {   # name command...
	local name=$1; shift
	local log=$logdir/$(echo "$name" | tr '/ ' '__').log
	local t0=$SECONDS
	if "$@" >"$log" 2>&1; then
		pass=$((pass + 1)); printf '  ok    %-40s %3ds\n' "$name" $((SECONDS - t0))
		# a part that was skipped says so here, not only in the log
		grep -m 1 '^ *skip' "$log" | sed 's/^ */        ~ /'
	else
		fail=$((fail + 1)); failed+=("$name"); printf '  FAIL  %-40s %3ds  (log: %s)\n' "$name" $((SECONDS - t0)) "$log"
		# the checks that failed first (a script's dump at its end may hide them), then the tail
		if grep -q '^ *FAIL' "$log"; then
			grep '^ *FAIL' "$log" | head -n 10 | sed 's/^/        ! /'
		fi
		tail -n 30 "$log" | sed 's/^/        | /'
	fi
}

echo "unit tests ($build)"
for t in "$build"/tests/test_*; do
	[ -x "$t" ] || continue
	run_one "$(basename "$t")" "$t"
done
if [ -n "$asan" ]; then
	echo "unit tests under ASan+UBSan ($asan)"
	for t in "$asan"/tests/test_*; do
		[ -x "$t" ] || continue
		run_one "asan/$(basename "$t")" env ENDOCAL_SANITIZED=1 "$t"
	done
fi
if [ $unit_only = 0 ]; then
	echo "integration tests"
	for s in "$here"/it_*.sh; do
		[ -f "$s" ] || continue
		# the cart VM is `make hil` (README): too long for this run's budget
		[ "$(basename "$s")" = it_cart_vm.sh ] && continue
		run_one "$(basename "$s")" bash "$s" "$build"
	done
fi
echo "tests: $pass passed, $fail failed"
[ $fail = 0 ]
