// The live demo: JavaScript owns the events and the drawing, dcbf-web (Rust → wasm) owns every
// number of the simulation. No bundler: this module imports the wasm-bindgen output in pkg/,
// dynamically, so that a missing or broken bundle is a message on the page, not a dead one.

/// The wasm-bindgen module (`Models`, `Simulation`, `timeControlPeriodsIn`), once imported.
let wasm = null;

const NODE = 0;
const DCBF = 1;
const NMPC = 2;
// The cars' names; with "you drive" the first two are the visitor's (see `setLabels`).
const LABELS = ['neural ODE', 'dCBF', 'NMPC expert'];
const MODEL_LABELS = [...LABELS];
const DRIVER_LABELS = ['you, unfiltered', 'you + dCBF', 'NMPC expert'];
// The driver's commands while a key is held: steering rate (rad/s) and jerk (m/s³).
const DRIVE_RATES = { steer: 0.5, jerk: 5 };
const DRIVE_KEYS = {
  ArrowLeft: 'left', KeyA: 'left', ArrowRight: 'right', KeyD: 'right',
  ArrowUp: 'up', KeyW: 'up', ArrowDown: 'down', KeyS: 'down',
};
const COLOURS = ['#e8590c', '#1c7ed6', '#868e96'];
const MODEL_FILES = [
  'models/node/model.json',
  'models/node/model.safetensors',
  'models/dcbf/model.json',
  'models/dcbf/model.safetensors',
];
// Page geometry (drawing only): 4 m lanes; the ego's lane is centred on y = 0, the overtaking
// lane on y = 4.
const LANE_EDGES = [-6, 10];
const LANE_MARKS = [-2, 2, 6];
const VIEW_METRES = { x: 90, y: 22 };
const EGO_SIZE = { length: 5, width: 2 };
const PLOT_WINDOW = 10; // s of history in the plots
const TIME_POINTS = 150; // control steps in the compute-time plot
const ROUND_PAUSE = 1.5; // s between the end of a round and the next one
const BRING_AHEAD = 35; // m ahead of the leading car where "bring ahead" puts the vehicle
const FLASH_MS = 1500; // how long a car flashes after a relaxed QP sample
const MODE_TEXT = {
  footprint: 'footprint: its four corners outside the enlarged disk (the whole car off the vehicle)',
  disk: "disk: its centre outside the paper's disk",
};

const $ = (id) => document.getElementById(id);
// The page's settings from its URL: the query (?seed=…&paused=1&barrier=…) and the fragment
// (#seed=…&noise=…&speed=…&solver=…&mode=…&ghost=…, which the page writes as they change);
// the fragment wins.
const params = new URLSearchParams(location.search);
for (const [k, v] of new URLSearchParams(location.hash.slice(1))) params.set(k, v);
if (params.has('barrier') && !params.has('mode')) params.set('mode', params.get('barrier'));
// The smallest module that uses a 128-bit SIMD instruction (i32x4.splat): the bundle is built
// with +simd128, which a browser without wasm SIMD refuses to compile, with a cryptic message.
const SIMD_PROBE = new Uint8Array([
  0, 97, 115, 109, 1, 0, 0, 0, 1, 5, 1, 96, 0, 1, 123, 3, 2, 1, 0, 10, 10, 1, 8, 0, 65, 0, 253, 17,
  253, 98, 11,
]);

const state = {
  sim: null,
  models: null,
  // Paused with ?paused=1, and by default where the visitor asked for reduced motion.
  playing: params.has('paused') ? params.get('paused') !== '1'
    : !matchMedia('(prefers-reduced-motion: reduce)').matches,
  lidarCar: DCBF,
  camera: { x: 0, y: 2, scale: 10 },
  drag: null,
  hover: false,
  banner: { text: '', until: 0, info: false },
  // Relaxed QP samples seen per car, the flash each relaxation starts and how many were shown.
  relax: { seen: [], until: [], flashes: [] },
  drawn: { barrier: '', items: 0, activeItems: 0, itemRadius: NaN, enlargedDisk: false, flashing: [] },
  roundEnd: null,
  // The preceding vehicle's speed the visitor chose (slider or #vehicle=), m/s; null: each
  // round's own.
  vehicleSpeed: null,
  // Whether each car touched the vehicle at the last frame (to announce a new contact once).
  touching: [],
  frames: [],
  loadMs: NaN,
  ready: false,
  errors: [],
  view: { w: 0, h: 0 },
  // The driving keys held (left, right, up, down) and the command last sent.
  keys: new Set(),
  command: [0, 0],
  // p₁, p₂ as the inputs show them (see `showGains`).
  shownGains: ['', ''],
};

function randomSeed() {
  const a = new Uint32Array(1);
  crypto.getRandomValues(a);
  return a[0] % 1000000;
}

// ---------------------------------------------------------------- loading

async function fetchBytes(url) {
  const r = await fetch(url);
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
  return new Uint8Array(await r.arrayBuffer());
}

let importAttempts = 0;

async function importBundle() {
  if (!WebAssembly.validate(SIMD_PROBE)) {
    throw new Error('this browser has no WebAssembly SIMD (128-bit), which the simulation is built ' +
      'with; a current Chrome, Edge, Firefox or Safari (16.4 or later) has it');
  }
  let module;
  // A failed module fetch stays failed for the document's lifetime, under its URL: a retry
  // imports under a new one.
  const attempt = importAttempts++;
  try {
    module = await import(attempt === 0 ? './pkg/dcbf_web.js' : `./pkg/dcbf_web.js?attempt=${attempt}`);
  } catch (err) {
    throw new Error(`the simulation's bundle (pkg/dcbf_web.js) did not load: ${err.message}. ` +
      'Serve the page with scripts/serve.sh, which builds it');
  }
  // The wasm too: the page's preload of it, or an earlier failed fetch, must not answer again.
  const wasmUrl = new URL(attempt === 0 ? './pkg/dcbf_web_bg.wasm' : `./pkg/dcbf_web_bg.wasm?attempt=${attempt}`, import.meta.url);
  await module.default({ module_or_path: wasmUrl });
  return module;
}

async function load() {
  $('loading').hidden = false;
  const [module, ...bytes] = await Promise.all([wasm ?? importBundle(), ...MODEL_FILES.map(fetchBytes)]);
  wasm = module;
  state.models = new wasm.Models(...bytes);
  const seed = params.has('seed') ? Number(params.get('seed')) : 1;
  state.sim = new wasm.Simulation(state.models, seed);
  // mode=disk|footprint; a bad name is the binding's error, shown, and the default stays.
  if (params.has('mode')) {
    try {
      state.sim.setBarrier(params.get('mode'));
    } catch (err) {
      fail(err);
    }
  }
  $('barrier').value = state.sim.barrier;
  showGains();
  controlsFromUrl();
  applyControls();
  writeUrl();
  snapCamera();
  resize();
  $('loading').hidden = true;
  $('controls').disabled = false;
  frame(performance.now());
  state.loadMs = performance.now();
  state.ready = true;
}

/// Loads, or after a failure loads again; a failure is shown with a retry.
function start() {
  hideError();
  load().catch((err) => {
    $('loading').hidden = true;
    fail(err);
  });
}

// ---------------------------------------------------------------- controls

