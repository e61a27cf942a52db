// Stratum dashboard: lists jobs, creates them from presets, drives them and
// draws their statistics and cells. Talks to the daemon through the project's
// own JS client (clients/js/stratum.js, copied into vendor/ by scripts/web.sh).
//
// The statistics are read defensively: any numeric series the daemon sends is
// kept and can be plotted, whether `series` comes as columns ({"t": [...],
// "cells": [...]}) or as rows ([{"t":..,"cells":..}, ...]).

import { Client, StratumError } from './vendor/stratum.js';

const $ = (id) => document.getElementById(id);
const TOKEN_KEY = 'stratum.token';
const POLL_MS = 1000;
const CELLS_MS = 2500;

const api = new Client('', { token: localStorage.getItem(TOKEN_KEY) || null, timeoutMs: 20000 });

// Known series: how each is labelled and coloured wherever it is drawn.
const SERIES = {
  attached_prolif: { label: 'attached proliferative', color: '#e8590c' },
  cells: { label: 'total', color: '#1d2433' },
  prolif: { label: 'proliferative', color: '#f08c00' },
  diff: { label: 'differentiated', color: '#1c7ed6' },
  attached: { label: 'attached (all)', color: '#2b8a3e' },
  death_rate: { label: 'death rate', color: '#c92a2a' },
  deaths: { label: 'deaths in interval', color: '#e03131' },
  vx: { label: 'vx', color: '#4263eb' },
  vy: { label: 'vy', color: '#12b886' },
  vz: { label: 'vz', color: '#e8590c' },
  speed: { label: 'speed', color: '#1d2433' },
  basal_density: { label: 'basal density', color: '#7048e8' },
  stability_margin: { label: 'stability margin', color: '#868e96' },
};
const PALETTE = ['#4263eb', '#e8590c', '#12b886', '#c2255c', '#7048e8', '#f08c00', '#1098ad', '#5c940d'];
const colorOf = (k, i = 0) => (SERIES[k] ? SERIES[k].color : PALETTE[i % PALETTE.length]);
const labelOf = (k) => (SERIES[k] ? SERIES[k].label : k.replace(/_/g, ' '));

// ---------------------------------------------------------------------------
// State
// ---------------------------------------------------------------------------
const state = {
  jobs: [],
  selected: null,        // job id (string)
  job: null,             // latest GET /jobs/{id}
  stats: null,           // see freshStats()
  scenes: [],            // [{name, description}]
  sceneDocs: new Map(),  // name -> full scene JSON (for the domain box)
  snapshots: [],
  cellsT: null, cellsAt: 0, cellsDoc: null,
  pollErrorKey: null,
  statsJobT: null,
  statsOf: null,         // {created, steps} of the job whose series `stats` holds
};

function freshStats() {
  return { cols: { t: [] }, points: new Map(), latest: null, hist: null, recent: 0, lastT: -Infinity };
}

// ---------------------------------------------------------------------------
// Formatting
// ---------------------------------------------------------------------------
function num(v) { const n = typeof v === 'string' && v.trim() !== '' ? Number(v) : v; return typeof n === 'number' && Number.isFinite(n) ? n : null; }
function fmt(v) {
  const n = num(v);
  if (n === null) return '—';
  if (Number.isInteger(n)) return n.toLocaleString('en-US');
  const a = Math.abs(n);
  if (a >= 1000) return n.toLocaleString('en-US', { maximumFractionDigits: 1 });
  if (a >= 1) return String(+n.toFixed(2));
  if (a >= 1e-3) return String(+n.toPrecision(3));
  if (a === 0) return '0';
  return n.toExponential(2);
}
function fmtT(h) {
  const n = num(h);
  if (n === null) return '—';
  const s = `${n.toFixed(n < 100 ? 2 : 1)} h`;
  return n >= 24 ? `${s} · ${(n / 24).toFixed(1)} d` : s;
}
function fmtWall(s) {
  const n = num(s);
  if (n === null) return '—';
  if (n < 60) return `${n.toFixed(1)} s`;
  if (n < 3600) return `${Math.floor(n / 60)} min ${String(Math.round(n % 60)).padStart(2, '0')} s`;
  return `${Math.floor(n / 3600)} h ${String(Math.round((n % 3600) / 60)).padStart(2, '0')} min`;
}
function jobName(j) {
  if (!j) return '';
  if (typeof j.scene === 'string') return j.scene;
  if (j.scene && typeof j.scene === 'object' && j.scene.name) return j.scene.name;
  return j.scene_name || j.name || (j.from_snapshot ? `from ${j.from_snapshot}` : 'job');
}
function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k === 'class') e.className = v;
    else if (k === 'dataset') Object.assign(e.dataset, v);
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? '' : v);
  }
  for (const c of children.flat()) if (c !== null && c !== undefined) e.append(c instanceof Node ? c : String(c));
  return e;
}

// ---------------------------------------------------------------------------
// Errors and notices
// ---------------------------------------------------------------------------
const FIELD_INPUTS = {
  seed: 'seed', scene: 'scene-select', set: 'overrides', hours: 'step-hours', steps: 'step-hours',
  until_hours: 'run-until', token: 'token', label: 'label',
};

function toast(kind, title, message, { field = null, code = null, status = null, ttl = 9000 } = {}) {
  const t = el('div', { class: `toast ${kind}`, role: kind === 'error' ? 'alert' : 'status',
    'data-testid': kind === 'error' ? 'error-toast' : 'notice', 'data-code': code, 'data-status': status, 'data-field': field },
    el('div', { class: 'toast-title' }, title),
    el('button', { class: 'toast-close', 'aria-label': 'dismiss', onclick: () => t.remove() }, '×'),
    message ? el('div', { class: 'toast-msg' }, message) : null,
    field ? el('div', { class: 'toast-field' }, 'field: ', el('code', {}, field)) : null);
  const box = $('toasts');
  box.prepend(t);
  while (box.children.length > 5) box.lastChild.remove();
  if (ttl) setTimeout(() => t.remove(), ttl);
  return t;
}

/** Shows an error; `input` (an input's id) is the one to mark for any field the
 * error names, e.g. the Set box for a Set request; without it the field picks. */
function showError(err, what, input = null) {
  if (err instanceof StratumError) {
    const head = err.status ? `${what}: ${err.status} ${err.code}` : `${what}: ${err.code}`;
    toast('error', head, err.message, { field: err.field, code: err.code, status: err.status });
    markField(err.field, input);
    if (err.status === 401) $('token').focus();
  } else {
    toast('error', what, String(err && err.message ? err.message : err));
    console.error(err);
  }
}

