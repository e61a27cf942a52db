#!/usr/bin/env bash
# libFuzzer targets of the core's inputs (tests/fuzz/: scenes, snapshots,
# overrides on a live simulation, --set assignments), built with clang, AddressSanitizer and
# UBSan into build/fuzz/ (the core built again there, at -O1), and the daemon
# built the same way for tests/fuzz/api_fuzz.py.
#   scripts/fuzz.sh build                 -- build the targets
#   scripts/fuzz.sh run [SECONDS] [T...]  -- a campaign of SECONDS (60) per target
#                                            (scene, snapshot, set, setarg, beta; all by default)
# A campaign starts from tests/fuzz/corpus/T and keeps what it finds in
# build/fuzz/corpus/T; a broken promise stops it with the input in
# build/fuzz/crash-* (add it to tests/fuzz/corpus/T once fixed: tests/fuzz/run.sh
# replays those in `make test`).
set -eu
cd "$(dirname "$0")/.."
targets="scene snapshot set setarg beta"
san="-fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=undefined"
build() {
  command -v clang >/dev/null || { echo "scripts/fuzz.sh: clang is missing (scripts/deps.sh test installs it)" >&2; exit 1; }
  make -s -j2 --no-print-directory B=build/fuzz CC=clang OPT="-O1 -g $san -fsanitize=fuzzer-no-link" \
    CFLAGS="-O1 -g $san -fsanitize=fuzzer-no-link -std=c11 -D_GNU_SOURCE -ffp-contract=off -w -pthread" build/fuzz/libstratum.a build/fuzz/stratumd
  for t in $targets; do
    if [ ! -x build/fuzz/fuzz_$t ] || [ tests/fuzz/fuzz_$t.c -nt build/fuzz/fuzz_$t ] || [ tests/fuzz/fuzz.h -nt build/fuzz/fuzz_$t ] ||
       [ build/fuzz/libstratum.a -nt build/fuzz/fuzz_$t ]; then
      clang -O1 -g $san -fsanitize=fuzzer -std=c11 -D_GNU_SOURCE -Iinclude -Icore -o build/fuzz/fuzz_$t tests/fuzz/fuzz_$t.c \
        build/fuzz/libstratum.a $(pkg-config --libs gsl jansson 2>/dev/null || echo -lgsl -lgslcblas -ljansson) -lm -pthread
    fi
  done
}
case ${1:-} in
  build) build ;;
  run)
    secs=${2:-60}
    shift $(( $# >= 2 ? 2 : 1 ))
    build
    for t in ${*:-$targets}; do
      mkdir -p build/fuzz/corpus/$t
      echo "== fuzz_$t, $secs s" >&2
      (cd build/fuzz && ./fuzz_$t -max_total_time="$secs" -timeout=60 -rss_limit_mb=4096 -max_len=32768 \
        -print_final_stats=1 corpus/$t ../../tests/fuzz/corpus/$t)
    done ;;
  *) echo "usage: scripts/fuzz.sh build | run [SECONDS] [scene|snapshot|set|setarg|beta ...]" >&2; exit 2 ;;
esac
