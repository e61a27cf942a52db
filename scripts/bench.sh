#!/usr/bin/env bash
# `make bench`: the benchmarks under bench/ that run without arguments, each
# printing its own figures (scripts/deps.sh bench installs python3, wrk and
# gnuplot). Not bench/ab.sh nor bench/ab_flatness.sh: they time two binaries
# given on their command lines (bench/ab.sh OLD_BIN NEW_BIN). Several rewrite their committed results
# (bench/*.json, bench/*.txt, bench/numerics.csv, docs/numerics.png).
set -u
cd "$(dirname "$0")/.." || exit 1
benches="cache_probe.sh flatness.sh http_stats.sh numerics.sh numerics_span.sh perf.sh"
for f in bench/*.sh; do # a new script is not forgotten silently
  case " $benches ab.sh ab_flatness.sh " in *" ${f#bench/} "*) ;; *) echo "bench: note: $f is not run by make bench (scripts/bench.sh)" >&2 ;; esac
done
failed=0
for b in $benches; do
  echo "== bench/$b"
  "bench/$b" || { echo "bench: bench/$b failed" >&2; failed=$((failed+1)); }
done
echo "== bench/ab.sh and bench/ab_flatness.sh skipped: they need two binaries (bench/ab.sh OLD_BIN NEW_BIN [RUNS] [SCENE];"
echo "   bench/ab_flatness.sh OLD_BIN NEW_BIN [PAIRS] [SNAPSHOT])"
[ $failed -eq 0 ]