// Marks the input an error's field belongs to. `inputId` overrides the lookup
// for requests whose every field comes from one input (the job's Set box);
// FIELD_INPUTS and dotted override paths describe the New-job form.
function markField(field, inputId = null) {
  if (!field) return;
  const key = String(field).split(/[.[]/)[0];
  const id = inputId || FIELD_INPUTS[field] || FIELD_INPUTS[key] || (String(field).includes('.') ? 'overrides' : null);
  const input = id && $(id);
  if (!input) return;
  if (id === 'overrides') input.closest('details').open = true;
  input.classList.add('invalid');
  setTimeout(() => input.classList.remove('invalid'), 5000);
}

/** Runs an API action with its button disabled; shows any error (marking
 * `input`, when given, for any field the error names). */
async function act(what, fn, button, input = null) {
  if (button) button.disabled = true;
  try {
    return await fn();
  } catch (e) {
    showError(e, what, input);
    return undefined;
  } finally {
    if (button) button.disabled = false;
    syncControls();
  }
}

// ---------------------------------------------------------------------------
// Charts
// ---------------------------------------------------------------------------
const charts = {};

function setupChartDefaults() {
  const C = window.Chart;
  C.defaults.font.family = getComputedStyle(document.documentElement).fontFamily;
  C.defaults.font.size = 11;
  C.defaults.color = '#4a5468';
  C.defaults.borderColor = '#e3e7ef';
  C.defaults.animation = false;
  C.defaults.maintainAspectRatio = false;
  C.defaults.plugins.legend.labels.boxWidth = 10;
  C.defaults.plugins.legend.labels.boxHeight = 10;
  C.defaults.plugins.tooltip.backgroundColor = 'rgba(29,36,51,.92)';
}

function pointsOf(key) {
  const s = state.stats;
  if (!s.points.has(key)) s.points.set(key, []);
  return s.points.get(key);
}

function lineChart(canvasId, keys, { yTitle = '', beginAtZero = false, fill = false, legend = true, suggestedMax } = {}) {
  const ch = new window.Chart($(canvasId), {
    type: 'line',
    data: { datasets: [] },
    options: {
      parsing: false,
      normalized: true,
      spanGaps: true,
      interaction: { mode: 'nearest', axis: 'x', intersect: false },
      elements: { point: { radius: 0, hoverRadius: 3 }, line: { borderWidth: 1.8 } },
      plugins: {
        decimation: { enabled: true, algorithm: 'min-max' },
        legend: { display: legend, position: 'bottom' },
        tooltip: { callbacks: { title: (items) => (items.length ? `t = ${fmtT(items[0].parsed.x)}` : ''),
          label: (item) => `${item.dataset.label}: ${fmt(item.parsed.y)}` } },
      },
      scales: {
        x: { type: 'linear', bounds: 'data', title: { display: true, text: 't (h)' }, ticks: { maxTicksLimit: 9, includeBounds: false }, grid: { display: false } },
        y: { beginAtZero, suggestedMax, title: { display: !!yTitle, text: yTitle }, ticks: { maxTicksLimit: 6, callback: (v) => fmt(v) } },
      },
    },
  });
  ch.$keys = keys;
  ch.$fill = fill;
  bindDatasets(ch);
  return ch;
}

function bindDatasets(ch) {
  ch.data.datasets = ch.$keys.map((k, i) => ({
    label: labelOf(k), $key: k, data: pointsOf(k),
    borderColor: colorOf(k, i), backgroundColor: ch.$fill ? hexAlpha(colorOf(k, i), 0.12) : colorOf(k, i),
    fill: ch.$fill ? 'origin' : false,
  }));
}

function hexAlpha(hex, a) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${a})`;
}

function makeCharts() {
  charts.headline = lineChart('chart-headline', ['attached_prolif'], { yTitle: 'cells', beginAtZero: true, fill: true, legend: false });
  charts.population = lineChart('chart-population', ['cells', 'prolif', 'diff', 'attached'], { yTitle: 'cells', beginAtZero: true });
  charts.deaths = lineChart('chart-deaths', ['death_rate'], { yTitle: '1/h', beginAtZero: true, fill: true, legend: false, suggestedMax: 1e-3 });
  charts.velocity = lineChart('chart-velocity', ['vx', 'vy', 'vz', 'speed'], { yTitle: 'CD/h' });
  charts.any = lineChart('chart-any', [], { legend: false });
  charts.height = new window.Chart($('chart-height'), {
    type: 'bar',
    data: { datasets: [{ label: 'daughters', data: [], backgroundColor: hexAlpha('#1c7ed6', 0.75), borderWidth: 0, barPercentage: 1, categoryPercentage: 0.94 }] },
    options: {
      parsing: false,
      plugins: { legend: { display: false },
        tooltip: { callbacks: { title: (items) => (items.length ? `height ${fmt(items[0].parsed.x)} CD` : ''),
          label: (item) => `${fmt(item.parsed.y)} daughters` } } },
      scales: {
        x: { type: 'linear', offset: false, title: { display: true, text: 'height at end of M (CD)' }, grid: { display: false }, ticks: { stepSize: 0.2 } },
        y: { beginAtZero: true, title: { display: true, text: 'daughters' }, ticks: { precision: 0 } },
      },
    },
  });
  $('series-select').addEventListener('change', () => { charts.any.$keys = [$('series-select').value].filter(Boolean); bindDatasets(charts.any); charts.any.update('none'); });
}

function resetCharts() {
  for (const [name, ch] of Object.entries(charts)) {
    if (name === 'height') ch.data.datasets[0].data = [];
    else bindDatasets(ch);
    ch.update('none');
  }
}

function updateCharts() {
  for (const [name, ch] of Object.entries(charts)) if (name !== 'height') ch.update('none');
  const h = normalizeHist(state.stats.hist);
  const hc = charts.height;
  if (h) {
    hc.data.datasets[0].data = h.centres.map((x, i) => ({ x, y: h.counts[i] }));
    hc.options.scales.x.min = h.lo;
    hc.options.scales.x.max = h.hi;
    hc.update('none');
    const total = h.counts.reduce((a, b) => a + b, 0);
    const raw = state.stats.hist || {};
    const out = (num(raw.under) ?? 0) + (num(raw.over) ?? 0);
    $('note-hist').textContent = total || out
      ? `${fmt(num(raw.total) ?? total)} daughters · mean ${fmt(h.mean)} CD${out ? ` · ${fmt(out)} outside [0, 2)` : ''}${state.stats.recent ? ` · ${fmt(state.stats.recent)} new` : ''}`
      : 'no division has finished M yet';
  } else {
    hc.data.datasets[0].data = [];
    hc.update('none');
    $('note-hist').textContent = 'no data';
  }
}

/** Reads the height histogram in any of the shapes the daemon may use. */
function normalizeHist(h) {
  if (!h || typeof h !== 'object') return null;
  const counts = (Array.isArray(h) ? h : h.counts || h.histogram || h.values || []).map((c) => num(c) ?? 0);
  if (!counts.length) return null;
  let bins = h.bins || h.edges || h.centres || h.centers || null;
  let centres;
  if (Array.isArray(bins) && bins.length === counts.length + 1) {
    centres = counts.map((_, i) => (num(bins[i]) + num(bins[i + 1])) / 2);
  } else if (Array.isArray(bins) && bins.length === counts.length) {
    // Left edges or centres: both label the bars the same way up to half a bin.
    const w = bins.length > 1 ? num(bins[1]) - num(bins[0]) : (num(h.width) ?? 0.05);
    centres = (h.centres || h.centers || num(bins[0]) > 0) ? bins.map(num) : bins.map((b) => num(b) + w / 2);
  } else {
    const lo = num(h.lo ?? h.min) ?? 0, hi = num(h.hi ?? h.max) ?? 2;
    const w = num(h.width ?? h.bin_width) ?? (hi - lo) / counts.length;
    centres = counts.map((_, i) => lo + (i + 0.5) * w);
  }
  const total = counts.reduce((a, b) => a + b, 0);
  const mean = total ? counts.reduce((a, c, i) => a + c * centres[i], 0) / total : null;
  const w = centres.length > 1 ? centres[1] - centres[0] : 0.05;
  return { centres, counts, mean, lo: Math.max(0, +(centres[0] - w / 2).toFixed(9)), hi: +(centres[centres.length - 1] + w / 2).toFixed(9) };
}

// ---------------------------------------------------------------------------
// Statistics
// ---------------------------------------------------------------------------
/** Turns `series` (columns or rows) into columns of equal length. */
function toColumns(series) {
  if (!series) return null;
  if (Array.isArray(series)) {
    const cols = {};
    series.forEach((row, i) => {
      for (const [k, v] of Object.entries(row || {})) {
        if (!cols[k]) cols[k] = new Array(i).fill(null);
        cols[k].push(v);
      }
      for (const k of Object.keys(cols)) if (cols[k].length < i + 1) cols[k].push(null);
    });
    return cols;
  }
  if (typeof series === 'object') return series;
  return null;
}

function mergeStats(doc) {
  const s = state.stats;
  const cols = toColumns(doc.series);
  let added = 0;
  const tcol = cols && (cols.t || cols.time || cols.hours);
  if (Array.isArray(tcol)) {
    const keys = Object.keys(cols).filter((k) => Array.isArray(cols[k]) && cols[k] !== tcol);
    for (let i = 0; i < tcol.length; i++) {
      const t = num(tcol[i]);
      if (t === null || t <= s.lastT) continue;   // `since` may include the boundary sample
      s.lastT = t;
      s.cols.t.push(t);
      for (const k of keys) {
        const v = num(cols[k][i]);
        if (!s.cols[k]) s.cols[k] = new Array(s.cols.t.length - 1).fill(null);
        s.cols[k].push(v);
        if (v !== null) pointsOf(k).push({ x: t, y: v });
      }
      for (const k of Object.keys(s.cols)) if (s.cols[k].length < s.cols.t.length) s.cols[k].push(null);
      added++;
    }
  } else if (doc.latest && num(doc.latest.t) !== null && num(doc.latest.t) > s.lastT) {
    // No series: build one from the successive `latest` samples.
    const t = num(doc.latest.t);
    s.lastT = t;
    s.cols.t.push(t);
    for (const [k, v0] of Object.entries(doc.latest)) {
      const v = num(v0);
      if (k === 't' || v === null) continue;
      if (!s.cols[k]) s.cols[k] = new Array(s.cols.t.length - 1).fill(null);
      s.cols[k].push(v);
      pointsOf(k).push({ x: t, y: v });
    }
    added++;
  }
  if (doc.latest && typeof doc.latest === 'object') s.latest = doc.latest;
  else if (s.cols.t.length) s.latest = Object.fromEntries(Object.keys(s.cols).map((k) => [k, s.cols[k][s.cols[k].length - 1]]));
  const hist = doc.height_at_m_end ?? doc.height_histogram ?? null;
  if (hist) {
    s.hist = hist;
    if (Array.isArray(hist.recent)) s.recent = hist.recent.length;
  }
  return added;
}

function updateSeriesSelect() {
  const sel = $('series-select');
  const keys = Object.keys(state.stats.cols).filter((k) => k !== 't' && state.stats.points.has(k));
  const have = [...sel.options].map((o) => o.value);
  if (keys.join() === have.join()) return;
  const cur = sel.value || (keys.includes('basal_density') ? 'basal_density' : keys.find((k) => !['attached_prolif', 'cells'].includes(k)) || keys[0]);
  sel.replaceChildren(...keys.map((k) => el('option', { value: k }, k)));
  if (cur) sel.value = cur;
  if (charts.any.$keys[0] !== sel.value) { charts.any.$keys = [sel.value].filter(Boolean); bindDatasets(charts.any); }
}

function renderKpis() {
  const L = state.stats.latest || {};
  const set = (id, v) => { const e = $(id); if (e) e.textContent = v; };
  for (const k of ['attached_prolif', 'cells', 'prolif', 'diff', 'attached', 'deaths', 'basal_density', 'stability_margin'])
    set(`kpi-${k}`, fmt(L[k]));
  set('kpi-death_rate', fmt(L.death_rate));
  set('kpi-speed', fmt(L.speed));
  set('kpi-vz', fmt(L.vz));
  const ap = num(L.attached_prolif), p = num(L.prolif);
  set('kpi-attached_prolif-sub', ap !== null && p ? `${Math.round((100 * ap) / p)}% of ${fmt(p)} proliferative` : 'the headline statistic');
  const first = state.stats.cols.attached_prolif?.find((v) => v !== null);
  $('note-headline').textContent = ap !== null
    ? `now ${fmt(ap)} at ${fmtT(L.t ?? state.stats.lastT)}${first != null ? ` · started at ${fmt(first)}` : ''} · ${fmt(state.stats.cols.t.length)} samples`
    : 'no samples yet';
  // All of `latest`, known fields first.
  const known = Object.keys(SERIES);
  const entries = Object.entries(L).sort(([a], [b]) => {
    const ia = known.indexOf(a), ib = known.indexOf(b);
    return (ia < 0 ? 99 : ia) - (ib < 0 ? 99 : ib) || a.localeCompare(b);
  });
  const tbody = $('latest-table').tBodies[0];
  tbody.replaceChildren(...entries.map(([k, v]) => el('tr', {}, el('td', {}, k),
    el('td', {}, typeof v === 'object' && v !== null ? JSON.stringify(v) : (num(v) !== null ? fmt(v) : String(v))))));
  $('note-latest').textContent = L.t !== undefined ? `t = ${fmtT(L.t)}` : '';
}

// ---------------------------------------------------------------------------
// 3D cell view (three.js, loaded lazily so the charts work without it)
// ---------------------------------------------------------------------------
const COLORS = { pa: 0xe8590c, pd: 0xf7b58a, da: 0x1c7ed6, dd: 0xa5d0f5 };

class CellView {
  constructor(box) {
    this.box = box;
    this.domain = { width: 10, depth: 10, height: 10 };
    this.doc = null;
    this.mode = null;        // 'webgl' | '2d'
    this.visible = 0;
  }

  async init() {
    try {
      const THREE = await import('three');
      const { OrbitControls } = await import('three/addons/OrbitControls.js');
      this.T = THREE;
      const r = new THREE.WebGLRenderer({ antialias: true, alpha: true, preserveDrawingBuffer: true });
      r.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
      r.domElement.dataset.testid = 'cells-canvas';
      this.box.prepend(r.domElement);
      this.renderer = r;
      this.scene = new THREE.Scene();
      this.camera = new THREE.PerspectiveCamera(38, 1, 0.1, 1000);
      this.controls = new OrbitControls(this.camera, r.domElement);
      this.controls.addEventListener('change', () => this.render());
      this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8d96a8, 2.2));
      const sun = new THREE.DirectionalLight(0xffffff, 1.6);
      sun.position.set(8, 20, 12);
      this.scene.add(sun);
      this.geometry = new THREE.IcosahedronGeometry(0.5, 2);
      this.material = new THREE.MeshLambertMaterial({ color: 0xffffff });
      this.mesh = null;
      this.frame = new THREE.Group();
      this.scene.add(this.frame);
      this.mode = 'webgl';
    } catch (e) {
      console.warn('3D view unavailable, using a 2D projection:', e);
      this.mode = '2d';
      this.canvas2d = el('canvas', { 'data-testid': 'cells-canvas' });
      this.box.prepend(this.canvas2d);
      this.ctx = this.canvas2d.getContext('2d');
    }
    new ResizeObserver(() => this.resize()).observe(this.box);
    this.resize();
    this.buildFrame();
    this.resetView();
  }

  resize() {
    const w = this.box.clientWidth, h = this.box.clientHeight;
    if (!w || !h) return;
    if (this.mode === 'webgl') {
      this.renderer.setSize(w, h, false);
      this.camera.aspect = w / h;
      this.camera.updateProjectionMatrix();
    } else if (this.mode === '2d') {
      const dpr = Math.min(window.devicePixelRatio || 1, 2);
      this.canvas2d.width = w * dpr; this.canvas2d.height = h * dpr;
      this.canvas2d.style.width = '100%'; this.canvas2d.style.height = '100%';
    }
    this.render();
  }

  setDomain(d) {
    if (!d) return;
    const nd = { width: num(d.width) ?? 10, depth: num(d.depth) ?? 10, height: num(d.height) ?? 10 };
    if (nd.width === this.domain.width && nd.depth === this.domain.depth && nd.height === this.domain.height) return;
    this.domain = nd;
    this.buildFrame();
    this.resetView();
  }

  buildFrame() {
    if (this.mode !== 'webgl') return;
    const T = this.T, { width: W, depth: D, height: H } = this.domain;
    for (const c of [...this.frame.children]) { this.frame.remove(c); c.geometry?.dispose(); }
    const membrane = new T.Mesh(new T.PlaneGeometry(W, D), new T.MeshBasicMaterial({ color: 0xd7dde8, transparent: true, opacity: 0.55, side: T.DoubleSide, depthWrite: false }));
    membrane.rotation.x = -Math.PI / 2;
    this.frame.add(membrane);
    const grid = [];
    for (let i = 0; i <= W; i++) grid.push(i - W / 2, 0, -D / 2, i - W / 2, 0, D / 2);
    for (let j = 0; j <= D; j++) grid.push(-W / 2, 0, j - D / 2, W / 2, 0, j - D / 2);
    const gg = new T.BufferGeometry();
    gg.setAttribute('position', new T.Float32BufferAttribute(grid, 3));
    this.frame.add(new T.LineSegments(gg, new T.LineBasicMaterial({ color: 0xb8c1d1, transparent: true, opacity: 0.8 })));
    const box = new T.LineSegments(new T.EdgesGeometry(new T.BoxGeometry(W, H, D)), new T.LineBasicMaterial({ color: 0x9aa5b8, transparent: true, opacity: 0.55 }));
    box.position.y = H / 2;
    this.frame.add(box);
    this.render();
  }

  resetView() {
    if (this.mode !== 'webgl') { this.render(); return; }
    const { width: W, depth: D, height: H } = this.domain;
    // Fit the domain's bounding sphere into the vertical field of view.
    const R = 0.5 * Math.hypot(W, D, H);
    const dist = (0.92 * R) / Math.sin((this.camera.fov * Math.PI) / 360);
    const dir = new this.T.Vector3(0.62, 0.42, 0.86).normalize();
    const target = new this.T.Vector3(0, H * 0.36, 0);
    this.camera.position.copy(target).addScaledVector(dir, dist);
    this.camera.near = dist / 100;
    this.camera.far = dist * 10;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(target);
    this.controls.update();
    this.render();
  }

  setCells(doc, filter) {
    this.doc = doc;
    this.filter = filter;
    const cells = Array.isArray(doc?.cells) ? doc.cells : [];
    const counts = { pa: 0, pd: 0, da: 0, dd: 0 };
    const shown = [];
    let maxX = 0, maxY = 0;
    for (const c of cells) {
      const prolif = c.type === 'prolif' || c.type === 'proliferative' || c.type === 0;
      const att = !!c.attached;
      const cls = (prolif ? 'p' : 'd') + (att ? 'a' : 'd');
      counts[cls]++;
      maxX = Math.max(maxX, num(c.x) ?? 0); maxY = Math.max(maxY, num(c.y) ?? 0);
      if ((prolif && !filter.prolif) || (!prolif && !filter.diff) || (filter.attachedOnly && !att)) continue;
      shown.push([num(c.x) ?? 0, num(c.y) ?? 0, num(c.z) ?? 0, cls]);
    }
    if (!this.domainKnown && cells.length) {
      this.setDomain({ width: Math.max(1, Math.ceil(maxX)), depth: Math.max(1, Math.ceil(maxY)), height: this.domain.height });
    }
    for (const k of Object.keys(counts)) $(`lg-${k}`).textContent = fmt(counts[k]);
    this.visible = shown.length;
    $('view-info').textContent = doc ? `${fmt(cells.length)} cells at ${fmtT(doc.t)} · ${fmt(shown.length)} shown · drag to orbit, scroll to zoom` : 'no cells loaded';
    this.shown = shown;
    if (this.mode === 'webgl') this.fillMesh(shown);
    this.render();
  }

  fillMesh(shown) {
    const T = this.T, { width: W, depth: D } = this.domain;
    if (!this.mesh || this.mesh.instanceMatrix.count < shown.length) {
      if (this.mesh) { this.scene.remove(this.mesh); this.mesh.dispose(); }
      let cap = 256;
      while (cap < shown.length) cap *= 2;
      this.mesh = new T.InstancedMesh(this.geometry, this.material, cap);
      this.mesh.instanceMatrix.setUsage(T.DynamicDrawUsage);
      this.scene.add(this.mesh);
    }
    const m = new T.Matrix4(), col = new T.Color();
    shown.forEach(([x, y, z, cls], i) => {
      m.makeTranslation(x - W / 2, z, y - D / 2);   // the model's z (up) is three's y
      this.mesh.setMatrixAt(i, m);
      this.mesh.setColorAt(i, col.setHex(COLORS[cls]));
    });
    this.mesh.count = shown.length;
    this.mesh.instanceMatrix.needsUpdate = true;
    if (this.mesh.instanceColor) this.mesh.instanceColor.needsUpdate = true;
    this.mesh.computeBoundingSphere();
  }

  render() {
    if (this.mode === 'webgl') {
      this.renderer.render(this.scene, this.camera);
    } else if (this.mode === '2d') {
      this.render2d();
    }
  }

  // Fallback without WebGL: an oblique projection, drawn back to front.
  render2d() {
    const ctx = this.ctx, cv = this.canvas2d;
    if (!ctx || !cv.width) return;
    const { width: W, depth: D, height: H } = this.domain;
    ctx.clearRect(0, 0, cv.width, cv.height);
    const s = Math.min(cv.width / (W + D * 0.5 + 2), cv.height / (H * 0.6 + D * 0.5 + 2));
    const ox = s, oy = cv.height - s;
    const P = (x, y, z) => [ox + (x + y * 0.5) * s, oy - (z * 0.6 + y * 0.5) * s];
    ctx.strokeStyle = '#b8c1d1';
    ctx.beginPath();
    for (const [a, b] of [[[0, 0], [W, 0]], [[W, 0], [W, D]], [[W, D], [0, D]], [[0, D], [0, 0]]]) {
      ctx.moveTo(...P(a[0], a[1], 0)); ctx.lineTo(...P(b[0], b[1], 0));
    }
    ctx.stroke();
    const hex = (c) => `#${c.toString(16).padStart(6, '0')}`;
    const list = [...(this.shown || [])].sort((a, b) => b[1] - a[1] || a[2] - b[2]);
    for (const [x, y, z, cls] of list) {
      const [px, py] = P(x, y, z);
      ctx.beginPath();
      ctx.arc(px, py, s * 0.42, 0, 2 * Math.PI);
      ctx.fillStyle = hex(COLORS[cls]);
      ctx.fill();
      ctx.strokeStyle = 'rgba(0,0,0,.18)';
      ctx.stroke();
    }
  }
}

