// Stratum HTTP API client: a dependency-free ES module for Node >= 18 (global
// fetch) and browsers.
//
//   import { Client, StratumError } from './stratum.js';
//   const c = new Client('http://127.0.0.1:8750', { token: process.env.STRATUM_TOKEN });
//   const job = await c.createJob('relax', { seed: 3 });
//   await c.step(job.id, { hours: 1, wait: true });
//   const { latest } = await c.stats(job.id);
//
// Every method returns the decoded JSON body. Any non-2xx answer throws a
// StratumError carrying the HTTP status and the API's error code, message and
// field ({"error": {"code", "message", "field"}}). Transport failures throw a
// StratumError with status 0 and code "network"; waitFor() timing out throws
// one with code "timeout".

/** An error answered by the API, or a transport failure (status 0). */
export class StratumError extends Error {
  constructor(status, code, message, field = null, body = null) {
    super(message || code || `HTTP ${status}`);
    this.name = 'StratumError';
    this.status = status;   // HTTP status; 0 for network errors and timeouts
    this.code = code;       // the API's stable error code, e.g. "bad_request"
    this.field = field;     // the offending input field, when the API names one
    this.body = body;       // the decoded error body, if any
  }

  toString() {
    const f = this.field ? ` (field: ${this.field})` : '';
    return `StratumError ${this.status} ${this.code}: ${this.message}${f}`;
  }
}

const enc = encodeURIComponent;

/** Returns the list inside `body` whether the API wraps it ({key: [...]}) or not. */
function unwrapList(body, key) {
  if (Array.isArray(body)) return body;
  if (body && Array.isArray(body[key])) return body[key];
  return body;
}

export class Client {
  /**
   * @param {string} baseUrl  e.g. "http://127.0.0.1:8750"; "" means same origin (browser).
   * @param {{token?: string, fetch?: Function, timeoutMs?: number}} [opts]
   *        token: sent as "Authorization: Bearer <token>"; fetch: an alternative
   *        fetch implementation; timeoutMs: per-request timeout (default 30 s).
   */
  constructor(baseUrl = '', { token = null, fetch: fetchImpl = null, timeoutMs = 30000 } = {}) {
    this.baseUrl = String(baseUrl || '').replace(/\/+$/, '');
    this.token = token || null;
    this.timeoutMs = timeoutMs;
    this._fetch = fetchImpl || globalThis.fetch.bind(globalThis);
  }

  /**
   * Sends one request and decodes the answer. `query` values that are null or
   * undefined are left out. Throws StratumError on any non-2xx status.
   */
  async request(method, path, { body, query, timeoutMs } = {}) {
    let url = this.baseUrl + path;
    if (query) {
      const q = Object.entries(query)
        .filter(([, v]) => v !== undefined && v !== null)
        .map(([k, v]) => `${enc(k)}=${enc(v)}`);
      if (q.length) url += (url.includes('?') ? '&' : '?') + q.join('&');
    }
    const headers = { Accept: 'application/json' };
    if (this.token) headers.Authorization = `Bearer ${this.token}`;
    const init = { method, headers };
    if (body !== undefined) {
      headers['Content-Type'] = 'application/json';
      init.body = typeof body === 'string' ? body : JSON.stringify(body);
    }
    const limit = timeoutMs ?? this.timeoutMs;
    let timer = null;
    if (limit > 0 && typeof AbortController !== 'undefined') {
      const ac = new AbortController();
      init.signal = ac.signal;
      timer = setTimeout(() => ac.abort(), limit);
    }
    let res, text;
    try {
      res = await this._fetch(url, init);
      text = await res.text();
    } catch (e) {
      const aborted = e && e.name === 'AbortError';
      throw new StratumError(0, aborted ? 'timeout' : 'network',
        aborted ? `${method} ${path}: no answer within ${limit} ms`
                : `${method} ${path}: ${e && e.message ? e.message : e}`);
    } finally {
      if (timer) clearTimeout(timer);
    }
    let data = null;
    if (text) {
      try { data = JSON.parse(text); } catch { data = text; }
    }
    if (!res.ok) {
      const err = data && typeof data === 'object' && data.error ? data.error : {};
      const code = (typeof err === 'object' && err.code) || `http_${res.status}`;
      const message = (typeof err === 'object' && err.message)
        || (typeof err === 'string' ? err : null)
        || (typeof data === 'string' && data) || res.statusText || `HTTP ${res.status}`;
      throw new StratumError(res.status, code, message, err.field ?? null, data);
    }
    return data;
  }

  get(path, query) { return this.request('GET', path, { query }); }
  post(path, body = {}, opts = {}) { return this.request('POST', path, { body, ...opts }); }

  // ---- service ------------------------------------------------------------
  /** GET /health -> {status, version, jobs}. */
  health() { return this.get('/health'); }
  /** GET /openapi.json -> the API description. */
  openapi() { return this.get('/openapi.json'); }

  // ---- scenes -------------------------------------------------------------
  /** GET /scenes -> the presets, as the API lists them. */
  scenes() { return this.get('/scenes'); }
  /** GET /scenes/{name} -> the preset's full scene JSON. */
  scene(name) { return this.get(`/scenes/${enc(name)}`); }

