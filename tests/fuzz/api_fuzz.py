#!/usr/bin/env python3
"""Random requests against the real daemon built with ASan and UBSan
(build/fuzz/stratumd, scripts/fuzz.sh build): every route of GET
/openapi.json with bodies drawn from its schema (right and wrong types,
extremes, unknown fields, broken JSON), path ids that exist and that do not,
and some requests that no route takes. A fixed seed gives the same requests.

Checked for every reply: the daemon is alive; the status is one GET
/openapi.json documents for that route (never a 500); a JSON route answers JSON, and an error reply is
{"error": {"code", "message"}}. At the end: /health answers, and SIGTERM ends
the daemon with status 0 and nothing from the sanitizers on its stderr.

    tests/fuzz/api_fuzz.py [--seed S] [--requests N] [--daemon PATH]
Prints TAP-style lines; exit 1 on a broken promise."""
import argparse
import http.client
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ap = argparse.ArgumentParser()
ap.add_argument("--seed", type=int, default=1)
ap.add_argument("--requests", type=int, default=600)
ap.add_argument("--daemon", default="build/fuzz/stratumd")
args = ap.parse_args()
rnd = random.Random(args.seed)
failures = []


def nok(what):
    failures.append(what)
    print("not ok - api fuzz: " + what)


# The daemon: small limits, so that the limits' replies are exercised too.
state = tempfile.mkdtemp(prefix="stratum-apifuzz-")
err = open(os.path.join(state, "stderr"), "w+")
env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0", UBSAN_OPTIONS="print_stacktrace=1")
d = subprocess.Popen([args.daemon, "--port", "0", "--max-jobs", "6", "--max-snapshots", "12", "--max-body", "200000",
                      "--web", "web", "--state-dir", state], stdout=subprocess.PIPE, stderr=err, env=env, text=True)
port = None
t0 = time.time()
while port is None and time.time() - t0 < 30:
    line = d.stdout.readline()
    if not line:
        break
    m = re.search(r"listening on http://[^:]+:(\d+)/", line)
    if m:
        port = int(m.group(1))
if port is None:
    print("not ok - api fuzz: the daemon started and said its port")
    sys.exit(1)

DOCUMENTED = {200, 201, 202, 204, 400, 401, 404, 405, 409, 413, 414, 429, 431, 503}


def request(method, path, body=None, raw=None, timeout=60):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    headers = {"Content-Type": "application/json"} if data is not None else {}
    try:
        c.request(method, path, body=data, headers=headers)
        r = c.getresponse()
        return r.status, r.getheader("Content-Type") or "", r.read()
    except (TimeoutError, OSError) as e:
        return None, "", str(e).encode()
    finally:
        c.close()


spec = json.loads(request("GET", "/openapi.json")[2])
params = json.loads(request("GET", "/params")[2])
param_paths = [p["path"] for p in (params.get("params", params) if isinstance(params, dict) else params)
               if isinstance(p, dict) and "path" in p] or ["forces.repulsion.k", "integrator.dt"]
presets = json.loads(request("GET", "/scenes")[2])
preset_names = [s["name"] if isinstance(s, dict) else s for s in presets.get("scenes", [])] or ["relax"]
routes = [(m.upper(), p, op) for p, v in spec["paths"].items() for m, op in v.items() if p != "/{file}"]
jobs, snaps = [], []
tally = {}

EXTREMES = [0, 1, -1, 2, 3, 0.5, -0.5, 1e-300, 1e300, -1e300, 2 ** 31, 2 ** 63 - 1, 2 ** 64, 1e9, 24, 0.01]
STRINGS = ["", "relax", "x" * 300, "\u00e9\u4e2d\U0001F600", "../../etc/passwd", "j1", "null", "1e400", "%00", " "]