let view = null;
function cellFilter() {
  return { prolif: $('show-prolif').checked, diff: $('show-diff').checked, attachedOnly: $('attached-only').checked };
}

// A 404 for a job that was just deleted (by this page or another client) is
// not an error to show: the next poll of GET /jobs/{id} deselects it.
function isGone(e, id) {
  return e instanceof StratumError && e.status === 404 && (id !== state.selected || e.code === 'unknown_job');
}

async function refreshCells(force = false) {
  if (!state.selected || !view) return;
  const j = state.job;
  const t = j ? num(j.t) : null;
  if (!force) {
    if (!$('auto-cells').checked) return;
    if (Date.now() - state.cellsAt < CELLS_MS) return;
    if (state.cellsDoc && t !== null && t === state.cellsT) return;
  }
  state.cellsAt = Date.now();
  const id = state.selected;
  let doc;
  try {
    doc = await api.cells(id);
  } catch (e) {
    if (isGone(e, id)) return; // deleted between two polls: refreshSelected says so
    throw e;
  }
  if (id !== state.selected) return;
  state.cellsDoc = doc;
  state.cellsT = t;
  view.setCells(doc, cellFilter());
}

async function loadDomain(job) {
  if (!view) return;
  let d = null;
  if (job.scene && typeof job.scene === 'object') d = job.scene.domain;
  else if (job.domain) d = job.domain;
  else {
    const name = jobName(job);
    if (state.scenes.some((s) => s.name === name)) {
      if (!state.sceneDocs.has(name)) {
        try { state.sceneDocs.set(name, await api.scene(name)); } catch { state.sceneDocs.set(name, null); }
      }
      d = state.sceneDocs.get(name)?.domain;
    }
  }
  view.domainKnown = !!d;
  if (d) view.setDomain(d);
}

