#!/usr/bin/env bash
# The libFuzzer targets of tests/fuzz/ (scripts/fuzz.sh) in `make test`: each
# replays its committed corpus (tests/fuzz/corpus/T: the seeds and every input
# a campaign found breaking a promise, once fixed), then fuzzes on for a fixed
# number of runs from a fixed seed (the same mutations every time), under
# AddressSanitizer and UBSan; then the daemon built the same way takes 2 000
# random requests (api_fuzz.py, seed 2). TAP-style lines.
set -u
cd "$(dirname "$0")/../.."
if ! scripts/fuzz.sh build >/tmp/stratum-fuzz-build.$$ 2>&1; then
  cat /tmp/stratum-fuzz-build.$$
  rm -f /tmp/stratum-fuzz-build.$$
  echo "not ok - fuzz: the targets build with clang and the sanitizers"
  exit 1
fi
rm -f /tmp/stratum-fuzz-build.$$
echo "ok - fuzz: the targets build with clang and the sanitizers"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
rc=0
# LeakSanitizer cannot run under ptrace (strace, gdb, some sandboxes): then the targets run without it.
leaks=
if ! (cd "$tmp" && "$OLDPWD/build/fuzz/fuzz_beta" -runs=1 "$OLDPWD/tests/fuzz/corpus/beta" >"$tmp/lsan" 2>&1) &&
   grep -q "LeakSanitizer has encountered a fatal error" "$tmp/lsan"; then
  leaks=-detect_leaks=0
  export ASAN_OPTIONS="detect_leaks=0${ASAN_OPTIONS:+:$ASAN_OPTIONS}"
  echo "# LeakSanitizer cannot run here: the targets run without its leak checks"
fi
for t in scene snapshot set setarg beta; do
  n=$(ls tests/fuzz/corpus/$t | wc -l)
  if (cd "$tmp" && "$OLDPWD/build/fuzz/fuzz_$t" $leaks -runs=0 -timeout=60 -rss_limit_mb=4096 "$OLDPWD/tests/fuzz/corpus/$t" >"$tmp/$t.replay" 2>&1); then
    echo "ok - fuzz: $t: the $n inputs of its corpus keep every promise"
  else
    tail -n 30 "$tmp/$t.replay"
    echo "not ok - fuzz: $t: an input of its corpus breaks a promise (above)"
    rc=1
  fi
  mkdir -p "$tmp/c-$t"
  if (cd "$tmp" && "$OLDPWD/build/fuzz/fuzz_$t" $leaks -seed=1 -runs=${FUZZ_RUNS:-3000} -timeout=60 -rss_limit_mb=4096 -max_len=32768 \
        "c-$t" "$OLDPWD/tests/fuzz/corpus/$t" >"$tmp/$t.run" 2>&1); then
    echo "ok - fuzz: $t: ${FUZZ_RUNS:-3000} runs from seed 1 keep every promise"
  else
    tail -n 30 "$tmp/$t.run"
    echo "not ok - fuzz: $t: a mutated input breaks a promise (above; the input is in the log)"
    rc=1
  fi
done
# The daemon under the same sanitizers, driven by random requests (api_fuzz.py).
python3 tests/fuzz/api_fuzz.py --requests "${API_FUZZ_REQUESTS:-2000}" --seed 2 || rc=1
exit $rc
