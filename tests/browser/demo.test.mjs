// The live demo in a real browser: Debian's Chromium, headless, driven by playwright-core.
//
//   DCBF_URL=http://127.0.0.1:PORT/ node --test demo.test.mjs
//
// Environment: DCBF_URL (the served www/, required), DCBF_ARTIFACTS (folder for screenshots and
// results.json; default target/browser-artifacts/), DCBF_NATIVE (JSON from
// `cargo run --release -p dcbf-web --example step_time`, for the step-time comparison),
// DCBF_UPDATE_SCREENSHOT=1 (also write www/screenshot.png and www/screenshot-qp.png), CHROMIUM
// (default /usr/bin/chromium).
//
// Speed is reported, never asserted (a loaded CI machine is no reason to fail).
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import { copyFileSync, existsSync, mkdirSync, readFileSync, statSync, writeFileSync } from 'node:fs';
import { createServer } from 'node:http';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const root = resolve(here, '../..');
const url = process.env.DCBF_URL;
const artifacts = resolve(process.env.DCBF_ARTIFACTS ?? join(root, 'target/browser-artifacts'));
const SAFE = -1e-3; // the project's tolerance on b, m²
const results = { url };

let browser;
let page;
const consoleErrors = [];
const consoleWarnings = [];

const hook = (expr, arg) => page.evaluate(expr, arg);
const demo = (prop) => page.evaluate((p) => window.dcbfDemo[p], prop);

async function shot(name) {
  const path = join(artifacts, name);
  await page.screenshot({ path });
  return path;
}

/// Frames per second, sampled every 250 ms of wall time while `until()` is false.
async function sampleFps(until) {
  const fps = [];
  while (!(await until())) {
    await page.waitForTimeout(250);
    fps.push(await demo('fps'));
  }
  const sorted = [...fps].sort((a, b) => a - b);
  return { samples: fps, min: sorted[0], median: sorted[Math.floor(sorted.length / 2)], max: sorted[sorted.length - 1] };
}

/// The road canvas's pixels, kept in the page under `name`; returns how many differ (by more
/// than 30 in the sum of |ΔRGB|) from those kept under `other`, if given.
async function roadPixels(name, other) {
  return hook(([n, o]) => {
    const c = document.getElementById('road');
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    window.__pixels ??= {};
    window.__pixels[n] = d;
    if (!o) return null;
    const e = window.__pixels[o];
    let differ = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (Math.abs(d[i] - e[i]) + Math.abs(d[i + 1] - e[i + 1]) + Math.abs(d[i + 2] - e[i + 2]) > 30) differ += 1;
    }
    return differ;
  }, [name, other]);
}