// ---------------------------------------------------------------------------
// Jobs list and the selected job
// ---------------------------------------------------------------------------
function renderJobs() {
  const ul = $('job-list');
  const jobs = [...state.jobs].sort((a, b) => (num(b.created) ?? 0) - (num(a.created) ?? 0)
    || String(b.id).localeCompare(String(a.id), undefined, { numeric: true }));
  ul.replaceChildren(...jobs.map((j) => el('li', {
    class: `job-item${String(j.id) === state.selected ? ' selected' : ''}`, 'data-job-id': j.id, tabindex: 0,
    onclick: () => selectSafely(String(j.id)), onkeydown: (e) => { if (e.key === 'Enter') selectSafely(String(j.id)); },
  },
  el('span', { class: 'ji-name', title: j.label || jobName(j) }, j.label || jobName(j), el('span', { class: 'ji-id' }, `#${j.id}`)),
  el('span', { class: `badge ${j.state || ''}` }, j.state || '?'),
  el('span', { class: 'ji-meta' }, `${j.label ? `${jobName(j)} · ` : ''}${fmtT(j.t)} · ${fmt(j.cells)} cells`))));
  $('job-count').textContent = jobs.length || '';
  $('job-list-empty').hidden = jobs.length > 0;
}

function renderSnapshots() {
  const snaps = state.snapshots;
  $('snap-list').replaceChildren(...snaps.map((s) => {
    const sid = s.snapshot ?? s.id ?? s.sid;
    return el('li', { class: 'snap-item', 'data-snapshot': sid },
      el('span', {}, el('span', { class: 'si-id' }, sid), ' ',
        el('span', { class: 'si-meta' }, [s.job !== undefined ? `job ${s.job}` : null, s.t !== undefined ? fmtT(s.t) : null].filter(Boolean).join(' · '))),
      el('button', { class: 'btn btn-small', title: 'Create a new job from this snapshot', onclick: (e) => fork(sid, e.currentTarget) }, 'Fork'));
  }));
  $('snap-count').textContent = snaps.length || '';
  $('snap-list-empty').hidden = snaps.length > 0;
}

