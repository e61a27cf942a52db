#!/usr/bin/env bash
# Black-box tests of `stratum sweep` and `stratum beta` on a short protocol:
# paper-base with a 24 h fill and a 24 h release, 3 seeds; of `bench perf`;
# and of the command line's usage errors (option values, output paths, --help,
# --from-snapshot's SCENE, --hours rounded to whole steps). Prints TAP lines.
# STRATUM=path/to/stratum overrides the binary (default build/stratum).
set -u
cd "$(dirname "$0")/../.." || exit 1
bin=${STRATUM:-build/stratum}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fails=0
ok() { echo "ok - $*"; }
nok() { echo "not ok - $*"; fails=$((fails+1)); }
check() { local what=$1; shift; if "$@"; then ok "$what"; else nok "$what"; fi; }
P='phases=[{"name":"fill","hours":24,"set":{"pin_prolif":true}},{"name":"release","hours":24,"set":{"pin_prolif":false}}]'

"$bin" sweep paper-base --seeds 3 --threads 1 --set "$P" --out "$tmp/t1.json" --quiet >"$tmp/t1.txt" 2>"$tmp/t1.err"
check "sweep with 1 thread exits 0" [ $? -eq 0 ]
"$bin" sweep paper-base --seeds 3 --threads 2 --set "$P" --out "$tmp/t2.json" --quiet >"$tmp/t2.txt" 2>"$tmp/t2.err"
check "sweep with 2 threads exits 0" [ $? -eq 0 ]
check "table names both analyses" grep -q "survival .*beta = " "$tmp/t2.txt"

py() { python3 - "$@"; }
check "1 thread and 2 threads give identical series and beta" py "$tmp/t1.json" "$tmp/t2.json" <<'PY'
import json, sys
a, b = (json.load(open(f)) for f in sys.argv[1:3])
for d in (a, b):
    d.pop("wall_s"); d.pop("threads")
sys.exit(0 if a == b else 1)
PY
check "series start at the release (t = 0, 100 attached prolif) with 5 samples" py "$tmp/t2.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1])); s = d["sets"][0]
ok = d["t_release"] == 24 and s["t"] == [0, 6, 12, 18, 24] and len(s["series"]) == 3
ok = ok and all(len(r) == 5 and r[0] == 100 for r in s["series"]) and s["beta"]["least_squares"]["rule"] in ("least_squares", "mean_final")
sys.exit(0 if ok else 1)
PY

# The fork path: forking the fill with the default alpha* must equal running straight through.
"$bin" sweep paper-base --seeds 3 --threads 2 --set "$P" --vary forces.membrane_adhesion.alpha_prolif=50,150 \
  --fill-snapshot-dir "$tmp/fills" --out "$tmp/v.json" --quiet >"$tmp/v.txt" 2>"$tmp/v.err"
check "sweep --vary exits 0" [ $? -eq 0 ]
check "fork with the default alpha* equals the straight run" py "$tmp/t2.json" "$tmp/v.json" <<'PY'
import json, sys
a, v = (json.load(open(f)) for f in sys.argv[1:3])
sys.exit(0 if v["sets"][0]["series"] == a["sets"][0]["series"] and len(v["sets"]) == 2 else 1)
PY
check "fill snapshots written per seed" [ -s "$tmp/fills/fill-seed1.json" -a -s "$tmp/fills/fill-seed3.json" ]
"$bin" sweep paper-base --seeds 3 --threads 2 --set "$P" --vary forces.membrane_adhesion.alpha_prolif=50,150 \
  --fill-snapshot-dir "$tmp/fills" --out "$tmp/v2.json" --quiet >/dev/null 2>&1
check "a second sweep reuses the fills and gives the same series" py "$tmp/v.json" "$tmp/v2.json" <<'PY'
import json, sys
a, b = (json.load(open(f)) for f in sys.argv[1:3])
sys.exit(0 if b["fills_reused"] == 3 and [s["series"] for s in a["sets"]] == [s["series"] for s in b["sets"]] else 1)
PY

