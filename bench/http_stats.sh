#!/usr/bin/env bash
# bench/http_stats.sh -- GET /jobs/{id}/stats under a bounded loopback load
# (wrk) while two jobs run, and the slowdown of those jobs' stepping.
#
# Short windows of WINDOW seconds alternate: no load (A) and load (B),
# A B A B ... A with PAIRS load windows; each B is compared with the mean of
# the two A windows beside it, so drifts of the machine (other processes on a
# shared box) mostly cancel, and the median over the B windows is quoted.
# The load is bounded: wrk with CONNS connections, each waiting DELAY_MS
# between requests (a busy dashboard and then some). One more B window without
# the delay (saturation) is reported apart: on a 2-core machine whose two
# cores both run a job it mostly measures CPU sharing with wrk itself.
#
# Slowdown is given two ways: wall clock (steps/s: everything, including
# CPU taken by the daemon's HTTP threads and by wrk), and per CPU second of the
# job threads (steps per second of their own CPU time, read from /proc: the
# interference of the load with the stepping itself -- locks, caches).
#
# Environment: WINDOW (5), PAIRS (6), CONNS (4), DELAY_MS (4), SATURATE (1),
# SCENE (relax). Bounded: about (2 PAIRS + 3) WINDOW seconds + 5 s.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v wrk >/dev/null || { echo "http_stats: wrk is missing (scripts/deps.sh test installs it)" >&2; exit 1; }
[ -x build/stratumd ] || make --no-print-directory build/stratumd >&2
exec python3 - "$@" <<'PY'
import json, os, re, signal, statistics, subprocess, sys, tempfile, time, urllib.request

WINDOW = float(os.environ.get("WINDOW", 5))
PAIRS = int(os.environ.get("PAIRS", 6))
CONNS = int(os.environ.get("CONNS", 4))
DELAY_MS = float(os.environ.get("DELAY_MS", 4))
SATURATE = os.environ.get("SATURATE", "1") == "1"
SCENE = os.environ.get("SCENE", "relax")
TICK = os.sysconf("SC_CLK_TCK")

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

def job_cpu():
    """CPU seconds of the job threads (named "job jN" by the daemon)."""
    total = 0
    for tid in os.listdir(f"/proc/{d.pid}/task"):
        try:
            with open(f"/proc/{d.pid}/task/{tid}/comm") as f:
                if not f.read().startswith("job "):
                    continue
            with open(f"/proc/{d.pid}/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime + stime
        except OSError:
            pass
    return total / TICK

def steps():
    return sum(call("GET", f"/jobs/{j}")["steps"] for j in jobs)

lua = tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False)
lua.write("function delay() return %g end\n" % DELAY_MS)
lua.close()

def unit(v, u):
    return float(v) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[u]

def window(load, delay=True):
    s0, c0, t0 = steps(), job_cpu(), time.monotonic()
    w = None
    if load:
        cmd = ["wrk", "-t1", f"-c{CONNS}", f"-d{WINDOW:g}s", "--latency", "--timeout", "5s"]
        if delay:
            cmd += ["-s", lua.name]
        txt = subprocess.run(cmd + [base + stats_path], capture_output=True, text=True).stdout
        rps = float(re.search(r"Requests/sec:\s*([\d.]+)", txt).group(1))
        pct = {p: unit(v, u) for p, v, u in re.findall(r"^\s+(50|99)(?:\.0+)?%\s+([\d.]+)(us|ms|s)\s*$", txt, re.M)}
        non2xx = re.search(r"Non-2xx or 3xx responses:\s*(\d+)", txt)
        errs = re.search(r"Socket errors:.*", txt)
        w = {"rps": rps, "p50": pct.get("50"), "p99": pct.get("99"),
             "bad": int(non2xx.group(1)) if non2xx else 0, "sockerr": errs.group(0) if errs else ""}
    else:
        time.sleep(WINDOW)
    s1, c1, t1 = steps(), job_cpu(), time.monotonic()
    return {"rate": (s1 - s0) / (t1 - t0), "per_cpu": (s1 - s0) / max(c1 - c0, 1e-9), "load": w}

def show(tag, r, ref=None):
    line = f"  {tag:<22} steps/s {r['rate']:8.0f}   steps/CPU-s {r['per_cpu']:8.0f}"
    if ref:
        w = r["load"]
        line += (f"   slowdown {r['slow']:5.1f} % wall, {r['slow_cpu']:5.1f} % per CPU-s   {w['rps']:7.0f} req/s   "
                 f"p50 {w['p50']:.3f} ms   p99 {w['p99']:.3f} ms   non-2xx {w['bad']} {w['sockerr']}")
    print(line, flush=True)

def compare(b, a1, a2):
    b["slow"] = 100 * (1 - b["rate"] / ((a1["rate"] + a2["rate"]) / 2))
    b["slow_cpu"] = 100 * (1 - b["per_cpu"] / ((a1["per_cpu"] + a2["per_cpu"]) / 2))

print(f"http_stats: {base}, 2 jobs of {SCENE} ({cells} cells each, running), GET {stats_path} "
      f"({doc_bytes} bytes), wrk -t1 -c{CONNS}, {DELAY_MS:g} ms between requests per connection, "
      f"{WINDOW:g} s windows, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}", flush=True)
a = window(False)
show("A no load", a)
As, Bs = [a], []
for i in range(PAIRS):
    b = window(True)
    a = window(False)
    compare(b, As[-1], a)
    As.append(a)
    Bs.append(b)
    show("B bounded load", b, True)
    show("A no load", a)
sat = None
if SATURATE:
    sat = window(True, delay=False)
    a = window(False)
    compare(sat, As[-1], a)
    show("S saturating load", sat, True)
    show("A no load", a)

med = statistics.median
L = [b["load"] for b in Bs]
print()
print(f"bounded load, medians of {PAIRS} windows: {med(w['rps'] for w in L):.0f} req/s, "
      f"p50 {med(w['p50'] for w in L):.3f} ms, p99 {med(w['p99'] for w in L):.3f} ms; jobs' slowdown "
      f"{med(b['slow'] for b in Bs):.1f} % wall clock, {med(b['slow_cpu'] for b in Bs):.1f} % per CPU second "
      f"(steps/s {med(x['rate'] for x in As):.0f} without load, {med(b['rate'] for b in Bs):.0f} with; "
      f"target < 10 %)")
if sat:
    w = sat["load"]
    print(f"saturating load (no delay, 1 window): {w['rps']:.0f} req/s, p50 {w['p50']:.3f} ms, p99 {w['p99']:.3f} ms; "
          f"jobs' slowdown {sat['slow']:.1f} % wall clock (CPU shared with wrk on {os.cpu_count()} cores), "
          f"{sat['slow_cpu']:.1f} % per CPU second")
print(f"load average at the end: {os.getloadavg()[0]:.2f} (other processes on the machine add noise)")
os.unlink(lua.name)
d.send_signal(signal.SIGTERM)
rc = d.wait(30)
if rc != 0:
    sys.exit(f"http_stats: stratumd exited with {rc}")
PY
