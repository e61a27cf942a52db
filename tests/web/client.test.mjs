// Black-box test of clients/js/stratum.js against the real daemon.
//   STRATUM_URL=http://127.0.0.1:PORT [STRATUM_TOKEN_URL=... STRATUM_TOKEN=...] node client.test.mjs
// Prints one TAP line per check; exits non-zero on any failure.
import { Client, StratumError } from '../../clients/js/stratum.js';
import { check, fail, assert, eq, rejects, exitCode } from './tap.mjs';

const base = process.env.STRATUM_URL;
if (!base) { fail('client: STRATUM_URL set', 'no daemon URL given'); process.exit(1); }
const c = new Client(base, { timeoutMs: 60000 });
const P = 'client: ';
const made = [];

async function main() {
  await check(`${P}health`, async () => {
    const h = await c.health();
    eq(h.status, 'ok', 'status');
    assert(typeof h.version === 'string' && h.version, 'version is a non-empty string');
    assert(Number.isInteger(h.jobs), 'jobs is an integer');
  });

  await check(`${P}scenes lists the presets`, async () => {
    const r = await c.scenes();
    const list = Array.isArray(r) ? r : r.scenes;
    assert(Array.isArray(list), 'a list of scenes');
    const names = list.map((s) => (typeof s === 'string' ? s : s.name));
    for (const n of ['paper-fill', 'paper-base', 'paper-rotational', 'paper-restrained', 'relax'])
      assert(names.includes(n), `preset ${n} listed (got ${names.join(', ')})`);
  });

  await check(`${P}scene returns the preset's JSON`, async () => {
    const s = await c.scene('paper-fill');
    eq(s.name, 'paper-fill', 'name');
    eq(s.domain, { width: 10, depth: 10, height: 10 }, 'domain');
    assert(s.pin_prolif === true, 'the fill pins proliferative cells');
  });

  await check(`${P}unknown scene is 404 unknown_scene`, () => rejects(() => c.scene('no-such-scene'), { status: 404, code: 'unknown_scene' }));

  // ---- a job through its life ------------------------------------------------
  const job = await check(`${P}createJob from a preset`, async () => {
    const j = await c.createJob('paper-fill', { seed: 7, label: 'client-test' });
    made.push(j.id);
    assert(j.id !== undefined && j.id !== '', 'has an id');
    eq(j.state, 'paused', 'state');
    eq(j.t, 0, 't');
    eq(j.cells, 100, 'cells');
    eq(j.seed, 7, 'seed');
    eq(j.scene, 'paper-fill', 'scene');
    return j;
  });
  if (!job) return;

  await check(`${P}jobs lists it`, async () => {
    const list = await c.jobs();
    assert(Array.isArray(list), 'an array');
    assert(list.some((j) => j.id === job.id && j.label === 'client-test'), `job ${job.id} in the list`);
  });

  const stepped = await check(`${P}step with wait advances the job`, async () => {
    const j = await c.step(job.id, { hours: 12, wait: true });
    eq(j.state, 'paused', 'state after the wait');
    assert(Math.abs(j.t - 12) < 1e-6, `t = 12 h (got ${j.t})`);
    assert(j.steps === 1440, `1440 steps of 30 s (got ${j.steps})`);
    assert(j.cells > 100, `cells divided (got ${j.cells})`);
    return j;
  });

  const stats = await check(`${P}stats has latest, series and the height histogram`, async () => {
    const s = await c.stats(job.id);
    for (const k of ['t', 'cells', 'prolif', 'diff', 'attached', 'attached_prolif', 'deaths', 'death_rate',
      'vx', 'vy', 'vz', 'speed', 'basal_density'])
      assert(typeof s.latest[k] === 'number', `latest.${k} is a number`);
    assert(Math.abs(s.latest.t - 12) < 1e-6, 'latest.t is the job time');
    eq(s.latest.cells, stepped ? stepped.cells : s.latest.cells, 'latest.cells = job cells');
    eq(s.latest.attached_prolif, 100, 'the pinned fill keeps all 100 proliferative cells attached');
    const n = s.series.t.length;
    assert(n >= 2, `at least two samples (got ${n})`);
    for (const k of ['cells', 'attached_prolif', 'death_rate', 'speed'])
      eq(s.series[k].length, n, `series.${k} length`);
    const h = s.height_at_m_end;
    assert(Array.isArray(h.counts) && h.counts.length === 40, '40 bins of 0.05 CD on [0, 2]');
    assert(h.counts.reduce((a, b) => a + b, 0) > 0, 'some daughters finished M');
    assert(Array.isArray(h.recent), 'recent heights listed');
    return s;
  });

  await check(`${P}stats since=T returns only later samples`, async () => {
    const all = stats.series.t;
    const cut = all[Math.floor(all.length / 2)];
    const s = await c.stats(job.id, { since: cut });
    eq(s.series.t, all.filter((t) => t > cut), 'series.t');
    eq(s.series.attached_prolif.length, s.series.t.length, 'columns stay aligned');
  });

  await check(`${P}stats since=abc is 400 bad_field`, () => rejects(() => c.stats(job.id, { since: 'abc' }), { status: 400, code: 'bad_field', field: 'since' }));

  await check(`${P}cells dump matches the job`, async () => {
    const d = await c.cells(job.id);
    assert(Math.abs(d.t - 12) < 1e-6, 'dump time');
    eq(d.cells.length, stepped.cells, 'number of cells');
    const cell = d.cells[0];
    for (const k of ['id', 'type', 'x', 'y', 'z', 'age', 'attached']) assert(k in cell, `cell has ${k}`);
    eq(d.cells.filter((x) => x.type === 'prolif').length, 100, 'proliferative cells');
    assert(d.cells.every((x) => x.x >= 0 && x.x < 10 && x.y >= 0 && x.y < 10), 'positions wrapped into the box');
  });

  const snap = await check(`${P}snapshot, list and fetch it`, async () => {
    const s = await c.snapshot(job.id);
    assert(s.snapshot, 'has a snapshot id');
    assert(Math.abs(s.t - 12) < 1e-6, `taken at t = 12 (got ${s.t})`);
    const list = await c.snapshots();
    assert(list.some((x) => x.snapshot === s.snapshot), 'listed');
    const doc = await c.getSnapshot(s.snapshot);
    assert(doc && typeof doc === 'object', 'a document');
    return s;
  });

  if (snap) {
    await check(`${P}fork from the snapshot continues bit-identically`, async () => {
      const f = await c.createJob({ from_snapshot: snap.snapshot });
      made.push(f.id);
      assert(Math.abs(f.t - 12) < 1e-9, `fork starts at the snapshot's time (got ${f.t})`);
      await Promise.all([c.step(job.id, { hours: 3, wait: true }), c.step(f.id, { hours: 3, wait: true })]);
      const [a, b] = await Promise.all([c.cells(job.id), c.cells(f.id)]);
      eq(b.t, a.t, 'time');
      assert(a.cells.length === b.cells.length, `same number of cells (${a.cells.length} vs ${b.cells.length})`);
      assert(JSON.stringify(a.cells) === JSON.stringify(b.cells), 'identical cells');
    });
    await check(`${P}unknown snapshot is 404 unknown_snapshot`, () => rejects(() => c.getSnapshot('no-such-snapshot'), { status: 404, code: 'unknown_snapshot' }));
  }

  await check(`${P}set changes a parameter of a paused job`, async () => {
    const j = await c.set(job.id, { 'forces.membrane_adhesion.alpha_prolif': 100 });
    assert(j && j.id === job.id, 'returns the job');
  });
  await check(`${P}set on an unknown path is 400 with the field`, async () => {
    const e = await rejects(() => c.set(job.id, { 'forces.no_such_force.k': 1 }), { status: 400 });
    assert(['invalid_scene', 'bad_field'].includes(e.code), `code (got ${e.code})`);
    assert(e.field && e.field.includes('no_such_force'), `field names the path (got ${e.field})`);
  });

  await check(`${P}run, waitFor running, pause`, async () => {
    const r = await c.run(job.id, { until_hours: 400 });
    assert(['running', 'paused'].includes(r.state), `state after run (got ${r.state})`);
    await rejects(() => c.step(job.id, { hours: 1 }), { status: 409, code: 'wrong_state' });
    const p = await c.pause(job.id);
    eq(p.state, 'paused', 'state after pause');
    assert(p.t > 15 - 1e-6 && p.t < 400, `paused between 15 and 400 h (t = ${p.t})`);
    const w = await c.waitFor(job.id, 'paused', { timeoutMs: 5000 });
    eq(w.state, 'paused', 'waitFor with a state name');
  });

  await check(`${P}run until a past time is 400 bad_field`, () => rejects(() => c.run(job.id, { until_hours: 1 }), { status: 400, code: 'bad_field', field: 'until_hours' }));
  await check(`${P}pause when not running is 409 wrong_state`, () => rejects(() => c.pause(job.id), { status: 409, code: 'wrong_state' }));

  // ---- errors the route table rejects ------------------------------------------
  await check(`${P}bad seed type is 400 bad_field seed`, () => rejects(() => c.createJob('relax', { seed: 'abc' }), { status: 400, code: 'bad_field', field: 'seed' }));
  await check(`${P}negative hours is 400 bad_field hours`, () => rejects(() => c.step(job.id, { hours: -1 }), { status: 400, code: 'bad_field', field: 'hours' }));
  await check(`${P}unknown body field is 400 bad_field`, () => rejects(() => c.createJob({ scene: 'relax', bogus: 1 }), { status: 400, code: 'bad_field', field: 'bogus' }));
  await check(`${P}unknown preset in POST /jobs is 400`, async () => {
    const e = await rejects(() => c.createJob('no-such-scene'), { status: 400 });
    eq(e.field, 'scene', 'field');
  });
  await check(`${P}malformed JSON is 400 bad_json`, () => rejects(() => c.request('POST', '/jobs', { body: '{"scene": ' }), { status: 400, code: 'bad_json' }));
  await check(`${P}unknown job is 404 unknown_job`, () => rejects(() => c.job('no-such-job'), { status: 404, code: 'unknown_job' }));
  await check(`${P}wrong method is 405`, () => rejects(() => c.request('PUT', '/jobs'), { status: 405, code: 'method_not_allowed' }));
  await check(`${P}network errors are StratumError status 0`, async () => {
    const dead = new Client('http://127.0.0.1:9', { timeoutMs: 3000 });
    const e = await rejects(() => dead.health(), { status: 0 });
    assert(e instanceof StratumError, 'a StratumError');
    assert(['network', 'timeout'].includes(e.code), `code (got ${e.code})`);
  });
  await check(`${P}waitFor times out with code timeout`, () => rejects(() => c.waitFor(job.id, () => false, { timeoutMs: 300, intervalMs: 50 }), { status: 0, code: 'timeout' }));

  await check(`${P}run and resume with wait block beyond a short request timeout`, async () => {
    const short = new Client(base, { timeoutMs: 800 });
    const j = await c.createJob('relax', { set: { hours: 1e6 } });
    made.push(j.id);
    for (const call of [() => short.run(j.id, { wait: true }), () => short.resume(j.id, { wait: true })]) {
      const t0 = Date.now();
      setTimeout(() => c.pause(j.id).catch(() => {}), 1500);
      eq((await call()).state, 'paused', 'state after the wait');
      assert(Date.now() - t0 > 1200, `waited ${Date.now() - t0} ms`);
    }
  });

  // ---- a token-protected daemon --------------------------------------------------
  if (process.env.STRATUM_TOKEN_URL) {
    const url = process.env.STRATUM_TOKEN_URL, tok = process.env.STRATUM_TOKEN;
    await check(`${P}token daemon: health needs no token`, async () => eq((await new Client(url).health()).status, 'ok', 'status'));
    await check(`${P}token daemon: no token is 401 unauthorized`, () => rejects(() => new Client(url).jobs(), { status: 401, code: 'unauthorized' }));
    await check(`${P}token daemon: wrong token is 401`, () => rejects(() => new Client(url, { token: tok + 'x' }).jobs(), { status: 401, code: 'unauthorized' }));
    await check(`${P}token daemon: the right token works`, async () => assert(Array.isArray(await new Client(url, { token: tok }).jobs()), 'a job list'));
  }

  // ---- delete --------------------------------------------------------------------
  await check(`${P}delete frees the jobs`, async () => {
    for (const id of made.splice(0)) {
      await c.delete(id);
      await rejects(() => c.job(id), { status: 404, code: 'unknown_job' });
    }
  });
}

main().catch((e) => fail(`${P}unexpected error`, e && e.stack ? e.stack.split('\n')[0] : e))
  .finally(async () => {
    for (const id of made) await c.delete(id).catch(() => {});
    process.exit(exitCode());
  });
