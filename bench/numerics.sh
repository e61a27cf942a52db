#!/usr/bin/env bash
# The work-precision report and its plot (docs/numerics.md).
#   bench/numerics.sh [bench numerics options]      # e.g. --repeats 5, --quick
#   STRATUM=/tmp/rk/stratum bench/numerics.sh       # a privately built binary
# Wall times are medians over the repeats (3 by default): the machine is shared.
# Writes bench/numerics.{csv,txt} and docs/numerics.png, only when the report ran.
set -eu
cd "$(dirname "$0")/.."
for a in "$@"; do
  case $a in -h | --help) sed -n '2,6s/^# \{0,1\}//p' "$0"; exit 0 ;; esac
done
bin=${STRATUM:-build/stratum}
[ -n "${STRATUM:-}" ] || make -s build/stratum
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# Into a scratch directory first: a usage error (exit 2) leaves the committed results alone.
"$bin" bench numerics --csv "$tmp/numerics.csv" "$@" | tee "$tmp/numerics.txt"
rc=${PIPESTATUS[0]}
[ "$rc" = 0 ] || { echo "bench/numerics.sh: stratum bench numerics failed (rc $rc); bench/ and docs/ untouched" >&2; exit "$rc"; }
cp "$tmp/numerics.csv" bench/numerics.csv
cp "$tmp/numerics.txt" bench/numerics.txt
scripts/plot_numerics.sh bench/numerics.csv docs/numerics.png