/// The URL's noise, speed, solver and ghost settings into the controls; a bad value is shown as
/// an error naming it, and that control keeps its default.
function controlsFromUrl() {
  const bad = (key, need) => fail(new Error(`#${key}=${params.get(key)}: ${need}`));
  if (params.has('noise')) {
    const q = Number(params.get('noise'));
    if (Number.isInteger(q) && q >= 0 && q <= 60) {
      $('noise-on').checked = q > 0;
      if (q > 0) $('noise').value = String(q);
    } else {
      bad('noise', 'must be a whole percent from 0 (off) to 60');
    }
  }
  if (params.has('speed')) {
    const r = document.querySelector(`input[name="speed"][value="${CSS.escape(params.get('speed'))}"]`);
    if (r) r.checked = true;
    else bad('speed', 'must be 1, 2 or 5');
  }
  if (params.has('solver')) {
    const v = params.get('solver');
    if (['dopri5', 'fixed'].includes(v)) $('solver').value = v;
    else bad('solver', 'must be "dopri5" or "fixed"');
  }
  if (params.has('vehicle')) {
    const v = Number(params.get('vehicle'));
    if (params.get('vehicle') !== '' && v >= 0 && v <= 20) state.vehicleSpeed = v;
    else bad('vehicle', 'must be a speed from 0 to 20 m/s');
  }
  if (params.has('ghost')) {
    const v = params.get('ghost');
    if (v === '0' || v === '1') $('ghost').checked = v === '1';
    else bad('ghost', 'must be 0 or 1');
  }
  if (params.has('drive')) {
    const v = params.get('drive');
    if (v === '0' || v === '1') $('drive').checked = v === '1';
    else bad('drive', 'must be 0 or 1');
  }
  for (const key of ['p1', 'p2']) {
    if (!params.has(key)) continue;
    const v = Number(params.get(key));
    if (params.get(key) !== '' && v >= 0.1 && v <= 20) $(key).value = String(v);
    else bad(key, 'must be a gain from 0.1 to 20');
  }
  if (params.has('theta')) {
    const v = params.get('theta');
    const q = Number(v);
    if (v === 'head') {
      $('theta-mode').value = 'head';
    } else if (v !== '' && q >= 0.5 && q <= 10) {
      $('theta-mode').value = 'fixed';
      $('theta-p').value = String(q);
    } else {
      bad('theta', 'must be "head" or a value from 0.5 to 10');
    }
  }
}

/// The current settings into the URL's fragment (replacing the history entry), so that the
/// address bar is a link to this configuration.
function writeUrl() {
  if (!state.sim) return;
  const h = new URLSearchParams({
    seed: String(state.sim.seed),
    noise: $('noise-on').checked ? $('noise').value : '0',
    speed: String(speed()),
    solver: $('solver').value,
    mode: state.sim.barrier,
    ghost: $('ghost').checked ? '1' : '0',
    drive: state.sim.driver ? '1' : '0',
  });
  const g = state.sim.gains();
  if (g.p[0] !== g.modelP[0] || g.p[1] !== g.modelP[1]) {
    h.set('p1', String(g.p[0]));
    h.set('p2', String(g.p[1]));
  }
  if (g.thetaPFixed !== null) h.set('theta', String(g.thetaPFixed));
  if (state.vehicleSpeed !== null) h.set('vehicle', String(state.vehicleSpeed));
  history.replaceState(null, '', `${location.pathname}${location.search}#${h}`);
}

function noiseLevel() {
  return $('noise-on').checked ? Number($('noise').value) / 100 : 0;
}

function speed() {
  return Number(document.querySelector('input[name="speed"]:checked').value);
}

/// Hands every control's value to the simulation (after a load or a new start).
function applyControls() {
  const sim = state.sim;
  sim.setBarrier($('barrier').value);
  sim.setNoise(noiseLevel());
  sim.setSpeed(speed());
  sim.setSolver($('solver').value);
  sim.setGhost($('ghost').checked);
  applyDriver();
  applyGains();
  applyThetaP();
  applyVehicleSpeed();
  state.lidarCar = Number($('lidar-car').value);
  $('noise-value').textContent = `${$('noise').value} %`;
  $('play').textContent = state.playing ? 'Pause' : 'Play';
}

/// The chosen vehicle speed into the simulation, or the round's own into the slider.
function applyVehicleSpeed() {
  if (state.vehicleSpeed !== null) state.sim.setObstacleSpeed(state.vehicleSpeed);
  const v = state.sim.obstacle().speed;
  $('vehicle-speed').value = String(v);
  $('vehicle-speed-value').textContent = `${v.toFixed(1)} m/s`;
}

/// "you drive" into the simulation: the cars' names, the pad, the keys let go.
function applyDriver() {
  const on = $('drive').checked;
  state.sim.setDriver(on);
  const names = on ? DRIVER_LABELS : MODEL_LABELS;
  names.forEach((n, i) => { LABELS[i] = n; });
  $('pad').hidden = !on;
  state.keys.clear();
  state.command = [0, 0];
  $('tally').hidden = !on;
}

/// p₁, p₂ into the simulation (a change restarts the round); a set the start is outside of is
/// the binding's error, shown, and the inputs go back to the gains in use.
function applyGains() {
  const shown = state.shownGains;
  if ($('p1').value !== shown[0] || $('p2').value !== shown[1]) {
    try {
      state.sim.setGains(Number($('p1').value), Number($('p2').value));
    } catch (err) {
      fail(err);
    }
  }
  showGains();
}

/// The gains in use into the inputs, to three significant digits (the model's are not round);
/// an input left as shown changes nothing.
function showGains() {
  const g = state.sim.gains();
  state.shownGains = g.p.map((v) => String(Number(v.toPrecision(3))));
  $('p1').value = state.shownGains[0];
  $('p2').value = state.shownGains[1];
}

/// ϑp from the model's head, or fixed at the slider's value (live).
function applyThetaP() {
  const fixed = $('theta-mode').value === 'fixed';
  $('theta-p').disabled = !fixed;
  $('theta-p-value').textContent = fixed ? $('theta-p').value : 'head';
  state.sim.setThetaP(fixed ? Number($('theta-p').value) : null);
}

/// The held driving keys (and pad buttons) as the driver's command.
function sendCommand() {
  if (!state.sim?.driver) return;
  const k = state.keys;
  const steer = (k.has('left') ? 1 : 0) - (k.has('right') ? 1 : 0);
  const jerk = (k.has('up') ? 1 : 0) - (k.has('down') ? 1 : 0);
  const c = [steer * DRIVE_RATES.steer, jerk * DRIVE_RATES.jerk];
  for (const b of document.querySelectorAll('#pad button')) b.classList.toggle('pressed', k.has(b.dataset.key));
  if (c[0] === state.command[0] && c[1] === state.command[1]) return;
  state.command = c;
  state.sim.drive(c[0], c[1]);
}

/// A driving key pressed or let go (not while typing in a field).
function driveKey(e, down) {
  if (!state.ready || !state.sim.driver) return false;
  const key = DRIVE_KEYS[e.code];
  if (!key || e.target.closest?.('input[type="number"], input[type="range"], select, textarea')) return false;
  e.preventDefault();
  if (down) state.keys.add(key);
  else state.keys.delete(key);
  sendCommand();
  return true;
}

function newRound(seed) {
  state.sim.reset(seed);
  applyVehicleSpeed();
  state.roundEnd = null;
  state.banner.until = 0;
  snapCamera();
  writeUrl();
}

/// The barrier toggle: the dCBF car's filter is rebuilt for the chosen rows and the round
/// restarts from its start (a guarantee needs a start in its mode's set, not the state mid-round).
function chooseBarrier() {
  const sim = state.sim;
  try {
    sim.setBarrier($('barrier').value);
  } catch (err) {
    $('barrier').value = sim.barrier;
    fail(err);
    return;
  }
  state.roundEnd = null;
  snapCamera();
  writeUrl();
  showBanner(`dCBF rows — ${MODE_TEXT[sim.barrier]}. The round restarted from its start (seed ${sim.seed}).`, 3, true);
}

function togglePlay() {
  state.playing = !state.playing;
  $('play').textContent = state.playing ? 'Pause' : 'Play';
}