  // ---- jobs ---------------------------------------------------------------
  /**
   * POST /jobs. `scene` is a preset name or a scene object; `opts` may hold
   * seed, set ({"path": value} overrides) and from_snapshot (or fromSnapshot).
   * A single object with a `scene` or `from_snapshot` key is sent as the body.
   */
  createJob(scene, opts = {}) {
    let body;
    if (scene && typeof scene === 'object' && ('scene' in scene || 'from_snapshot' in scene || 'fromSnapshot' in scene)) {
      body = { ...scene };
    } else {
      body = { scene, ...opts };
    }
    if ('fromSnapshot' in body) { body.from_snapshot = body.fromSnapshot; delete body.fromSnapshot; }
    for (const k of Object.keys(body)) if (body[k] === undefined) delete body[k];
    return this.post('/jobs', body);
  }
  /** GET /jobs -> an array of job summaries. */
  async jobs() { return unwrapList(await this.get('/jobs'), 'jobs'); }
  /** GET /jobs/{id} -> {id, state, t, steps, cells, wall_s, message, ...}. */
  job(id) { return this.get(`/jobs/${enc(id)}`); }
  /**
   * POST /jobs/{id}/step with {hours} or {steps}; wait: true blocks until the
   * steps are done. A long wait gets a request timeout of at least 10 minutes.
   */
  step(id, { hours, steps, wait = false, ...rest } = {}) {
    const body = { ...rest, wait };
    if (hours !== undefined) body.hours = hours;
    if (steps !== undefined) body.steps = steps;
    return this.post(`/jobs/${enc(id)}/step`, body, this._waitOpts(wait));
  }
  /** POST /jobs/{id}/run {until_hours}; without it the scene's protocol runs to its end. */
  run(id, { until_hours, untilHours, wait = false, ...rest } = {}) {
    const body = { ...rest, wait };
    const u = until_hours ?? untilHours;
    if (u !== undefined) body.until_hours = u;
    return this.post(`/jobs/${enc(id)}/run`, body, this._waitOpts(wait));
  }
  /** POST /jobs/{id}/pause (takes effect at the next step boundary). */
  pause(id) { return this.post(`/jobs/${enc(id)}/pause`); }
  /** POST /jobs/{id}/resume {wait}; wait: true blocks until the job stops again. */
  resume(id, { wait = false, ...rest } = {}) {
    return this.post(`/jobs/${enc(id)}/resume`, { ...rest, wait }, this._waitOpts(wait));
  }
  /** A waiting call's request options: a timeout of at least 10 minutes. */
  _waitOpts(wait) { return wait ? { timeoutMs: Math.max(this.timeoutMs, 600000) } : {}; }
  /** GET /jobs/{id}/stats[?since=T] -> {latest, series, height_at_m_end}. */
  stats(id, { since } = {}) { return this.get(`/jobs/${enc(id)}/stats`, { since }); }
  /** GET /jobs/{id}/cells -> {t, cells: [{id, type, x, y, z, age, attached}]}. */
  cells(id) { return this.get(`/jobs/${enc(id)}/cells`); }
  /** POST /jobs/{id}/set {"set": {"path": value}} -> parameter overrides. */
  set(id, overrides) { return this.post(`/jobs/${enc(id)}/set`, { set: overrides }); }
  /** DELETE /jobs/{id}: stops and frees the job. */
  delete(id) { return this.request('DELETE', `/jobs/${enc(id)}`); }
  /** Same as delete(); for callers that avoid the reserved word. */
  deleteJob(id) { return this.delete(id); }

  // ---- snapshots ----------------------------------------------------------
  /** POST /jobs/{id}/snapshot -> {snapshot: SID, t}. */
  snapshot(id) { return this.post(`/jobs/${enc(id)}/snapshot`); }
  /** GET /snapshots -> an array of snapshot summaries. */
  async snapshots() { return unwrapList(await this.get('/snapshots'), 'snapshots'); }
  /** GET /snapshots/{sid} -> the restorable snapshot document. */
  getSnapshot(sid) { return this.get(`/snapshots/${enc(sid)}`); }

  // ---- helpers ------------------------------------------------------------
  /**
   * Polls GET /jobs/{id} until `predicate(job)` is true and returns that job.
   * `predicate` may also be a state name or an array of state names.
   * Throws StratumError code "timeout" after timeoutMs (default 60 s).
   */
  async waitFor(id, predicate, { intervalMs = 200, timeoutMs = 60000 } = {}) {
    let pred = predicate;
    if (typeof predicate === 'string') pred = (j) => j.state === predicate;
    else if (Array.isArray(predicate)) pred = (j) => predicate.includes(j.state);
    const deadline = Date.now() + timeoutMs;
    for (;;) {
      const j = await this.job(id);
      if (await pred(j)) return j;
      if (Date.now() >= deadline) {
        throw new StratumError(0, 'timeout', `job ${id}: condition not met within ${timeoutMs} ms (state ${j.state}, t ${j.t})`, null, j);
      }
      await new Promise((r) => setTimeout(r, intervalMs));
    }
  }
}

export default Client;
