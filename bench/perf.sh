#!/usr/bin/env bash
# The performance benchmark (docs/performance.md): `stratum bench perf` run
# REPEATS times (3 by default; the machine is shared), the median of each
# figure per case printed as a table, and the raw JSON of every run kept in
# bench/perf.json.
#   bench/perf.sh                 # the 21-day fill and the 10/40/100 CD bases
#   bench/perf.sh --quick         # the short version (100 h fill), for CI
#   REPEATS=1 bench/perf.sh       # one run
#   STRATUM=/tmp/x/stratum bench/perf.sh   # a privately built binary
#   OUT=F bench/perf.sh ...       # the raw JSON into F instead (bench/flatness.sh)
set -eu
cd "$(dirname "$0")/.."
bin=${STRATUM:-build/stratum}
[ -n "${STRATUM:-}" ] || make -s build/stratum
reps=${REPEATS:-3}
out=${OUT:-bench/perf.json}
echo "[" > "$out"
for r in $(seq "$reps"); do
  echo "bench/perf.sh: run $r of $reps" >&2
  [ "$r" -gt 1 ] && echo "," >> "$out"
  "$bin" bench perf --json "$@" >> "$out"
done
echo "]" >> "$out"
python3 - "$out" <<'PY'
import json, statistics, sys
runs = json.load(open(sys.argv[1]))
cases = [c["case"] for c in runs[0]["cases"]]
keys = ["cells", "pairs_per_step", "steps", "wall_s", "wall_s_per_day", "cell_steps_per_s",
        "peak_rss_per_cell", "run_rss_per_cell", "sim_memory_per_cell"]
med = {c: {k: statistics.median(r["cases"][i][k] for r in runs) for k in keys} for i, c in enumerate(cases)}
print(f"median of {len(runs)} run(s){' (quick)' if runs[0]['quick'] else ''}; *_tN cases: parallel.threads = N")
print(f"{'case':11} {'cells':>8} {'pairs':>9} {'steps':>6} {'wall_s':>8} {'s/day':>8} {'Mcs/s':>7} "
      f"{'peakB/c':>8} {'rssB/c':>7} {'simB/c':>7}")
for c in cases:
    m = med[c]
    print(f"{c:11} {m['cells']:8.0f} {m['pairs_per_step']:9.0f} {m['steps']:6.0f} {m['wall_s']:8.2f} "
          f"{m['wall_s_per_day']:8.2f} {m['cell_steps_per_s']/1e6:7.2f} {m['peak_rss_per_cell']:8.0f} "
          f"{m['run_rss_per_cell']:7.0f} {m['sim_memory_per_cell']:7.0f}")
b = [med[c]["cell_steps_per_s"] for i, c in enumerate(cases) if c.startswith("base") and runs[0]["cases"][i].get("threads", 1) == 1]
for q in runs[0].get("thread_scaling", []):
    i1 = cases.index(q["case"])
    w1 = statistics.median(r["thread_scaling"][runs[0]["thread_scaling"].index(q)]["wall_s_1"] for r in runs)
    wn = statistics.median(r["thread_scaling"][runs[0]["thread_scaling"].index(q)]["wall_s_n"] for r in runs)
    print(f"{q['case']}: threads 1 -> {q['threads']}: {w1:.2f} -> {wn:.2f} s wall, speed-up {w1/wn:.2f}x (medians)")
ts = [r["thread_scaling_interleaved"] for r in runs if "thread_scaling_interleaved" in r]
if ts:
    print(f"base100: threads 1 -> {ts[0]['threads']} interleaved in one process ({ts[0]['rounds']} rounds a run): "
          f"speed-up {statistics.median(t['speedup'] for t in ts):.2f}x (medians of the runs; rounds "
          f"{min(t['speedup_min'] for t in ts):.2f} .. {max(t['speedup_max'] for t in ts):.2f})")
if len(b) >= 2:
    print(f"cost per cell-step, largest base vs 10 x 10 (separate runs): {b[0]/b[-1]:.2f}x")
fl = [r["flatness"] for r in runs if "flatness" in r]
if fl:
    rat = statistics.median(f["ratio"] for f in fl)
    print(f"flatness, base10 and base100 interleaved ({fl[0]['rounds']} rounds a run): cost per cell-step "
          f"{rat:.3f}x (medians of the runs; rounds {min(f['ratio_min'] for f in fl):.3f} .. {max(f['ratio_max'] for f in fl):.3f}); "
          f"{statistics.median(f['base10_cell_steps_per_s'] for f in fl)/1e6:.2f} and "
          f"{statistics.median(f['base100_cell_steps_per_s'] for f in fl)/1e6:.2f} M cell-steps/s "
          f"(flat within 20%: {'yes' if rat <= 1.2 else 'no'}); best round over best round "
          f"{statistics.median(f.get('ratio_of_best_rounds', float('nan')) for f in fl):.3f}x")
cr = [r["creation"] for r in runs if "creation" in r]
if cr:
    print(f"creation of a simulation (paper-base): {statistics.median(c['first_ms'] for c in cr):.2f} ms with a pair "
          f"law not fitted before, {statistics.median(c['cached_law_ms'] for c in cr):.3f} ms with one fitted before "
          f"(medians of the runs)")
PY