function wireControls() {
  $('play').addEventListener('click', togglePlay);
  $('reset').addEventListener('click', () => newRound(randomSeed()));
  for (const r of document.querySelectorAll('input[name="speed"]')) {
    r.addEventListener('change', () => {
      state.sim.setSpeed(speed());
      writeUrl();
    });
  }
  $('solver').addEventListener('change', () => {
    state.sim.setSolver($('solver').value);
    writeUrl();
  });
  $('barrier').addEventListener('change', chooseBarrier);
  $('noise-on').addEventListener('change', () => {
    state.sim.setNoise(noiseLevel());
    writeUrl();
  });
  $('noise').addEventListener('input', () => {
    $('noise-value').textContent = `${$('noise').value} %`;
    state.sim.setNoise(noiseLevel());
    writeUrl();
  });
  $('vehicle-speed').addEventListener('input', () => {
    state.vehicleSpeed = Number($('vehicle-speed').value);
    try {
      applyVehicleSpeed();
    } catch (err) {
      fail(err);
    }
    writeUrl();
  });
  $('bring').addEventListener('click', bringAhead);
  $('error-retry').addEventListener('click', retry);
  $('error-dismiss').addEventListener('click', hideError);
  $('lidar-car').addEventListener('change', () => {
    state.lidarCar = Number($('lidar-car').value);
  });
  $('ghost').addEventListener('change', () => {
    state.sim.setGhost($('ghost').checked);
    state.roundEnd = null;
    snapCamera();
    writeUrl();
  });
  $('drive').addEventListener('change', () => {
    applyDriver();
    state.roundEnd = null;
    snapCamera();
    writeUrl();
    if ($('drive').checked) showBanner('You are the network: arrows or WASD (or the pad). Orange takes your input as it is, blue through the dCBF filter.', 4, true);
  });
  for (const id of ['p1', 'p2']) {
    $(id).addEventListener('change', () => {
      applyGains();
      state.roundEnd = null;
      snapCamera();
      writeUrl();
    });
  }
  for (const id of ['theta-mode', 'theta-p']) {
    $(id).addEventListener('input', () => {
      applyThetaP();
      writeUrl();
    });
  }
  for (const b of document.querySelectorAll('#pad button')) {
    const press = (down) => (e) => {
      e.preventDefault();
      if (down) {
        state.keys.add(b.dataset.key);
        b.setPointerCapture?.(e.pointerId);
      } else {
        state.keys.delete(b.dataset.key);
      }
      sendCommand();
    };
    b.addEventListener('pointerdown', press(true));
    for (const type of ['pointerup', 'pointercancel', 'lostpointercapture']) b.addEventListener(type, press(false));
  }
  document.addEventListener('keyup', (e) => driveKey(e, false));
  window.addEventListener('blur', () => {
    state.keys.clear();
    sendCommand();
  });
  document.addEventListener('keydown', (e) => {
    if (driveKey(e, true)) return;
    if (e.code === 'Space' && e.target === document.body) {
      e.preventDefault();
      togglePlay();
    }
  });
  const road = $('road');
  road.addEventListener('pointerdown', pointerDown);
  road.addEventListener('pointermove', pointerMove);
  road.addEventListener('pointerup', pointerUp);
  road.addEventListener('pointercancel', pointerUp);
  road.addEventListener('keydown', roadKey);
  window.addEventListener('resize', resize);
}

// ---------------------------------------------------------------- camera and coordinates

function resize() {
  for (const c of document.querySelectorAll('canvas')) {
    const r = c.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    c.width = Math.max(1, Math.round(r.width * dpr));
    c.height = Math.max(1, Math.round(r.height * dpr));
  }
  const r = $('road').getBoundingClientRect();
  state.view = { w: r.width, h: r.height };
  // 90 m of road across a wide window; a narrow one shows less of it (at least 52 m: a start
  // and the vehicle ahead of it still fit), so that the cars stay big enough to see and grab.
  const metres = Math.min(VIEW_METRES.x, Math.max(52, r.width / 9));
  state.camera.scale = Math.min(r.width / metres, r.height / VIEW_METRES.y);
  if (state.sim) snapCamera();
}

/// Where the camera looks: the two ego cars in the left part of the view, the road ahead of them
/// shown; and, whenever the cars and the preceding vehicle fit in the view together, the vehicle
/// too (on a narrow screen the cars' place alone would leave it off to the right).
function cameraTarget() {
  const cars = state.sim.cars();
  const xs = [cars[NODE].pose.px, cars[DCBF].pose.px];
  const view = state.view.w / state.camera.scale;
  const ahead = (xs[0] + xs[1]) / 2 + 0.15 * view;
  const margin = 0.04 * view + EGO_SIZE.length / 2;
  const o = state.sim.obstacle();
  const lo = Math.min(...xs, o.cx - o.length / 2);
  const hi = Math.max(...xs, o.cx + o.length / 2);
  const [from, to] = [hi + margin - view / 2, lo - margin + view / 2];
  return from <= to ? Math.min(Math.max(ahead, from), to) : ahead;
}

function snapCamera() {
  state.camera.x = cameraTarget();
}

/// The camera moves with the cars, easing toward its target (0.2 s), so that the vehicle coming
/// into or leaving the framing does not jerk the view; it holds still while dragging, so that the
/// road does not slide under the pointer.
function followCamera(dt) {
  if (state.drag) return;
  const target = cameraTarget();
  const k = Math.min(1, dt / 0.2);
  state.camera.x += (target - state.camera.x) * k;
}

function toScreen(x, y) {
  const { camera: c, view } = state;
  return [(x - c.x) * c.scale + view.w / 2, view.h / 2 - (y - c.y) * c.scale];
}

function toWorld(sx, sy) {
  const { camera: c, view } = state;
  return [(sx - view.w / 2) / c.scale + c.x, c.y - (sy - view.h / 2) / c.scale];
}

function pointerWorld(e) {
  const r = $('road').getBoundingClientRect();
  return toWorld(e.clientX - r.left, e.clientY - r.top);
}

// ---------------------------------------------------------------- dragging the preceding vehicle

function overObstacle(x, y) {
  const { cx, cy, length, width } = state.sim.obstacle();
  const margin = 1.5;
  return Math.abs(x - cx) <= length / 2 + margin && Math.abs(y - cy) <= width / 2 + margin;
}

function pointerDown(e) {
  const [x, y] = pointerWorld(e);
  if (!overObstacle(x, y)) return;
  const { cx, cy } = state.sim.obstacle();
  state.drag = { id: e.pointerId, dx: x - cx, dy: y - cy, x: cx, y: cy };
  $('road').setPointerCapture(e.pointerId);
  $('road').className = 'grabbing';
  e.preventDefault();
}

function pointerMove(e) {
  const [x, y] = pointerWorld(e);
  const d = state.drag;
  if (d && e.pointerId === d.id) {
    d.x = x - d.dx;
    d.y = y - d.dy;
    state.sim.setObstacle(d.x, d.y);
  } else {
    $('road').className = overObstacle(x, y) ? 'grab' : '';
  }
}

function pointerUp(e) {
  const d = state.drag;
  if (!d || e.pointerId !== d.id) return;
  state.sim.setObstacle(d.x, d.y);
  state.drag = null;
  $('road').className = 'grab';
  const inside = state.sim.cars().map((c, i) => [c.b, i]).filter(([v]) => v < 0);
  if (inside.length > 0) {
    const who = inside.map(([v, i]) => `${LABELS[i]} (b = ${v.toFixed(1)} m²)`).join(', ');
    showBanner(`Dropped inside the unsafe set of: ${who}. The guarantee needs a safe start, so ` +
      'b stays below 0 for a moment; the dCBF steers out, its QP status below the road.', 5);
  }
}

/// The keyboard's alternative to dragging: with the road focused, the arrows move the preceding
/// vehicle by 1 m along the road and 0.5 m across it (Shift: five times as far).
function roadKey(e) {
  const moves = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, 0.5], ArrowDown: [0, -0.5] };
  const m = moves[e.key];
  // With "you drive" the arrows drive (the document's listener); the vehicle is dragged.
  if (!m || !state.ready || state.sim.driver) return;
  e.preventDefault();
  const k = e.shiftKey ? 5 : 1;
  const { cx, cy } = state.sim.obstacle();
  try {
    state.sim.setObstacle(cx + k * m[0], cy + k * m[1]);
  } catch (err) {
    fail(err);
  }
}

/// Puts the preceding vehicle back in the ego lane ahead of the cars (once they have passed it,
/// or when it has run off the view).
function bringAhead() {
  const lead = Math.max(...state.sim.cars().map((c) => c.pose.px));
  state.sim.setObstacle(lead + BRING_AHEAD, 0);
}

