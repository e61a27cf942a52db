#!/usr/bin/env bash
# clients/curl/examples.sh -- the README's curl quickstart, runnable against a
# daemon (make run, or build/stratumd):
#
#   clients/curl/examples.sh                      # http://localhost:8750
#   BASE=http://127.0.0.1:9000 TOKEN=s3cret clients/curl/examples.sh
#
# Each line is one API call; the ids the daemon hands out (j<N>, s<N>) are
# picked from the replies with sed so the lines chain.
set -eu
BASE=${BASE:-http://localhost:8750}
auth=()
[ -n "${TOKEN:-}" ] && auth=(-H "Authorization: Bearer $TOKEN")
c() { curl -sS "${auth[@]}" -H 'Content-Type: application/json' "$@"; echo; }
field() { sed -n "s/.*\"$1\": *\"\([^\"]*\)\".*/\1/p"; }   # first "key": "string" of a reply

set -x
curl -sS "$BASE/health"; echo                                           # no token needed
c "$BASE/scenes"
JOB=$(c -X POST "$BASE/jobs" -d '{"scene": "paper-rotational", "seed": 1}' | field id)   # -> {"id": "j1", ...}
c -X POST "$BASE/jobs/$JOB/step" -d '{"hours": 24, "wait": true}'      # blocks until done
c -X POST "$BASE/jobs/$JOB/run" -d '{"until_hours": 504}'              # runs in the job's thread
c "$BASE/jobs/$JOB" | cut -c 1-400                                # state, t, steps, cells, progress
c "$BASE/jobs/$JOB/stats" | cut -c 1-400                          # {"latest", "series", ...}
c "$BASE/jobs/$JOB/stats?since=24" | cut -c 1-400
c -X POST "$BASE/jobs/$JOB/pause"                                      # at the next step boundary
SID=$(c -X POST "$BASE/jobs/$JOB/snapshot" | field snapshot)           # -> {"snapshot": "s1", "t"}
FORK=$(c -X POST "$BASE/jobs" -d "{\"from_snapshot\": \"$SID\", \"set\": {\"forces.rotational.k_phi\": 5}}" | field id)
c -X POST "$BASE/jobs/$FORK/step" -d '{"hours": 1, "wait": true}' | cut -c 1-300
c -X POST "$BASE/jobs/$JOB/set" -d '{"set": {"integrator.dt": 0.004166666666666667}}' | cut -c 1-300
c -X POST "$BASE/jobs/$JOB/resume" | cut -c 1-300
c "$BASE/jobs/$JOB/cells" > cells.json                                 # cell dump
c "$BASE/snapshots"
c "$BASE/snapshots/$SID" > snapshot.json                               # restorable document
c -X DELETE "$BASE/jobs/$FORK"
c -X DELETE "$BASE/jobs/$JOB"
c "$BASE/openapi.json" | cut -c 1-200
c -X POST "$BASE/jobs" -d '{"scene": 5}'                               # 400 {"error": {"code": "bad_field", "field": "scene", ...}}
