#!/usr/bin/env bash
# Interleaved A/B timing of two stratum binaries on one scene (docs/performance.md):
# on a shared VM whose speed drifts by tens of percent over minutes, running
# old and new alternately and quoting medians and pairwise ratios is the only
# fair before/after.
#   bench/ab.sh OLD_BIN NEW_BIN [RUNS] [SCENE] [extra run args...]
#   bench/ab.sh /tmp/old/stratum build/stratum 5 paper-fill
set -eu
usage="usage: bench/ab.sh OLD_BIN NEW_BIN [RUNS] [SCENE] [extra run args...]"
case ${1:-} in -h | --help) echo "$usage"; exit 0 ;; esac
[ $# -ge 2 ] || { echo "$usage" >&2; exit 2; }
a=$1 b=$2 runs=${3:-5} scene=${4:-paper-fill}
for x in "$a" "$b"; do [ -x "$x" ] || { echo "bench/ab.sh: '$x' is not an executable" >&2; exit 2; }; done
case $runs in '' | *[!0-9]* | 0) echo "bench/ab.sh: RUNS must be a positive integer, got '$runs'" >&2; exit 2 ;; esac
shift $(( $# < 4 ? $# : 4 ))
python3 - "$a" "$b" "$runs" "$scene" "$@" <<'PY'
import json, statistics, subprocess, sys
a, b, runs, scene, extra = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5:]
wall = {a: [], b: []}
for r in range(runs):
    for x in (a, b):
        out = subprocess.run([x, "run", scene, "--quiet", *extra], capture_output=True, text=True, check=True).stdout
        wall[x].append(json.loads(out.strip().split("\n")[-1])["wall_s"])
for name, x in (("A", a), ("B", b)):
    w = wall[x]
    print(f"{name} {x}: runs {' '.join(f'{v:.2f}' for v in w)}  median {statistics.median(w):.2f}  min {min(w):.2f}")
pr = [q / p for p, q in zip(wall[a], wall[b])]
print(f"B/A: median of pairwise ratios {statistics.median(pr):.3f} ({' '.join(f'{v:.2f}' for v in pr)}); "
      f"ratio of medians {statistics.median(wall[b]) / statistics.median(wall[a]):.3f}")
PY
