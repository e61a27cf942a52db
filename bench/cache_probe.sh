#!/usr/bin/env bash
# What the small tissue's lower cost per cell is made of (docs/performance.md,
# *Seventh* and *Eighth pass*): the pair kernel on base10 warm and after its
# data were pushed out of the caches, on a window, a run and 4 or 16 runs of
# base100's rows, and on all of base100, in one process. Runs the probe RUNS
# times.
#   bench/cache_probe.sh [RUNS] [SNAPSHOT]
set -eu
cd "$(dirname "$0")/.."
runs=${1:-3} snap=${2:-}
[ -x build/bench/cache_probe ] || make -s build/bench/cache_probe
if [ -z "$snap" ]; then
  tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
  snap=$tmp/fill.json
  echo "cache_probe: filling a 10 x 10 tissue (paper-fill, ~10 s)..."
  build/stratum run paper-fill --snapshot-out "$snap" --quiet >/dev/null
fi
for _ in $(seq "$runs"); do build/bench/cache_probe "$snap" 9; done