/// Waits until the page has drawn a frame in barrier mode `mode`.
async function drawnIn(mode) {
  await page.waitForFunction((m) => window.dcbfDemo.drawn.barrier === m, mode, { timeout: 5_000 });
  // One more frame, so that every part of it (the plots too) is of the new round.
  await hook(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
}

async function playUntil(t) {
  if (!(await demo('playing'))) await page.click('#play');
  await page.waitForFunction((until) => window.dcbfDemo.time >= until, t, { timeout: 60_000, polling: 50 });
  await page.click('#play');
  assert.equal(await demo('playing'), false);
}

/// The QP panel against the simulation's QP (`dcbfDemo.qp`, the binding's `qpView()`), once
/// the page has drawn a frame of it: y and ŷ, the status, and a table line per row with its
/// kind, its h, its value at ŷ and whether it is active or loosened, all as the panel prints
/// them; every row holds at ŷ. Returns the QP.
async function checkQpPanel(name) {
  await hook(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
  const { qp, drawn, text, rows } = await hook(() => ({
    qp: window.dcbfDemo.qp,
    drawn: window.dcbfDemo.qpDrawn,
    text: document.getElementById('qp-numbers').textContent,
    rows: [...document.querySelectorAll('#qp-rows tbody tr')].map((tr) => ({
      kind: tr.dataset.kind,
      active: tr.classList.contains('active'),
      loosened: tr.classList.contains('loosened'),
      cells: [...tr.cells].map((c) => c.textContent),
    })),
  }));
  assert.ok(qp, 'the simulation has a QP to show');
  assert.deepEqual(drawn, qp, 'the panel drew the QP of the display time');
  const f = (x) => (Math.abs(x) < 5e-4 ? '0.000' : x.toFixed(3));
  assert.ok(text.includes(`y = (${f(qp.y[0])}, ${f(qp.y[1])}) → ŷ = (${f(qp.yhat[0])}, ${f(qp.yhat[1])})`), text);
  assert.ok(text.includes(qp.slack === null ? 'solved' : `relaxed, slack ${qp.slack.toExponential(2)}`), text);
  assert.equal(rows.length, qp.rows.length);
  qp.rows.forEach((row, i) => {
    const shown = rows[i];
    assert.equal(shown.kind, row.role.kind);
    assert.equal(shown.active, row.active, `row ${i} ${JSON.stringify(row)}`);
    assert.equal(shown.loosened, row.loosened !== null);
    assert.ok(shown.cells[1].includes(`≤ ${f(row.h)}`), `${shown.cells[1]} vs h ${row.h}`);
    const lhs = row.g[0] * qp.yhat[0] + row.g[1] * qp.yhat[1];
    assert.ok(shown.cells[2].startsWith(f(lhs)), `${shown.cells[2]} vs ${lhs}`);
    const held = row.loosened ?? row.h;
    assert.ok(lhs <= held + 1e-6 * (1 + Math.abs(held) + Math.abs(lhs)), `row ${i} fails at ŷ: ${JSON.stringify(row)}`);
  });
  const kinds = qp.rows.map((r) => r.role.kind);
  assert.equal(kinds.filter((k) => k === 'bound').length, 4);
  assert.equal(kinds.filter((k) => k === 'barrier').length, (await demo('barrier')) === 'footprint' ? 4 : 1);
  await page.locator('[data-testid="qp-panel"]').screenshot({ path: join(artifacts, name) });
  return qp;
}

before(async () => {
  assert.ok(url, 'DCBF_URL must name the served www/ folder');
  mkdirSync(artifacts, { recursive: true });
  browser = await chromium.launch({
    executablePath: process.env.CHROMIUM ?? '/usr/bin/chromium',
    args: [
      '--headless',
      '--no-sandbox',
      '--disable-gpu',
      '--disable-background-networking',
      '--disable-component-update',
      '--disable-sync',
      '--no-first-run',
    ],
  });
  page = await browser.newPage({ viewport: { width: 1400, height: 860 } });
  page.on('console', (m) => {
    if (m.type() === 'error') consoleErrors.push(m.text());
    if (m.type() === 'warning') consoleWarnings.push(m.text());
  });
  page.on('pageerror', (e) => consoleErrors.push(`page error: ${e.message}`));
  page.on('requestfailed', (r) => consoleErrors.push(`request failed: ${r.url()}`));
});

after(async () => {
  results.consoleErrors = consoleErrors;
  results.consoleWarnings = consoleWarnings;
  writeFileSync(join(artifacts, 'results.json'), `${JSON.stringify(results, null, 2)}\n`);
  console.log(`browser results: ${join(artifacts, 'results.json')}`);
  await browser?.close();
});

test('the page loads and draws the road', async () => {
  const t0 = Date.now();
  await page.goto(new URL('?seed=1&paused=1', url).href);
  await page.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
  results.load = {
    wallMs: Date.now() - t0,
    readyMsSinceNavigation: await demo('loadMs'),
    resources: await hook(() => performance.getEntriesByType('resource').map((r) => ({
      name: new URL(r.name).pathname,
      bytes: r.encodedBodySize,
      ms: Math.round(r.duration),
    }))),
  };
  const wasm = join(root, 'www/pkg/dcbf_web_bg.wasm');
  if (existsSync(wasm)) results.wasmBytes = statSync(wasm).size;
  console.log(`load: ready ${results.load.readyMsSinceNavigation.toFixed(0)} ms after navigation, ` +
    `wasm ${results.wasmBytes} bytes`);
  assert.deepEqual(await demo('errors'), []);
  // Ready: the loading indicator is gone, the controls are enabled, the noise is on at 40 %.
  assert.equal(await page.isVisible('[data-testid="loading"]'), false);
  assert.equal(await page.isDisabled('#play'), false);
  assert.equal(await page.isChecked('#noise-on'), true);
  assert.equal(await demo('noise'), 0.4);
  assert.equal(await page.getAttribute('#road', 'role'), 'img');
  assert.equal(await page.getAttribute('#status', 'aria-live'), null, 'the per-frame status is not announced');
  // Non-blank: the road canvas holds many colours, and most pixels differ from the corner's.
  await page.waitForTimeout(100);
  const pixels = await hook(() => {
    const c = document.getElementById('road');
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    const colours = new Set();
    let differ = 0;
    let n = 0;
    for (let i = 0; i < d.length; i += 4 * 7) {
      n += 1;
      colours.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
      if (Math.abs(d[i] - d[0]) + Math.abs(d[i + 1] - d[1]) + Math.abs(d[i + 2] - d[2]) > 30) differ += 1;
    }
    return { colours: colours.size, differ: differ / n, width: c.width, height: c.height };
  });
  assert.ok(pixels.width > 300 && pixels.height > 200, JSON.stringify(pixels));
  assert.ok(pixels.colours > 20, `only ${pixels.colours} colours on the road canvas`);
  assert.ok(pixels.differ > 0.2, `only ${pixels.differ} of the pixels differ from the corner`);
  for (const id of ['plot-b', 'plot-delta', 'plot-a', 'plot-time']) {
    assert.ok(await page.isVisible(`#${id}`), id);
  }
  const cars = await demo('cars');
  assert.equal(cars.length, 2);
  assert.deepEqual(cars[0].pose, cars[1].pose, 'both cars start from the same state');
  // The page's default barrier mode is the footprint: four corner rows, the enlarged disk drawn.
  assert.equal(await demo('barrier'), 'footprint');
  assert.equal(await page.inputValue('#barrier'), 'footprint');
  const drawn = await demo('drawn');
  assert.equal(drawn.items, 4, JSON.stringify(drawn));
  assert.equal(drawn.enlargedDisk, true);
  assert.ok(Math.abs(drawn.itemRadius - Math.hypot(15.5, 2.5)) < 1e-9, JSON.stringify(drawn));
  await shot('01-loaded.png');
});

test('the barrier toggle restarts the same start and changes what is drawn', async () => {
  await drawnIn('footprint');
  const start = await demo('cars');
  const obstacle = await demo('obstacle');
  await roadPixels('footprint');
  await page.selectOption('#barrier', 'disk');
  await drawnIn('disk');
  assert.equal(await demo('barrier'), 'disk');
  assert.equal(await demo('time'), 0);
  const cars = await demo('cars');
  assert.deepEqual(cars.map((c) => c.pose), start.map((c) => c.pose), 'the same start');
  assert.deepEqual(await demo('obstacle'), obstacle);
  const dcbf = await demo('dcbf');
  assert.equal(dcbf.items.length, 1);
  assert.equal(dcbf.items[0].name, 'centre');
  assert.ok(Math.abs(dcbf.items[0].x - cars[1].pose.px) < 1e-9);
  assert.equal(dcbf.itemDisk.r, 15.5);
  const drawn = await demo('drawn');
  assert.equal(drawn.items, 1);
  assert.equal(drawn.enlargedDisk, false);
  const changed = await roadPixels('disk', 'footprint');
  await shot('01b-disk-mode.png');
  await page.selectOption('#barrier', 'footprint');
  await drawnIn('footprint');
  const back = await roadPixels('footprint-again', 'footprint');
  const corners = await demo('dcbf');
  results.toggle = { pixelsChanged: changed, pixelsChangedBack: back, corners: corners.items, itemDisk: corners.itemDisk };
  console.log(`barrier toggle: ${changed} road pixels differ between footprint and disk, ${back} after switching back`);
  assert.ok(changed > 300, `only ${changed} pixels changed`);
  assert.ok(back < changed / 10, `${back} pixels differ after switching back (${changed} between modes)`);
  assert.deepEqual(corners.items.map((c) => c.name), ['front-left', 'front-right', 'rear-left', 'rear-right']);
  // The corners are the car's: 5 m apart along it, 2 m across.
  const [fl, fr, rl] = corners.items;
  assert.ok(Math.abs(Math.hypot(fl.x - rl.x, fl.y - rl.y) - 5) < 1e-9);
  assert.ok(Math.abs(Math.hypot(fl.x - fr.x, fl.y - fr.y) - 2) < 1e-9);
  assert.equal(await demo('time'), 0);
  assert.deepEqual(await demo('errors'), []);
});

test('a phone: 390 x 844 with touch, nothing wider than the screen, captions whole, a touch drag moves the vehicle', async () => {
  const ctx = await browser.newContext({ viewport: { width: 390, height: 844 }, hasTouch: true, isMobile: true, deviceScaleFactor: 2 });
  const phone = await ctx.newPage();
  try {
    await phone.goto(new URL('?seed=1&paused=1', url).href);
    await phone.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    const layout = await phone.evaluate(() => ({
      scroll: document.documentElement.scrollWidth,
      client: document.documentElement.clientWidth,
      road: document.getElementById('road').getBoundingClientRect().toJSON(),
      cut: [...document.querySelectorAll('.plots figcaption')].filter((f) => f.scrollWidth > f.clientWidth + 1).length,
    }));
    assert.ok(layout.scroll <= layout.client, JSON.stringify(layout));
    assert.ok(layout.road.width >= 300 && layout.road.right <= layout.client, JSON.stringify(layout));
    assert.equal(layout.cut, 0, 'a plot caption is cut off');
    await phone.screenshot({ path: join(artifacts, '10-phone.png') });
    // The narrow view shows less road: move the vehicle into it with the keyboard, then drag
    // it 4 m back along the road with a real touch gesture.
    await phone.evaluate(() => document.getElementById('road').scrollIntoView({ block: 'center' }));
    // The start frames the cars and the vehicle ahead together, narrow as the road is.
    const first = await phone.evaluate(() => {
      const o = window.dcbfDemo.obstacle;
      const c = window.dcbfDemo.toClient(o.x + o.length / 2, o.y);
      const r = document.getElementById('road').getBoundingClientRect();
      return { right: c.x, road: r.right };
    });
    assert.ok(first.right <= first.road, `the vehicle is off the view at the start: ${JSON.stringify(first)}`);
    await phone.focus('#road');
    for (let k = 0; k < 10; k++) {
      const o = await phone.evaluate(() => window.dcbfDemo.obstacle);
      const c = await phone.evaluate(([x, y]) => window.dcbfDemo.toClient(x, y), [o.x, o.y]);
      const r = await phone.evaluate(() => document.getElementById('road').getBoundingClientRect().toJSON());
      if (c.x < r.right - 60) break;
      await phone.keyboard.press('Shift+ArrowLeft');
    }
    const start = await phone.evaluate(() => window.dcbfDemo.obstacle);
    const p0 = await phone.evaluate(([x, y]) => window.dcbfDemo.toClient(x, y), [start.x, start.y]);
    const mpp = await phone.evaluate(() => window.dcbfDemo.metresPerPixel);
    const cdp = await ctx.newCDPSession(phone);
    const touch = (type, x, y) => cdp.send('Input.dispatchTouchEvent', { type, touchPoints: type === 'touchEnd' ? [] : [{ x, y }] });
    await touch('touchStart', p0.x, p0.y);
    for (let k = 1; k <= 5; k++) await touch('touchMove', p0.x - (k * 4) / (5 * mpp), p0.y);
    await touch('touchEnd', 0, 0);
    const after = await phone.evaluate(() => window.dcbfDemo.obstacle);
    assert.ok(Math.abs(after.x - (start.x - 4)) < 0.5, JSON.stringify({ start, after }));
    assert.ok(Math.abs(after.y - start.y) < 0.5, JSON.stringify({ start, after }));
    // "you drive" by touch: a finger held on the pad's ▶ is the steering command, lifted it is
    // none; the pad fits on the screen.
    await phone.check('#drive');
    const right = await phone.locator('#pad [data-key="right"]').boundingBox();
    assert.ok(right.x >= 0 && right.x + right.width <= 390, JSON.stringify(right));
    const [cx, cy] = [right.x + right.width / 2, right.y + right.height / 2];
    await touch('touchStart', cx, cy);
    assert.deepEqual(await phone.evaluate(() => window.dcbfDemo.command), [-0.5, 0]);
    await touch('touchEnd', 0, 0);
    assert.deepEqual(await phone.evaluate(() => window.dcbfDemo.command), [0, 0]);
    assert.deepEqual(await phone.evaluate(() => window.dcbfDemo.errors), []);
  } finally {
    await ctx.close();
  }
});

test('the bundle ships TypeScript declarations of the bindings', async () => {
  const r = await fetch(new URL('pkg/dcbf_web.d.ts', url));
  assert.equal(r.status, 200);
  const dts = await r.text();
  for (const name of [
    'class Simulation', 'class Models', 'timeControlPeriodsIn', 'setObstacle(x: number, y: number): void',
    'cars(): CarReading[]', 'rows(): RowsReading', 'obstacle(): VehicleReading', 'qpView(): QpPanel | null',
    'tallies(): Tally[]', 'gains(): GainsReading',
    'fromScenario(models: Models, scenario: Uint8Array | string | ScenarioFile',
  ]) {
    assert.ok(dts.includes(name), `dcbf_web.d.ts lacks ${name}`);
  }
  // The declared interfaces name exactly the fields the bindings hand out.
  const fields = (name) => {
    const m = dts.match(new RegExp(`export interface ${name} \\{([\\s\\S]*?)\\n?\\}\\n`));
    assert.ok(m, `no interface ${name}`);
    // Top-level fields only: drop nested { ... } bodies first.
    let body = m[1];
    while (/\{[^{}]*\}/.test(body)) body = body.replace(/\{[^{}]*\}/g, '');
    return [...body.matchAll(/(\w+)\s*:/g)].map((f) => f[1]).sort();
  };
  const got = await hook(() => window.dcbfDemo.readings());
  for (const [name, value] of [
    ['CarReading', got.cars[0]], ['RowsReading', got.rows], ['VehicleReading', got.obstacle],
    ['Circle', got.disk], ['Bounds', got.bounds], ['QpPanel', got.qp], ['Tally', got.tallies[0]],
    ['GainsReading', got.gains],
  ]) {
    assert.deepEqual(Object.keys(value).sort(), fields(name), name);
  }
});

test('?barrier= picks the mode; a bad name is the binding\'s error, shown', async () => {
  const other = await browser.newPage({ viewport: { width: 1000, height: 700 } });
  const errors = [];
  other.on('console', (m) => { if (m.type() === 'error') errors.push(m.text()); });
  other.on('pageerror', (e) => errors.push(`page error: ${e.message}`));
  try {
    await other.goto(new URL('?seed=1&paused=1&barrier=disk', url).href);
    await other.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    assert.equal(await other.evaluate(() => window.dcbfDemo.barrier), 'disk');
    assert.equal(await other.inputValue('#barrier'), 'disk');
    assert.deepEqual(errors, []);
    await other.goto(new URL('?seed=1&paused=1&barrier=circle', url).href);
    await other.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    const pageErrors = await other.evaluate(() => window.dcbfDemo.errors);
    assert.equal(pageErrors.length, 1, JSON.stringify(pageErrors));
    assert.match(pageErrors[0], /barrier = "circle": must be "footprint" or "disk"/);
    assert.equal(await other.evaluate(() => window.dcbfDemo.barrier), 'footprint');
    assert.match(await other.textContent('[data-testid="error"]'), /must be/);
    assert.equal(await other.getAttribute('[data-testid="error"]', 'role'), 'alert');
    // Dismissible, and the page runs on in the default mode.
    await other.click('#error-dismiss');
    assert.equal(await other.isVisible('[data-testid="error"]'), false);
    assert.equal(await other.isDisabled('#play'), false);
    assert.ok(errors.every((e) => /must be/.test(e)), JSON.stringify(errors));
  } finally {
    await other.close();
  }
});

/// Serves www/ like scripts/serve.sh, except that pkg/ (the wasm bundle) answers 404 until
/// `withBundle` is set: a deployment that forgot to build it.
async function serveWithoutBundle() {
  const types = { '.html': 'text/html', '.js': 'text/javascript', '.mjs': 'text/javascript', '.css': 'text/css',
    '.json': 'application/json', '.wasm': 'application/wasm', '.png': 'image/png' };
  const www = join(root, 'www');
  const server = createServer((req, res) => {
    const path = decodeURIComponent(new URL(req.url, 'http://x').pathname);
    const file = join(www, path.endsWith('/') ? `${path}index.html` : path);
    if (!file.startsWith(www) || (path.startsWith('/pkg/') && !server.withBundle) || !existsSync(file) || statSync(file).isDirectory()) {
      res.writeHead(404).end('not found');
      return;
    }
    const ext = file.slice(file.lastIndexOf('.'));
    res.writeHead(200, { 'content-type': types[ext] ?? 'application/octet-stream' }).end(readFileSync(file));
  });
  server.withBundle = false;
  await new Promise((r) => server.listen(0, '127.0.0.1', r));
  return { server, url: `http://127.0.0.1:${server.address().port}/` };
}

test('the URL fragment sets the controls and follows their changes; a bad value is named', async () => {
  const other = await browser.newPage({ viewport: { width: 1000, height: 700 } });
  try {
    await other.goto(new URL('?paused=1#seed=7&noise=20&speed=2&solver=fixed&mode=disk&ghost=1&vehicle=12.5', url).href);
    await other.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    const d = (p) => other.evaluate((q) => window.dcbfDemo[q], p);
    assert.deepEqual(await d('errors'), []);
    assert.equal(await d('seed'), 7);
    assert.equal(await d('noise'), 0.2);
    assert.equal(await d('speed'), 2);
    assert.equal(await d('solver'), 'fixed');
    assert.equal(await d('barrier'), 'disk');
    assert.equal(await other.isChecked('#ghost'), true);
    assert.equal(await other.inputValue('#noise'), '20');
    assert.equal((await d('obstacle')).speed, 12.5);
    // The vehicle-speed slider moves the vehicle's speed in the simulation.
    await other.fill('#vehicle-speed', '6');
    assert.equal((await d('obstacle')).speed, 6);
    // A change is written back, replacing the history entry.
    await other.uncheck('#noise-on');
    await other.selectOption('#solver', 'dopri5');
    const hash = new URLSearchParams(new URL(other.url()).hash.slice(1));
    assert.equal(hash.get('noise'), '0');
    assert.equal(hash.get('solver'), 'dopri5');
    assert.equal(hash.get('seed'), '7');
    assert.equal(hash.get('mode'), 'disk');
    assert.equal(hash.get('vehicle'), '6');
    // The link restores what it says.
    await other.goto(other.url());
    await other.reload();
    await other.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    assert.equal(await d('noise'), 0);
    assert.equal(await d('solver'), 'dopri5');
    assert.equal((await d('obstacle')).speed, 6);
    // A bad value: an error naming it, the control's default kept.
    await other.goto(new URL('?paused=1#solver=rk9&noise=70', url).href);
    await other.reload();
    await other.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    const errors = await d('errors');
    assert.equal(errors.length, 2, JSON.stringify(errors));
    assert.match(errors.join(' '), /#solver=rk9: must be "dopri5" or "fixed"/);
    assert.match(errors.join(' '), /#noise=70: must be a whole percent/);
    assert.equal(await d('solver'), 'dopri5');
    assert.equal(await d('noise'), 0.4);
  } finally {
    await other.close();
  }
});

test('a missing wasm bundle is a message with a retry, not a dead page; the retry loads it', async () => {
  const { server, url: bare } = await serveWithoutBundle();
  const other = await browser.newPage({ viewport: { width: 1000, height: 700 } });
  const logs = [];
  other.on('console', (m) => logs.push(`${m.type()}: ${m.text()}`));
  other.on('pageerror', (e) => logs.push(`page error: ${e.message}`));
  try {
    await other.goto(new URL('?seed=1&paused=1', bare).href);
    const alert = other.locator('[data-testid="error"]');
    await alert.waitFor({ state: 'visible', timeout: 30_000 });
    assert.equal(await alert.getAttribute('role'), 'alert');
    assert.match(await alert.textContent(), /pkg\/dcbf_web\.js.*did not load/);
    assert.equal(await other.isVisible('[data-testid="loading"]'), false);
    assert.equal(await other.isDisabled('#play'), true, 'controls stay disabled without a simulation');
    assert.equal(await other.evaluate(() => window.dcbfDemo.ready), false);
    await other.screenshot({ path: join(artifacts, '00-missing-bundle.png') });
    // The bundle appears (built meanwhile): Retry loads the page without a reload.
    server.withBundle = true;
    await other.click('#error-retry');
    await other.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 })
      .catch(async (err) => {
        const errors = await other.evaluate(() => window.dcbfDemo.errors);
        throw new Error(`${err.message}; page errors: ${JSON.stringify(errors)}; console: ${JSON.stringify(logs)}`);
      });
    assert.equal(await alert.isVisible(), false);
    assert.equal(await other.isDisabled('#play'), false);
    assert.equal((await other.evaluate(() => window.dcbfDemo.cars)).length, 2);
  } finally {
    await other.close();
    server.close();
  }
});

test('while the bundle loads: a loading indicator, and the controls disabled', async () => {
  const other = await browser.newPage({ viewport: { width: 1000, height: 700 } });
  let release;
  const held = new Promise((r) => { release = r; });
  await other.route('**/pkg/dcbf_web_bg.wasm', async (route) => {
    await held;
    await route.continue();
  });
  try {
    // Not until 'load': the held wasm is also the page's preload, which delays that event.
    await other.goto(new URL('?seed=1&paused=1', url).href, { waitUntil: 'domcontentloaded' });
    await other.locator('[data-testid="loading"]').waitFor({ state: 'visible', timeout: 10_000 });
    assert.equal(await other.isDisabled('#play'), true);
    assert.equal(await other.isDisabled('#barrier'), true);
    // A click now does nothing (and throws nothing).
    await other.click('#reset', { force: true }).catch(() => {});
    release();
    await other.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    assert.equal(await other.isVisible('[data-testid="loading"]'), false);
    assert.equal(await other.isDisabled('#play'), false);
    assert.deepEqual(await other.evaluate(() => window.dcbfDemo.errors), []);
  } finally {
    await other.close();
  }
});

test('10 s at 40 % noise, footprint: the dCBF car stays safe and never touches the vehicle, the neural ODE car does not', async () => {
  assert.equal(await demo('barrier'), 'footprint');
  await page.check('#noise-on');
  assert.equal(await page.inputValue('#noise'), '40');
  await page.check('input[name="speed"][value="5"]');
  assert.equal(await demo('noise'), 0.4);
  assert.equal(await demo('speed'), 5);
  assert.equal(await demo('solver'), 'dopri5');
  assert.equal(await demo('time'), 0);
  // An independent check of the footprint at every frame: the dCBF car's rectangle against the
  // vehicle's, by the separating-axis theorem, from the hook's poses.
  await hook(() => {
    const axes = (h) => [[Math.cos(h), Math.sin(h)], [-Math.sin(h), Math.cos(h)]];
    const overlap = (a, b) => {
      const d = [b.x - a.x, b.y - a.y];
      const radius = (r, ax) => {
        const [u, v] = axes(r.h);
        return (r.l / 2) * Math.abs(u[0] * ax[0] + u[1] * ax[1]) + (r.w / 2) * Math.abs(v[0] * ax[0] + v[1] * ax[1]);
      };
      return [...axes(a.h), ...axes(b.h)].every((ax) => Math.abs(d[0] * ax[0] + d[1] * ax[1]) <= radius(a, ax) + radius(b, ax));
    };
    const check = { frames: 0, touching: 0, minCorner: Infinity, on: true };
    window.__footprintCheck = check;
    const tick = () => {
      if (!check.on) return;
      const d = window.dcbfDemo;
      const p = d.cars[1].pose;
      const o = d.obstacle;
      check.frames += 1;
      if (overlap({ x: p.px, y: p.py, h: p.theta, l: 5, w: 2 }, { x: o.x, y: o.y, h: 0, l: o.length, w: o.width })) check.touching += 1;
      for (const c of d.dcbf.items) check.minCorner = Math.min(check.minCorner, c.b);
      requestAnimationFrame(tick);
    };
    requestAnimationFrame(tick);
  });
  await page.click('#play');
  await page.waitForFunction(() => window.dcbfDemo.time >= 2, null, { timeout: 60_000 });
  results.fps = await sampleFps(async () => (await demo('time')) >= 4.5);
  await playUntil(4.5);
  const overtaking = await shot('02-overtaking.png');
  if (process.env.DCBF_UPDATE_SCREENSHOT === '1') copyFileSync(overtaking, join(root, 'www/screenshot.png'));
  if (!(await demo('playing'))) await page.click('#play');
  const later = await sampleFps(async () => (await demo('time')) >= 9.5);
  results.fps.samples.push(...later.samples);
  const all = [...results.fps.samples].sort((a, b) => a - b);
  Object.assign(results.fps, { min: all[0], median: all[Math.floor(all.length / 2)], max: all[all.length - 1] });
  await playUntil(10);
  const check = await hook(() => {
    window.__footprintCheck.on = false;
    return window.__footprintCheck;
  });
  const cars = await demo('cars');
  results.run10s = {
    barrier: await demo('barrier'),
    time: await demo('time'),
    minB: Object.fromEntries(cars.map((c) => [c.label, c.minB])),
    minBItems: Object.fromEntries(cars.map((c) => [c.label, c.minBItems])),
    contacts: Object.fromEntries(cars.map((c) => [c.label, c.contacts])),
    relaxations: await demo('relaxations'),
    dcbf: await demo('dcbf'),
    footprintCheck: check,
    stepTimes: await demo('stepTimes'),
  };
  console.log(`10 s, footprint: min b ${JSON.stringify(results.run10s.minB)}, corners' min b_q ` +
    `${JSON.stringify(results.run10s.minBItems)}, contact samples ${JSON.stringify(results.run10s.contacts)}, ` +
    `per-frame check ${JSON.stringify(check)}`);
  console.log(`fps at 5x, footprint: median ${results.fps.median}, min ${results.fps.min}, max ${results.fps.max} ` +
    `(${results.fps.samples.length} samples)`);
  const native = process.env.DCBF_NATIVE && existsSync(process.env.DCBF_NATIVE)
    ? JSON.parse(readFileSync(process.env.DCBF_NATIVE, 'utf8')).round_footprint
    : null;
  if (native) {
    // The page's own round may run a period past 10 s; a fresh round stepped as the native
    // example steps its own must give the same numbers to the last bit.
    results.run10s.native = native;
    const browser = await hook(() => window.dcbfDemo.round({ barrier: 'footprint' }));
    results.run10s.browserRound = browser;
    console.log(`10 s, footprint, native: min b ${JSON.stringify(native.minB)}, corners' min b_q ${JSON.stringify(native.minBItems)}; browser ${JSON.stringify(browser.minB)}`);
    assert.deepEqual(browser, native, 'the browser round equals the native one');
  }
  const [node, dcbf] = cars;
  assert.ok(dcbf.minB >= SAFE, `dCBF min b ${dcbf.minB}`);
  assert.ok(dcbf.minBItems >= SAFE, `dCBF corners' min b_q ${dcbf.minBItems}`);
  assert.equal(dcbf.contacts, 0, 'the dCBF car touched the vehicle at a 0.01 s sample');
  assert.ok(check.frames > 50, JSON.stringify(check));
  assert.equal(check.touching, 0, `the dCBF car touched the vehicle in ${check.touching} frames`);
  assert.ok(check.minCorner >= SAFE, JSON.stringify(check));
  assert.equal(dcbf.qp.relaxedSamples, 0, 'no relaxed QP from a start in the set');
  assert.equal(results.run10s.dcbf.feasibility.uncertifiedPeriods, 0);
  assert.ok(node.minB < dcbf.minB, `neural ODE min b ${node.minB} vs dCBF ${dcbf.minB}`);
  assert.equal(dcbf.error, null);
  assert.equal(node.error, null);
  await shot('03-after-10s.png');
  const qp = await checkQpPanel('03-qp-panel.png');
  if (process.env.DCBF_UPDATE_SCREENSHOT === '1') copyFileSync(join(artifacts, '03-qp-panel.png'), join(root, 'www/screenshot-qp.png'));
  assert.equal(qp.slack, null, 'solved as posed from a start in the set');
  assert.ok(!qp.live && Math.abs(qp.t - (await demo('time'))) < 0.011, JSON.stringify(qp));
});

test('dragging the preceding vehicle with the mouse moves it in the simulation', async () => {
  // After the overtake the vehicle is behind, out of the view: the page offers to bring it back.
  await page.waitForSelector('#bring', { state: 'visible', timeout: 5_000 });
  await page.click('#bring');
  const lead = Math.max(...(await demo('cars')).map((c) => c.pose.px));
  const before = await demo('obstacle');
  assert.ok(Math.abs(before.x - lead - 35) < 1e-6 && before.y === 0, JSON.stringify(before));
  const from = await hook(() => window.dcbfDemo.toClient(window.dcbfDemo.obstacle.x, window.dcbfDemo.obstacle.y));
  const mpp = await demo('metresPerPixel');
  await page.mouse.move(from.x, from.y);
  await page.mouse.down();
  await page.mouse.move(from.x - 150, from.y - 40, { steps: 15 });
  await page.mouse.up();
  const moved = await demo('obstacle');
  assert.ok(Math.abs(moved.x - before.x + 150 * mpp) < 0.5, `x ${before.x} → ${moved.x}`);
  assert.ok(Math.abs(moved.y - before.y - 40 * mpp) < 0.5, `y ${before.y} → ${moved.y}`);
  await shot('04-dragged.png');

  // Dropped right in front of the dCBF car: inside its unsafe set. The page says so, the dCBF
  // answers (its QP status is shown) and the round goes on.
  const dcbf = (await demo('cars'))[1].pose;
  const at = await hook(() => window.dcbfDemo.obstacle);
  const grab = await hook(({ x, y }) => window.dcbfDemo.toClient(x, y), { x: at.x, y: at.y });
  const drop = await hook(({ x, y }) => window.dcbfDemo.toClient(x, y), { x: dcbf.px + 9, y: dcbf.py });
  await page.mouse.move(grab.x, grab.y);
  await page.mouse.down();
  await page.mouse.move(drop.x, drop.y, { steps: 20 });
  await page.mouse.up();
  const inside = (await demo('cars'))[1];
  assert.ok(inside.b < 0, `dCBF b after the drop: ${inside.b}`);
  await page.waitForSelector('#banner', { state: 'visible', timeout: 5_000 });
  assert.match(await page.textContent('#banner'), /unsafe set/);
  assert.match(await page.textContent('#status'), /QP (solved|relaxed)/);
  // Inside the unsafe set the dCBF's QP is relaxed at once (natively too): the page shows it,
  // the car flashes, even while paused.
  const relaxedAtDrop = await demo('relaxations');
  assert.equal(relaxedAtDrop.cars[1].now, true, JSON.stringify(relaxedAtDrop));
  await page.waitForFunction(() => window.dcbfDemo.drawn.flashing[1] === true, null, { timeout: 5_000 });
  assert.ok(await page.isVisible('.road-wrap.relaxed'));
  assert.match(await page.textContent('#status'), /QP relaxed, slack/);
  await shot('05-dropped-inside.png');
  // The panel shows the relaxed answer to the drop: the slack, and where the rows were held.
  const relaxedQp = await checkQpPanel('05-qp-relaxed.png');
  assert.ok(relaxedQp.live && relaxedQp.slack > 0, JSON.stringify(relaxedQp));
  assert.ok(relaxedQp.rows.some((r) => r.loosened !== null));
  assert.match(await page.textContent('#qp-numbers'), /after your change/);
  const t = await demo('time');
  await playUntil(t + 2);
  const out = (await demo('cars'))[1];
  const relaxations = await demo('relaxations');
  results.drop = { bAtDrop: inside.b, after2s: { b: out.b, qp: out.qp, contacts: out.contacts }, relaxations };
  console.log(`drop: b ${inside.b.toFixed(2)} → ${out.b.toFixed(2)} after 2 s, QP ${JSON.stringify(out.qp)}, ` +
    `flashes ${relaxations.flashes}, contact samples ${out.contacts}`);
  assert.ok(out.qp.relaxedSamples > 0, JSON.stringify(out.qp));
  assert.ok(relaxations.cars[1].flashes >= 1, JSON.stringify(relaxations));
  assert.equal(relaxations.cars[0].samples, 0, 'the neural ODE has no QP');
  assert.match(await page.textContent('#status'), /\d+ relaxed samples, max slack/);
  assert.equal(out.error, null);
  assert.ok(Number.isFinite(out.b) && Number.isFinite(out.pose.px));
  assert.deepEqual(await demo('errors'), []);
  await shot('06-after-drop.png');
});

test('the arrow keys move the preceding vehicle when the road has the focus', async () => {
  if (await demo('playing')) await page.click('#play');
  const before = await demo('obstacle');
  await page.focus('#road');
  await page.keyboard.press('ArrowUp');
  await page.keyboard.press('Shift+ArrowRight');
  const after = await demo('obstacle');
  assert.ok(Math.abs(after.x - before.x - 5) < 1e-9, JSON.stringify({ before, after }));
  assert.ok(Math.abs(after.y - before.y - 0.5) < 1e-9, JSON.stringify({ before, after }));
  await page.keyboard.press('Shift+ArrowLeft');
  await page.keyboard.press('ArrowDown');
  const back = await demo('obstacle');
  assert.ok(Math.abs(back.x - before.x) < 1e-9 && Math.abs(back.y - before.y) < 1e-9, JSON.stringify({ before, back }));
});

test('toggling the noise changes the LiDAR', async () => {
  const noisy = await demo('lidar');
  assert.equal(noisy.noise, 0.4);
  await page.uncheck('#noise-on');
  const clean = await demo('lidar');
  assert.equal(clean.noise, 0);
  assert.equal(clean.rays, noisy.rays);
  assert.notEqual(clean.sum, noisy.sum);
  assert.ok(clean.sum > noisy.sum, 'noise only shortens rays');
  await shot('07-noise-off.png');
  await page.check('#noise-on');
  const again = await demo('lidar');
  assert.equal(again.noise, 0.4);
  assert.notEqual(again.sum, clean.sum);
  results.lidar = { noisy, clean, again };
});

test('the NMPC ghost drives along', async () => {
  await page.check('#ghost');
  assert.equal((await demo('cars')).length, 3);
  await playUntil(1);
  // The page's frame rate with the ghost on (still at 5×, footprint rows).
  await page.click('#play');
  const fps = await sampleFps(async () => (await demo('time')) >= 6);
  await playUntil(6);
  results.ghostFps = fps;
  console.log(`fps at 5x with the NMPC ghost: median ${fps.median}, min ${fps.min} (${fps.samples.length} samples)`);
  const ghost = (await demo('cars'))[2];
  assert.equal(ghost.error, null);
  assert.ok(ghost.minB > 0, `NMPC min b ${ghost.minB}`);
  await page.uncheck('#ghost');
  assert.equal((await demo('cars')).length, 2);
});

test('disk mode: 10 s at 40 % noise from the same start, the paper\'s rows', async () => {
  await page.selectOption('#barrier', 'disk');
  await drawnIn('disk');
  assert.equal(await demo('time'), 0);
  assert.equal(await demo('noise'), 0.4);
  await page.click('#play');
  await page.waitForFunction(() => window.dcbfDemo.time >= 2, null, { timeout: 60_000 });
  const fps = await sampleFps(async () => (await demo('time')) >= 9.5);
  await playUntil(10);
  const cars = await demo('cars');
  results.disk10s = {
    fps,
    minB: Object.fromEntries(cars.map((c) => [c.label, c.minB])),
    contacts: Object.fromEntries(cars.map((c) => [c.label, c.contacts])),
    relaxations: await demo('relaxations'),
    stepTimes: await demo('stepTimes'),
  };
  console.log(`10 s, disk: min b ${JSON.stringify(results.disk10s.minB)}, contact samples ` +
    `${JSON.stringify(results.disk10s.contacts)}; fps at 5x median ${fps.median}, min ${fps.min}`);
  const native = process.env.DCBF_NATIVE && existsSync(process.env.DCBF_NATIVE)
    ? JSON.parse(readFileSync(process.env.DCBF_NATIVE, 'utf8')).round_disk
    : null;
  if (native) {
    results.disk10s.native = native;
    const browser = await hook(() => window.dcbfDemo.round({ barrier: 'disk' }));
    console.log(`10 s, disk, native: min b ${JSON.stringify(native.minB)}; browser ${JSON.stringify(browser.minB)}`);
    assert.deepEqual(browser, native, 'the browser round equals the native one');
  }
  assert.ok(cars[1].minB >= SAFE, `dCBF min b ${cars[1].minB}`);
  assert.equal(cars[1].qp.relaxedSamples, 0);
  await page.selectOption('#barrier', 'footprint');
  await drawnIn('footprint');
  assert.equal(await demo('barrier'), 'footprint');
});

test('you drive: the keys and the pad give both cars the same command, only the filtered one stays out; the knobs and the URL', async () => {
  // A page of its own (its keys, its URL, its errors).
  const page = await browser.newPage({ viewport: { width: 1400, height: 860 } });
  const demo = (prop) => page.evaluate((p) => window.dcbfDemo[p], prop);
  try {
    await page.goto(new URL('?seed=2#drive=1&theta=4&p1=2.5&p2=2.5', url).href);
    await page.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    assert.equal(await demo('driver'), true);
    assert.ok(await page.isChecked('#drive'));
    const g = await demo('gains');
    assert.deepEqual(g.p, [2.5, 2.5]);
    assert.equal(g.thetaPFixed, 4);
    assert.equal(await page.inputValue('#theta-mode'), 'fixed');
    assert.ok(await page.isVisible('#pad'));
    assert.ok(await page.isVisible('[data-testid="tally"]'));
    const cars = await demo('cars');
    assert.deepEqual(cars.map((c) => c.label), ['you, unfiltered', 'you + dCBF']);
    // Flat out with the pad (real pointer events: a held button is a held key), from the start,
    // straight at the vehicle ahead.
    const up = await page.locator('#pad [data-key="up"]').boundingBox();
    await page.mouse.move(up.x + up.width / 2, up.y + up.height / 2);
    await page.mouse.down();
    assert.deepEqual(await demo('command'), [0, 5]);
    if (!(await demo('playing'))) await page.click('#play');
    assert.ok(await page.locator('#pad [data-key="up"].pressed').isVisible());
    // Until the unfiltered car has entered the disk (8 s at most).
    await page.waitForFunction(() => window.dcbfDemo.tallies[0].unsafeSamples > 0 || window.dcbfDemo.time > 8, null, { timeout: 30_000, polling: 100 });
    await page.mouse.up();
    assert.deepEqual(await demo('command'), [0, 0]);
    const t = await demo('tallies');
    results.drive = { tallies: t, gains: await demo('gains') };
    console.log(`you drive: ${JSON.stringify(t)}`);
    assert.ok(t[0].unsafeSamples > 0, `the unfiltered car never entered the disk: ${JSON.stringify(t)}`);
    assert.equal(t[1].unsafeSamples, 0, JSON.stringify(t));
    assert.equal(t[1].contacts, 0, JSON.stringify(t));
    // Then steer left with a held key: both cars get [0.5 rad/s, 0]; the unfiltered one integrates it.
    const d0 = (await demo('cars')).map((c) => c.controls.delta);
    await page.focus('#road');
    await page.keyboard.down('ArrowLeft');
    assert.deepEqual(await demo('command'), [0.5, 0]);
    const t0 = await demo('time');
    await page.waitForFunction((t) => window.dcbfDemo.time >= t + 0.3, t0, { timeout: 10_000 });
    await page.keyboard.up('ArrowLeft');
    assert.deepEqual(await demo('command'), [0, 0]);
    const d1 = (await demo('cars')).map((c) => c.controls.delta);
    assert.ok(d1[0] > d0[0] + 0.1, `unfiltered δ ${d0[0]} → ${d1[0]}`);
    assert.ok(d1[1] > d0[1], `filtered δ ${d0[1]} → ${d1[1]}`);
    assert.match(await page.textContent('#tally'), /Across 1 round .*you \+ dCBF: 0 samples with b < 0, 0 touching/);
    await page.screenshot({ path: join(artifacts, '10-you-drive.png') });
    // ϑp: the model's head again, then fixed at 6, live (the round goes on).
    const before = await demo('time');
    await page.selectOption('#theta-mode', 'head');
    assert.equal((await demo('gains')).thetaPFixed, null);
    assert.ok(await page.isDisabled('#theta-p'));
    await page.selectOption('#theta-mode', 'fixed');
    await page.fill('#theta-p', '6');
    await page.dispatchEvent('#theta-p', 'input');
    await page.waitForFunction(() => window.dcbfDemo.gains.thetaP === 6, null, { timeout: 5_000 });
    assert.ok((await demo('time')) >= before);
    assert.match(page.url(), /theta=6/);
    // p₂ changed: the round restarts, in the URL; a gain outside the range is named.
    await page.fill('#p2', '3');
    await page.dispatchEvent('#p2', 'change');
    assert.deepEqual((await demo('gains')).p, [2.5, 3]);
    assert.ok((await demo('time')) < 0.2, 'the round restarted');
    assert.match(page.url(), /p1=2\.5&p2=3/);
    assert.match(page.url(), /drive=1/);
    // Off: the models drive again, the pad and the tally go.
    await page.uncheck('#drive');
    assert.equal(await demo('driver'), false);
    assert.ok(await page.isHidden('#pad'));
    assert.ok(await page.isHidden('[data-testid="tally"]'));
    assert.deepEqual((await demo('cars')).map((c) => c.label), ['neural ODE', 'dCBF']);
    assert.match(page.url(), /drive=0/);
    assert.deepEqual(await demo('errors'), []);
    await page.goto(new URL('?seed=2#p1=0&theta=x', url).href);
    await page.reload();
    await page.waitForFunction(() => window.dcbfDemo?.ready === true, null, { timeout: 30_000 });
    const errors = await demo('errors');
    assert.ok(errors.some((e) => e.includes('#p1=0: must be a gain')), JSON.stringify(errors));
    assert.ok(errors.some((e) => e.includes('#theta=x')), JSON.stringify(errors));
    assert.deepEqual((await demo('gains')).p, (await demo('gains')).modelP);
  } finally {
    await page.close();
  }
});

test('in-browser time per control step (reported next to native)', async () => {
  const bench = {};
  for (const [key, controller, barrier, solver] of [
    ['dcbf_footprint_dopri5', 'dcbf', 'footprint', 'dopri5'],
    ['dcbf_disk_dopri5', 'dcbf', 'disk', 'dopri5'],
    ['dcbf_footprint_fixed', 'dcbf', 'footprint', 'fixed'],
    ['dcbf_disk_fixed', 'dcbf', 'disk', 'fixed'],
    ['node_dopri5', 'node', 'footprint', 'dopri5'],
    ['node_fixed', 'node', 'footprint', 'fixed'],
  ]) {
    bench[key] = await hook(
      (o) => window.dcbfDemo.benchmark(o),
      { controller, barrier, solver, noise: 0.4, seed: 1, periods: 100, repeats: 5 },
    );
  }
  results.benchmark = bench;
  const native = process.env.DCBF_NATIVE && existsSync(process.env.DCBF_NATIVE)
    ? JSON.parse(readFileSync(process.env.DCBF_NATIVE, 'utf8'))
    : null;
  results.native = native;
  const rows = Object.entries(bench).map(([k, b]) => {
    const n = native?.[k];
    const p = native?.[`${k}_portable`];
    const us = (ms) => `${(ms * 1000).toFixed(1)} µs`;
    return `${k.padEnd(22)} browser mean ${us(b.meanMs)}, median ${us(b.medianMs)}` +
      (n ? `; native mean ${us(n.meanMs)}, median ${us(n.medianMs)}; ` +
        `browser/native ${(b.meanMs / n.meanMs).toFixed(2)}× (means), ${(b.medianMs / n.medianMs).toFixed(2)}× (medians)` : '') +
      (p ? `; against native on the portable kernel (wasm's lane width) ${(b.medianMs / p.medianMs).toFixed(2)}× (medians)` : '');
  });
  console.log(`time per 0.1 s control step (cross-origin isolated: ${bench.dcbf_footprint_dopri5.crossOriginIsolated}):\n  ${rows.join('\n  ')}`);
  for (const b of Object.values(bench)) {
    assert.equal(b.n, 500);
    assert.ok(Number.isFinite(b.meanMs) && b.meanMs > 0);
  }
});

test('no console errors', async () => {
  assert.deepEqual(await demo('errors'), []);
  assert.deepEqual(consoleErrors, []);
});