# stratum beta on the saved series reproduces the sweep's report.
"$bin" beta "$tmp/v.json" --json >"$tmp/b.json" 2>"$tmp/b.err"
check "beta FILE exits 0" [ $? -eq 0 ]
check "beta FILE reproduces the sweep's estimates" py "$tmp/v.json" "$tmp/b.json" <<'PY'
import json, sys
v, b = (json.load(open(f)) for f in sys.argv[1:3])
sys.exit(0 if [s["beta"] for s in v["sets"]] == [r["beta"] for r in b["results"]] else 1)
PY
check "beta --json carries each set's scene, seeds and overrides from the sweep's report" py "$tmp/v.json" "$tmp/b.json" <<'PY'
import json, sys
v, b = (json.load(open(f)) for f in sys.argv[1:3])
ok = all(r["scene"] == v["scene"] and r["sweep_set"] == v["set"] and r["seeds"] == s["seeds"] and r["set"] == s["set"] and r["fill_set"] == s["fill_set"]
         for s, r in zip(v["sets"], b["results"]))
sys.exit(0 if ok and len(b["results"]) == 2 and b["results"][1]["set"] != b["results"][0]["set"] else 1)
PY
printf '{"t": [0, 10, 20, 30, 40, 50], "series": [[10, 8, 7, 6, 6, 6], [10, 9, 7, 7, 6, 6], [10, 9, 8, 6, 6, 5]]}' >"$tmp/simple.json"
"$bin" beta "$tmp/simple.json" >"$tmp/s.txt" 2>&1
check "beta on a simple {t, series} document" grep -q "least squares" "$tmp/s.txt"

"$bin" sweep paper-base >/dev/null 2>&1; check "sweep without --seeds is a usage error (2)" [ $? -eq 2 ]
"$bin" sweep paper-base --seeds 2 --set "$P" --vary nosuch.field=1,2 --quiet >/dev/null 2>"$tmp/e.err"
check "an invalid --vary path is rejected before running" [ $? -eq 2 ]
"$bin" beta "$tmp/nope.json" >/dev/null 2>&1; check "beta on a missing file fails" [ $? -ne 0 ]

# stratum bench perf on a saved fill, two cases, a short span.
"$bin" run paper-fill --hours 100 --snapshot-out "$tmp/fill.json" --quiet >/dev/null 2>&1
"$bin" bench perf --json --from-snapshot "$tmp/fill.json" --case base10 --case base40 --hours 0.5 >"$tmp/p.json" 2>"$tmp/p.err"
check "bench perf --from-snapshot --case --hours exits 0" [ $? -eq 0 ]
check "bench perf: just the two cases, 60 steps each, 16x the cells, memory under 1 KiB/cell on the base" py "$tmp/p.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1])); c = {x["case"]: x for x in d["cases"]}
a, b = c.get("base10"), c.get("base40")
ok = sorted(c) == ["base10", "base40"] and a["steps"] == 60 and b["steps"] == 60
ok = ok and 15 * a["cells"] <= b["cells"] <= 17 * a["cells"] and b["sim_memory_per_cell"] < 1024
ok = ok and all(x["cell_steps_per_s"] > 0 and x["nlist_builds"] >= 1 for x in (a, b))
# the tiles' cycles are out of phase: the base has list repairs (events) in many more steps than the 10 x 10 tissue
ok = ok and b["nlist_repairs"] + b["nlist_builds"] > 2 * (a["nlist_repairs"] + a["nlist_builds"])
sys.exit(0 if ok else 1)
PY
"$bin" bench perf --case nosuch --from-snapshot "$tmp/fill.json" >/dev/null 2>"$tmp/p2.err"
rc=$?
check "bench perf: an unknown case is a usage error (2) naming it" bash -c "[ $rc -eq 2 ] && grep -q nosuch '$tmp/p2.err'"
"$bin" bench perf --hours abc >/dev/null 2>"$tmp/p4.err"
rc=$?
check "bench perf: a bad --hours is a usage error (2) naming the option and the value" \
  bash -c "[ $rc -eq 2 ] && grep -q -- \"--hours must be a number.*'abc'\" '$tmp/p4.err'"
"$bin" scene paper-base >"$tmp/scene.json"
"$bin" bench perf --from-snapshot "$tmp/scene.json" --case base10 >/dev/null 2>"$tmp/p3.err"
rc=$?
check "bench perf: a scene given as the snapshot is refused before running, saying so" \
  bash -c "[ $rc -ne 0 ] && grep -q 'not a Stratum snapshot' '$tmp/p3.err' && ! grep -q 'base10 (1 x 1' '$tmp/p3.err'"
