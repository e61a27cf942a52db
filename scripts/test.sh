#!/usr/bin/env bash
# Run every test suite; each prints TAP-style lines ("ok - ..." / "not ok - ...").
# Prints a closing line "tests: N passed, M failed" and exits non-zero on any failure.
set -u
cd "$(dirname "$0")/.." || exit 1
log=$(mktemp -d)/tests.log
fail_suites=0
run_suite() { # name, command...
  local name=$1; shift
  echo "== $name"
  if ! "$@" 2>&1 | tee -a "$log"; then fail_suites=$((fail_suites+1)); echo "not ok - suite $name exited non-zero" | tee -a "$log"; fi
}
for t in build/tests/*; do
  [ -x "$t" ] && run_suite "unit/$(basename "$t")" "$t"
done
for s in tests/*/run.sh; do
  [ -x "$s" ] && run_suite "$(basename "$(dirname "$s")")" "$s"
done
passed=$(grep -c '^ok ' "$log" || true)
failed=$(grep -c '^not ok ' "$log" || true)
echo
grep '^not ok ' "$log" | sed 's/^/  /'
echo "tests: $passed passed, $failed failed"
[ "$failed" -eq 0 ] && [ "$fail_suites" -eq 0 ] && [ "$passed" -gt 0 ]
