#!/usr/bin/env bash
# Install the Debian packages Stratum needs, if any is missing.
#   scripts/deps.sh build   -- compiler and libraries (make)
#   scripts/deps.sh run     -- build + curl, node and npm (make run: the demo job, the dashboard's assets)
#   scripts/deps.sh test    -- build + what the tests drive (make test; clang and its
#                              sanitizer and libFuzzer runtimes for tests/fuzz/)
#   scripts/deps.sh bench   -- build + python3, wrk and gnuplot (make bench)
# As root it runs apt-get itself; otherwise it prints the exact line to run.
set -eu
want="gcc make pkg-config libgsl-dev libjansson-dev libmicrohttpd-dev"
case ${1:-build} in
  build) ;;
  run) want="$want curl nodejs npm" ;;
  test) want="$want python3 curl nodejs npm chromium wrk libopenmpi-dev openmpi-bin clang libclang-rt-dev" ;;
  bench) want="$want python3 wrk gnuplot-nox" ;;
  *) echo "usage: scripts/deps.sh [build|run|test|bench]" >&2; exit 2 ;;
esac
missing=""
for p in $want; do
  # A tool that is already on PATH counts (e.g. npm bundled with another nodejs build).
  case $p in
    nodejs) command -v node >/dev/null 2>&1 && continue ;;
    make|npm|curl|wrk|python3) command -v "$p" >/dev/null 2>&1 && continue ;;
    gnuplot-nox) command -v gnuplot >/dev/null 2>&1 && continue ;;
    chromium) [ -x /usr/bin/chromium ] && continue ;;
  esac
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
[ -z "$missing" ] && exit 0
if [ "$(id -u)" = 0 ]; then
  echo "deps: installing$missing" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null 2>&1 || apt-get update
  apt-get install -y -qq $missing >/dev/null || apt-get install -y $missing
else
  echo "deps: missing Debian packages. Run:" >&2
  echo "  sudo apt-get install -y$missing" >&2
  exit 1
fi