function renderJob() {
  const j = state.job;
  $('empty-state').hidden = !!state.selected;
  $('job-view').hidden = !state.selected;
  if (!j) return;
  $('job-scene').textContent = j.label ? `${j.label} (${jobName(j)})` : jobName(j);
  $('job-id').textContent = `#${j.id}`;
  const b = $('job-state');
  b.textContent = j.state || '?';
  b.className = `badge ${j.state || ''}`;
  $('job-t').textContent = fmtT(j.t);
  $('job-steps').textContent = fmt(j.steps);
  $('job-cells').textContent = fmt(j.cells);
  $('job-wall').textContent = fmtWall(j.wall_s);
  $('job-seed').textContent = j.seed !== undefined ? fmt(j.seed) : '—';
  $('job-phase').textContent = j.phase || j.progress?.phase || '—';
  $('job-dt').textContent = num(j.dt) !== null ? `${+(j.dt * 3600).toPrecision(4)} s` : '—';
  const p = j.progress || {};
  $('job-rate').textContent = j.state === 'running' && num(p.steps_per_s) ? `${fmt(Math.round(p.steps_per_s))} steps/s` : '—';
  const target = num(p.target_t ?? j.until_hours ?? j.end_t);
  const eta = num(p.eta_s);
  $('job-target').textContent = target !== null ? `${fmtT(target)}${j.state === 'running' && eta !== null ? ` · ETA ${fmtWall(eta)}` : ''}` : '—';
  const msg = $('job-message');
  msg.hidden = !j.message;
  msg.textContent = j.message || '';
  msg.classList.toggle('bad', j.state === 'failed' || j.state === 'unstable');
  let frac = num(p.fraction);
  if (frac === null && target) frac = (num(j.t) ?? 0) / target;
  const prog = $('job-progress');
  prog.hidden = !(frac !== null && j.state === 'running');
  if (frac !== null) prog.firstElementChild.style.width = `${Math.max(0, Math.min(100, 100 * frac))}%`;
  document.body.dataset.jobState = j.state || '';
  syncControls();
}

