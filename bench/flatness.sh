#!/usr/bin/env bash
# The flatness target of docs/performance.md (cost per cell-step of the
# 100 x 100 CD base within 1.2x of the 10 x 10 tissue's), read RUNS times
# (12 by default): each run is `stratum bench perf --case base10 --case
# base100`, which times the two sizes taking turns in one process (12 rounds),
# run by bench/perf.sh (its table of medians first). On a shared VM one
# reading swings by +-5 % with the minute, so this then prints every run's
# ratio and their median, quartiles and extremes, and how many are within
# 1.2x; the raw JSON of every run goes to bench/flatness.json.
#   bench/flatness.sh                  # 12 runs, ~4 min
#   bench/flatness.sh 6 /tmp/fill.json # 6 runs from a saved filled tissue
#   STRATUM=/tmp/x/stratum bench/flatness.sh   # a privately built binary
set -eu
cd "$(dirname "$0")/.."
runs=${1:-12}
snap=${2:-}
case "$runs" in '' | *[!0-9]*) runs=0 ;; esac
runs=$((10#$runs))
if [ "$runs" -lt 1 ]; then echo "bench/flatness.sh: RUNS must be a positive integer, got '${1:-}'" >&2; exit 2; fi
[ -z "$snap" ] || [ -r "$snap" ] || { echo "bench/flatness.sh: SNAPSHOT '$snap' is not a readable file" >&2; exit 2; }
bin=${STRATUM:-build/stratum}
[ -n "${STRATUM:-}" ] || make -s build/stratum
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if [ -z "$snap" ]; then # the filled 10 x 10 tissue, once (the 21-day fill, ~7 s)
  snap=$tmp/fill.json
  "$bin" run paper-fill --snapshot-out "$snap" --quiet > /dev/null
fi
out=bench/flatness.json
OUT=$out REPEATS=$runs STRATUM=$bin bench/perf.sh --from-snapshot "$snap" --case base10 --case base100
echo
python3 - "$out" <<'PY'
import json, statistics, sys
runs = json.load(open(sys.argv[1]))
f = [r["flatness"]["ratio"] for r in runs]
s = sorted(f)
q = statistics.quantiles(s, n=4) if len(s) >= 2 else [s[0]] * 3
print("flatness by run (base100 over base10, cost per cell-step, interleaved):", " ".join(f"{x:.3f}" for x in f))
print(f"median {statistics.median(f):.3f}x, quartiles {q[0]:.3f} .. {q[2]:.3f}, extremes {s[0]:.3f} .. {s[-1]:.3f}; "
      f"within 1.2x: {sum(x <= 1.2 for x in f)} of {len(f)}")
print(f"base10 {statistics.median(r['flatness']['base10_cell_steps_per_s'] for r in runs) / 1e6:.2f} and base100 "
      f"{statistics.median(r['flatness']['base100_cell_steps_per_s'] for r in runs) / 1e6:.2f} M cell-steps/s (medians)")
PY
