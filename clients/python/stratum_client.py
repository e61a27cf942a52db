"""stratum_client -- a small client of the Stratum daemon's HTTP API.

Standard library only (urllib, json). Every method returns the decoded JSON
reply; any non-2xx answer raises StratumError(status, code, message, field)
with the API's stable error code ("bad_field", "unknown_job", ...).
Transport failures raise StratumError with status 0 and code "network"
("timeout" when the request timed out, as in the JavaScript client). A call
with wait=True gets a request timeout of at least an hour.

    from stratum_client import Client
    c = Client("http://127.0.0.1:8750", token=None)
    job = c.create_job("paper-fill", seed=1)
    c.step(job["id"], steps=300, wait=True)
    print(c.stats(job["id"])["latest"]["attached_prolif"])
"""

import json
import time
import urllib.error
import urllib.parse
import urllib.request

__all__ = ["Client", "StratumError"]


class StratumError(Exception):
    """An error answered by the API (or status 0 for a transport failure)."""

    def __init__(self, status, code, message, field=None, body=None):
        super().__init__(f"{status} {code}: {message}" + (f" (field {field})" if field else ""))
        self.status = status
        self.code = code
        self.message = message
        self.field = field
        self.body = body


class Client:
    """Client(base_url, token=None, timeout=30)."""

    def __init__(self, base_url="http://127.0.0.1:8750", token=None, timeout=30.0):
        self.base_url = base_url.rstrip("/")
        # A token read from a file keeps its newline: stripped (a header cannot hold it).
        self.token = token.strip() if isinstance(token, str) else token
        if self.token is not None and (not isinstance(self.token, str) or any(ord(ch) < 33 for ch in self.token)):
            raise StratumError(0, "bad_token", "the token must be a string without spaces or control characters",
                               "token")
        self.timeout = timeout

    # ---- transport ---------------------------------------------------------

    def request(self, method, path, body=None, query=None, timeout=None, raw=False):
        """Send one request; returns the decoded JSON (or bytes when raw)."""
        url = self.base_url + path
        if query:
            q = {k: v for k, v in query.items() if v is not None}
            if q:
                url += "?" + urllib.parse.urlencode(q)
        headers = {"Accept": "application/json"}
        if self.token:
            headers["Authorization"] = "Bearer " + self.token
        data = None
        if body is not None:
            data = body if isinstance(body, (bytes, bytearray)) else json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        req = urllib.request.Request(url, data=data, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=timeout or self.timeout) as resp:
                payload = resp.read()
        except urllib.error.HTTPError as e:
            payload = e.read()
            try:
                doc = json.loads(payload)
            except ValueError:
                doc = None
            err = doc.get("error") if isinstance(doc, dict) and isinstance(doc.get("error"), dict) else {}
            raise StratumError(e.code, err.get("code", f"http_{e.code}"),
                               err.get("message", e.reason), err.get("field"), doc) from None
        except (urllib.error.URLError, OSError) as e:
            timed_out = isinstance(e, TimeoutError) or isinstance(getattr(e, "reason", None), TimeoutError)
            raise StratumError(0, "timeout" if timed_out else "network", f"{method} {path}: {e}") from None
        if raw:
            return payload
        return json.loads(payload) if payload else None

    def _get(self, path, **query):
        return self.request("GET", path, query=query)

    def _post(self, path, body=None, timeout=None):
        return self.request("POST", path, body=body if body is not None else {}, timeout=timeout)

    @staticmethod
    def _q(s):
        return urllib.parse.quote(str(s), safe="")

    # ---- service -----------------------------------------------------------

    def health(self):
        """GET /health -> {"status": "ok", "version", "jobs", ...}."""
        return self._get("/health")

    def openapi(self):
        """GET /openapi.json."""
        return self._get("/openapi.json")

    def params(self):
        """GET /params: the scene parameter table."""
        return self._get("/params")

    # ---- scenes ------------------------------------------------------------

    def scenes(self):
        """GET /scenes -> [{"name", "description"}, ...]."""
        return self._get("/scenes")["scenes"]

    def scene(self, name):
        """GET /scenes/{name} -> the preset's scene JSON."""
        return self._get("/scenes/" + self._q(name))

    # ---- jobs ----------------------------------------------------------------

    def create_job(self, scene=None, seed=None, set=None, from_snapshot=None, start=None,
                   until_hours=None, label=None):
        """POST /jobs. scene: preset name or scene dict; from_snapshot: SID or document."""
        body = {k: v for k, v in (("scene", scene), ("seed", seed), ("set", set),
                                  ("from_snapshot", from_snapshot), ("start", start),
                                  ("until_hours", until_hours), ("label", label)) if v is not None}
        return self._post("/jobs", body)

    def jobs(self):
        """GET /jobs -> [job, ...]."""
        return self._get("/jobs")["jobs"]

    def job(self, job_id):
        """GET /jobs/{id}."""
        return self._get("/jobs/" + self._q(job_id))

    def step(self, job_id, steps=None, hours=None, wait=False, timeout=None):
        """POST /jobs/{id}/step with steps or hours; wait blocks until done."""
        body = {"wait": bool(wait)}
        if steps is not None:
            body["steps"] = steps
        if hours is not None:
            body["hours"] = hours
        return self._post(f"/jobs/{self._q(job_id)}/step", body,
                          timeout=timeout or (max(self.timeout, 3600) if wait else None))

    def run(self, job_id, until_hours=None, wait=False, timeout=None):
        """POST /jobs/{id}/run; without until_hours to the end of the protocol."""
        body = {"wait": bool(wait)}
        if until_hours is not None:
            body["until_hours"] = until_hours
        return self._post(f"/jobs/{self._q(job_id)}/run", body,
                          timeout=timeout or (max(self.timeout, 3600) if wait else None))

    def pause(self, job_id):
        """POST /jobs/{id}/pause: returns once the job has stopped at a step boundary."""
        return self._post(f"/jobs/{self._q(job_id)}/pause")

    def resume(self, job_id, wait=False, timeout=None):
        """POST /jobs/{id}/resume; wait blocks until the job stops again."""
        return self._post(f"/jobs/{self._q(job_id)}/resume", {"wait": bool(wait)},
                          timeout=timeout or (max(self.timeout, 3600) if wait else None))

    def stats(self, job_id, since=None):
        """GET /jobs/{id}/stats[?since=T] -> {"latest", "series", "height_at_m_end"}."""
        return self._get(f"/jobs/{self._q(job_id)}/stats", since=since)

    def cells(self, job_id):
        """GET /jobs/{id}/cells -> {"t", "cells": [...]}."""
        return self._get(f"/jobs/{self._q(job_id)}/cells")

    def cells_text(self, job_id):
        """GET /jobs/{id}/cells as the exact bytes sent (for bit-for-bit comparisons)."""
        return self.request("GET", f"/jobs/{self._q(job_id)}/cells", raw=True)

    def set(self, job_id, overrides):
        """POST /jobs/{id}/set {"set": {"path": value}} (job not running)."""
        return self._post(f"/jobs/{self._q(job_id)}/set", {"set": overrides})

    def snapshot(self, job_id):
        """POST /jobs/{id}/snapshot -> {"snapshot": SID, "t", ...}."""
        return self._post(f"/jobs/{self._q(job_id)}/snapshot")

    def delete(self, job_id):
        """DELETE /jobs/{id}."""
        return self.request("DELETE", "/jobs/" + self._q(job_id))

    # ---- snapshots -------------------------------------------------------------

    def snapshots(self):
        """GET /snapshots -> [{"snapshot", "job", "t", ...}, ...]."""
        return self._get("/snapshots")["snapshots"]

    def get_snapshot(self, sid):
        """GET /snapshots/{sid} -> the restorable document."""
        return self._get("/snapshots/" + self._q(sid))

    def delete_snapshot(self, sid):
        """DELETE /snapshots/{sid}."""
        return self.request("DELETE", "/snapshots/" + self._q(sid))

    # ---- helpers ---------------------------------------------------------------

    def wait_for(self, job_id, state=None, t=None, timeout=60.0, interval=0.05):
        """Poll GET /jobs/{id} until its state is `state` (a name or a list of
        names) and/or its time t >= `t`; returns the job. Without either, waits
        until it is no longer running. Raises StratumError code "timeout"."""
        states = [state] if isinstance(state, str) else state
        deadline = time.monotonic() + timeout
        while True:
            j = self.job(job_id)
            ok_state = (j["state"] in states) if states else (t is not None or j["state"] != "running")
            ok_t = t is None or j["t"] >= t - 1e-9
            if ok_state and ok_t:
                return j
            if time.monotonic() >= deadline:
                raise StratumError(0, "timeout", f"job {job_id}: state {j['state']}, t {j['t']} after {timeout} s",
                                   body=j)
            time.sleep(interval)
