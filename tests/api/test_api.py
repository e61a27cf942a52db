#!/usr/bin/env python3
"""Black-box tests of stratumd: start the real daemon on a free loopback port
and drive it over HTTP with the Python client (clients/python) and raw
http.client where exact bytes or paths matter.

Prints one TAP-style line per test ("ok - name" / "not ok - name: reason")
and a closing "N passed, M failed" line; exits non-zero on any failure.
Standard library only."""

import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "clients", "python"))
from stratum_client import Client, StratumError  # noqa: E402

DAEMON = os.path.join(ROOT, "build", "stratumd")
WEB = os.path.join(ROOT, "web")
SCENE = "paper-fill"  # 100 cells at t = 0: a few hundred steps take milliseconds.


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Daemon:
    """One build/stratumd process on a free loopback port."""

    def __init__(self, *args, token=None, web=WEB):
        self.port = free_port()
        self.token = token
        # STRATUMD_WRAP="valgrind --leak-check=full" runs the daemon under a tool.
        wrap = os.environ.get("STRATUMD_WRAP", "").split()
        cmd = wrap + [DAEMON, "--bind", "127.0.0.1", "--port", str(self.port)]
        if web:
            cmd += ["--web", web]
        if token:
            cmd += ["--token", token]
        cmd += list(args)
        env = dict(os.environ)
        self.err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self.err, env=env)
        self.base = f"http://127.0.0.1:{self.port}"
        self.client = Client(self.base, token=token)
        deadline = time.monotonic() + (60 if wrap else 10)
        while True:
            try:
                Client(self.base).health()
                break
            except StratumError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"stratumd did not start: {self.stderr()}")
                time.sleep(0.02)

    def stderr(self):
        self.err.seek(0)
        return self.err.read().decode(errors="replace")

    def raw(self, method, path, body=None, headers=None):
        """(status, headers dict, body bytes) for an exact request line."""
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        h = dict(headers or {})
        if self.token and "Authorization" not in h:
            h["Authorization"] = "Bearer " + self.token
        if isinstance(body, str):
            body = body.encode()
        conn.putrequest(method, path, skip_accept_encoding=True)
        for k, v in h.items():
            conn.putheader(k, v)
        if body is not None:
            conn.putheader("Content-Length", str(len(body)))
        conn.endheaders(body)
        r = conn.getresponse()
        data = r.read()
        hdrs = {k.lower(): v for k, v in r.getheaders()}
        conn.close()
        return r.status, hdrs, data

    def stop(self, sig=signal.SIGTERM, timeout=60):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


D = None  # The shared daemon (setUpModule).


def setUpModule():
    global D
    D = Daemon("--max-jobs", "64")


def tearDownModule():
    if D:
        D.stop()


class Base(unittest.TestCase):
    def setUp(self):
        self.c = D.client
        self.made = []

    def tearDown(self):
        for j in self.made:
            try:
                self.c.delete(j)
            except StratumError:
                pass

    def job(self, scene=SCENE, **kw):
        j = self.c.create_job(None if "from_snapshot" in kw else scene, **kw)
        self.made.append(j["id"])
        return j

    def assertApiError(self, status, code, field, fn, *args, **kw):
        with self.assertRaises(StratumError) as cm:
            fn(*args, **kw)
        e = cm.exception
        self.assertEqual((e.status, e.code), (status, code), f"{e}")
        if field is not None:
            self.assertEqual(e.field, field, f"{e}")
        self.assertTrue(e.message, "error without a message")
        return e

    def raw_error(self, method, path, body, status, code, field=None):
        st, _, data = D.raw(method, path, body, {"Content-Type": "application/json"})
        doc = json.loads(data)
        self.assertEqual(st, status, data)
        self.assertEqual(doc["error"]["code"], code, data)
        if field is not None:
            self.assertEqual(doc["error"].get("field"), field, data)
        self.assertIsInstance(doc["error"]["message"], str)
        return doc


# ----- service routes ------------------------------------------------------------


