// Minimal TAP-style reporting: every check prints "ok - name" or
// "not ok - name: reason" on stdout (scripts/test.sh counts those lines).
let passed = 0, failed = 0;

const oneLine = (e) => String(e && e.message ? e.message : e).replace(/\s+/g, ' ').slice(0, 400);

/** Runs fn; prints one TAP line. Returns fn's value, or undefined on failure. */
export async function check(name, fn) {
  try {
    const r = await fn();
    passed++;
    console.log(`ok - ${name}`);
    return r === undefined ? true : r;
  } catch (e) {
    failed++;
    console.log(`not ok - ${name}: ${oneLine(e)}`);
    if (process.env.TEST_VERBOSE && e && e.stack) console.error(e.stack);
    return undefined;
  }
}

/** Prints a failing line without running anything (e.g. a prerequisite failed). */
export function fail(name, reason) {
  failed++;
  console.log(`not ok - ${name}: ${reason}`);
}

export function assert(cond, msg) {
  if (!cond) throw new Error(msg || 'assertion failed');
}

export function eq(actual, expected, what = 'value') {
  const a = JSON.stringify(actual), b = JSON.stringify(expected);
  if (a !== b) throw new Error(`${what}: expected ${b}, got ${a}`);
}

/** Expects fn to reject with an error whose fields match `want` (status, code, field...). */
export async function rejects(fn, want) {
  let err = null;
  try { await fn(); } catch (e) { err = e; }
  if (!err) throw new Error(`expected an error ${JSON.stringify(want)}, got success`);
  for (const [k, v] of Object.entries(want)) {
    if (err[k] !== v) throw new Error(`expected ${k} = ${JSON.stringify(v)}, got ${JSON.stringify(err[k])} (${err.message})`);
  }
  return err;
}

export function counts() { return { passed, failed }; }

/** Exit code for the process: non-zero when anything failed or nothing ran. */
export function exitCode() { return failed === 0 && passed > 0 ? 0 : 1; }
