#!/usr/bin/env bash
# The events-off comparison at 1e-4 CD against the span of the run
# (docs/numerics.md, "Against the span"): `bench numerics --case events-off`
# once per span, then one line per span with each method's cost at 1e-4 CD
# and its ratio to euler.
#   bench/numerics_span.sh [SPAN_H ...]          # default: 2 4 8 12 24
#   REPEATS=5 STRATUM=/tmp/x/stratum bench/numerics_span.sh 2 8
# Writes bench/numerics_span.json (the reports) and bench/numerics_span.txt.
set -eu
cd "$(dirname "$0")/.."
bin=${STRATUM:-build/stratum}
[ -n "${STRATUM:-}" ] || make -s build/stratum
spans=${*:-2 4 8 12 24}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for h in $spans; do
    echo "span $h h ..." >&2
    "$bin" bench numerics --json --case events-off --no-bias --repeats "${REPEATS:-3}" --hours "$h" >"$tmp/$h.json"
done
python3 - "$tmp" $spans <<'PY' | tee bench/numerics_span.txt
import json, sys
d, spans = sys.argv[1], sys.argv[2:]
reports = {h: json.load(open(f"{d}/{h}.json")) for h in spans}
json.dump(reports, open("bench/numerics_span.json", "w"), indent=1)
ms = ["euler", "bs23", "rkc", "ros2", "sdirk2"]
def f(x, fmt):
    return "-" if x is None else fmt % x
print("cost at 1e-4 CD RMS on the events-off case, by span (wall s median / force evaluations; x = times cheaper than euler in wall time)")
print("%6s  %s  %s" % ("span h", "  ".join("%-22s" % m for m in ms), "best"))
for h in spans:
    c = reports[h]["cases"][0]
    cost = c["at_rms_1e-4"]["cost"]
    cells = []
    for m in ms:
        e = cost[m]
        w, n, x = e["wall_s"], e["evals"], e["x_euler_wall"]
        cells.append("%-22s" % ("-" if w is None else "%.3f/%d %s" % (w, round(n), f(x, "(%.1fx)"))))
    a = c["at_rms_1e-4"]
    print("%6s  %s  %s %s wall, %s evals" % (h, "  ".join(cells), a["best"], f(a["speedup_wall"], "%.1fx"), f(a["speedup_evals"], "%.1fx")))
PY