function syncControls() {
  const s = state.job?.state;
  const running = s === 'running', finished = s === 'finished';
  $('btn-run').disabled = running || finished;
  $('btn-pause').disabled = !running;
  $('btn-resume').disabled = !['paused', 'unstable', 'failed'].includes(s);
  $('btn-step').disabled = running || finished;
  $('btn-set').disabled = running;
}

// For event handlers: select and show (never leak) any error.
function selectSafely(id) {
  select(id).catch((e) => showError(e, 'Selecting the job'));
}

async function select(id) {
  if (state.selected === id) return;
  state.selected = id;
  state.job = state.jobs.find((j) => String(j.id) === id) || null;
  state.stats = freshStats();
  state.statsJobT = null;
  state.statsOf = null;
  state.cellsDoc = null; state.cellsT = null; state.cellsAt = 0;
  history.replaceState(null, '', id ? `#job=${encodeURIComponent(id)}` : '#');
  document.body.dataset.selectedJob = id || '';
  resetCharts();
  renderJobs();
  renderJob();
  renderKpis();
  updateCharts();
  if (view) view.setCells(null, cellFilter());
  if (id) {
    try { await refreshSelected(true); } catch (e) { if (!isGone(e, id)) showError(e, 'Loading the job'); }
    if (state.job) await loadDomain(state.job);
    try { await refreshCells(true); } catch (e) { showError(e, 'Loading cells'); }
  }
}

// The same id can name another job later: a restarted daemon numbers its jobs
// from j1 again (and --demo always creates j1). The held series then belongs
// to the old job, and `since` its last time would skip the new job's samples.
// A job is another one when its creation time differs, or when its time or
// step count went back (neither can for one job).
function isOtherJob(j) {
  const held = state.statsOf;
  if (!held) return false;
  const created = j.created ?? null;
  if (held.created !== null && created !== null && String(created) !== String(held.created)) return true;
  const t = num(j.t), steps = num(j.steps);
  if (t !== null && Number.isFinite(state.stats.lastT) && t < state.stats.lastT - 1e-9) return true;
  if (steps !== null && held.steps !== null && steps < held.steps) return true;
  return false;
}

/** Drops the held series and cells of the selected job (see isOtherJob). */
function forgetHeldJob() {
  state.stats = freshStats();
  state.statsJobT = null;
  state.statsOf = null;
  state.cellsDoc = null; state.cellsT = null; state.cellsAt = 0;
  resetCharts();
  updateSeriesSelect();
  updateCharts();
  renderKpis();
  if (view) view.setCells(null, cellFilter());
}