# The vector paths (AVX-512 or AVX2, whichever this CPU has) against the
# scalar ones over a whole run: the same cells, bit for bit.
"$bin" run paper-fill --hours 40 --seed 7 --dump-cells "$tmp/vec.json" --quiet >/dev/null
STRATUM_NO_AVX512=1 STRATUM_NO_AVX2=1 "$bin" run paper-fill --hours 40 --seed 7 --dump-cells "$tmp/sca.json" --quiet >/dev/null
STRATUM_NO_AVX512=1 "$bin" run paper-fill --hours 40 --seed 7 --dump-cells "$tmp/avx2.json" --quiet >/dev/null
check "paper-fill 40 h: the vector kernels (this CPU's best, and AVX2 alone) and the scalar ones give byte-identical cells (more than 100)" \
  py "$tmp/vec.json" "$tmp/sca.json" "$tmp/avx2.json" <<'PY'
import json, sys
a, b, c = (open(f, "rb").read() for f in sys.argv[1:4])
n = len(json.loads(a)["cells"])
sys.exit(0 if a == b == c and n > 100 else 1)
PY

# ----- usage errors: refused at once (exit 2), naming the option -----------------
# rc_err WHAT RC PATTERN CMD...: CMD exits RC within 20 s and its stderr matches PATTERN (grep -E).
rc_err() {
  local what=$1 want=$2 pat=$3; shift 3
  timeout 20 "$@" </dev/null >"$tmp/rc.out" 2>"$tmp/rc.err"
  local rc=$?
  if [ $rc -eq "$want" ] && grep -qE -- "$pat" "$tmp/rc.err"; then ok "$what"
  else nok "$what (exit $rc; stderr: $(head -c 300 "$tmp/rc.err"))"; fi
}

# Output paths are checked before the run: nothing is run and nothing written.
mkdir -p "$tmp/out"
rc_err "run: a --dump-cells in a missing directory is refused before the run (2), naming option and path" 2 \
  "--dump-cells /nonexistent/d/c.json" "$bin" run paper-fill --hours 100 --dump-cells /nonexistent/d/c.json \
  --stats "$tmp/out/st.json" --snapshot-out "$tmp/out/sn.json" --quiet
check "run: ... and writes none of the other outputs, nor the final statistics" \
  bash -c "[ ! -e '$tmp/out/st.json' ] && [ ! -e '$tmp/out/sn.json' ] && [ ! -s '$tmp/rc.out' ]"
rc_err "run: a --stats that is a directory is refused (2) naming it" 2 "--stats $tmp/out.*directory" \
  "$bin" run paper-fill --hours 100 --stats "$tmp/out" --quiet
rc_err "run: a --snapshot-out in a missing directory is refused (2) naming it" 2 "--snapshot-out $tmp/nodir/s.json" \
  "$bin" run paper-fill --hours 100 --snapshot-out "$tmp/nodir/s.json" --quiet
rc_err "sweep: an --out in a missing directory is refused before any seed runs (2)" 2 "--out /nonexistent/x.json" \
  "$bin" sweep paper-base --seeds 3 --threads 1 --set "$P" --out /nonexistent/x.json --quiet
check "sweep: ... and prints no report" [ ! -s "$tmp/rc.out" ]
rc_err "sweep: a --fill-snapshot-dir under a missing directory is refused (2)" 2 \
  "--fill-snapshot-dir /nonexistent/a/b" \
  "$bin" sweep paper-base --seeds 3 --threads 1 --set "$P" --fill-snapshot-dir /nonexistent/a/b --quiet
rc_err "bench numerics: a --csv in a missing directory is refused before the runs (2)" 2 "--csv /nonexistent/x.csv" \
  "$bin" bench numerics --quick --csv /nonexistent/x.csv
"$bin" run paper-base --steps 2 --stats "$tmp/out/st.json" --snapshot-out "$tmp/out/base.json" --quiet >/dev/null 2>&1
check "run: good output paths are still written at the end" [ -s "$tmp/out/st.json" -a -s "$tmp/out/base.json" ]

# Numbers: empty strings, trailing garbage, overflow and out-of-range values.
big=99999999999999999999999
while IFS='|' read -r opt val rest; do
  # shellcheck disable=SC2086
  rc_err "$rest $opt '$val' is a usage error (2) naming the option" 2 "^stratum: ${opt} must be .*got '" \
    "$bin" $rest "$opt" "$val"
