#!/usr/bin/env bash
# Black-box tests of the daemon: starts build/stratumd on free loopback ports
# and drives it over HTTP (tests/api/test_api.py; TAP-style lines).
#   tests/api/run.sh                       -- every test
#   tests/api/run.sh TestJobs.test_stats   -- some
set -eu
cd "$(dirname "$0")/../.."
[ -x build/stratumd ] || make --no-print-directory build/stratumd >&2
exec python3 tests/api/test_api.py "$@"