async function refreshSelected(force = false) {
  const id = state.selected;
  if (!id) return;
  let j;
  try {
    j = await api.job(id);
  } catch (e) {
    if (e instanceof StratumError && e.status === 404) {
      if (id === state.selected) {
        toast('info', `Job ${id} is gone`, 'It was deleted or the daemon restarted.', { ttl: 5000 });
        await select(null);
      }
      return;
    }
    throw e;
  }
  if (id !== state.selected) return;
  const replaced = isOtherJob(j);
  if (replaced) {
    forgetHeldJob();
    toast('info', `Job ${id} was replaced`, 'A new job has this id (the daemon restarted); its statistics are loaded from the start.', { ttl: 5000 });
  }
  state.job = j;
  if (!state.statsOf) state.statsOf = { created: j.created ?? null, steps: null };
  const steps = num(j.steps);
  if (steps !== null) state.statsOf.steps = steps;
  renderJob();
  if (replaced) await loadDomain(j);
  const t = num(j.t);
  if (force || replaced || j.state === 'running' || t !== state.statsJobT) {
    const stats = state.stats;
    const since = Number.isFinite(stats.lastT) ? stats.lastT : undefined;
    let doc;
    try {
      doc = await api.stats(id, { since });
    } catch (e) {
      if (isGone(e, id)) return; // deleted between api.job and api.stats
      throw e;
    }
    if (id !== state.selected || stats !== state.stats) return;
    const lt = num(doc?.latest?.t);
    if (lt !== null && Number.isFinite(stats.lastT) && lt < stats.lastT - 1e-9) {
      // Replaced between api.job and api.stats: start over on the next poll.
      forgetHeldJob();
      return;
    }
    mergeStats(doc);
    state.statsJobT = t;
    updateSeriesSelect();
    updateCharts();
    renderKpis();
  }
}

async function refreshJobs() {
  state.jobs = await api.jobs();
  if (!Array.isArray(state.jobs)) state.jobs = [];
  renderJobs();
}

async function refreshSnapshots() {
  try {
    const s = await api.snapshots();
    state.snapshots = Array.isArray(s) ? s : [];
  } catch (e) {
    if (!(e instanceof StratumError && (e.status === 404 || e.status === 405))) throw e;
    state.snapshots = [];
  }
  renderSnapshots();
}

// GET /health needs no token even when the daemon runs with --token, so an
// authenticated call (GET /jobs) tells whether this page's token is accepted.
async function refreshHealth() {
  const box = $('health');
  const show = (cls, text) => { box.className = `health ${cls}`; $('health-text').textContent = text; };
  const tokenProblem = () => (api.token ? 'token wrong' : 'token required');
  let h;
  try {
    h = await api.health();
  } catch (e) {
    if (e instanceof StratumError && e.status === 401) show('auth', tokenProblem());
    else show('down', 'daemon unreachable');
    return;
  }
  try {
    await api.jobs();
  } catch (e) {
    if (e instanceof StratumError && e.status === 401) { show('auth', tokenProblem()); return; }
    // Any other failure of GET /jobs is reported by the poll; the daemon answers.
  }
  show('up', `${h.status || 'ok'}${h.version ? ` · v${String(h.version).replace(/^v/, '')}` : ''}${h.jobs !== undefined ? ` · ${fmt(typeof h.jobs === 'object' ? h.jobs.count ?? h.jobs.total : h.jobs)} jobs` : ''}`);
}

// ---------------------------------------------------------------------------
// Polling
// ---------------------------------------------------------------------------
let polling = false;
async function poll() {
  if (polling) return;
  polling = true;
  try {
    await refreshJobs();
    await refreshSelected();
    await refreshCells();
    if (state.pollErrorKey) { state.pollErrorKey = null; refreshHealth(); }
  } catch (e) {
    // Report a failing poll once, not every second.
    const key = e instanceof StratumError ? `${e.status}:${e.code}` : String(e);
    if (key !== state.pollErrorKey) {
      state.pollErrorKey = key;
      showError(e, 'Updating');
      refreshHealth();
    }
  } finally {
    polling = false;
  }
}

// ---------------------------------------------------------------------------
// Actions
// ---------------------------------------------------------------------------
/** "a.b=1" lines (or a JSON object) -> {"a.b": 1}. Values are JSON when they parse. */
function parseOverrides(text) {
  const src = text.trim();
  if (!src) return undefined;
  if (src.startsWith('{')) return JSON.parse(src);
  const out = {};
  for (const raw of src.split('\n')) {
    const line = raw.trim();
    if (!line || line.startsWith('#')) continue;
    const eq = line.indexOf('=');
    if (eq < 1) throw new Error(`"${line}" is not path=value`);
    const k = line.slice(0, eq).trim(), v = line.slice(eq + 1).trim();
    try { out[k] = JSON.parse(v); } catch { out[k] = v; }
  }
  return out;
}

/** Number if the text is one; otherwise the text itself, for the API to judge. */
function numberOrText(text) {
  const s = String(text).trim();
  if (s === '') return undefined;
  return /^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$/.test(s) ? Number(s) : s;
}

async function createJob(ev) {
  ev.preventDefault();
  const body = { scene: $('scene-select').value };
  const seed = numberOrText($('seed').value);
  if (seed !== undefined) body.seed = seed;
  const label = $('label').value.trim();
  if (label) body.label = label;
  try {
    const set = parseOverrides($('overrides').value);
    if (set) body.set = set;
  } catch (e) {
    toast('error', 'Overrides', e.message, { field: 'set' });
    markField('set');
    return;
  }
  const job = await act('Creating job', () => api.createJob(body), $('create-btn'));
  if (!job) return;
  await refreshJobs().catch(() => {});
  if (job.id !== undefined) await select(String(job.id));
  refreshHealth();
}

async function fork(sid, button) {
  const job = await act(`Forking ${sid}`, () => api.createJob({ from_snapshot: sid }), button);
  if (!job) return;
  await refreshJobs().catch(() => {});
  if (job.id !== undefined) await select(String(job.id));
}

function jobAction(what, fn, button, input = null) {
  return async (ev) => {
    ev?.preventDefault?.();
    const id = state.selected;
    if (!id) return;
    const r = await act(what, () => fn(id), button, input);
    if (r !== undefined) {
      try { await refreshSelected(true); } catch (e) { showError(e, 'Updating'); }
    }
    return r;
  };
}

