#!/usr/bin/env bash
# Interleaved A/B of the flatness target (docs/performance.md) between two
# stratum binaries: each run is `stratum bench perf --json --case base10
# --case base100 --from-snapshot SNAPSHOT` (the two sizes taking turns in one
# process), and the binaries take turns run by run (ABBA...), so a spell of
# the shared VM falls on both. Prints each binary's readings and medians (the
# flatness and both sizes' M cell-steps/s) and the median of the pairwise
# ratios B/A of the flatness.
#   bench/ab_flatness.sh OLD_BIN NEW_BIN [PAIRS] [SNAPSHOT]
#   bench/ab_flatness.sh /tmp/old/stratum build/stratum 8 /tmp/fill.json
# Without SNAPSHOT the filled 10 x 10 tissue is made once with NEW_BIN (~7 s).
set -eu
usage="usage: bench/ab_flatness.sh OLD_BIN NEW_BIN [PAIRS] [SNAPSHOT]"
case ${1:-} in -h | --help) echo "$usage"; exit 0 ;; esac
[ $# -ge 2 ] || { echo "$usage" >&2; exit 2; }
a=$1 b=$2 pairs=${3:-8} snap=${4:-}
for x in "$a" "$b"; do [ -x "$x" ] || { echo "bench/ab_flatness.sh: '$x' is not an executable" >&2; exit 2; }; done
case $pairs in '' | *[!0-9]* | 0) echo "bench/ab_flatness.sh: PAIRS must be a positive integer, got '$pairs'" >&2; exit 2 ;; esac
[ -z "$snap" ] || [ -r "$snap" ] || { echo "bench/ab_flatness.sh: SNAPSHOT '$snap' is not a readable file" >&2; exit 2; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if [ -z "$snap" ]; then
  snap=$tmp/fill.json
  "$b" run paper-fill --snapshot-out "$snap" --quiet > /dev/null
fi
python3 - "$a" "$b" "$pairs" "$snap" <<'PY'
import json, statistics, subprocess, sys
a, b, pairs, snap = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
res = {a: [], b: []}
for r in range(pairs):
    for x in ((a, b) if r % 2 == 0 else (b, a)):
        out = subprocess.run([x, "bench", "perf", "--json", "--from-snapshot", snap, "--case", "base10", "--case", "base100"],
                             capture_output=True, text=True, check=True).stdout
        j = json.loads(out)
        c = {k["case"]: k for k in j["cases"]}
        res[x].append((j["flatness"]["ratio"], c["base10"]["cell_steps_per_s"] / 1e6, c["base100"]["cell_steps_per_s"] / 1e6))
for name, x in (("A", a), ("B", b)):
    f = [v[0] for v in res[x]]
    print(f"{name} {x}: flatness {' '.join(f'{v:.3f}' for v in f)}  median {statistics.median(f):.3f}x; "
          f"base10 {statistics.median(v[1] for v in res[x]):.2f}, base100 {statistics.median(v[2] for v in res[x]):.2f} "
          f"M cell-steps/s (medians)")
pr = [q[0] / p[0] for p, q in zip(res[a], res[b])]
print(f"B/A flatness: median of pairwise ratios {statistics.median(pr):.3f} ({' '.join(f'{v:.3f}' for v in pr)})")
PY
