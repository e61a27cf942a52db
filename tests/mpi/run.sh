#!/usr/bin/env bash
# Black-box tests of `stratum-mpi sweep` (docs/analysis.md, "Across machines
# with MPI"): on 2 and 3 ranks of this machine (loopback only) it must print
# the very report and --out document of `stratum sweep` with the same
# arguments (wall_s and threads aside), share and reuse fill snapshots, and
# fail cleanly, once, on every rank count. Short protocol: paper-base, 12 h
# fill, 24 h release, 3 seeds, 2 fill sets x 2 fork sets. Prints TAP lines.
# STRATUM / STRATUM_MPI override the binaries (default build/stratum, build/stratum-mpi).
set -u
cd "$(dirname "$0")/../.." || exit 1
if ! command -v mpirun >/dev/null 2>&1; then
  echo "ok - mpi: skipped (no mpirun)"
  exit 0
fi
bin=${STRATUM:-build/stratum}
mbin=${STRATUM_MPI:-build/stratum-mpi}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fails=0
ok() { echo "ok - mpi: $*"; }
nok() { echo "not ok - mpi: $*"; fails=$((fails+1)); }
check() { local what=$1; shift; if "$@"; then ok "$what"; else nok "$what"; fi; }
if [ ! -x "$mbin" ]; then
  nok "$mbin is built (mpirun is here; is mpicc? see make)"
  exit 1
fi

# Loopback only: shared memory and self, the runtime's TCP on lo.
root=(); [ "$(id -u)" = 0 ] && root=(--allow-run-as-root)
mpi() { # np, args...
  local np=$1; shift
  timeout 60 mpirun "${root[@]}" --oversubscribe --bind-to none -np "$np" --mca btl self,vader \
    --mca btl_vader_single_copy_mechanism none --mca oob_tcp_if_include lo "$mbin" "$@"
}
P='phases=[{"name":"fill","hours":12,"set":{"pin_prolif":true}},{"name":"release","hours":24,"set":{"pin_prolif":false}}]'
args=(sweep paper-base --seeds 3 --set "$P" --vary-fill division.spring_length=0.001,0.01
      --vary forces.membrane_adhesion.alpha_prolif=0,50 --quiet)
py() { python3 - "$@"; }
same_doc() { # a.json b.json: equal but for wall_s and threads
  py "$1" "$2" <<'PY'
import json, sys
a, b = (json.load(open(f)) for f in sys.argv[1:3])
for d in (a, b):
    d.pop("wall_s"); d.pop("threads")
sys.exit(0 if a == b else 1)
PY
}
mask() { sed -E 's/; [0-9]+ threads, [0-9.]+ s wall$/; (threads, wall)/' "$1"; }

"$bin" "${args[@]}" --threads 2 --json --out "$tmp/ref.json" >"$tmp/ref.stdout" 2>"$tmp/ref.err"
check "reference stratum sweep exits 0" [ $? -eq 0 ]
"$bin" "${args[@]}" --threads 2 >"$tmp/ref.txt" 2>/dev/null

for np in 2 3; do
  extra=(); [ "$np" = 2 ] && extra=(--fill-snapshot-dir "$tmp/fills")
  mpi "$np" "${args[@]}" --threads 1 "${extra[@]}" --json --out "$tmp/m$np.json" >"$tmp/m$np.stdout" 2>"$tmp/m$np.err"
  check "-np $np sweep exits 0" [ $? -eq 0 ]
  check "-np $np --out document (every series and beta) equals stratum sweep's" same_doc "$tmp/ref.json" "$tmp/m$np.json"
  check "-np $np --json report equals stratum sweep's" same_doc "$tmp/ref.stdout" "$tmp/m$np.stdout"
done
check "the --out document has 4 sets of 3 seeds, no failed run" py "$tmp/m3.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
sys.exit(0 if len(d["sets"]) == 4 and all(len(s["series"]) == 3 for s in d["sets"]) and d["failed_runs"] == 0 else 1)
PY
mpi 3 "${args[@]}" --threads 1 >"$tmp/m3.txt" 2>/dev/null
check "-np 3 text report equals stratum sweep's (but the threads and wall of its header)" \
  cmp -s <(mask "$tmp/ref.txt") <(mask "$tmp/m3.txt")

# Fill snapshots: the 2-rank sweep wrote all 6 fills; a 3-rank sweep reuses them.
check "-np 2 wrote every fill snapshot" [ "$(ls "$tmp/fills" 2>/dev/null | wc -l)" -eq 6 ]
mpi 3 "${args[@]}" --threads 1 --fill-snapshot-dir "$tmp/fills" --out "$tmp/r3.json" >/dev/null 2>"$tmp/r3.err"
check "-np 3 reuses the 6 fills of the -np 2 sweep with the same series" py "$tmp/ref.json" "$tmp/r3.json" <<'PY'
import json, sys
a, b = (json.load(open(f)) for f in sys.argv[1:3])
sys.exit(0 if b["fills_reused"] == 6 and a["sets"] == b["sets"] else 1)
PY

# Errors: the same exit code as stratum sweep, the field named, printed once.
"$bin" sweep paper-base --seeds 3 --set nosuch.field=1 >/dev/null 2>"$tmp/e.err"; want=$?
for np in 1 2 3; do
  mpi "$np" sweep paper-base --seeds 3 --set nosuch.field=1 >/dev/null 2>"$tmp/e$np.err"; rc=$?
  check "-np $np bad --set field exits $want like stratum sweep, names the field once" \
    [ "$rc" -eq "$want" -a "$want" -ne 0 -a "$(grep -c 'field: nosuch' "$tmp/e$np.err")" -eq 1 ]
done
mpi 2 sweep paper-base --seeds 3 --threads >/dev/null 2>"$tmp/n.err"; rc=$?
novalue() { [ "$rc" -eq 2 ] && grep -q -- "--threads needs a value" "$tmp/n.err"; }
check "-np 2 an option without its value exits 2, no hang" novalue
# A failure on one rank only (its scene file is missing there): nothing runs, the rank is named.
timeout 60 mpirun "${root[@]}" --oversubscribe --bind-to none --mca btl self,vader --mca btl_vader_single_copy_mechanism none \
  --mca oob_tcp_if_include lo -np 1 "$mbin" sweep paper-base --seeds 2 --set "$P" --quiet : \
  -np 1 "$mbin" sweep "$tmp/missing.json" --seeds 2 --set "$P" --quiet >"$tmp/o.out" 2>"$tmp/o.err"; rc=$?
one_rank() { [ "$rc" -ne 0 ] && [ "$rc" -ne 124 ] && [ ! -s "$tmp/o.out" ] && grep -q "rank 1: .*missing.json" "$tmp/o.err"; }
check "a scene missing on rank 1 only: non-zero exit, rank 1 named, no report" one_rank
[ $fails -eq 0 ]
