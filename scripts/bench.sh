#!/usr/bin/env bash
# `make bench`: every benchmark under bench/, each printing its own figures.
set -u
cd "$(dirname "$0")/.."
for b in bench/*.sh; do
  [ -x "$b" ] || continue
  echo "== $b"
  "$b" || echo "bench: $b failed" >&2
done
