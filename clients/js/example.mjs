#!/usr/bin/env node
// Example: drive a Stratum daemon from Node (>= 18) with clients/js/stratum.js.
//
//   build/stratumd &                                   # listens on 127.0.0.1:8750
//   node clients/js/example.mjs [http://127.0.0.1:8750] [scene] [hours]
//
// STRATUM_URL and STRATUM_TOKEN in the environment are used when set.
// Creates a job from a preset, advances it, prints the headline statistic,
// snapshots it, forks a second job from the snapshot and checks that both
// continue identically, then deletes both.

import { Client, StratumError } from './stratum.js';

const base = process.argv[2] || process.env.STRATUM_URL || 'http://127.0.0.1:8750';
const sceneName = process.argv[3] || 'paper-fill';
const hours = Number(process.argv[4] || 24);
const c = new Client(base, { token: process.env.STRATUM_TOKEN });

async function main() {
  const h = await c.health();
  console.log(`daemon ${h.version ?? '?'} at ${base}: ${h.jobs} job(s)`);

  const job = await c.createJob(sceneName, { seed: 42, label: 'example' });
  console.log(`created job ${job.id} (${job.scene}, state ${job.state})`);

  // Run in the job's own thread and poll until it has paused at the target.
  await c.run(job.id, { until_hours: hours });
  const done = await c.waitFor(job.id, (j) => j.state !== 'running', { timeoutMs: 600000 });
  console.log(`t = ${done.t.toFixed(2)} h after ${done.steps} steps, ${done.cells} cells, ${done.wall_s.toFixed(2)} s wall`);

  const { latest, series } = await c.stats(job.id);
  console.log(`attached proliferative cells: ${latest.attached_prolif} of ${latest.prolif} ` +
    `(${series.t.length} samples; death rate ${latest.death_rate.toExponential(2)} /h)`);

  // Snapshot, fork, and run both on by the same amount: they must agree exactly.
  const snap = await c.snapshot(job.id);
  const fork = await c.createJob({ from_snapshot: snap.snapshot, label: 'example fork' });
  await c.step(job.id, { hours: 2, wait: true });
  await c.step(fork.id, { hours: 2, wait: true });
  const [a, b] = await Promise.all([c.cells(job.id), c.cells(fork.id)]);
  const same = JSON.stringify(a.cells) === JSON.stringify(b.cells);
  console.log(`snapshot ${snap.snapshot} at t = ${snap.t}; fork ${fork.id} ${same ? 'matches' : 'DIFFERS from'} the original 2 h later`);

  // Errors carry the API's status, code and field.
  try {
    await c.createJob(sceneName, { seed: -1 });
  } catch (e) {
    if (!(e instanceof StratumError)) throw e;
    console.log(`as expected: ${e.status} ${e.code} (field ${e.field}): ${e.message}`);
  }

  await c.delete(job.id);
  await c.delete(fork.id);
  return same ? 0 : 1;
}

main().then((rc) => process.exit(rc), (e) => {
  console.error(e instanceof StratumError ? e.toString() : e);
  process.exit(1);
});