/// Shows the "bring ahead" button, on the side where the preceding vehicle left the view.
function drawBring() {
  const { cx, length } = state.sim.obstacle();
  const [sx] = toScreen(cx, 0);
  const half = (length / 2) * state.camera.scale;
  const side = sx + half < 0 ? 'behind' : sx - half > state.view.w ? 'ahead' : null;
  const button = $('bring');
  if (side === null) {
    if (!button.hidden) button.hidden = true;
    return;
  }
  const gap = Math.abs(cx - toWorld(side === 'behind' ? 0 : state.view.w, 0)[0]);
  const text = side === 'behind'
    ? `◀ preceding vehicle ${gap.toFixed(0)} m behind — bring it ahead`
    : `preceding vehicle ${gap.toFixed(0)} m ahead ▶ — bring it closer`;
  if (button.textContent !== text) button.textContent = text;
  if (button.className !== `bring ${side}`) button.className = `bring ${side}`;
  if (button.hidden) button.hidden = false;
}

function showBanner(text, seconds, info = false) {
  state.banner = { text, until: performance.now() + seconds * 1000, info };
}

// ---------------------------------------------------------------- the frame loop

let lastFrame = null;

/// Whether the drawing loop is scheduled (a failure inside a frame stops it until a retry).
let running = false;

function frame(now) {
  try {
    // rAF time stamps are frame start times: the first can precede the performance.now() of load.
    const dt = lastFrame === null ? 0 : Math.min(0.25, Math.max(0, now - lastFrame) / 1000);
    lastFrame = now;
    step(dt, now);
    trackRelaxations(now);
    followCamera(dt);
    drawRoad(now);
    drawBring();
    drawPlots();
    drawQp();
    drawStatus(now);
    drawTally();
    state.frames.push(now);
    while (state.frames.length > 0 && state.frames[0] < now - 1000) state.frames.shift();
  } catch (err) {
    running = false;
    fail(err);
    return;
  }
  running = true;
  requestAnimationFrame(frame);
}

function step(dt, now) {
  const sim = state.sim;
  if (state.drag) sim.setObstacle(state.drag.x, state.drag.y);
  if (!state.playing) return;
  sim.step(dt);
  if (sim.finished) {
    if (state.roundEnd === null) {
      state.roundEnd = now;
      announce('round over; a new start follows');
    }
    if (now - state.roundEnd > ROUND_PAUSE * 1000) newRound(randomSeed());
  }
}

/// A relaxed QP sample (new since the last frame, or the one shown now) starts a car's flash.
function trackRelaxations(now) {
  const sim = state.sim;
  const cars = sim.cars();
  const r = state.relax;
  for (let i = 0; i < cars.length; i++) {
    const samples = cars[i].qp.relaxedSamples;
    const fresh = samples > (r.seen[i] ?? 0) || cars[i].qp.relaxed;
    r.seen[i] = samples;
    r.flashes[i] ??= 0;
    r.until[i] ??= 0;
    if (fresh) {
      if (now >= r.until[i]) {
        r.flashes[i] += 1;
        announce(`${LABELS[i]}: QP relaxed`);
      }
      r.until[i] = now + FLASH_MS;
    }
  }
  const flashing = r.until.slice(0, sim.carCount).some((u) => now < u);
  const wrap = document.querySelector('.road-wrap');
  if (wrap.classList.contains('relaxed') !== flashing) wrap.classList.toggle('relaxed', flashing);
}

/// Tells a screen reader about an event (the per-frame status is not announced).
function announce(text) {
  const a = $('announce');
  if (a.textContent !== text) a.textContent = text;
}

/// Shows a failure in the alert (dismissible, with a retry) and keeps it in `dcbfDemo.errors`.
function fail(err) {
  const text = String(err && err.message ? err.message : err);
  state.errors.push(text);
  console.error('dcbf demo:', err);
  $('error-text').textContent = `Error: ${text}`;
  $('error').hidden = false;
}

function hideError() {
  $('error').hidden = true;
}

/// Retry: before the first load, load again; after it, restart the round from its seed (the
/// drawing loop is restarted if a failure stopped it).
function retry() {
  hideError();
  if (!state.ready) {
    start();
    return;
  }
  try {
    newRound(state.sim.seed);
    if (!running) requestAnimationFrame(frame);
  } catch (err) {
    fail(err);
  }
}

// ---------------------------------------------------------------- drawing the road

function context(canvas) {
  const ctx = canvas.getContext('2d');
  const dpr = canvas.width / Math.max(1, canvas.getBoundingClientRect().width);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return ctx;
}

function drawRoad(now) {
  const canvas = $('road');
  const ctx = context(canvas);
  const sim = state.sim;
  const { w, h } = state.view;
  const s = state.camera.scale;
  ctx.fillStyle = '#b7d7a8';
  ctx.fillRect(0, 0, w, h);
  const [, top] = toScreen(0, LANE_EDGES[1]);
  const [, bottom] = toScreen(0, LANE_EDGES[0]);
  ctx.fillStyle = '#5c636a';
  ctx.fillRect(0, top, w, bottom - top);
  ctx.strokeStyle = '#f8f9fa';
  ctx.lineWidth = 2;
  for (const y of LANE_EDGES) hline(ctx, toScreen(0, y)[1], w, []);
  const dash = 3 * s;
  ctx.lineDashOffset = ((state.camera.x * s) % (4 * dash) + 4 * dash) % (4 * dash);
  for (const y of LANE_MARKS) hline(ctx, toScreen(0, y)[1], w, [dash, 3 * dash]);
  ctx.lineDashOffset = 0;

  // The dCBF's safety disk: b < 0 inside.
  const { cx: dx, cy: dy, radius: r } = sim.disk();
  const [sx, sy] = toScreen(dx, dy);
  ctx.beginPath();
  ctx.arc(sx, sy, r * s, 0, 2 * Math.PI);
  ctx.fillStyle = 'rgba(224, 49, 49, 0.16)';
  ctx.fill();
  ctx.setLineDash([6, 4]);
  ctx.strokeStyle = 'rgba(224, 49, 49, 0.9)';
  ctx.lineWidth = 1.5;
  ctx.stroke();
  ctx.setLineDash([]);
  const [, diskTop] = toScreen(dx, dy + r);
  label(ctx, 'unsafe set b < 0', sx, diskTop - 6, '#c92a2a', 'center');

  // Footprint mode: the enlarged disk the dCBF car's corners are kept outside (same centre,
  // radius √(r² + (L/2)²)), which keeps its whole rectangle outside the red disk.
  const footprint = sim.barrier === 'footprint';
  const rows = sim.rows();
  const { cx: ix, cy: iy, radius: ir } = rows.itemDisk;
  if (footprint) {
    const [isx, isy] = toScreen(ix, iy);
    ctx.beginPath();
    ctx.arc(isx, isy, ir * s, 0, 2 * Math.PI);
    ctx.setLineDash([2, 3]);
    ctx.strokeStyle = hexAlpha(COLOURS[DCBF], 0.95);
    ctx.lineWidth = 2;
    ctx.stroke();
    ctx.setLineDash([]);
    const [, itop] = toScreen(ix, iy + ir);
    label(ctx, `dCBF corners kept outside r = ${ir.toFixed(2)} m`, isx, itop - 20, COLOURS[DCBF], 'center');
  }

  // LiDAR rays of the selected car.
  const car = Math.min(state.lidarCar, sim.carCount - 1);
  const cars = sim.cars();
  const ends = sim.rayEnds(car);
  const [ox, oy] = toScreen(cars[car].pose.px, cars[car].pose.py);
  ctx.strokeStyle = hexAlpha(COLOURS[car], 0.35);
  ctx.lineWidth = 1;
  ctx.beginPath();
  for (let k = 0; k < ends.length; k += 2) {
    const [ex, ey] = toScreen(ends[k], ends[k + 1]);
    ctx.moveTo(ox, oy);
    ctx.lineTo(ex, ey);
  }
  ctx.stroke();
  const scan = sim.scan(car);
  ctx.fillStyle = hexAlpha(COLOURS[car], 0.9);
  for (let k = 0; k < scan.length; k++) {
    if (scan[k] >= 30 - 1e-9) continue;
    const [ex, ey] = toScreen(ends[2 * k], ends[2 * k + 1]);
    ctx.fillRect(ex - 1.5, ey - 1.5, 3, 3);
  }

  // The preceding vehicle.
  const { cx, cy, length, width, speed: v } = sim.obstacle();
  vehicle(ctx, cx, cy, 0, length, width, state.drag ? '#343a40' : '#495057', 1);
  const [lx, ly] = toScreen(cx, cy - width / 2);
  label(ctx, `preceding, ${v.toFixed(0)} m/s${state.drag ? '' : ' — drag me'}`, lx, ly + 14, '#212529', 'center');

  // The ego cars (the ghost first, under the others).
  const items = rows.items;
  const flashing = [];
  for (const i of order(sim.carCount)) {
    const { px, py, theta } = cars[i].pose;
    vehicle(ctx, px, py, theta, EGO_SIZE.length, EGO_SIZE.width, COLOURS[i], i === NMPC ? 0.55 : 1);
    if (i === DCBF) drawItems(ctx, items, [ix, iy, ir]);
    const flash = now < (state.relax.until[i] ?? 0);
    flashing[i] = flash;
    if (flash) drawFlash(ctx, px, py, now);
    // Labels above the cars; the ghost's below it, as it often drives right next to the dCBF.
    const below = i === NMPC;
    const [tx, ty] = toScreen(px, py + (below ? -1 : 1) * (EGO_SIZE.width / 2));
    let text = `${LABELS[i]}  b = ${cars[i].b.toFixed(1)}`;
    if (cars[i].qp.relaxedSamples > 0) text += ` · QP relaxed ×${cars[i].qp.relaxedSamples}`;
    const bad = cars[i].b < 0 || flash || (i === DCBF && footprint && minItem(items) < 0);
    label(ctx, text, tx, below ? ty + 14 : ty - 6, bad ? '#c92a2a' : COLOURS[i], 'center');
  }
  state.drawn.flashing = flashing.map(Boolean);
}

