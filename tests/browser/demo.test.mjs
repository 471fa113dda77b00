// The live demo in a real browser: Debian's Chromium, headless, driven by playwright-core.
//
//   DCBF_URL=http://127.0.0.1:PORT/ node --test demo.test.mjs
//
// Environment: DCBF_URL (the served www/, required), DCBF_ARTIFACTS (folder for screenshots and
// results.json; default target/browser-artifacts/), DCBF_NATIVE (JSON from
// `cargo run --release -p dcbf-web --example step_time`, for the step-time comparison),
// DCBF_UPDATE_SCREENSHOT=1 (also write www/screenshot.png), CHROMIUM (default /usr/bin/chromium).
//
// Speed is reported, never asserted (a loaded CI machine is no reason to fail).
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import { copyFileSync, existsSync, mkdirSync, readFileSync, statSync, writeFileSync } from 'node:fs';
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

async function playUntil(t) {
  if (!(await demo('playing'))) await page.click('#play');
  await page.waitForFunction((until) => window.dcbfDemo.time >= until, t, { timeout: 60_000, polling: 50 });
  await page.click('#play');
  assert.equal(await demo('playing'), false);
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
  await shot('01-loaded.png');
});

test('10 s at 40 % noise: the dCBF car stays safe, the neural ODE car does not', async () => {
  await page.check('#noise-on');
  assert.equal(await page.inputValue('#noise'), '40');
  await page.check('input[name="speed"][value="5"]');
  assert.equal(await demo('noise'), 0.4);
  assert.equal(await demo('speed'), 5);
  assert.equal(await demo('solver'), 'dopri5');
  assert.equal(await demo('time'), 0);
  await page.click('#play');
  await page.waitForFunction(() => window.dcbfDemo.time >= 2, null, { timeout: 60_000 });
  results.fps = await demo('fps');
  await playUntil(4.5);
  const overtaking = await shot('02-overtaking.png');
  if (process.env.DCBF_UPDATE_SCREENSHOT === '1') copyFileSync(overtaking, join(root, 'www/screenshot.png'));
  await playUntil(10);
  const cars = await demo('cars');
  results.run10s = {
    time: await demo('time'),
    minB: Object.fromEntries(cars.map((c) => [c.label, c.minB])),
    stepTimes: await demo('stepTimes'),
  };
  console.log(`10 s: min b ${JSON.stringify(results.run10s.minB)}, fps ${results.fps}`);
  const [node, dcbf] = cars;
  assert.ok(dcbf.minB >= SAFE, `dCBF min b ${dcbf.minB}`);
  assert.ok(node.minB < dcbf.minB, `neural ODE min b ${node.minB} vs dCBF ${dcbf.minB}`);
  assert.equal(dcbf.error, null);
  assert.equal(node.error, null);
  await shot('03-after-10s.png');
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
  await shot('05-dropped-inside.png');
  const t = await demo('time');
  await playUntil(t + 2);
  const out = (await demo('cars'))[1];
  results.drop = { bAtDrop: inside.b, after2s: { b: out.b, qp: out.qp } };
  console.log(`drop: b ${inside.b.toFixed(2)} → ${out.b.toFixed(2)} after 2 s, QP ${JSON.stringify(out.qp)}`);
  assert.equal(out.error, null);
  assert.ok(Number.isFinite(out.b) && Number.isFinite(out.pose.px));
  assert.deepEqual(await demo('errors'), []);
  await shot('06-after-drop.png');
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
  const ghost = (await demo('cars'))[2];
  assert.equal(ghost.error, null);
  assert.ok(ghost.minB > 0, `NMPC min b ${ghost.minB}`);
  await page.uncheck('#ghost');
  assert.equal((await demo('cars')).length, 2);
});

test('in-browser time per control step (reported next to native)', async () => {
  const bench = {};
  for (const [controller, solver] of [['dcbf', 'dopri5'], ['dcbf', 'fixed'], ['node', 'dopri5'], ['node', 'fixed']]) {
    bench[`${controller}_${solver}`] = await hook(
      (o) => window.dcbfDemo.benchmark(o),
      { controller, solver, noise: 0.4, seed: 1, periods: 100, repeats: 5 },
    );
  }
  results.benchmark = bench;
  const native = process.env.DCBF_NATIVE && existsSync(process.env.DCBF_NATIVE)
    ? JSON.parse(readFileSync(process.env.DCBF_NATIVE, 'utf8'))
    : null;
  results.native = native;
  const rows = Object.entries(bench).map(([k, b]) => {
    const n = native?.[k];
    const us = (ms) => `${(ms * 1000).toFixed(1)} µs`;
    return `${k.padEnd(12)} browser mean ${us(b.meanMs)}, median ${us(b.medianMs)}` +
      (n ? `; native mean ${us(n.meanMs)}, median ${us(n.medianMs)}; ` +
        `browser/native ${(b.meanMs / n.meanMs).toFixed(2)}× (means), ${(b.medianMs / n.medianMs).toFixed(2)}× (medians)` : '');
  });
  console.log(`time per 0.1 s control step (cross-origin isolated: ${bench.dcbf_dopri5.crossOriginIsolated}):\n  ${rows.join('\n  ')}`);
  for (const b of Object.values(bench)) {
    assert.equal(b.n, 500);
    assert.ok(Number.isFinite(b.meanMs) && b.meanMs > 0);
  }
});

test('no console errors', async () => {
  assert.deepEqual(await demo('errors'), []);
  assert.deepEqual(consoleErrors, []);
});
