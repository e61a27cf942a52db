// Drives the dashboard (web/) served by the real daemon in headless Debian
// chromium through playwright-core, and checks what it shows against the API.
//   STRATUM_URL=http://127.0.0.1:PORT [STRATUM_TOKEN_URL=.. STRATUM_TOKEN=..] \
//   SHOT_DIR=build node dashboard.test.mjs
// Prints one TAP line per check; exits non-zero on any failure.
import { chromium } from 'playwright-core';
import { spawn } from 'node:child_process';
import { createServer } from 'node:net';
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { Client } from '../../clients/js/stratum.js';
import { check, fail, assert, eq, exitCode } from './tap.mjs';

const base = process.env.STRATUM_URL;
const shotDir = process.env.SHOT_DIR || 'build';
const chromiumPath = process.env.CHROMIUM || '/usr/bin/chromium';
const P = 'web: ';
if (!base) { fail(`${P}STRATUM_URL set`, 'no daemon URL given'); process.exit(1); }
const api = new Client(base);
const root = fileURLToPath(new URL('../../', import.meta.url));
const stratumd = resolve(root, process.env.STRATUMD || 'build/stratumd');

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
/** Polls fn until it returns a truthy value; throws the last reason on timeout. */
async function until(fn, { timeout = 10000, every = 150, what = 'condition' } = {}) {
  const end = Date.now() + timeout;
  let last;
  for (;;) {
    try {
      const v = await fn();
      if (v) return v;
    } catch (e) { last = e; }
    if (Date.now() > end) throw new Error(`${what} not met within ${timeout} ms${last ? ` (${last.message})` : ''}`);
    await sleep(every);
  }
}

/** A free loopback port (free when asked; the daemon binds it right after). */
function freePort() {
  return new Promise((resolve, reject) => {
    const srv = createServer();
    srv.on('error', reject);
    srv.listen(0, '127.0.0.1', () => { const { port } = srv.address(); srv.close(() => resolve(port)); });
  });
}

/** Starts a daemon of this test's own on `port` (so it can be restarted there). */
async function startDaemon(port, stateDir, args) {
  for (let attempt = 1; ; attempt++) {
    const d = spawn(stratumd, ['--bind', '127.0.0.1', '--port', String(port), '--web', join(root, 'web'),
      '--state-dir', stateDir, ...args], { stdio: ['ignore', 'ignore', 'pipe'] });
    d.log = '';
    d.stderr.on('data', (b) => { d.log += b; });
    d.exited = new Promise((r) => d.on('exit', r));
    let gone = false;
    d.exited.then(() => { gone = true; });
    const end = Date.now() + 10000;
    while (!gone && Date.now() < end) {
      const up = await fetch(`http://127.0.0.1:${port}/health`).then((r) => r.ok, () => false);
      // The daemon answers /health before --demo has created its job: wait for j1 too.
      const ready = up && (!args.includes('--demo') ||
        await fetch(`http://127.0.0.1:${port}/jobs/j1`).then((r) => r.ok, () => false));
      if (ready) return d;
      await sleep(100);
    }
    await stopDaemon(d);
    // The port may still be held by the previous daemon's closing sockets.
    if (attempt >= 5) throw new Error(`stratumd ${args.join(' ')} did not start on port ${port}: ${d.log.trim().split('\n').pop()}`);
    await sleep(500);
  }
}

/** SIGTERM (SIGKILL after 5 s); resolves once the daemon has exited. */
async function stopDaemon(d) {
  if (!d || d.exitCode !== null || d.signalCode !== null) return;
  d.kill('SIGTERM');
  const t = setTimeout(() => d.kill('SIGKILL'), 5000);
  await d.exited;
  clearTimeout(t);
}

// The dashboard's number format for integers.
const fmtInt = (n) => n.toLocaleString('en-US');

let browser;
const pageErrors = [];

async function newPage(url) {
  const page = await browser.newPage({ viewport: { width: 1440, height: 1000 }, deviceScaleFactor: 1 });
  page.on('pageerror', (e) => pageErrors.push(e.message));
  await page.goto(url);
  await page.waitForSelector('body[data-ready="1"]', { timeout: 15000 });
  return page;
}

/** Headline dataset as plotted: [{x, y}] (undecimated). */
const headlinePoints = (page) => page.evaluate(() => {
  const ds = window.__stratum.charts.headline.data.datasets[0];
  return (ds._data || ds.data).map((p) => [p.x, p.y]);
});