done <<NUMBERS
--hours||run paper-base --quiet
--hours|1h|run paper-base --quiet
--steps||run paper-base --quiet
--steps|$big|run paper-base --quiet
--steps|1.5|run paper-base --quiet
--steps|-1|run paper-base --quiet
--seed||run paper-base --steps 1 --quiet
--seed|$big|run paper-base --steps 1 --quiet
--seed|7x|run paper-base --steps 1 --quiet
--first-seed||sweep paper-base --seeds 2 --quiet
--first-seed|$big|sweep paper-base --seeds 2 --quiet
--seeds||sweep paper-base --quiet
--seeds|$big|sweep paper-base --quiet
--threads||sweep paper-base --seeds 2 --quiet
--threads|$big|sweep paper-base --seeds 2 --quiet
--bootstrap||sweep paper-base --seeds 2 --quiet
--boot-seed|-1|sweep paper-base --seeds 2 --quiet
--boot-seed|$big|sweep paper-base --seeds 2 --quiet
--t0||beta $tmp/simple.json
--bootstrap|$big|beta $tmp/simple.json
--hours||bench perf
--threads||bench perf
--threads|$big|bench perf
--hours||bench numerics --quick
--hours|abc|bench numerics --quick
--seeds||bench numerics --quick
--repeats|$big|bench numerics --quick
NUMBERS

# --from-snapshot takes its scene from the snapshot: SCENE must be '-'.
rc_err "run: a scene name with --from-snapshot is a usage error (2) saying to give '-'" 2 "give '-' as SCENE" \
  "$bin" run nonexistent-scene --from-snapshot "$tmp/out/base.json" --steps 1
rc_err "run: even a real preset with --from-snapshot is refused (2)" 2 "give '-' as SCENE.*paper-base" \
  "$bin" run paper-base --from-snapshot "$tmp/out/base.json" --steps 1
"$bin" run - --from-snapshot "$tmp/out/base.json" --steps 1 --quiet </dev/null >"$tmp/fs.json" 2>"$tmp/fs.err"
check "run - --from-snapshot continues the snapshot (exit 0, one step on from t = 2 dt)" py "$tmp/fs.json" <<'PY'
import json, sys
sys.exit(0 if abs(json.load(open(sys.argv[1]))["t"] - 3 / 120) < 1e-9 else 1)
PY
"$bin" run --from-snapshot "$tmp/out/base.json" --steps 1 --quiet </dev/null >"$tmp/fs2.json" 2>"$tmp/fs2.err"
check "run --from-snapshot without a SCENE continues it too (t = 3 dt)" py "$tmp/fs2.json" <<'PY'
import json, sys
sys.exit(0 if abs(json.load(open(sys.argv[1]))["t"] - 3 / 120) < 1e-9 else 1)
PY

# --help on every command: its usage on stdout, exit 0.
for c in run sweep beta scenes scene params integrators bench "bench perf" "bench numerics"; do
  for h in --help -h; do
    # shellcheck disable=SC2086
    timeout 20 "$bin" $c $h </dev/null >"$tmp/h.out" 2>"$tmp/h.err"
    rc=$?
    check "$c $h prints its usage to stdout and exits 0" \
      bash -c "[ $rc -eq 0 ] && grep -q '^usage: ' '$tmp/h.out' && [ ! -s '$tmp/h.err' ]"
  done
done
# Unknown options are named; commands without operands refuse extra arguments.
for c in "run paper-base" "sweep paper-base --seeds 2" "beta $tmp/simple.json" "bench perf" "bench numerics" params; do
  # shellcheck disable=SC2086
  rc_err "$c --bogus is a usage error (2) naming the option" 2 "unknown option --bogus" "$bin" $c --bogus
done
for c in scenes params integrators "scene paper-base"; do
  # shellcheck disable=SC2086
  rc_err "$c with an extra argument is a usage error (2) naming it" 2 "unexpected argument extra" "$bin" $c extra more
done

# --hours that is not a whole number of steps (dt = 1/120 h) says how it is rounded, once.
"$bin" run paper-base --hours 0.01 >/dev/null 2>"$tmp/r.err"
check "run --hours 0.01 notes, once, that it runs 2 steps to t = 0.0166667 h" \
  bash -c "[ \$(grep -c 'note: --hours 0.01 .*rounded up to 2 steps (t = 0.0166667 h)' '$tmp/r.err') -eq 1 ]"