def small_scene():
    """A preset's components on a 3 x 3 grid of a 4 x 4 CD base, sometimes with one parameter changed."""
    sc = {"domain": {"width": 4, "depth": 4, "height": 10},
          "cells": {"grid": {"nx": 3, "ny": 3, "z": 0, "type": rnd.choice(["prolif", "diff"])}},
          "forces": {"repulsion": {"k": 15}, "adhesion": {"alpha": 0.02, "gamma": 7}}, "hours": rnd.choice([1, 4, 24])}
    if rnd.random() < 0.5:
        sc["forces"]["membrane_adhesion"] = {"alpha_prolif": 50}
        sc["cycle"] = {"m": 1, "g1_base": 3, "g1_spread": 4, "s": 5, "g2": 4}
    if rnd.random() < 0.25:
        node, path = sc, rnd.choice(param_paths).split(".")
        for k in path[:-1]:
            node = node.setdefault(k, {}) if isinstance(node.get(k, {}), dict) else {}
        node[path[-1]] = value(0)
    return sc


def value(depth):
    r = rnd.random()
    if r < 0.3:
        return rnd.choice(EXTREMES)
    if r < 0.45:
        return rnd.choice(STRINGS)
    if r < 0.55:
        return rnd.choice([True, False, None])
    if r < 0.65 and depth < 2:
        return [value(depth + 1) for _ in range(rnd.randint(0, 3))]
    if r < 0.75 and depth < 2:
        return {rnd.choice(param_paths + ["x", ""]): value(depth + 1) for _ in range(rnd.randint(0, 3))}
    return rnd.uniform(-10, 100)


def field_value(name):
    """A value for a known field: mostly plausible, sometimes not."""
    if rnd.random() < 0.15:
        return value(0)
    if name == "scene":
        return small_scene() if rnd.random() < 0.8 else rnd.choice(preset_names + ["nope"])
    if name == "set":
        return {rnd.choice(param_paths): value(1) for _ in range(rnd.randint(1, 3))}
    if name == "from_snapshot":
        return rnd.choice(snaps) if snaps and rnd.random() < 0.8 else rnd.choice(STRINGS + [{"snapshot": 1}])
    if name in ("steps",):
        return rnd.randint(1, 50)
    if name in ("hours", "until_hours", "bias_hours"):
        return rnd.choice([0.05, 0.5, 1, 2])
    if name in ("wait", "start", "quick"):
        return rnd.random() < 0.5
    if name == "seed":
        return rnd.randint(0, 2 ** 32)
    if name in ("seeds", "repeats"):
        return rnd.randint(1, 2)
    return value(0)


def fill(path):
    out = path
    for key, pool in (("{id}", jobs), ("{sid}", snaps), ("{name}", preset_names)):
        if key in out:
            pick = rnd.choice(pool) if pool and rnd.random() < 0.85 else rnd.choice(["j999", "x", "%C2%FF", "..", "j1%00"])
            out = out.replace(key, pick)
    return out