function bindControls() {
  $('create-form').addEventListener('submit', createJob);
  $('run-form').addEventListener('submit', jobAction('Run', (id) => {
    const u = numberOrText($('run-until').value);
    return api.run(id, u === undefined ? {} : { until_hours: u });
  }, $('btn-run')));
  $('btn-pause').addEventListener('click', jobAction('Pause', (id) => api.pause(id), $('btn-pause')));
  $('btn-resume').addEventListener('click', jobAction('Resume', (id) => api.resume(id), $('btn-resume')));
  $('step-form').addEventListener('submit', jobAction('Step', (id) => api.step(id, { hours: numberOrText($('step-hours').value) }), $('btn-step')));
  $('btn-snapshot').addEventListener('click', jobAction('Snapshot', async (id) => {
    const r = await api.snapshot(id);
    toast('ok', `Snapshot ${r.snapshot ?? r.id ?? ''} taken`, r.t !== undefined ? `at t = ${fmtT(r.t)}; fork it from the Snapshots list.` : '', { ttl: 5000 });
    refreshSnapshots().catch(() => {});
    return r;
  }, $('btn-snapshot')));
  $('set-form').addEventListener('submit', jobAction('Set', async (id) => {
    let set;
    try { set = parseOverrides($('set-expr').value); } catch (e) { throw new StratumError(0, 'bad_input', e.message, 'set'); }
    if (!set) throw new StratumError(0, 'bad_input', 'write path=value, e.g. forces.rotational.k_phi=5', 'set');
    const r = await api.set(id, set);
    toast('ok', 'Parameters set', Object.entries(set).map(([k, v]) => `${k} = ${JSON.stringify(v)}`).join(', '), { ttl: 4000 });
    return r ?? {};
  }, $('btn-set'), 'set-expr'));

  // Delete asks for a second click instead of a native dialog.
  const del = $('btn-delete');
  let armed = null;
  del.addEventListener('click', async () => {
    if (!armed) {
      del.classList.add('confirm');
      del.textContent = 'Confirm delete';
      armed = setTimeout(() => { armed = null; del.classList.remove('confirm'); del.textContent = 'Delete'; }, 3000);
      return;
    }
    clearTimeout(armed); armed = null;
    del.classList.remove('confirm'); del.textContent = 'Delete';
    const id = state.selected;
    const r = await act('Delete', () => api.delete(id).then((x) => x ?? {}), del);
    if (r !== undefined) {
      await select(null);
      await refreshJobs().catch(() => {});
    }
  });

  for (const id of ['show-prolif', 'show-diff', 'attached-only'])
    $(id).addEventListener('change', () => { if (view && state.cellsDoc) view.setCells(state.cellsDoc, cellFilter()); });
  $('btn-cells').addEventListener('click', () => act('Loading cells', () => refreshCells(true).then(() => ({})), $('btn-cells')));
  $('btn-reset-view').addEventListener('click', () => view?.resetView());
  $('auto-cells').addEventListener('change', () => refreshCells().catch(() => {}));

  const tok = $('token');
  tok.value = localStorage.getItem(TOKEN_KEY) || '';
  $('token-form').addEventListener('submit', (ev) => {
    ev.preventDefault();
    const v = tok.value.trim();
    if (v) localStorage.setItem(TOKEN_KEY, v); else localStorage.removeItem(TOKEN_KEY);
    api.token = v || null;
    toast('ok', v ? 'Token saved' : 'Token cleared', v ? 'Sent as Authorization: Bearer on every request.' : '', { ttl: 3000 });
    state.pollErrorKey = null;
    refreshHealth();
    loadScenes();
    loadParams();
    poll();
  });

  $('scene-select').addEventListener('change', describeScene);
}

function describeScene() {
  const s = state.scenes.find((x) => x.name === $('scene-select').value);
  $('scene-desc').textContent = s?.description || s?.summary || '';
}

async function loadParams() {
  try {
    const r = await api.get('/params');
    const list = Array.isArray(r) ? r : r?.params || [];
    $('param-paths').replaceChildren(...list.filter((p) => p && p.path && p.type !== 'group').map((p) =>
      el('option', { value: `${p.path}=${p.default !== undefined ? JSON.stringify(p.default) : ''}` }, p.doc || p.type || '')));
  } catch { /* optional: older daemons have no /params */ }
}

async function loadScenes() {
  try {
    const r = await api.scenes();
    const list = Array.isArray(r) ? r : (r?.scenes || r?.presets || (r && typeof r === 'object' ? Object.keys(r) : []));
    state.scenes = list.map((s) => (typeof s === 'string' ? { name: s } : { ...s, name: s.name ?? s.id }));
    const sel = $('scene-select');
    const cur = sel.value;
    sel.replaceChildren(...state.scenes.map((s) => el('option', { value: s.name }, s.name)));
    const pick = state.scenes.find((s) => s.name === cur) || state.scenes.find((s) => s.name === 'paper-base') || state.scenes[0];
    if (pick) sel.value = pick.name;
    describeScene();
  } catch (e) {
    showError(e, 'Loading presets');
  }
}

// ---------------------------------------------------------------------------
// Start
// ---------------------------------------------------------------------------
async function start() {
  window.__stratumStarted = true;
  $('boot').remove();
  if (!window.Chart) {
    await new Promise((r) => window.addEventListener('load', r, { once: true }));
  }
  if (!window.Chart) {
    toast('error', 'Charts unavailable', 'vendor/chart.umd.js did not load; run scripts/web.sh.', { ttl: 0 });
    return;
  }
  setupChartDefaults();
  state.stats = freshStats();
  makeCharts();
  bindControls();
  view = new CellView($('view-box'));
  await view.init();
  window.__stratum = { state, charts, view, api, normalizeHist };
  await Promise.all([refreshHealth(), loadScenes()]);
  loadParams();
  try { await refreshJobs(); } catch (e) { showError(e, 'Listing jobs'); }
  refreshSnapshots().catch(() => {});
  const m = /job=([^&]+)/.exec(location.hash);
  if (m) await select(decodeURIComponent(m[1]));
  else renderJob();
  setInterval(poll, POLL_MS);
  setInterval(refreshHealth, 5000);
  setInterval(() => refreshSnapshots().catch(() => {}), 5000);
  document.body.dataset.ready = '1';
}

start();
