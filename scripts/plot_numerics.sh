#!/usr/bin/env bash
# Plot the work-precision report: RMS error against wall time, log-log, one
# panel per case. Needs gnuplot (Debian: apt-get install -y gnuplot-nox).
#   build/stratum bench numerics --csv /tmp/numerics.csv
#   scripts/plot_numerics.sh /tmp/numerics.csv docs/numerics.png
set -eu
csv=${1:-numerics.csv}; out=${2:-docs/numerics.png}
command -v gnuplot >/dev/null || { echo "plot_numerics: gnuplot is missing (scripts/deps.sh bench installs gnuplot-nox); $out not written" >&2; exit 1; }
[ -r "$csv" ] || { echo "plot_numerics: '$csv' is not a readable CSV (build/stratum bench numerics --csv FILE)" >&2; exit 2; }
tmp=$(mktemp -d)
for c in events-off membrane; do
  for m in euler bs23 sdirk2 rkc ros2; do
    awk -F, -v c=$c -v m=$m 'NR>1 && $1==c && $2==m && $12=="ok" && $9>0 {print $5, $9}' "$csv" > "$tmp/$c-$m.dat"
  done
done
# the spans (last CSV column; 2 h for a CSV from before it was written) and euler's dt range
span() { awk -F, -v c=$1 'NR>1 && $1==c {print (NF >= 15 ? $15 : 2); exit}' "$csv"; }
edt() { awk -F, -v c=$1 'NR>1 && $1==c && $2=="euler" {d=int(1/$3+0.5); if (!lo || d<lo) lo=d; if (d>hi) hi=d} END {printf "1/%d..1/%d", lo, hi}' "$csv"; }
h_off=$(span events-off); h_mem=$(span membrane)
gnuplot <<GP
set terminal pngcairo size 1100,460 font "sans,10"
set output "$out"
set multiplot layout 1,2
set logscale xy
set grid
set xlabel "wall time (s, median of repeats)"
set ylabel "RMS position error at the end of the span (CD)"
set key bottom left
set format y "10^{%L}"
set title "events-off (packed tissue, 1352 cells, ${h_off:-?} h)"
plot "$tmp/events-off-euler.dat" w lp pt 7 t "euler (dt $(edt events-off))", \
     "$tmp/events-off-bs23.dat" w lp pt 5 t "bs23 (tol 1e-2..1e-6)", \
     "$tmp/events-off-sdirk2.dat" w lp pt 9 t "sdirk2 (tol 3e-2..1e-5)", \
     "$tmp/events-off-rkc.dat" w lp pt 11 t "rkc (tol 1e-2..1e-6)", \
     "$tmp/events-off-ros2.dat" w lp pt 13 t "ros2 (tol 3e-2..1e-6)", 1e-4 w l dt 2 lc rgb "gray" t "1e-4 CD"
set title "membrane projection on (events every 1/120 h, ${h_mem:-?} h)"
plot "$tmp/membrane-euler.dat" w lp pt 7 t "euler (dt $(edt membrane))", \
     "$tmp/membrane-bs23.dat" w lp pt 5 t "bs23", \
     "$tmp/membrane-sdirk2.dat" w lp pt 9 t "sdirk2", \
     "$tmp/membrane-rkc.dat" w lp pt 11 t "rkc", \
     "$tmp/membrane-ros2.dat" w lp pt 13 t "ros2", 1e-4 w l dt 2 lc rgb "gray" t "1e-4 CD"
unset multiplot
GP
rm -rf "$tmp"
echo "wrote $out"
