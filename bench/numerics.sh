#!/usr/bin/env bash
# The work-precision report and its plot (docs/numerics.md).
set -eu
cd "$(dirname "$0")/.."
make -s build/stratum
build/stratum bench numerics --csv bench/numerics.csv "$@" | tee bench/numerics.txt
scripts/plot_numerics.sh bench/numerics.csv docs/numerics.png
