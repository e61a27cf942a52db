#!/usr/bin/env bash
# bench/http_stats.sh -- GET /jobs/{id}/stats under a bounded loopback load
# (wrk) while two jobs run, and the slowdown of those jobs' stepping.
#
# Windows of WINDOW seconds alternate: no load (A) and load (B), A B A B ... A,
# REPS load windows in all; each B is compared with the mean of the A windows
# beside it, so a drift of the step cost cancels. The load is bounded: wrk
# with CONNS connections, each waiting DELAY_MS between requests (a busy
# dashboard and then some). One extra window with no delay (saturation) is
# reported apart: on a 2-core machine it mostly measures CPU sharing.
#
# Prints one line per window and the medians: requests/s, p50/p99 latency,
# jobs' steps/s and slowdown. Environment: WINDOW (10), REPS (3), CONNS (4),
# DELAY_MS (4), SATURATE (1: add the no-delay window), SCENE (relax).
set -euo pipefail
cd "$(dirname "$0")/.."
command -v wrk >/dev/null || { echo "http_stats: wrk is missing (scripts/deps.sh test installs it)" >&2; exit 1; }
[ -x build/stratumd ] || make --no-print-directory build/stratumd >&2
exec python3 - "$@" <<'PY'
import json, os, re, signal, statistics, subprocess, sys, tempfile, time, urllib.request

WINDOW = float(os.environ.get("WINDOW", 10))
REPS = int(os.environ.get("REPS", 3))
CONNS = int(os.environ.get("CONNS", 4))
DELAY_MS = float(os.environ.get("DELAY_MS", 4))
SATURATE = os.environ.get("SATURATE", "1") == "1"
SCENE = os.environ.get("SCENE", "relax")

out = tempfile.NamedTemporaryFile("w+", suffix=".log")
d = subprocess.Popen(["build/stratumd", "--port", "0", "--web", "web"], stdout=out, stderr=subprocess.STDOUT)
base = None
for _ in range(200):
    out.seek(0)
    m = re.search(r"listening on (http://[^/]+)/", out.read())
    if m:
        base = m.group(1)
        break
    time.sleep(0.02)
if not base:
    sys.exit("http_stats: the daemon did not start")

def call(method, path, body=None):
    req = urllib.request.Request(base + path, method=method, data=None if body is None else json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())

# Two jobs whose step cost does not change: mechanics only, a long protocol, and
# a fixed-size statistics document (the paper's scenes grow from 100 to 1,350 cells).
jobs = []
for seed in (1, 2):
    j = call("POST", "/jobs", {"scene": SCENE, "seed": seed, "start": True,
                               "set": {"hours": 1e7, "stats.interval": 1e6}})
    jobs.append(j["id"])
stats_path = f"/jobs/{jobs[0]}/stats"
doc_bytes = len(urllib.request.urlopen(base + stats_path).read())
cells = call("GET", f"/jobs/{jobs[0]}")["cells"]
time.sleep(2)  # warm up

def steps():
    return sum(call("GET", f"/jobs/{j}")["steps"] for j in jobs)

lua = tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False)
lua.write("function delay() return %g end\n" % DELAY_MS)
lua.close()

def unit(v, u):
    return float(v) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[u]

def window(load, delay=True):
    s0, t0 = steps(), time.monotonic()
    w = None
    if load:
        cmd = ["wrk", "-t1", f"-c{CONNS}", f"-d{WINDOW:g}s", "--latency", "--timeout", "5s"]
        if delay:
            cmd += ["-s", lua.name]
        res = subprocess.run(cmd + [base + stats_path], capture_output=True, text=True)
        txt = res.stdout
        rps = float(re.search(r"Requests/sec:\s*([\d.]+)", txt).group(1))
        pct = {p: unit(v, u) for p, v, u in re.findall(r"^\s+(50|99)(?:\.0+)?%\s+([\d.]+)(us|ms|s)\s*$", txt, re.M)}
        non2xx = re.search(r"Non-2xx or 3xx responses:\s*(\d+)", txt)
        errs = re.search(r"Socket errors:.*", txt)
        w = {"rps": rps, "p50": pct.get("50"), "p99": pct.get("99"),
             "bad": int(non2xx.group(1)) if non2xx else 0, "sockerr": errs.group(0) if errs else ""}
    else:
        time.sleep(WINDOW)
    s1, t1 = steps(), time.monotonic()
    return (s1 - s0) / (t1 - t0), w

print(f"http_stats: {base}, 2 jobs of {SCENE} ({cells} cells each, running), GET {stats_path} "
      f"({doc_bytes} bytes), wrk -t1 -c{CONNS}, {DELAY_MS:g} ms between requests per connection, "
      f"{WINDOW:g} s windows, {os.cpu_count()} CPUs")
rates_a, loads = [], []
ra, _ = window(False)
rates_a.append(ra)
print(f"  A no load           steps/s {ra:10.0f}")
for i in range(REPS):
    rb, w = window(True)
    ra2, _ = window(False)
    rates_a.append(ra2)
    ref = (rates_a[-2] + rates_a[-1]) / 2
    slow = 100 * (1 - rb / ref)
    loads.append((w, rb, slow))
    print(f"  B bounded load      steps/s {rb:10.0f}   slowdown {slow:5.1f} %   {w['rps']:8.0f} req/s   "
          f"p50 {w['p50']:.3f} ms   p99 {w['p99']:.3f} ms   non-2xx {w['bad']} {w['sockerr']}")
    print(f"  A no load           steps/s {ra2:10.0f}")
sat = None
if SATURATE:
    rs, ws = window(True, delay=False)
    ra3, _ = window(False)
    slow_s = 100 * (1 - rs / ((rates_a[-1] + ra3) / 2))
    sat = (ws, rs, slow_s)
    print(f"  S saturating load   steps/s {rs:10.0f}   slowdown {slow_s:5.1f} %   {ws['rps']:8.0f} req/s   "
          f"p50 {ws['p50']:.3f} ms   p99 {ws['p99']:.3f} ms   non-2xx {ws['bad']} {ws['sockerr']}")
    print(f"  A no load           steps/s {ra3:10.0f}")

med = statistics.median
print()
print(f"bounded load, medians of {REPS}: {med(w['rps'] for w, _, _ in loads):.0f} req/s, "
      f"p50 {med(w['p50'] for w, _, _ in loads):.3f} ms, p99 {med(w['p99'] for w, _, _ in loads):.3f} ms, "
      f"jobs' slowdown {med(s for _, _, s in loads):.1f} % "
      f"(steps/s {med(rates_a):.0f} without load, {med(r for _, r, _ in loads):.0f} with; target < 10 %)")
if sat:
    print(f"saturating load (no delay, 1 window): {sat[0]['rps']:.0f} req/s, p50 {sat[0]['p50']:.3f} ms, "
          f"p99 {sat[0]['p99']:.3f} ms, jobs' slowdown {sat[2]:.1f} % (CPU shared with wrk on {os.cpu_count()} cores)")
os.unlink(lua.name)
d.send_signal(signal.SIGTERM)
rc = d.wait(30)
if rc != 0:
    sys.exit(f"http_stats: stratumd exited with {rc}")
PY