function minItem(items) {
  return Math.min(...items.map((it) => it.b));
}

/// The dCBF car's safety items, one QP row each (its corners, or its centre in disk mode): a
/// dot, highlighted with a line to its disk while its row is active in the QP.
function drawItems(ctx, items, [cx, cy, r]) {
  let active = 0;
  for (const { x, y, b: bq, active: on } of items) {
    const [sx, sy] = toScreen(x, y);
    if (on) {
      active += 1;
      const d = Math.hypot(x - cx, y - cy) || 1;
      const [ex, ey] = toScreen(cx + ((x - cx) * r) / d, cy + ((y - cy) * r) / d);
      segment(ctx, [sx, sy], [ex, ey], '#f08c00', 2);
    }
    ctx.beginPath();
    ctx.arc(sx, sy, on ? 5 : 3, 0, 2 * Math.PI);
    ctx.fillStyle = on ? '#fab005' : bq < 0 ? '#e03131' : '#ffffff';
    ctx.fill();
    ctx.strokeStyle = on ? '#c92a2a' : '#0b4f8a';
    ctx.lineWidth = on ? 2 : 1.2;
    ctx.stroke();
  }
  state.drawn = { ...state.drawn, barrier: state.sim.barrier, items: items.length, activeItems: active, itemRadius: r, enlargedDisk: state.sim.barrier === 'footprint' };
}

/// A relaxed QP: a pulsing red ring around the car and a tag.
function drawFlash(ctx, x, y, now) {
  const s = state.camera.scale;
  const [sx, sy] = toScreen(x, y);
  const pulse = 0.5 + 0.5 * Math.sin(now / 90);
  ctx.beginPath();
  ctx.arc(sx, sy, (EGO_SIZE.length / 2 + 1.2) * s + 4 * pulse, 0, 2 * Math.PI);
  ctx.strokeStyle = `rgba(224, 49, 49, ${0.55 + 0.45 * pulse})`;
  ctx.lineWidth = 3;
  ctx.stroke();
  const [, ty] = toScreen(x, y - EGO_SIZE.width / 2 - 1.2);
  label(ctx, 'QP RELAXED', sx, ty + 16, '#c92a2a', 'center');
}

function order(n) {
  return n > NMPC ? [NMPC, NODE, DCBF] : [NODE, DCBF];
}

function hline(ctx, y, w, dash) {
  ctx.setLineDash(dash);
  ctx.beginPath();
  ctx.moveTo(0, y);
  ctx.lineTo(w, y);
  ctx.stroke();
  ctx.setLineDash([]);
}

function vehicle(ctx, x, y, theta, length, width, colour, alpha) {
  const s = state.camera.scale;
  const [sx, sy] = toScreen(x, y);
  ctx.save();
  ctx.globalAlpha = alpha;
  ctx.translate(sx, sy);
  ctx.rotate(-theta);
  ctx.fillStyle = colour;
  roundRect(ctx, (-length / 2) * s, (-width / 2) * s, length * s, width * s, 0.35 * s);
  ctx.fill();
  ctx.fillStyle = 'rgba(255, 255, 255, 0.75)'; // windscreen: shows the heading
  ctx.fillRect(0.6 * s, (-width / 2 + 0.25) * s, 0.7 * s, (width - 0.5) * s);
  ctx.restore();
}

/// A straight line from `a` to `b` (screen pixels).
function segment(ctx, a, b, colour, width) {
  ctx.strokeStyle = colour;
  ctx.lineWidth = width;
  ctx.beginPath();
  ctx.moveTo(a[0], a[1]);
  ctx.lineTo(b[0], b[1]);
  ctx.stroke();
}

function roundRect(ctx, x, y, w, h, r) {
  ctx.beginPath();
  ctx.moveTo(x + r, y);
  ctx.arcTo(x + w, y, x + w, y + h, r);
  ctx.arcTo(x + w, y + h, x, y + h, r);
  ctx.arcTo(x, y + h, x, y, r);
  ctx.arcTo(x, y, x + w, y, r);
  ctx.closePath();
}

function label(ctx, text, x, y, colour, align) {
  ctx.font = '600 12px system-ui, sans-serif';
  ctx.textAlign = align;
  ctx.lineWidth = 3;
  ctx.strokeStyle = 'rgba(255, 255, 255, 0.85)';
  ctx.strokeText(text, x, y);
  ctx.fillStyle = colour;
  ctx.fillText(text, x, y);
}

