#!/usr/bin/env bash
# The work-precision report and its plot (docs/numerics.md).
#   bench/numerics.sh [bench numerics options]      # e.g. --repeats 5, --quick
#   STRATUM=/tmp/rk/stratum bench/numerics.sh       # a privately built binary
# Wall times are medians over the repeats (3 by default): the machine is shared.
set -eu
cd "$(dirname "$0")/.."
bin=${STRATUM:-build/stratum}
[ -n "${STRATUM:-}" ] || make -s build/stratum
"$bin" bench numerics --csv bench/numerics.csv "$@" | tee bench/numerics.txt
scripts/plot_numerics.sh bench/numerics.csv docs/numerics.png