async function main() {
  browser = await chromium.launch({
    executablePath: chromiumPath,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync',
      '--enable-unsafe-swiftshader', '--use-angle=swiftshader'],
  });
  const page = await check(`${P}dashboard loads from GET /`, async () => {
    const p = await newPage(`${base}/`);
    await until(async () => /ok/.test(await p.textContent('#health-text')), { what: 'health shown' });
    return p;
  });
  if (!page) return;

  await check(`${P}preset list matches GET /scenes`, async () => {
    const r = await api.scenes();
    const want = (Array.isArray(r) ? r : r.scenes).map((s) => (typeof s === 'string' ? s : s.name));
    const got = await page.$$eval('#scene-select option', (os) => os.map((o) => o.value));
    eq(got, want, 'options');
  });

  await check(`${P}API error shown for a bad request`, async () => {
    await page.fill('#seed', 'abc');
    await page.click('#create-btn');
    const t = await page.waitForSelector('[data-testid="error-toast"][data-code="bad_field"]', { timeout: 5000 });
    eq(await t.getAttribute('data-status'), '400', 'status');
    eq(await t.getAttribute('data-field'), 'seed', 'field');
    const text = await t.textContent();
    assert(/seed/.test(text) && /integer/.test(text), `toast gives the API's message (got "${text}")`);
    assert(await page.$eval('#seed', (e) => e.classList.contains('invalid')), 'the seed input is marked');
    await page.$$eval('[data-testid="error-toast"] .toast-close', (bs) => bs.forEach((b) => b.click()));
  });

  const before = new Set((await api.jobs()).map((j) => j.id));
  const id = await check(`${P}create a job from a preset`, async () => {
    await page.selectOption('#scene-select', 'paper-base');
    await page.fill('#seed', '3');
    await page.fill('#label', 'web-test');
    await page.click('#create-btn');
    const id = await until(() => page.evaluate(() => document.body.dataset.selectedJob), { what: 'job selected' });
    assert(!before.has(id), 'a new job is selected');
    const j = await api.job(id);
    eq([j.scene, j.seed, j.label, j.state], ['paper-base', 3, 'web-test', 'paused'], 'the job the API has');
    await page.waitForSelector(`#job-list [data-job-id="${id}"]`, { timeout: 5000 });
    eq(await page.textContent('#job-state'), 'paused', 'state badge');
    return id;
  });
  if (!id) return;

  await check(`${P}run starts the job`, async () => {
    await page.click('#btn-run');
    await until(async () => (await page.textContent('#job-state')) === 'running', { what: 'badge says running' });
    eq((await api.job(id)).state, 'running', 'API state');
  });

  await check(`${P}headline chart updates live while running`, async () => {
    const n1 = await until(async () => { const n = (await headlinePoints(page)).length; return n >= 3 && n; }, { timeout: 20000, what: '3 samples plotted' });
    const n2 = await until(async () => { const n = (await headlinePoints(page)).length; return n > n1 && n; }, { timeout: 20000, what: 'more samples plotted' });
    assert(n2 > n1, `${n1} -> ${n2} points`);
  });

  await check(`${P}pause stops the job`, async () => {
    await page.click('#btn-pause');
    await until(async () => (await page.textContent('#job-state')) === 'paused', { what: 'badge says paused' });
    eq((await api.job(id)).state, 'paused', 'API state');
  });

  // Errors mark the input they belong to. Clear earlier marks first: they last 5 s.
  const clearMarks = () => page.$$eval('.invalid', (es) => es.forEach((e) => e.classList.remove('invalid')));
  const marks = () => page.evaluate(() => ({
    setExpr: document.getElementById('set-expr').classList.contains('invalid'),
    overrides: document.getElementById('overrides').classList.contains('invalid'),
    overridesOpen: document.getElementById('overrides').closest('details').open,
  }));
  const closeToasts = () => page.$$eval('[data-testid="error-toast"] .toast-close', (bs) => bs.forEach((b) => b.click()));

  await check(`${P}an error from the job's Set box marks the Set input`, async () => {
    await clearMarks();
    await page.$eval('#overrides', (e) => { e.closest('details').open = false; });
    await page.fill('#set-expr', 'forces.nope=2');
    await page.click('#btn-set');
    const t = await page.waitForSelector('[data-testid="error-toast"][data-field="forces.nope"]', { timeout: 5000 });
    eq(await t.getAttribute('data-status'), '400', 'status');
    eq(await marks(), { setExpr: true, overrides: false, overridesOpen: false }, 'marked inputs');
    await page.fill('#set-expr', '');
    await closeToasts();
  });

  await check(`${P}an override error from the New-job form marks the overrides box`, async () => {
    await clearMarks();
    const n = (await api.jobs()).length;
    await page.$eval('#overrides', (e) => { e.closest('details').open = true; });
    await page.fill('#overrides', 'forces.nope=1');
    await page.$eval('#overrides', (e) => { e.closest('details').open = false; });
    await page.click('#create-btn');
    const t = await page.waitForSelector('[data-testid="error-toast"][data-field="forces.nope"]', { timeout: 5000 });
    eq(await t.getAttribute('data-status'), '400', 'status');
    eq(await marks(), { setExpr: false, overrides: true, overridesOpen: true }, 'marked inputs');
    eq((await api.jobs()).length, n, 'no job created');
    await page.fill('#overrides', '');
    await page.$eval('#overrides', (e) => { e.closest('details').open = false; });
    await clearMarks();
    await closeToasts();
  });

  await check(`${P}headline chart matches GET /jobs/{id}/stats`, async () => {
    const s = await api.stats(id);
    const want = s.series.t.map((t, i) => [t, s.series.attached_prolif[i]]);
    assert(want.length >= 3, `API has samples (${want.length})`);
    await until(async () => JSON.stringify(await headlinePoints(page)) === JSON.stringify(want),
      { timeout: 8000, what: `chart points = API series (${want.length} samples, last ${JSON.stringify(want[want.length - 1])})` });
    await until(async () => (await page.textContent('#kpi-attached_prolif')) === fmtInt(s.latest.attached_prolif),
      { timeout: 5000, what: `headline tile shows ${s.latest.attached_prolif}` });
    await until(async () => (await page.textContent('#kpi-cells')) === fmtInt(s.latest.cells), { timeout: 5000, what: `cells tile shows ${s.latest.cells}` });
  });

  await check(`${P}other charts carry the API's series`, async () => {
    const s = await api.stats(id);
    const got = await page.evaluate(() => {
      const out = {};
      for (const [name, ch] of Object.entries(window.__stratum.charts))
        out[name] = ch.data.datasets.map((d) => [d.$key, (d._data || d.data).length]);
      return out;
    });
    const n = s.series.t.length;
    for (const [k, len] of [...got.population, ...got.velocity, ...got.deaths]) eq(len, n, `${k} points`);
    const total = await page.evaluate(() => window.__stratum.charts.height.data.datasets[0].data.reduce((a, p) => a + p.y, 0));
    eq(total, s.height_at_m_end.counts.reduce((a, b) => a + b, 0), 'height histogram total');
  });

  await check(`${P}3D view renders the cells`, async () => {
    const dump = await api.cells(id);
    await page.click('#btn-cells');
    await until(() => page.evaluate((n) => window.__stratum.view.visible === n, dump.cells.length), { timeout: 8000, what: `${dump.cells.length} cells drawn` });
    const mode = await page.evaluate(() => window.__stratum.view.mode);
    eq(mode, 'webgl', 'rendered with WebGL');
    const px = await page.evaluate(() => {
      const src = document.querySelector('[data-testid="cells-canvas"]');
      const c = document.createElement('canvas');
      c.width = src.width; c.height = src.height;
      const g = c.getContext('2d');
      g.drawImage(src, 0, 0);
      const d = g.getImageData(0, 0, c.width, c.height).data;
      let colored = 0;
      for (let i = 0; i < d.length; i += 4) {
        if (d[i + 3] < 20) continue;
        if (Math.max(d[i], d[i + 1], d[i + 2]) - Math.min(d[i], d[i + 1], d[i + 2]) > 60) colored++;
      }
      return { colored, total: d.length / 4 };
    });
    assert(px.colored > px.total * 0.02, `coloured cell pixels: ${px.colored} of ${px.total}`);
    const legend = await page.textContent('#lg-pa');
    const pa = dump.cells.filter((c) => c.type === 'prolif' && c.attached).length;
    eq(legend, fmtInt(pa), 'legend count of attached proliferative cells');
  });

  await check(`${P}orbit controls move the camera`, async () => {
    const cam = () => page.evaluate(() => window.__stratum.view.camera.position.toArray().map((v) => +v.toFixed(4)));
    const a = await cam();
    const box = await (await page.$('[data-testid="cells-canvas"]')).boundingBox();
    await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width / 2 + 120, box.y + box.height / 2 + 30, { steps: 6 });
    await page.mouse.up();
    const b = await cam();
    assert(JSON.stringify(a) !== JSON.stringify(b), `camera moved (${a} -> ${b})`);
    await page.click('#btn-reset-view');
  });

  await check(`${P}screenshot of the dashboard`, async () => {
    await page.evaluate(() => window.scrollTo(0, 0));
    await sleep(200);
    await page.screenshot({ path: `${shotDir}/dashboard.png`, fullPage: true });
    const card = await page.$('.card-3d');
    await card.screenshot({ path: `${shotDir}/dashboard-cells.png` });
  });

  await check(`${P}step advances by the given hours`, async () => {
    const t0 = (await api.job(id)).t;
    await page.fill('#step-hours', '2');
    await page.click('#btn-step');
    const j = await until(async () => { const j = await api.job(id); return j.state === 'paused' && j.t > t0 + 1.999 && j; }, { timeout: 20000, what: 'the job stepped 2 h' });
    assert(Math.abs(j.t - (t0 + 2)) < 1e-6, `t ${t0} -> ${j.t}`);
    await until(async () => (await page.textContent('#job-t')).startsWith(`${j.t.toFixed(j.t < 100 ? 2 : 1)} h`), { what: 'time shown' });
  });

  const sid = await check(`${P}snapshot from the dashboard`, async () => {
    const have = new Set((await api.snapshots()).map((s) => s.snapshot));
    await page.click('#btn-snapshot');
    await page.waitForSelector('[data-testid="notice"]', { timeout: 5000 });
    const s = await until(async () => (await api.snapshots()).find((x) => !have.has(x.snapshot)), { what: 'a new snapshot' });
    await page.waitForSelector(`#snap-list [data-snapshot="${s.snapshot}"]`, { timeout: 8000 });
    return s.snapshot;
  });

  if (sid) {
    await check(`${P}fork a job from the snapshot`, async () => {
      await page.click(`#snap-list [data-snapshot="${sid}"] button`);
      const fid = await until(async () => { const v = await page.evaluate(() => document.body.dataset.selectedJob); return v && v !== id && v; }, { what: 'the fork is selected' });
      const [f, snap] = await Promise.all([api.job(fid), api.snapshots().then((l) => l.find((x) => x.snapshot === sid))]);
      assert(Math.abs(f.t - snap.t) < 1e-9, `the fork starts at the snapshot's time (${f.t} vs ${snap.t})`);
      await api.delete(fid);
    });
  }

  await check(`${P}delete (with confirmation) removes the job`, async () => {
    await page.click(`#job-list [data-job-id="${id}"]`);
    await until(() => page.evaluate((id) => document.body.dataset.selectedJob === id, id), { what: 'job reselected' });
    await page.click('#btn-delete');
    assert((await page.textContent('#btn-delete')) === 'Confirm delete', 'asks to confirm');
    await page.click('#btn-delete');
    await until(async () => !(await page.$(`#job-list [data-job-id="${id}"]`)), { what: 'gone from the list' });
    const e = await api.job(id).then(() => null, (err) => err);
    assert(e && e.status === 404, 'GET /jobs/{id} is 404');
    assert(await page.isVisible('#empty-state'), 'the empty state is shown');
  });

  await page.close();

  if (process.env.STRATUM_TOKEN_URL) {
    await check(`${P}health light: token required, token wrong, then ok`, async () => {
      const p = await newPage(`${process.env.STRATUM_TOKEN_URL}/`);
      const light = () => p.evaluate(() => [document.getElementById('health').className, document.getElementById('health-text').textContent]);
      const wait = async (cls, re, what) => until(async () => { const [c, t] = await light(); return c === `health ${cls}` && re.test(t); },
        { timeout: 8000, what: `${what} (shown: ${JSON.stringify(await light())})` });
      await wait('auth', /^token required$/, 'no token: "token required"');
      await p.fill('#token', `${process.env.STRATUM_TOKEN}x`);
      await p.click('#token-form button');
      await wait('auth', /^token wrong$/, 'a wrong token: "token wrong"');
      await p.fill('#token', process.env.STRATUM_TOKEN);
      await p.click('#token-form button');
      await wait('up', /^ok\b/, 'the right token: "ok"');
      await p.close();
    });

    await check(`${P}token field: 401 shown, then the saved token is used`, async () => {
      const p = await newPage(`${process.env.STRATUM_TOKEN_URL}/`);
      await p.waitForSelector('[data-testid="error-toast"][data-code="unauthorized"]', { timeout: 5000 });
      eq(await p.$$eval('#scene-select option', (os) => os.length), 0, 'no presets without a token');
      await p.fill('#token', process.env.STRATUM_TOKEN);
      await p.click('#token-form button');
      await until(async () => (await p.$$eval('#scene-select option', (os) => os.length)) > 0, { what: 'presets loaded with the token' });
      eq(await p.evaluate(() => localStorage.getItem('stratum.token')), process.env.STRATUM_TOKEN, 'token stored in localStorage');
      await p.reload();
      await p.waitForSelector('body[data-ready="1"]');
      await until(async () => (await p.$$eval('#scene-select option', (os) => os.length)) > 0, { what: 'presets loaded after reload' });
      await p.close();
    });
  }

  // A restarted daemon numbers its jobs from j1 again (--demo always makes j1):
  // the page must drop the old job's series instead of asking for samples
  // after the old job's last time.
  await check(`${P}after a daemon restart the charts show only the new j1's samples`, async () => {
    const port = await freePort();
    const url = `http://127.0.0.1:${port}`;
    const dir = mkdtempSync(join(tmpdir(), 'stratum-web-restart-'));
    const c = new Client(url);
    let d = null, p = null;
    const series = async () => { const s = await c.stats('j1'); return s.series.t.map((t, i) => [t, s.series.attached_prolif[i]]); };
    const shows = async (want, what) => {
      await until(async () => JSON.stringify(await headlinePoints(p)) === JSON.stringify(want),
        { timeout: 10000, what: `${what}: chart = API series (${want.length} samples to t = ${want[want.length - 1][0]}; chart has ${(await headlinePoints(p)).length})` });
      const got = await p.evaluate(() => ({
        t: window.__stratum.state.stats.cols.t,
        population: window.__stratum.charts.population.data.datasets.map((ds) => (ds._data || ds.data).length),
        note: document.getElementById('note-headline').textContent,
      }));
      eq(got.t, want.map(([t]) => t), `${what}: held sample times`);
      eq(got.population, got.population.map(() => want.length), `${what}: population chart points`);
      assert(got.note.endsWith(` · ${fmtInt(want.length)} samples`), `${what}: headline note "${got.note}"`);
    };
    try {
      d = await startDaemon(port, dir, ['--demo', 'paper-rotational']);
      await c.waitFor('j1', (j) => j.t > 60, { timeoutMs: 20000 });
      await c.pause('j1');
      const old = await series();
      p = await newPage(`${url}/#job=j1`);
      await shows(old, 'old j1');

      await stopDaemon(d);
      d = await startDaemon(port, dir, ['--demo', 'relax']);
      await c.waitFor('j1', (j) => j.state === 'finished', { timeoutMs: 20000 });
      const relax = await series();
      assert(relax[relax.length - 1][0] < old[old.length - 1][0], 'the new j1 ends before the old one\'s last sample');
      await shows(relax, 'new j1 (relax)');
      const cells = (await c.cells('j1')).cells.length;
      await until(() => p.evaluate((n) => window.__stratum.state.cellsDoc?.cells?.length === n, cells), { what: `the new j1's ${cells} cells loaded` });
      eq(await p.textContent('#job-scene'), 'demo (relax)', 'header');

      // Once more, to a job already past the held series' last time: only
      // its creation time tells it apart.
      await stopDaemon(d);
      d = await startDaemon(port, dir, ['--demo', 'paper-rotational']);
      await c.waitFor('j1', (j) => j.t > 30, { timeoutMs: 20000 });
      await c.pause('j1');
      const again = await series();
      await shows(again, 'new j1 (paper-rotational)');
    } finally {
      if (p) await p.close().catch(() => {});
      await stopDaemon(d);
      rmSync(dir, { recursive: true, force: true });
    }
  });

  await check(`${P}no uncaught page errors`, async () => {
    assert(pageErrors.length === 0, pageErrors.join(' | '));
  });
}

main().catch((e) => fail(`${P}unexpected error`, e && e.message ? e.message.split('\n')[0] : e))
  .finally(async () => {
    if (browser) await browser.close().catch(() => {});
    process.exit(exitCode());
  });