function hexAlpha(hex, a) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${n >> 16}, ${(n >> 8) & 255}, ${n & 255}, ${a})`;
}

// ---------------------------------------------------------------- plots

const sqrtScale = (v) => Math.sign(v) * Math.sqrt(Math.abs(v));

function drawPlots() {
  const sim = state.sim;
  const t = sim.time;
  const t0 = Math.max(0, t - PLOT_WINDOW);
  const histories = [];
  for (let i = 0; i < sim.carCount; i++) histories.push(sim.history(i, PLOT_WINDOW));
  const series = (field) => histories.map((h, i) => ({ h, field, colour: COLOURS[i] }));
  let lo = -25;
  let hi = 100;
  for (const h of histories) {
    for (let k = 1; k < h.length; k += 5) {
      lo = Math.min(lo, h[k]);
      hi = Math.max(hi, h[k]);
    }
  }
  plot($('plot-b'), {
    x: [t0, t0 + PLOT_WINDOW],
    y: [sqrtScale(lo) * 1.05, sqrtScale(hi) * 1.05],
    map: sqrtScale,
    series: series(1),
    ticks: [-400, -100, -25, 0, 25, 100, 400, 900, 1600].filter((v) => v >= lo && v <= hi),
    lines: [{ v: 0, colour: '#e03131', dash: [] }],
  });
  const { deltaMax, accelMax } = sim.bounds();
  plot($('plot-delta'), {
    x: [t0, t0 + PLOT_WINDOW],
    y: [-deltaMax * 1.2, deltaMax * 1.2],
    series: series(2),
    ticks: [-deltaMax, 0, deltaMax],
    lines: [{ v: -deltaMax, colour: '#adb5bd', dash: [4, 3] }, { v: deltaMax, colour: '#adb5bd', dash: [4, 3] }],
  });
  plot($('plot-a'), {
    x: [t0, t0 + PLOT_WINDOW],
    y: [-accelMax * 1.2, accelMax * 1.2],
    series: series(3),
    ticks: [-accelMax, 0, accelMax],
    lines: [{ v: -accelMax, colour: '#adb5bd', dash: [4, 3] }, { v: accelMax, colour: '#adb5bd', dash: [4, 3] }],
  });
  drawTimes();
}

function plot(canvas, o) {
  const ctx = context(canvas);
  const r = canvas.getBoundingClientRect();
  const pad = { l: 38, r: 6, t: 4, b: 14 };
  const W = r.width - pad.l - pad.r;
  const H = r.height - pad.t - pad.b;
  const map = o.map || ((v) => v);
  const X = (x) => pad.l + ((x - o.x[0]) / (o.x[1] - o.x[0])) * W;
  const Y = (v) => pad.t + (1 - (map(v) - o.y[0]) / (o.y[1] - o.y[0])) * H;
  ctx.clearRect(0, 0, r.width, r.height);
  ctx.font = '10px system-ui, sans-serif';
  ctx.fillStyle = '#6c757d';
  ctx.textAlign = 'right';
  ctx.strokeStyle = '#e9ecef';
  ctx.lineWidth = 1;
  for (const v of o.ticks) {
    const y = Y(v);
    ctx.beginPath();
    ctx.moveTo(pad.l, y);
    ctx.lineTo(pad.l + W, y);
    ctx.stroke();
    ctx.fillText(formatTick(v), pad.l - 4, y + 3);
  }
  ctx.textAlign = 'center';
  const xStep = o.xStep ?? 2;
  for (let s = Math.ceil(o.x[0] / xStep) * xStep; s <= o.x[1]; s += xStep) {
    ctx.fillText(o.xLabel ? o.xLabel(s) : `${s}`, X(s), pad.t + H + 11);
  }
  for (const l of o.lines) {
    ctx.strokeStyle = l.colour;
    ctx.setLineDash(l.dash);
    ctx.beginPath();
    ctx.moveTo(pad.l, Y(l.v));
    ctx.lineTo(pad.l + W, Y(l.v));
    ctx.stroke();
  }
  ctx.setLineDash([]);
  ctx.save();
  ctx.beginPath();
  ctx.rect(pad.l, pad.t, W, H);
  ctx.clip();
  ctx.lineWidth = 1.6;
  for (const { h, field, colour } of o.series) {
    ctx.strokeStyle = colour;
    ctx.beginPath();
    for (let k = 0; k < h.length; k += 5) {
      const x = X(h[k]);
      const y = Y(h[k + field]);
      if (k === 0) ctx.moveTo(x, y);
      else ctx.lineTo(x, y);
    }
    ctx.stroke();
  }
  ctx.restore();
}

function formatTick(v) {
  if (v === 0) return '0';
  return Math.abs(v) >= 10 ? v.toFixed(0) : v.toFixed(1);
}

function stats(times) {
  if (times.length === 0) return { n: 0, meanMs: NaN, medianMs: NaN, p95Ms: NaN, maxMs: NaN };
  const sorted = Float64Array.from(times).sort();
  const q = (p) => sorted[Math.min(sorted.length - 1, Math.floor(p * sorted.length))];
  const mean = sorted.reduce((a, b) => a + b, 0) / sorted.length;
  return { n: sorted.length, meanMs: mean, medianMs: q(0.5), p95Ms: q(0.95), maxMs: sorted[sorted.length - 1] };
}

function drawTimes() {
  const sim = state.sim;
  const canvas = $('plot-time');
  const all = [];
  for (let i = 0; i < sim.carCount; i++) all.push(sim.stepTimes(i));
  const recent = all.map((t) => t.slice(Math.max(0, t.length - TIME_POINTS)));
  // Up to 3× the median: the first steps after a load (the engine still compiling) would
  // flatten the plot otherwise.
  let hi = 0.2;
  for (const t of recent) if (t.length > 0) hi = Math.max(hi, 3 * stats(t).medianMs);
  const series = recent.map((t, i) => {
    const h = new Float64Array(t.length * 5);
    for (let k = 0; k < t.length; k++) {
      h[5 * k] = k;
      h[5 * k + 1] = t[k];
    }
    return { h, field: 1, colour: COLOURS[i] };
  });
  plot(canvas, {
    x: [0, TIME_POINTS],
    y: [0, hi],
    xStep: 50,
    xLabel: (k) => (k === TIME_POINTS ? 'now' : `−${TIME_POINTS - k}`),
    series,
    ticks: [0, hi / 2].map((v) => Number(v.toPrecision(2))),
    lines: [],
  });
  const ctx = context(canvas);
  ctx.font = '11px system-ui, sans-serif';
  ctx.textAlign = 'left';
  recent.forEach((t, i) => {
    const m = stats(t);
    ctx.fillStyle = COLOURS[i];
    const value = m.n > 0 ? `${(m.medianMs * 1000).toFixed(0)} µs median` : '—';
    ctx.fillText(`${LABELS[i]}: ${value}`, 44, 14 + 13 * i);
  });
}

// ---------------------------------------------------------------- the QP panel

const QP_COLOURS = { barrier: '#1971c2', feasibility: '#9c36b5', bound: '#868e96' };
const CONTROL_NAMES = ['δ̇', 'ȧ'];

/// What a row of the QP is called on the page.
function rowName(role, names) {
  if (role.kind === 'barrier') return `dCBF, ${names[role.item] ?? `item ${role.item}`}`;
  if (role.kind === 'bound') return `bound, ${CONTROL_NAMES[role.control]} ${role.upper ? '≤' : '≥'}`;
  return `feasibility ${role.index + 1}`;
}

/// The part of the convex polygon `poly` where g · p ≤ h (Sutherland–Hodgman, one half-plane).
function clipHalfPlane(poly, g, h) {
  const out = [];
  const f = (p) => g[0] * p[0] + g[1] * p[1] - h;
  for (let i = 0; i < poly.length; i++) {
    const a = poly[i];
    const b = poly[(i + 1) % poly.length];
    const fa = f(a);
    const fb = f(b);
    if (fa <= 0) out.push(a);
    if ((fa < 0 && fb > 0) || (fa > 0 && fb < 0)) {
      const s = fa / (fa - fb);
      out.push([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]);
    }
  }
  return out;
}

/// The view of the (δ̇, ȧ) plane: the bound box, y and ŷ, padded.
function qpRange(v) {
  const box = { lo: [Infinity, Infinity], hi: [-Infinity, -Infinity] };
  for (const r of v.rows) {
    if (r.role.kind !== 'bound') continue;
    const j = r.role.control;
    if (r.role.upper) box.hi[j] = r.h / r.g[j];
    else box.lo[j] = r.h / r.g[j];
  }
  const lo = [0, 1].map((j) => Math.min(box.lo[j], v.y[j], v.yhat[j]));
  const hi = [0, 1].map((j) => Math.max(box.hi[j], v.y[j], v.yhat[j]));
  return [0, 1].map((j) => {
    const pad = 0.12 * Math.max(hi[j] - lo[j], 1e-3);
    return [lo[j] - pad, hi[j] + pad];
  });
}

function drawQp() {
  const canvas = $('qp-plot');
  const ctx = context(canvas);
  const r = canvas.getBoundingClientRect();
  ctx.clearRect(0, 0, r.width, r.height);
  const v = state.sim.qpView();
  state.drawn.qp = v;
  if (!v) return;
  const [rx, ry] = qpRange(v);
  const pad = { l: 36, r: 8, t: 8, b: 18 };
  const W = r.width - pad.l - pad.r;
  const H = r.height - pad.t - pad.b;
  const X = (x) => pad.l + ((x - rx[0]) / (rx[1] - rx[0])) * W;
  const Y = (y) => pad.t + (1 - (y - ry[0]) / (ry[1] - ry[0])) * H;
  // Axes through zero, with the bounds' values as ticks.
  ctx.font = '10px system-ui, sans-serif';
  ctx.fillStyle = '#6c757d';
  ctx.strokeStyle = '#dee2e6';
  ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(X(0), pad.t);
  ctx.lineTo(X(0), pad.t + H);
  ctx.moveTo(pad.l, Y(0));
  ctx.lineTo(pad.l + W, Y(0));
  ctx.stroke();
  ctx.textAlign = 'center';
  for (const x of [rx[0], 0, rx[1]]) ctx.fillText(formatTick(x), X(x), pad.t + H + 12);
  ctx.textAlign = 'right';
  for (const y of [ry[0], 0, ry[1]]) ctx.fillText(formatTick(y), pad.l - 4, Y(y) + 3);
  ctx.fillText('ȧ', pad.l - 4, pad.t + 9);
  ctx.textAlign = 'left';
  ctx.fillText('δ̇', pad.l + W - 10, Y(0) - 4);
  // The set where every row holds as posed, shaded; after a relaxation, the loosened set.
  const view = [[rx[0], ry[0]], [rx[1], ry[0]], [rx[1], ry[1]], [rx[0], ry[1]]];
  let feasible = view;
  let loosened = view;
  for (const row of v.rows) {
    feasible = clipHalfPlane(feasible, row.g, row.h);
    loosened = clipHalfPlane(loosened, row.g, row.loosened ?? row.h);
  }
  const fill = (poly, colour) => {
    if (poly.length < 3) return;
    ctx.fillStyle = colour;
    ctx.beginPath();
    poly.forEach(([x, y], i) => (i === 0 ? ctx.moveTo(X(x), Y(y)) : ctx.lineTo(X(x), Y(y))));
    ctx.closePath();
    ctx.fill();
  };
  fill(feasible, 'rgba(28, 126, 214, 0.16)');
  if (v.slack !== null) fill(loosened, 'rgba(224, 49, 49, 0.12)');
  state.drawn.qpFeasible = feasible.length >= 3;
  // Each row's line g · p = h across the view.
  ctx.save();
  ctx.beginPath();
  ctx.rect(pad.l, pad.t, W, H);
  ctx.clip();
  const line = (g, h) => {
    const pts = [];
    if (Math.abs(g[1]) > Math.abs(g[0]) * 1e-9) {
      for (const x of rx) pts.push([x, (h - g[0] * x) / g[1]]);
    } else if (g[0] !== 0) {
      for (const y of ry) pts.push([h / g[0], y]);
    }
    if (pts.length < 2) return;
    ctx.beginPath();
    ctx.moveTo(X(pts[0][0]), Y(pts[0][1]));
    ctx.lineTo(X(pts[1][0]), Y(pts[1][1]));
    ctx.stroke();
  };
  for (const row of v.rows) {
    ctx.strokeStyle = QP_COLOURS[row.role.kind];
    ctx.lineWidth = row.active ? 3 : 1.2;
    ctx.setLineDash(row.role.kind === 'bound' ? [4, 3] : []);
    line(row.g, row.h);
    if (row.loosened !== null) {
      ctx.lineWidth = 1.2;
      ctx.setLineDash([6, 4]);
      line(row.g, row.loosened);
    }
  }
  ctx.setLineDash([]);
  // y → ŷ.
  const [yx, yy] = [X(v.y[0]), Y(v.y[1])];
  const [hx, hy] = [X(v.yhat[0]), Y(v.yhat[1])];
  segment(ctx, [yx, yy], [hx, hy], '#495057', 1);
  ctx.strokeStyle = COLOURS[NODE];
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.arc(yx, yy, 5, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.fillStyle = COLOURS[DCBF];
  ctx.beginPath();
  ctx.arc(hx, hy, 4, 0, 2 * Math.PI);
  ctx.fill();
  ctx.restore();
  if (v.slack !== null) label(ctx, `QP RELAXED (slack ${v.slack.toExponential(1)})`, pad.l + 6, pad.t + 14, '#e03131', 'left');
  drawQpText(v);
}

/// The panel's numbers: y, ŷ, the status and a line per row (rewritten when the QP changes).
function drawQpText(v) {
  const f = (x) => (Math.abs(x) < 5e-4 ? '0.000' : x.toFixed(3));
  const pair = (p) => `(${f(p[0])}, ${f(p[1])})`;
  const names = state.sim.rows().items.map((it) => it.name);
  const active = v.rows.filter((r) => r.active).map((r) => rowName(r.role, names));
  const status = v.slack === null ? 'solved' : `relaxed, slack ${v.slack.toExponential(2)}`;
  const law = v.law ? ` · backup “${v.law}”` : '';
  const text = `t = ${v.t.toFixed(2)} s${v.live ? ' (after your change)' : ''} · y = ${pair(v.y)} → ŷ = ${pair(v.yhat)} · ` +
    `${status} · active: ${active.length > 0 ? active.join(', ') : 'none (ŷ = y)'}${law}`;
  const numbers = $('qp-numbers');
  if (numbers.textContent !== text) numbers.textContent = text;
  const html = v.rows.map((r) => {
    const g = `${f(r.g[0])} δ̇ ${r.g[1] < 0 ? '−' : '+'} ${f(Math.abs(r.g[1]))} ȧ ≤ ${f(r.h)}`;
    const at = f(r.g[0] * v.yhat[0] + r.g[1] * v.yhat[1]);
    const cls = [r.active ? 'active' : '', r.loosened !== null ? 'loosened' : ''].join(' ').trim();
    const held = r.loosened !== null ? ` (held to ${f(r.loosened)})` : '';
    return `<tr class="${cls}" data-kind="${r.role.kind}"><td>${escapeHtml(rowName(r.role, names))}</td><td>${g}${held}</td><td>${at}${r.active ? ' active' : ''}</td></tr>`;
  }).join('');
  const body = $('qp-rows').tBodies[0];
  if (body.innerHTML !== html) body.innerHTML = html;
}

// ---------------------------------------------------------------- status line

function drawStatus(now) {
  const sim = state.sim;
  const cars = sim.cars();
  const parts = [`<span>t = ${sim.time.toFixed(1)} / ${sim.duration.toFixed(0)} s · seed ${sim.seed} · ${sim.solver} · ${sim.barrier} rows</span>`];
  for (let i = 0; i < sim.carCount; i++) {
    const c = cars[i];
    const cls = c.minB < -1e-3 ? 'unsafe' : 'ok';
    let text = `<span><span class="car" style="color:${COLOURS[i]}">${LABELS[i]}</span> b = ${c.b.toFixed(1)}, ` +
      `min <span class="${cls}">${c.minB.toFixed(2)}</span>`;
    if (i === DCBF) {
      if (sim.barrier === 'footprint') {
        const k = c.minBItems < -1e-3 ? 'unsafe' : 'ok';
        text += ` · corners min <span class="${k}">${c.minBItems.toFixed(2)}</span>`;
      }
      const relaxed = c.qp.relaxed;
      text += relaxed
        ? ` · <span class="unsafe">QP relaxed, slack ${c.qp.slack.toExponential(1)}</span>`
        : ' · QP solved';
      // The round's count of recorded 0.01 s samples whose QP was relaxed: always shown.
      const n = c.qp.relaxedSamples;
      const title = 'title="recorded 0.01 s samples of this round whose QP was relaxed"';
      text += n > 0
        ? ` <span class="relax-count bad" ${title}>${n} relaxed samples, max slack ${c.qp.maxSlack.toExponential(1)}</span>`
        : ` <span class="relax-count${relaxed ? ' bad' : ''}" ${title}>0 relaxed samples</span>`;
      const { active, feasibility: f } = sim.rows();
      text += ` · active rows: ${active.barrier} dCBF, ${active.bound} bound, ${active.feasibility} feasibility`;
      if (f.lawIndex !== null) text += ` · backup “${escapeHtml(f.law)}”`;
      if (f.uncertifiedPeriods > 0) text += ` · <span class="unsafe">${f.uncertifiedPeriods} uncertified periods</span>`;
    }
    if (c.contacts.samples > 0) text += ` · <span class="unsafe">touched the vehicle (${c.contacts.samples} samples)</span>`;
    if (c.contacts.touching && !state.touching[i]) announce(`${LABELS[i]} touched the vehicle`);
    state.touching[i] = c.contacts.touching;
    if (c.error) text += ` · <span class="unsafe">stopped: ${escapeHtml(c.error)}</span>`;
    parts.push(`${text}</span>`);
  }
  const html = parts.join('');
  const status = $('status');
  if (status.innerHTML !== html) status.innerHTML = html;
  const banner = $('banner');
  const show = now < state.banner.until;
  if (show && banner.textContent !== state.banner.text) banner.textContent = state.banner.text;
  const info = show && state.banner.info && state.errors.length === 0;
  if (banner.classList.contains('info') !== info) banner.classList.toggle('info', info);
  if (banner.hidden === show && state.errors.length === 0) banner.hidden = !show;
}

/// With "you drive": each of the visitor's cars' counts across the rounds.
function drawTally() {
  const el = $('tally');
  if (!state.sim.driver) return;
  const t = state.sim.tallies();
  const part = (i) => `<span style="color:${COLOURS[i]}">${LABELS[i]}</span>: ${t[i].unsafeSamples} samples with b &lt; 0, ` +
    `${t[i].contacts} touching the vehicle`;
  const html = `Across ${t[0].rounds} round${t[0].rounds === 1 ? '' : 's'} (${(t[0].samples / 100).toFixed(1)} s): ${part(NODE)} · ${part(DCBF)}`;
  if (el.innerHTML !== html) el.innerHTML = html;
}

function escapeHtml(text) {
  return text.replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' })[c]);
}

// ---------------------------------------------------------------- the read-only test hook

function lidarSummary() {
  const sim = state.sim;
  const car = Math.min(state.lidarCar, sim.carCount - 1);
  const d = sim.scan(car);
  let sum = 0;
  let min = Infinity;
  let hits = 0;
  for (const v of d) {
    sum += v;
    min = Math.min(min, v);
    if (v < 30 - 1e-9) hits += 1;
  }
  return { car: LABELS[car], noise: sim.noise, rays: d.length, sum, min, mean: sum / d.length, hits };
}

function carsNow() {
  return state.sim.cars().map((c, i) => ({
    label: LABELS[i],
    b: c.b,
    minB: c.minB,
    minBItems: c.minBItems,
    contacts: c.contacts.samples,
    touching: c.contacts.touching,
    pose: c.pose,
    controls: c.controls,
    qp: c.qp,
    error: c.error,
  }));
}

/// The dCBF car's rows now: its items (with whether each row is active), their disk, the active
/// rows of its QP and the feasibility layer.
function dcbfNow() {
  const r = state.sim.rows();
  const f = r.feasibility;
  return {
    barrier: r.mode,
    items: r.items,
    itemDisk: { x: r.itemDisk.cx, y: r.itemDisk.cy, r: r.itemDisk.radius },
    activeRows: { dcbf: r.active.barrier, bounds: r.active.bound, feasibility: r.active.feasibility },
    feasibility: { law: f.lawIndex !== null ? f.law : null, score: f.score ?? NaN, uncertifiedPeriods: f.uncertifiedPeriods, rows: f.rows },
  };
}

function relaxationsNow() {
  const sim = state.sim;
  const readings = sim.cars();
  const now = performance.now();
  const cars = [];
  for (let i = 0; i < readings.length; i++) {
    const qp = readings[i].qp;
    cars.push({
      label: LABELS[i],
      samples: qp.relaxedSamples,
      maxSlack: qp.maxSlack,
      now: qp.relaxed,
      flashing: now < (state.relax.until[i] ?? 0),
      flashes: state.relax.flashes[i] ?? 0,
    });
  }
  return { cars, flashing: cars.some((c) => c.flashing), flashes: cars.reduce((a, c) => a + c.flashes, 0) };
}

/// Times `periods` control periods of a fresh round (the benchmark of the README's figure):
/// the per-period times measured inside wasm, and the wall time of each whole call.
function benchmark({ controller = 'dcbf', barrier = 'footprint', solver = 'dopri5', noise = 0.4, seed = 1, periods = 100, repeats = 5 } = {}) {
  const per = [];
  const walls = [];
  // One round first, unmeasured, so that the engine has compiled the hot code with its
  // optimising tier.
  wasm.timeControlPeriodsIn(state.models, barrier, controller, solver, noise, seed, periods);
  for (let r = 0; r < repeats; r++) {
    const t0 = performance.now();
    const times = wasm.timeControlPeriodsIn(state.models, barrier, controller, solver, noise, seed, periods);
    walls.push(performance.now() - t0);
    per.push(...times);
  }
  const s = stats(per);
  return { controller, barrier, solver, noise, seed, periods, repeats, ...s, callMs: walls, crossOriginIsolated: self.crossOriginIsolated === true };
}

/// A fresh round of its own, stepped as `cargo run -p dcbf-web --example step_time` steps its
/// native one (0.25 s calls at 5x until 10 s, 40 % noise, the given seed and mode): each car's
/// smallest `b`, smallest `b_q` and contact samples, to compare with the native figures.
function round({ barrier = 'footprint', seed = 1, seconds = 10 } = {}) {
  const sim = new wasm.Simulation(state.models, seed);
  try {
    sim.setBarrier(barrier);
    sim.setNoise(0.4);
    sim.setSpeed(5);
    while (sim.time < seconds - 1e-9) sim.step(0.25);
    const cars = sim.cars();
    return {
      minB: cars.map((c) => c.minB),
      minBItems: cars.map((c) => c.minBItems),
      contacts: cars.map((c) => c.contacts.samples),
    };
  } finally {
    sim.free();
  }
}

window.dcbfDemo = Object.freeze({
  get ready() { return state.ready; },
  get errors() { return [...state.errors]; },
  get loadMs() { return state.loadMs; },
  get playing() { return state.playing; },
  get time() { return state.sim.time; },
  get simTime() { return state.sim.simTime; },
  get seed() { return state.sim.seed; },
  get solver() { return state.sim.solver; },
  get speed() { return state.sim.speed; },
  get noise() { return state.sim.noise; },
  get barrier() { return state.sim.barrier; },
  get cars() { return carsNow(); },
  get dcbf() { return dcbfNow(); },
  get relaxations() { return relaxationsNow(); },
  /// The dCBF car's QP as the simulation has it now (`Simulation.qpView()`), and as the panel
  /// last drew it.
  get qp() { return state.sim.qpView(); },
  get qpDrawn() { return state.drawn.qp ?? null; },
  get driver() { return state.sim.driver; },
  /// The driver's command last sent, [δ̇, ȧ].
  get command() { return [...state.command]; },
  get tallies() { return state.sim.tallies(); },
  get gains() { return state.sim.gains(); },
  /// Every named reading of the bindings as they hand it out.
  readings() {
    const sim = state.sim;
    return {
      cars: sim.cars(), rows: sim.rows(), obstacle: sim.obstacle(), disk: sim.disk(), bounds: sim.bounds(),
      qp: sim.qpView(), tallies: sim.tallies(), gains: sim.gains(),
    };
  },
  /// What the last frame drew of the dCBF car's rows.
  get drawn() { return { ...state.drawn, flashing: [...state.drawn.flashing] }; },
  get obstacle() {
    const { cx: x, cy: y, length, width, speed } = state.sim.obstacle();
    return { x, y, length, width, speed };
  },
  /// The client (viewport CSS pixel) coordinates of the world point (x, y), m.
  toClient(x, y) {
    const [sx, sy] = toScreen(x, y);
    const r = $('road').getBoundingClientRect();
    return { x: r.left + sx, y: r.top + sy };
  },
  get metresPerPixel() { return 1 / state.camera.scale; },
  get lidar() { return lidarSummary(); },
  get stepTimes() {
    const sim = state.sim;
    const cars = [];
    for (let i = 0; i < sim.carCount; i++) cars.push({ label: LABELS[i], ...stats(sim.stepTimes(i)) });
    return { solver: sim.solver, crossOriginIsolated: self.crossOriginIsolated === true, cars };
  },
  get fps() { return Math.max(0, state.frames.length - 1); },
  benchmark,
  round,
});

// ---------------------------------------------------------------- start

$('timer-note').textContent = self.crossOriginIsolated ? '' : '(0.1 ms timer here)';
wireControls();
start();