"$bin" run paper-base --hours 0.01 --quiet >/dev/null 2>"$tmp/r2.err"
check "run --hours 0.01 --quiet prints no note" [ ! -s "$tmp/r2.err" ]
"$bin" run paper-base --hours 0.025 >/dev/null 2>"$tmp/r3.err"
check "run --hours 0.025 (3 whole steps) prints no note" bash -c "! grep -q 'rounded' '$tmp/r3.err'"
# --vary-fill changes the fill (the first phase) over its own setting, and the
# later phases keep theirs: pin_prolif=false fills unpinned; with
# pin_prolif=true the release still removes the pin (cells then leave).
"$bin" sweep paper-base --seeds 2 --quiet --out "$tmp/pf.json" --vary-fill pin_prolif=false,true \
  --set 'phases=[{"name":"fill","hours":48,"set":{"pin_prolif":true}},{"name":"release","hours":24,"set":{"pin_prolif":false}}]' \
  >/dev/null 2>"$tmp/pf.err"
check "sweep --vary-fill pin_prolif: false fills unpinned, true still releases the pin" py "$tmp/pf.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
by = {s["label"]: s["series"] for s in d["sets"]}
f, t = by["pin_prolif=false"], by["pin_prolif=true"]
ok = all(r[0] < 100 for r in f) and all(r[0] == 100 and r[-1] < 100 for r in t)
sys.exit(0 if ok else 1)
PY

rc_err "sweep --vary with an empty value in its list is a usage error (2)" 2 "empty value" \
  "$bin" sweep relax --seeds 1 --vary forces.repulsion.k=10,,20 --quiet
rc_err "sweep --vary of one path twice is a usage error (2), not the last list alone" 2 "has a list already" \
  "$bin" sweep relax --seeds 1 --vary forces.repulsion.k=10 --vary forces.repulsion.k=20 --quiet

# Values that are not UTF-8 text (JSON strings must be) were dropped without a word (a fuzzer's find).
rc_err "run --set with a value that is not UTF-8 is a usage error (2), not ignored" 2 "is not UTF-8 text" \
  "$bin" run relax --hours 0.1 --set $'forces.rotational.k_phi=6\x0edg\xc2' --quiet
rc_err "sweep --set with a value that is not UTF-8 is a usage error (2)" 2 "is not UTF-8 text" \
  "$bin" sweep relax --seeds 1 --set $'cycle.m=\xc2' --quiet
rc_err "sweep --vary with a value that is not UTF-8 is a usage error (2), not one value fewer" 2 "neither JSON nor UTF-8" \
  "$bin" sweep relax --seeds 1 --vary $'forces.repulsion.k=10,\xc2' --quiet

check "sweep's report records the --set overrides it ran with" py "$tmp/pf.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))["set"]
sys.exit(0 if len(s) == 1 and s[0].startswith("phases=") else 1)
PY
printf '{"t": [0, 1, 2, 3, 4, 5], "series": [[10, 9, 8, 7, 6, 5], [10, 9, 8, 7]]}' >"$tmp/mm.json"
rc_err "beta: a seed's series shorter than t is refused naming it (1), not cut to the shortest" 1 "series\[1\] has 4 values" \
  "$bin" beta "$tmp/mm.json"

# The work-precision report's cost at an error target in evaluations is the
# same in every run (it follows the rows' evals and errors, not wall times).
for k in 1 2 3; do
  "$bin" bench numerics --json --quick --scene relax --hours 0.5 --no-bias >"$tmp/nb$k.json" 2>/dev/null
done
check "bench numerics: the evals at RMS 1e-4 are the same in three runs" py "$tmp/nb1.json" "$tmp/nb2.json" "$tmp/nb3.json" <<'PY'
import json, sys
def ev(f):
    cost = json.load(open(f))["cases"][0]["at_rms_1e-4"]["cost"]
    return {m: c["evals"] for m, c in cost.items()}
a = [ev(f) for f in sys.argv[1:]]
sys.exit(0 if a[0] == a[1] == a[2] and any(v is not None for v in a[0].values()) else 1)
PY
[ $fails -eq 0 ]