class TestService(Base):
    def test_health(self):
        h = self.c.health()
        self.assertEqual(h["status"], "ok")
        self.assertIsInstance(h["version"], str)
        self.assertIsInstance(h["jobs"], int)

    def test_head_health(self):
        st, hdrs, data = D.raw("HEAD", "/health")
        self.assertEqual(st, 200)
        self.assertEqual(data, b"")

    def test_openapi_describes_every_route(self):
        doc = self.c.openapi()
        self.assertTrue(doc["openapi"].startswith("3."))
        paths = doc["paths"]
        want = [("get", "/health"), ("get", "/scenes"), ("get", "/scenes/{name}"), ("post", "/jobs"),
                ("get", "/jobs"), ("get", "/jobs/{id}"), ("delete", "/jobs/{id}"), ("post", "/jobs/{id}/step"),
                ("post", "/jobs/{id}/run"), ("post", "/jobs/{id}/pause"), ("post", "/jobs/{id}/resume"),
                ("get", "/jobs/{id}/stats"), ("get", "/jobs/{id}/cells"), ("post", "/jobs/{id}/snapshot"),
                ("get", "/snapshots"), ("get", "/snapshots/{sid}"), ("post", "/jobs/{id}/set"),
                ("get", "/openapi.json")]
        for m, p in want:
            self.assertIn(p, paths)
            self.assertIn(m, paths[p], f"{m} {p}")
            self.assertIn("responses", paths[p][m])
        body = paths["/jobs"]["post"]["requestBody"]["content"]["application/json"]["schema"]
        for f in ("scene", "seed", "set", "from_snapshot", "start"):
            self.assertIn(f, body["properties"])
        codes = doc["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["code"]["enum"]
        for code in ("bad_json", "bad_field", "unknown_job", "wrong_state", "too_large", "unauthorized",
                     "too_many_jobs", "not_found", "method_not_allowed"):
            self.assertIn(code, codes)
        self.assertIn("409", paths["/jobs/{id}/step"]["post"]["responses"])

    def test_scenes(self):
        names = [s["name"] for s in self.c.scenes()]
        for n in ("paper-fill", "paper-base", "paper-rotational", "paper-restrained", "relax"):
            self.assertIn(n, names)
        s = self.c.scene("paper-fill")
        self.assertIsInstance(s, dict)
        self.assertEqual(s.get("name"), "paper-fill")

    def test_scene_unknown(self):
        self.assertApiError(404, "unknown_scene", None, self.c.scene, "no-such-scene")

    def test_params(self):
        p = self.c.params()
        self.assertTrue(p)


# ----- job life cycle --------------------------------------------------------------


class TestJobs(Base):
    def test_create_from_preset(self):
        j = self.job(seed=3, label="x")
        self.assertEqual(j["state"], "paused")
        self.assertEqual((j["t"], j["steps"], j["cells"]), (0, 0, 100))
        self.assertEqual(j["seed"], 3)
        self.assertEqual(j["label"], "x")
        for k in ("wall_s", "message", "progress"):
            self.assertIn(k, j)
        for k in ("target_t", "steps_per_s", "eta_s", "components", "phase"):
            self.assertIn(k, j["progress"])
        self.assertIn("repulsion", j["progress"]["components"])
        self.assertEqual(self.c.job(j["id"])["id"], j["id"])
        self.assertIn(j["id"], [x["id"] for x in self.c.jobs()])

    def test_create_from_object_with_set(self):
        scene = self.c.scene("relax")
        j = self.job(scene, set={"forces.repulsion.k": 20}, seed=2)
        self.assertEqual(j["scene"], "relax")
        self.assertEqual(j["seed"], 2)

    def test_step_steps_and_hours(self):
        j = self.job()
        r = self.c.step(j["id"], steps=50, wait=True)
        self.assertEqual((r["state"], r["steps"]), ("paused", 50))
        r = self.c.step(j["id"], hours=1, wait=True)
        self.assertEqual(r["steps"], 50 + 120)  # dt = 1/120 h
        self.assertAlmostEqual(r["t"], 170 / 120, places=9)
        self.assertGreater(r["wall_s"], 0)

    def test_step_without_wait_then_wait_for(self):
        j = self.job()
        r = self.c.step(j["id"], steps=200)
        self.assertIn(r["state"], ("running", "paused"))
        r = self.c.wait_for(j["id"], state="paused", timeout=20)
        self.assertEqual(r["steps"], 200)

    def test_run_until(self):
        j = self.job()
        r = self.c.run(j["id"], until_hours=2, wait=True)
        self.assertEqual(r["state"], "paused")
        self.assertEqual(r["steps"], 240)
        self.assertAlmostEqual(r["t"], 2, places=9)
        self.assertApiError(400, "bad_field", "until_hours", self.c.run, j["id"], until_hours=1)

    def test_run_to_end_of_protocol(self):
        j = self.job("relax")  # 2 h of mechanics
        r = self.c.run(j["id"], wait=True)
        self.assertEqual(r["state"], "finished")
        self.assertAlmostEqual(r["t"], r["end_t"], places=6)
        self.assertApiError(409, "wrong_state", None, self.c.step, j["id"], steps=1)
        self.assertApiError(409, "wrong_state", None, self.c.resume, j["id"])

    def test_create_started(self):
        j = self.job(start=True, until_hours=1)
        r = self.c.wait_for(j["id"], state="paused", timeout=20)
        self.assertEqual(r["steps"], 120)

    def test_stats(self):
        j = self.job()
        self.c.step(j["id"], hours=13, wait=True)
        s = self.c.stats(j["id"])
        for k in ("latest", "series", "height_at_m_end"):
            self.assertIn(k, s)
        self.assertEqual(s["latest"]["t"], self.c.job(j["id"])["t"])
        self.assertIn("attached_prolif", s["series"])
        self.assertEqual(len(s["series"]["t"]), len(s["series"]["attached_prolif"]))
        since = self.c.stats(j["id"], since=6.5)
        self.assertTrue(all(t > 6.5 for t in since["series"]["t"]))
        self.assertLess(len(since["series"]["t"]), len(s["series"]["t"]))

    def test_cells(self):
        j = self.job()
        self.c.step(j["id"], steps=30, wait=True)
        d = self.c.cells(j["id"])
        self.assertAlmostEqual(d["t"], 30 / 120, places=12)
        self.assertEqual(len(d["cells"]), 100)
        for k in ("id", "type", "x", "y", "z", "age", "attached"):
            self.assertIn(k, d["cells"][0])

    def test_set_changes_dt(self):
        j = self.job()
        r = self.c.set(j["id"], {"integrator.dt": 1 / 240})
        self.assertAlmostEqual(r["dt"], 1 / 240)
        r = self.c.step(j["id"], hours=1, wait=True)
        self.assertEqual(r["steps"], 240)
        self.assertApiError(400, "invalid_scene", "forces.repulsion.k", self.c.set, j["id"],
                            {"forces.repulsion.k": -5})

    def test_delete(self):
        j = self.c.create_job(SCENE)
        self.c.run(j["id"])
        r = self.c.delete(j["id"])
        self.assertEqual(r, {"id": j["id"], "deleted": True})
        self.assertApiError(404, "unknown_job", None, self.c.job, j["id"])
        self.assertApiError(404, "unknown_job", None, self.c.delete, j["id"])

    def test_unstable_then_smaller_dt(self):
        j = self.job("relax", set={"forces.repulsion.k": 1500})
        r = self.c.step(j["id"], steps=20, wait=True)
        self.assertEqual(r["state"], "unstable")
        self.assertIn("unstable", r["message"])
        s = self.c.snapshot(j["id"])  # the last good state is kept and can be saved
        self.assertEqual(s["t"], r["t"])
        self.c.set(j["id"], {"integrator.dt": 1e-5})
        r = self.c.step(j["id"], steps=5, wait=True)
        self.assertEqual(r["state"], "paused", r["message"])
        self.assertEqual(r["message"], "")

    def test_failed_max_cells(self):
        j = self.job(set={"limits.max_cells": 105})
        r = self.c.run(j["id"], wait=True)
        self.assertEqual(r["state"], "failed")
        self.assertIn("max_cells", r["message"])
        self.assertLessEqual(r["cells"], 105)
        self.assertEqual(self.c.snapshot(j["id"])["t"], r["t"])
        self.assertEqual(len(self.c.cells(j["id"])["cells"]), r["cells"])


class TestBenchNumerics(Base):
    def test_bench_numerics_route(self):
        st, _, data = D.raw("POST", "/bench/numerics",
                            json.dumps({"scene": "relax", "quick": True, "bias": False, "hours": 0.25}),
                            {"Content-Type": "application/json"})
        doc = json.loads(data)
        self.assertEqual(st, 202, data)
        self.assertEqual(doc["state"], "running")
        bid = doc["id"]
        deadline = time.time() + 60
        while time.time() < deadline:
            st, _, data = D.raw("GET", "/bench/numerics/" + bid, None, {})
            doc = json.loads(data)
            if doc["state"] != "running":
                break
            time.sleep(0.2)
        self.assertEqual(doc["state"], "done", data[:500])
        runs = doc["report"]["cases"][0]["runs"]
        methods = {r["method"] for r in runs}
        self.assertTrue({"euler", "bs23"} <= methods, methods)
        for r in runs:
            if r["status"] == "ok":
                self.assertGreater(r["evals"], 0)
                self.assertGreaterEqual(r["rms"], 0)
        # Euler's error falls with dt (first order): the finest dt is the most accurate.
        eu = sorted((r for r in runs if r["method"] == "euler" and r["status"] == "ok"), key=lambda r: -r["dt"])
        self.assertGreater(eu[0]["rms"], eu[-1]["rms"], [(r["dt"], r["rms"]) for r in eu])
        st, _, data = D.raw("GET", "/bench/numerics", None, {})
        self.assertIn(bid, data.decode() if isinstance(data, bytes) else data)

    def test_bench_numerics_errors(self):
        self.raw_error("POST", "/bench/numerics", json.dumps({"quick": "yes"}), 400, "bad_field", "quick")
        self.raw_error("POST", "/bench/numerics", json.dumps({"scene": "no-such"}), 400, "invalid_scene", "scene")
        self.raw_error("POST", "/bench/numerics", json.dumps({"case": "events"}), 400, "bad_field", "case")
        self.raw_error("POST", "/bench/numerics", json.dumps({"repeats": 17}), 400, "bad_field", "repeats")
        self.raw_error("POST", "/bench/numerics", json.dumps({"repeats": 0}), 400, "bad_field", "repeats")
        self.raw_error("POST", "/bench/numerics", json.dumps({"hours": 49}), 400, "bad_field", "hours")
        self.raw_error("POST", "/bench/numerics", json.dumps({"seeds": 101}), 400, "bad_field", "seeds")
        self.raw_error("GET", "/bench/numerics/b999", None, 404, "unknown_bench")


class TestJobEdges(Base):
    def test_wait_on_a_deleted_job_is_404(self):
        j = self.job(set={"hours": 1e6})
        out = {}

        def waiter():
            try:
                out["job"] = self.c.step(j["id"], steps=10 ** 9, wait=True)
            except StratumError as e:
                out["error"] = e

        th = threading.Thread(target=waiter)
        th.start()
        time.sleep(0.3)
        self.c.delete(j["id"])
        th.join(30)
        self.assertFalse(th.is_alive())
        self.assertIn("error", out, out)
        self.assertEqual((out["error"].status, out["error"].code), (404, "unknown_job"))

    def test_steps_left_unknown_is_null(self):
        j = self.job("relax", set={"hours": 1e12, "integrator.dt": 1e-6})  # 1e18 steps: not counted
        self.assertIsNone(self.c.job(j["id"])["progress"]["steps_left"])
        k = self.job("relax")
        self.assertGreater(self.c.job(k["id"])["progress"]["steps_left"], 0)

    def test_client_waits_and_timeouts(self):
        self.assertEqual(Client(D.base, token="tok\n").token, "tok")  # as read from a token file
        with self.assertRaises(StratumError):
            Client(D.base, token="a b")
        short = Client(D.base, timeout=1)
        j = self.job("relax", set={"hours": 1e6})
        threading.Timer(2.0, lambda: self.c.pause(j["id"])).start()
        t0 = time.monotonic()
        self.assertEqual(short.resume(j["id"], wait=True)["state"], "paused")  # beyond its 1 s timeout
        self.assertGreater(time.monotonic() - t0, 1.5)
        with self.assertRaises(StratumError) as cm:
            short.step(j["id"], steps=10 ** 9, wait=True, timeout=0.3)
        self.assertEqual((cm.exception.status, cm.exception.code), (0, "timeout"))
        self.c.pause(j["id"])

    def test_bench_created_is_unix_time(self):
        st, _, data = D.raw("POST", "/bench/numerics",
                            json.dumps({"scene": "relax", "quick": True, "bias": False, "hours": 0.05}),
                            {"Content-Type": "application/json"})
        self.assertEqual(st, 202, data)
        self.assertLess(abs(json.loads(data)["created"] - time.time()), 300, data)


# ----- errors --------------------------------------------------------------------


class TestErrors(Base):
    def test_malformed_json(self):
        doc = self.raw_error("POST", "/jobs", '{"scene": "paper-fill"', 400, "bad_json")
        self.assertIn("line", doc["error"]["message"])
        self.raw_error("POST", "/jobs", "[1, 2]", 400, "bad_json")
        self.raw_error("POST", "/jobs", '{"scene": "a", "scene": "b"}', 400, "bad_json")
        self.raw_error("POST", "/jobs", b"\xff\xfe", 400, "bad_json")

    def test_wrong_types(self):
        self.assertApiError(400, "bad_field", "scene", self.c.create_job, 5)
        self.assertApiError(400, "bad_field", "seed", self.c.create_job, SCENE, seed="x")
        self.assertApiError(400, "bad_field", "seed", self.c.create_job, SCENE, seed=1.5)
        self.assertApiError(400, "bad_field", "seed", self.c.create_job, SCENE, seed=-1)
        self.assertApiError(400, "bad_field", "set", self.c.create_job, SCENE, set=[1])
        self.assertApiError(400, "bad_field", "start", self.c.create_job, SCENE, start="yes")
        self.raw_error("POST", "/jobs", '{"scene": null}', 400, "bad_field", "scene")

    def test_absurdly_dense_cells(self):
        # 20 000 cells in a 10 x 10 x 0.05 CD slab: refused before any pair is visited (the list would take
        # ~4 s and hundreds of MB); nothing is created.
        before = len(self.c.jobs())
        scene = {"domain": {"width": 10, "depth": 10},
                 "forces": {"repulsion": {"k": 15}, "adhesion": {"alpha": 0.02, "gamma": 7}},
                 "integrator": {"dt": 0.0001}, "limits": {"max_cells": 20000},
                 "cells": {"grid": {"nx": 100, "ny": 100, "nz": 2, "dz": 0.05}}}
        doc = self.raw_error("POST", "/jobs", json.dumps({"scene": scene}), 400, "invalid_scene", "cells")
        self.assertIn("densely", doc["error"]["message"])
        self.assertEqual(len(self.c.jobs()), before)

    def test_unknown_field(self):
        self.raw_error("POST", "/jobs", '{"scene": "paper-fill", "bogus": 1}', 400, "bad_field", "bogus")
        j = self.job()
        self.raw_error("POST", f"/jobs/{j['id']}/step", '{"steps": 1, "sleep": 1}', 400, "bad_field", "sleep")
        self.raw_error("POST", f"/jobs/{j['id']}/pause", '{"now": true}', 400, "bad_field", "now")

    def test_missing_and_conflicting_fields(self):
        self.raw_error("POST", "/jobs", "{}", 400, "bad_field", "scene")
        self.raw_error("POST", "/jobs", "", 400, "bad_field", "scene")
        self.raw_error("POST", "/jobs", '{"scene": "paper-fill", "from_snapshot": "s1"}', 400, "bad_field",
                       "from_snapshot")
        self.raw_error("POST", "/jobs", '{"from_snapshot": "no-such"}', 400, "bad_field", "from_snapshot")
        j = self.job()
        p = f"/jobs/{j['id']}"
        self.raw_error("POST", p + "/step", "{}", 400, "bad_field", "steps")
        self.raw_error("POST", p + "/step", '{"steps": 1, "hours": 1}', 400, "bad_field", "hours")
        self.raw_error("POST", p + "/step", '{"steps": 0}', 400, "bad_field", "steps")
        self.raw_error("POST", p + "/step", '{"steps": 2.5}', 400, "bad_field", "steps")
        self.raw_error("POST", p + "/step", '{"hours": -1}', 400, "bad_field", "hours")
        self.raw_error("POST", p + "/step", '{"steps": 1, "wait": "yes"}', 400, "bad_field", "wait")
        self.raw_error("POST", p + "/run", '{"until_hours": "soon"}', 400, "bad_field", "until_hours")
        self.raw_error("POST", p + "/set", "{}", 400, "bad_field", "set")
        self.raw_error("GET", p + "/stats?since=abc", None, 400, "bad_field", "since")

    def test_out_of_range_numbers_name_their_field(self):
        self.raw_error("POST", "/jobs", '{"scene": "paper-fill", "seed": 1e400}', 400, "bad_field", "seed")
        self.raw_error("POST", "/jobs", '{"scene": "paper-fill", "seed": 99999999999999999999999}', 400, "bad_field",
                       "seed")
        self.raw_error("POST", "/jobs", '{"scene": "paper-fill", "set": {"integrator.dt": -1e999}}', 400, "bad_field",
                       "integrator.dt")
        # an unknown override path is named whole, at creation and on a live job
        self.assertApiError(400, "invalid_scene", "no.such.path", self.c.create_job, SCENE, set={"no.such.path": 1})
        j = self.job()
        self.assertApiError(400, "invalid_scene", "forces.repulsion.nope", self.c.set, j["id"],
                            {"forces.repulsion.nope": 1})

    def test_rejected_create_leaves_no_job(self):
        before = [j["id"] for j in self.c.jobs()]
        self.assertApiError(400, "bad_field", "until_hours", self.c.create_job, SCENE, start=True, until_hours=0)
        self.assertEqual([j["id"] for j in self.c.jobs()], before)
        done = self.job(set={"hours": 0.05})
        self.assertEqual(self.c.run(done["id"], wait=True)["state"], "finished")
        sid = self.c.snapshot(done["id"])["snapshot"]
        before = [j["id"] for j in self.c.jobs()]
        e = self.assertApiError(409, "wrong_state", "start", self.c.create_job, from_snapshot=sid, start=True)
        self.assertEqual([j["id"] for j in self.c.jobs()], before)
        self.assertNotIn(" j", " " + e.message.split("(")[0])  # names no job the client never saw
        nxt = self.job()  # ids stay consecutive: the rejected requests used none up
        self.assertEqual(int(nxt["id"][1:]), int(done["id"][1:]) + 1, (done["id"], nxt["id"]))
        self.c.delete_snapshot(sid)

    def test_core_rejects_scene(self):
        self.assertApiError(400, "invalid_scene", "scene", self.c.create_job, "no-such-preset")
        self.assertApiError(400, "invalid_scene", "forces.repulsion.k", self.c.create_job, SCENE,
                            set={"forces.repulsion.k": -1})
        self.assertApiError(400, "invalid_scene", None, self.c.create_job, SCENE, set={"forces.nope": 1})
        self.assertApiError(400, "invalid_scene", None, self.c.create_job, {"domain": {"width": "wide"}})

    def test_unknown_job_everywhere(self):
        for m, p in (("GET", ""), ("DELETE", ""), ("POST", "/step"), ("POST", "/run"), ("POST", "/pause"),
                     ("POST", "/resume"), ("GET", "/stats"), ("GET", "/cells"), ("POST", "/snapshot"),
                     ("POST", "/set")):
            body = {"/step": '{"steps": 1}', "/set": '{"set": {}}'}.get(p, "{}" if m == "POST" else None)
            self.raw_error(m, "/jobs/j999999" + p, body, 404, "unknown_job")
        self.assertApiError(404, "unknown_snapshot", None, self.c.get_snapshot, "s999999")

    def test_not_found_and_method_not_allowed(self):
        self.raw_error("GET", "/nope", None, 404, "not_found")
        self.raw_error("POST", "/nope", "{}", 404, "not_found")
        self.raw_error("GET", "/jobs/j1/nope", None, 404, "not_found")
        for m, p in (("PUT", "/jobs"), ("DELETE", "/health"), ("POST", "/health"), ("GET", "/jobs/j1/step"),
                     ("PATCH", "/jobs/j1"), ("POST", "/snapshots")):
            st, hdrs, data = D.raw(m, p, "{}" if m != "GET" else None)
            self.assertEqual(st, 405, f"{m} {p}: {data}")
            self.assertEqual(json.loads(data)["error"]["code"], "method_not_allowed")
            self.assertIn("allow", hdrs)

    def test_wrong_state(self):
        j = self.job()
        self.c.run(j["id"])
        for fn, args in ((self.c.step, {"steps": 1}), (self.c.run, {}), (self.c.resume, {})):
            self.assertApiError(409, "wrong_state", None, fn, j["id"], **args)
        self.assertApiError(409, "wrong_state", None, self.c.set, j["id"], {"integrator.dt": 0.001})
        self.c.pause(j["id"])
        self.assertApiError(409, "wrong_state", None, self.c.pause, j["id"])

    def test_oversized_body(self):
        # The shared daemon's limit is the default (16 MiB).
        big = '{"scene": "paper-fill", "label": "' + "a" * (17 << 20) + '"}'
        st, _, data = D.raw("POST", "/jobs", big, {"Content-Type": "application/json"})
        self.assertEqual(st, 413, data[:200])
        self.assertEqual(json.loads(data)["error"]["code"], "too_large")


# ----- concurrency, pause, snapshots, determinism ------------------------------------


class TestConcurrency(Base):
    def test_pause_latency(self):
        j = self.job()
        self.c.run(j["id"])
        time.sleep(0.3)
        t0 = time.monotonic()
        r = self.c.pause(j["id"])
        elapsed = time.monotonic() - t0
        self.assertEqual(r["state"], "paused")
        self.assertGreater(r["steps"], 0)
        self.assertLess(elapsed, 0.5, "pause took %.3f s" % elapsed)
        time.sleep(0.1)
        again = self.c.job(j["id"])
        self.assertEqual(again["steps"], r["steps"], "steps changed after pause returned")
        self.assertEqual(self.c.cells(j["id"])["t"], r["t"])
        # Resume continues to the same target.
        r2 = self.c.resume(j["id"])
        self.assertEqual(r2["state"], "running")
        time.sleep(0.05)
        self.assertGreaterEqual(self.c.pause(j["id"])["steps"], r["steps"])

    def test_snapshot_fork_equals_original(self):
        a = self.job(seed=5)
        self.c.step(a["id"], steps=500, wait=True)
        snap = self.c.snapshot(a["id"])
        self.assertEqual(snap["t"], self.c.job(a["id"])["t"])
        self.assertIn(snap["snapshot"], [s["snapshot"] for s in self.c.snapshots()])
        doc = self.c.get_snapshot(snap["snapshot"])
        self.assertIsInstance(doc, dict)
        self.c.step(a["id"], steps=700, wait=True)
        want = self.c.cells_text(a["id"])

        b = self.job(from_snapshot=snap["snapshot"])
        self.assertEqual((b["t"], b["steps"]), (snap["t"], 500))
        self.c.step(b["id"], steps=700, wait=True)
        self.assertEqual(self.c.cells_text(b["id"]), want, "job forked from a snapshot id diverged")

        c = self.job(from_snapshot=doc)  # the document itself, as a client would send it back
        self.c.step(c["id"], steps=700, wait=True)
        self.assertEqual(self.c.cells_text(c["id"]), want, "job restored from the snapshot document diverged")
        self.assertEqual(self.c.stats(c["id"])["series"], self.c.stats(a["id"])["series"])

    def test_fork_with_overrides(self):
        a = self.job(seed=9)
        self.c.step(a["id"], steps=300, wait=True)
        sid = self.c.snapshot(a["id"])["snapshot"]
        forks = [self.job(from_snapshot=sid, set={"forces.membrane_adhesion.alpha_prolif": v})
                 for v in (0, 100)]
        for f in forks:
            self.assertEqual(f["steps"], 300)
            self.assertEqual(f["origin"], "snapshot " + sid)
        self.assertApiError(400, "bad_field", "seed", self.c.create_job, from_snapshot=sid, seed=3)
        self.assertApiError(400, "invalid_scene", None, self.c.create_job, from_snapshot=sid,
                            set={"forces.repulsion.k": -1})

    def test_delete_snapshot(self):
        j = self.job()
        sid = self.c.snapshot(j["id"])["snapshot"]
        self.assertEqual(self.c.delete_snapshot(sid), {"snapshot": sid, "deleted": True})
        self.assertNotIn(sid, [s["snapshot"] for s in self.c.snapshots()])
        self.assertApiError(404, "unknown_snapshot", None, self.c.get_snapshot, sid)
        self.assertApiError(404, "unknown_snapshot", None, self.c.delete_snapshot, sid)

    def test_snapshot_while_running(self):
        j = self.job()
        self.c.run(j["id"])
        time.sleep(0.1)
        s = self.c.snapshot(j["id"])
        self.assertGreater(s["t"], 0)
        self.assertEqual(self.c.job(j["id"])["state"], "running")
        self.c.pause(j["id"])

    def test_four_jobs_with_stats_polling(self):
        ids = [self.job(seed=s)["id"] for s in (11, 12, 13, 14)]
        for i in ids:
            self.c.step(i, hours=20)
        polls, worst, seen_running = 0, 0.0, False
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            states = []
            for i in ids:
                t0 = time.monotonic()
                s = self.c.stats(i)
                worst = max(worst, time.monotonic() - t0)
                self.assertIn("latest", s)
                polls += 1
                states.append(self.c.job(i)["state"])
            seen_running = seen_running or "running" in states
            if all(st == "paused" for st in states):
                break
        for i in ids:
            j = self.c.job(i)
            self.assertEqual((j["state"], j["steps"]), ("paused", 2400))
            self.assertEqual(self.c.stats(i)["latest"]["t"], j["t"])
        self.assertTrue(seen_running, "the jobs were never seen running")
        self.assertLess(worst, 0.5, "a stats read took %.3f s" % worst)

    def test_determinism_alone_vs_beside_three(self):
        alone = self.job(seed=21)
        self.c.step(alone["id"], steps=900, wait=True)
        want = self.c.cells_text(alone["id"])
        self.c.delete(alone["id"])
        same = self.job(seed=21)
        others = [self.job(seed=s) for s in (22, 23, 24)]
        for j in [same] + others:
            self.c.step(j["id"], steps=900)
        for j in [same] + others:
            self.c.wait_for(j["id"], state="paused", timeout=60)
        self.assertEqual(self.c.cells_text(same["id"]), want, "cells differ when run beside three other jobs")


# ----- limits, token, static files, signals (their own daemons) ------------------------


class TestLimits(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.web = tempfile.TemporaryDirectory()
        w = cls.web.name
        os.mkdir(os.path.join(w, "sub"))
        with open(os.path.join(w, "index.html"), "w") as f:
            f.write("<!doctype html><title>t</title>")
        with open(os.path.join(w, "sub", "a.js"), "w") as f:
            f.write("export const a = 1;\n")
        cls.outside = tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False)
        cls.outside.write("SECRET-OUTSIDE")
        cls.outside.close()
        os.symlink(cls.outside.name, os.path.join(w, "leak.txt"))
        os.symlink("/", os.path.join(w, "root"))
        os.symlink(os.path.join(w, "sub", "a.js"), os.path.join(w, "inside.js"))
        cls.d = Daemon("--max-jobs", "2", "--max-body", "4096", "--cors", "http://example.test", "--timeout", "1",
                       "--max-cells", "30000", web=w)

    @classmethod
    def tearDownClass(cls):
        cls.d.stop()
        cls.web.cleanup()
        os.unlink(cls.outside.name)

    def test_max_body_413(self):
        body = json.dumps({"scene": "paper-fill", "label": "x" * 5000})
        st, _, data = self.d.raw("POST", "/jobs", body, {"Content-Type": "application/json"})
        self.assertEqual(st, 413)
        self.assertEqual(json.loads(data)["error"]["code"], "too_large")
        # Under the limit it is fine.
        j = self.d.client.create_job("paper-fill", label="x" * 100)
        self.d.client.delete(j["id"])

    def test_max_body_413_expect_continue(self):
        conn = http.client.HTTPConnection("127.0.0.1", self.d.port, timeout=10)
        conn.putrequest("POST", "/jobs")
        conn.putheader("Content-Type", "application/json")
        conn.putheader("Content-Length", str(10 << 20))
        conn.putheader("Expect", "100-continue")
        conn.endheaders()
        r = conn.getresponse()
        self.assertEqual(r.status, 413)
        self.assertEqual(json.loads(r.read())["error"]["code"], "too_large")
        conn.close()

    def test_wait_longer_than_connection_timeout(self):
        c = self.d.client
        j = c.create_job("relax", set={"hours": 1e6})
        try:
            threading.Timer(1.6, lambda: c.pause(j["id"])).start()
            t0 = time.monotonic()
            r = c.run(j["id"], wait=True)  # blocks beyond --timeout 1: the idle timeout must not cut it
            self.assertGreater(time.monotonic() - t0, 1.5)
            self.assertEqual(r["state"], "paused")
        finally:
            c.delete(j["id"])

    def test_max_cells(self):
        # --max-cells 30000: the presets' limits.max_cells (20 000) fit; a scene, a creation's set or a live set
        # naming more is refused naming the field (nothing created or changed); a grid of more cells than the
        # bound is refused naming it; GET /params gives the bound as the range.
        c = self.d.client
        for body, field in (({"scene": "paper-fill", "set": {"limits.max_cells": 30001}}, "limits.max_cells"),
                            ({"scene": "paper-fill", "set": {"cells.grid.nx": 200, "cells.grid.ny": 200,
                                                             "limits.max_cells": 30000}}, "cells.grid")):
            st, _, data = self.d.raw("POST", "/jobs", json.dumps(body), {"Content-Type": "application/json"})
            doc = json.loads(data)
            self.assertEqual((st, doc["error"]["field"]), (400, field), data)
            self.assertIn("--max-cells", doc["error"]["message"])
        self.assertEqual(c.jobs(), [])
        j = c.create_job("paper-fill", set={"limits.max_cells": 30000})
        try:
            with self.assertRaises(StratumError) as cm:
                c.set(j["id"], {"limits.max_cells": 40000})
            self.assertEqual((cm.exception.status, cm.exception.field), (400, "limits.max_cells"))
            c.set(j["id"], {"limits.max_cells": 25000})
        finally:
            c.delete(j["id"])
        row = [p for p in c.params()["params"] if p["path"] == "limits.max_cells"][0]
        self.assertEqual(row["max"], 30000)

    def test_max_jobs_429(self):
        c = self.d.client
        a = c.create_job("paper-fill")
        b = c.create_job("paper-fill")
        try:
            with self.assertRaises(StratumError) as cm:
                c.create_job("paper-fill")
            self.assertEqual((cm.exception.status, cm.exception.code), (429, "too_many_jobs"))
            c.delete(a["id"])
            a = c.create_job("paper-fill")
        finally:
            for j in (a, b):
                c.delete(j["id"])

    def test_static_files(self):
        st, h, data = self.d.raw("GET", "/")
        self.assertEqual(st, 200)
        self.assertTrue(h["content-type"].startswith("text/html"))
        st, h, data = self.d.raw("GET", "/sub/a.js")
        self.assertEqual((st, data), (200, b"export const a = 1;\n"))
        self.assertTrue(h["content-type"].startswith("text/javascript"))
        st, _, data = self.d.raw("GET", "/inside.js")  # a symlink that stays inside: fine
        self.assertEqual(st, 200)
        st, _, _ = self.d.raw("GET", "/sub/")
        self.assertEqual(st, 404)  # no index.html there, and no listings

    def test_static_never_outside(self):
        for p in ("/../Makefile", "/%2e%2e/Makefile", "/%2E%2E/%2E%2E/etc/passwd", "/..%2fMakefile",
                  "/sub/../../Makefile", "/sub/%2e%2e/%2e%2e/Makefile", "//etc/passwd", "/leak.txt",
                  "/root/etc/passwd", "/root/", "/./index.html", "/.%2e/Makefile", "/sub/..%5c..%5cMakefile",
                  "/%00index.html", "/index.html%00.js"):
            st, _, data = self.d.raw("GET", p)
            self.assertEqual(st, 404, f"{p}: {st} {data[:80]}")
            self.assertNotIn(b"SECRET-OUTSIDE", data)
            self.assertNotIn(b"root:", data)
            self.assertNotIn(b"CFLAGS", data)

    def test_cors(self):
        st, h, _ = self.d.raw("OPTIONS", "/jobs", None,
                              {"Origin": "http://example.test", "Access-Control-Request-Method": "POST"})
        self.assertEqual(st, 204)
        self.assertEqual(h.get("access-control-allow-origin"), "http://example.test")
        self.assertIn("POST", h.get("access-control-allow-methods", ""))
        st, h, _ = self.d.raw("GET", "/health")
        self.assertEqual(h.get("access-control-allow-origin"), "http://example.test")

    def test_no_cors_by_default(self):
        st, h, _ = D.raw("GET", "/health")
        self.assertNotIn("access-control-allow-origin", h)


class TestGuards(unittest.TestCase):
    """--max-connections (503 beyond it), --header-timeout, --max-snapshots."""

    @classmethod
    def setUpClass(cls):
        cls.d = Daemon("--max-connections", "4", "--header-timeout", "1", "--max-snapshots", "2")

    @classmethod
    def tearDownClass(cls):
        cls.d.stop()

    def health_soon(self, within=10):
        """GET /health's status once the closed connections are gone (MHD's threads take a moment)."""
        deadline = time.monotonic() + within
        while True:
            st = self.d.raw("GET", "/health")[0]
            if st == 200 or time.monotonic() > deadline:
                return st
            time.sleep(0.1)

    def test_over_max_connections_is_503(self):
        held = [socket.create_connection(("127.0.0.1", self.d.port)) for _ in range(4)]
        try:
            time.sleep(0.3)
            st, h, data = self.d.raw("GET", "/jobs")
            self.assertEqual(st, 503, data)
            self.assertEqual(json.loads(data)["error"]["code"], "too_many_connections")
            self.assertEqual(h.get("connection", "").lower(), "close")
        finally:
            for k in held:
                k.close()
        self.assertEqual(self.health_soon(), 200)

    def test_slow_request_head_is_cut(self):
        # A client that trickles header lines (slowloris) loses its connection
        # after --header-timeout, and the slots come back.
        socks = []
        for _ in range(4):
            k = socket.create_connection(("127.0.0.1", self.d.port))
            k.sendall(b"GET /health HTTP/1.1\r\nHost: x\r\n")
            socks.append(k)
        t0 = time.monotonic()
        try:
            for k in socks:
                k.settimeout(10)
                while True:
                    try:
                        k.sendall(b"X-a: b\r\n")
                        got = k.recv(4096)
                    except (ConnectionError, socket.timeout, OSError):
                        break
                    if not got:
                        break
            self.assertLess(time.monotonic() - t0, 8)
            self.assertEqual(self.health_soon(), 200)
        finally:
            for k in socks:
                k.close()

    def test_a_long_request_is_not_cut(self):
        c = self.d.client
        j = c.create_job("relax", set={"hours": 1e6})
        try:
            threading.Timer(2.5, lambda: c.pause(j["id"])).start()
            r = c.run(j["id"], wait=True)  # its head arrived: the deadline no longer applies
            self.assertEqual(r["state"], "paused")
        finally:
            c.delete(j["id"])

    def test_max_snapshots_429(self):
        c = self.d.client
        j = c.create_job("relax")
        made = []
        try:
            made = [c.snapshot(j["id"])["snapshot"] for _ in range(2)]
            with self.assertRaises(StratumError) as cm:
                c.snapshot(j["id"])
            self.assertEqual((cm.exception.status, cm.exception.code), (429, "too_many_snapshots"))
            self.assertEqual(len(c.snapshots()), 2)
            c.delete_snapshot(made.pop())
            made.append(c.snapshot(j["id"])["snapshot"])
        finally:
            for sid in made:
                c.delete_snapshot(sid)
            c.delete(j["id"])

    def test_empty_token_refused(self):
        r = subprocess.run([DAEMON, "--port", "0", "--token", ""], capture_output=True, timeout=10)
        self.assertEqual(r.returncode, 2)
        self.assertIn(b"--token", r.stderr)


class TestToken(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.d = Daemon(token="s3cret")

    @classmethod
    def tearDownClass(cls):
        cls.d.stop()

    def test_token_file(self):
        with tempfile.NamedTemporaryFile("w", suffix=".token") as f:
            f.write("fromfile\n")
            f.flush()
            d = Daemon("--token-file", f.name)
            try:
                self.assertEqual(d.raw("GET", "/jobs", headers={"Authorization": "Bearer fromfile"})[0], 200)
                self.assertEqual(d.raw("GET", "/jobs", headers={"Authorization": "Bearer s3cret"})[0], 401)
            finally:
                d.stop()

    def test_health_is_public(self):
        st, _, _ = self.d.raw("GET", "/health", headers={"Authorization": ""})
        self.assertEqual(st, 200)

    def test_missing_token(self):
        anon = Client(self.d.base)
        for fn, args in ((anon.jobs, ()), (anon.scenes, ()), (anon.openapi, ()), (anon.snapshots, ()),
                         (anon.create_job, ("paper-fill",)), (anon.job, ("j1",))):
            with self.assertRaises(StratumError) as cm:
                fn(*args)
            self.assertEqual((cm.exception.status, cm.exception.code), (401, "unauthorized"))
        st, h, _ = self.d.raw("GET", "/jobs", headers={"Authorization": ""})
        self.assertEqual(st, 401)
        self.assertIn("bearer", h.get("www-authenticate", "").lower())

    def test_wrong_token(self):
        for tok in ("wrong", "s3cre", "s3cret2", ""):
            st, _, data = self.d.raw("GET", "/jobs", headers={"Authorization": "Bearer " + tok})
            self.assertEqual(st, 401, tok)
            self.assertEqual(json.loads(data)["error"]["code"], "unauthorized")
        st, _, _ = self.d.raw("GET", "/jobs", headers={"Authorization": "Basic czNjcmV0"})
        self.assertEqual(st, 401)

    def test_right_token(self):
        c = self.d.client
        j = c.create_job("paper-fill")
        self.assertEqual(c.step(j["id"], steps=10, wait=True)["steps"], 10)
        c.delete(j["id"])

    def test_static_needs_no_token(self):
        st, _, _ = self.d.raw("GET", "/", headers={"Authorization": ""})
        self.assertIn(st, (200, 404))


class TestSignals(unittest.TestCase):
    def test_sigterm_pauses_and_exits_zero(self):
        state = tempfile.TemporaryDirectory()
        d = Daemon("--state-dir", state.name)
        c = d.client
        j = c.create_job("paper-fill")
        c.run(j["id"])
        sid = c.snapshot(j["id"])["snapshot"]
        self.assertTrue(os.path.exists(os.path.join(state.name, sid + ".json")))
        waiter_result = {}

        def waiter():  # a client blocked in "wait": true must be released
            try:
                waiter_result["job"] = c.resume(j["id"], wait=True)
            except StratumError as e:
                waiter_result["error"] = e

        c.pause(j["id"])
        th = threading.Thread(target=waiter)
        th.start()
        time.sleep(0.2)
        t0 = time.monotonic()
        rc = d.stop(signal.SIGTERM)
        th.join(10)
        self.assertEqual(rc, 0, d.stderr())
        self.assertLess(time.monotonic() - t0, 5)
        self.assertFalse(th.is_alive())
        self.assertIn("stopped", d.stderr())
        self.assertIn(f"job {j['id']} saved as snapshot", d.stderr())
        # Snapshots written to --state-dir (the one taken and the one saved at
        # shutdown) are there after a restart.
        d2 = Daemon("--state-dir", state.name)
        try:
            snaps = d2.client.snapshots()
            self.assertIn(sid, [s["snapshot"] for s in snaps])
            self.assertEqual(len(snaps), 2)
            k = d2.client.create_job(from_snapshot=sid)
            self.assertEqual(d2.client.step(k["id"], steps=5, wait=True)["state"], "paused")
        finally:
            self.assertEqual(d2.stop(signal.SIGINT), 0)
            state.cleanup()


# ----- TAP output -------------------------------------------------------------------


class TapResult(unittest.TestResult):
    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.passed = 0

    @staticmethod
    def _name(test):
        return f"api: {test.__class__.__name__}.{test._testMethodName}"

    @staticmethod
    def _reason(err):
        etype, value, _ = err
        lines = str(value).strip().splitlines() or [etype.__name__]
        return f"{etype.__name__}: {lines[0][:300]}"

    def addSuccess(self, test):
        super().addSuccess(test)
        self.passed += 1
        print(f"ok - {self._name(test)}", flush=True)

    def addFailure(self, test, err):
        super().addFailure(test, err)
        print(f"not ok - {self._name(test)}: {self._reason(err)}", flush=True)
        sys.stderr.write(self._exc_info_to_string(err, test))

    def addError(self, test, err):
        super().addError(test, err)
        name = self._name(test) if isinstance(test, unittest.TestCase) else f"api: {test}"
        print(f"not ok - {name}: {self._reason(err)}", flush=True)
        sys.stderr.write(self._exc_info_to_string(err, test))

    def addSkip(self, test, reason):
        super().addSkip(test, reason)
        print(f"ok - {self._name(test)} # SKIP {reason}", flush=True)


def main():
    if not os.access(DAEMON, os.X_OK):
        print(f"not ok - api: {DAEMON} is not built (make build/stratumd)")
        return 1
    names = sys.argv[1:]
    loader = unittest.TestLoader()
    suite = loader.loadTestsFromNames(names, sys.modules[__name__]) if names else \
        loader.loadTestsFromModule(sys.modules[__name__])
    result = TapResult()
    t0 = time.monotonic()
    suite.run(result)
    failed = len(result.failures) + len(result.errors)
    print(f"# api: {result.passed} passed, {failed} failed in {time.monotonic() - t0:.1f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
