#!/usr/bin/env bash
# `make run`: start the daemon on 127.0.0.1:8750 with one demo job
# (paper-rotational, seed 1) running, and say where to look.
set -eu
cd "$(dirname "$0")/.."
PORT=${PORT:-8750}
BIND=${BIND:-127.0.0.1}
if [ ! -x build/stratumd ]; then
  echo "run: build/stratumd is not built; running paper-rotational from the command line instead" >&2
  exec build/stratum run paper-rotational --progress
fi
command -v curl >/dev/null || { echo "run: curl is missing (scripts/deps.sh run installs it)" >&2; exit 1; }
[ -x scripts/web.sh ] && { scripts/web.sh >/dev/null 2>&1 || echo "run: note: dashboard assets not built (scripts/web.sh failed); the API works" >&2; }
if curl -sf "http://$BIND:$PORT/health" >/dev/null 2>&1; then
  echo "run: something already answers on http://$BIND:$PORT (another stratumd?); stop it or set PORT" >&2
  exit 1
fi
build/stratumd --bind "$BIND" --port "$PORT" --web web "$@" &
pid=$!
trap 'kill -TERM $pid 2>/dev/null; wait $pid' INT TERM
# fail: stop the daemon and exit 1 with a message.
fail() { echo "run: $1" >&2; kill -TERM $pid 2>/dev/null; wait $pid 2>/dev/null; exit 1; }
up=0
for _ in $(seq 1 50); do
  curl -sf "http://$BIND:$PORT/health" >/dev/null 2>&1 && { up=1; break; }
  kill -0 $pid 2>/dev/null || fail "build/stratumd exited before answering on http://$BIND:$PORT (port in use?)"
  sleep 0.1
done
[ $up = 1 ] || fail "build/stratumd did not answer GET http://$BIND:$PORT/health within 5 s"
job=$(curl -sf -X POST "http://$BIND:$PORT/jobs" -H 'Content-Type: application/json' \
      -d '{"scene": "paper-rotational", "seed": 1}' | sed -n 's/.*"id": *"\{0,1\}\([^",}]*\).*/\1/p') || true
[ -n "$job" ] || fail "could not create the demo job (POST /jobs gave no id)"
curl -sf -X POST "http://$BIND:$PORT/jobs/$job/run" -H 'Content-Type: application/json' -d '{}' >/dev/null ||
  fail "could not start the demo job $job (POST /jobs/$job/run failed)"
cat <<MSG

  Stratum daemon on http://$BIND:$PORT  (pid $pid)
  Dashboard:   http://$BIND:$PORT/
  Demo job:    $job (paper-rotational, seed 1), running
  Try:         curl -s http://$BIND:$PORT/jobs/$job/stats | head -c 600; echo
  Stop:        Ctrl-C

MSG
wait $pid