def one():
    method, path, op = rnd.choice(routes + [r for r in routes if r[0] == "POST" and r[1] == "/jobs"] * 5)
    if path.startswith("/bench/numerics") and method == "POST" and rnd.random() < 0.9:
        return  # a benchmark runs for minutes; a few are posted
    schema = op.get("requestBody", {}).get("content", {}).get("application/json", {}).get("schema", {})
    props = list(schema.get("properties", {}).keys())
    body, raw = None, None
    if props or method == "POST":
        body = {k: field_value(k) for k in props if rnd.random() < (0.3 if path == "/jobs" else 0.5)}
        if path == "/jobs" and method == "POST" and "scene" not in body and "from_snapshot" not in body:
            body["scene"] = small_scene()
        if body.get("wait") and path.endswith(("/run", "/resume")):
            body["wait"] = False  # (a run to the protocol's end under the sanitizers takes long)
        r = rnd.random()
        if r < 0.05:
            body["unknown_field"] = 1
        elif r < 0.08:
            raw = b'{"scene": '
        elif r < 0.1:
            raw = rnd.choice([b"[]", b"null", b"1", b'"x"', b"\xc2\xff", b"{" * 5000])
    own = method
    if rnd.random() < 0.05:
        method = rnd.choice(["PUT", "PATCH", "DELETE", "GET", "POST", "OPTIONS"])
    url = fill(path)
    if path.endswith("/stats") and rnd.random() < 0.5:
        url += "?since=" + rnd.choice(["0", "-1", "1e308", "abc", "", "nan"])
    status, ctype, data = request(method, url, body, raw)
    tally[(method, path, status)] = tally.get((method, path, status), 0) + 1
    if os.environ.get("API_FUZZ_VERBOSE") and status and status >= 400 and path == "/jobs":
        print("#", status, data[:160])
    if d.poll() is not None:
        nok(f"the daemon died on {method} {url} {json.dumps(body)[:300] if body is not None else raw!r}")
        return
    if status is None:
        nok(f"no reply to {method} {url} ({data[:100]!r})")
        return
    # The route's own documented statuses (GET /openapi.json), and 503 (the connection limit) anywhere;
    # with another method, any status the API has.
    mine = {int(k) for k in op.get("responses", {}) if k.isdigit()} | {503}
    if status not in (mine if method == own else DOCUMENTED):
        nok(f"{method} {url}: status {status} is not one GET /openapi.json documents for it "
            f"({sorted(mine) if method == own else 'any route'}; {data[:200]!r})")
    if status in (204,) or method == "OPTIONS":
        return
    if "json" in ctype:
        try:
            doc = json.loads(data)
        except ValueError:
            nok(f"{method} {url}: a JSON reply that does not parse ({data[:200]!r})")
            return
        if status >= 400 and not (isinstance(doc, dict) and isinstance(doc.get("error"), dict) and
                                  isinstance(doc["error"].get("code"), str) and isinstance(doc["error"].get("message"), str)):
            nok(f"{method} {url}: error {status} without {{error: {{code, message}}}} ({data[:200]!r})")
        if status == 201 and isinstance(doc, dict):
            if doc.get("id") and path == "/jobs":
                jobs.append(doc["id"])
            if doc.get("snapshot"):
                snaps.append(doc["snapshot"])
    elif status < 400 or status in (400, 404, 405, 409, 429):
        nok(f"{method} {url}: status {status} with Content-Type '{ctype}', not JSON")
    if len(jobs) > 4 and rnd.random() < 0.3:  # keep within --max-jobs, now and then
        request("DELETE", "/jobs/" + jobs.pop(0))


t0 = time.time()
for i in range(args.requests):
    one()
    if d.poll() is not None:
        break
for k in sorted(tally, key=str):
    if os.environ.get("API_FUZZ_VERBOSE"):
        print("#", *k, tally[k])
print(f"# {args.requests} requests in {time.time() - t0:.1f} s; {len(jobs)} jobs and {len(snaps)} snapshots at the end")
if d.poll() is None and not failures:
    print("ok - api fuzz: %d random requests (seed %d) got documented replies, the daemon alive" % (args.requests, args.seed))
status, _, _ = request("GET", "/health")
if status != 200:
    nok("GET /health after the requests (status %s)" % status)
if d.poll() is None:
    d.send_signal(signal.SIGTERM)
    try:
        rc = d.wait(timeout=120)
    except subprocess.TimeoutExpired:
        d.kill()
        rc = "killed after 120 s"
    if rc != 0:
        nok(f"SIGTERM ends the daemon with status 0 (got {rc})")
err.seek(0)
log = err.read()
if "ERROR: AddressSanitizer" in log or "runtime error:" in log:
    i = max(log.find("ERROR: AddressSanitizer"), log.find("runtime error:"))
    nok("the sanitizers reported:\n" + log[max(0, i - 200):i + 3000])
else:
    print("ok - api fuzz: nothing from AddressSanitizer or UBSan on the daemon's stderr")
err.close()
shutil.rmtree(state, ignore_errors=True)
sys.exit(1 if failures else 0)
