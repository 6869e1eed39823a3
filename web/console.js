// Morphing MILR operator console. Plain ES module: no build step, no CDN, REST + /ws only.
import { api, ApiError, StateStream, withToken } from "./api.js";

const $ = (id) => document.getElementById(id);
const HEARTBEAT_MS = 200; // well inside the default 0.5 s deadman
const LOG_MAX = 300;
const MOTION_MODES_BLOCKED = new Set(["estop", "fault"]);
const ERROR_BITS = [
  [0x01, "voltage"],
  [0x04, "overheat"],
  [0x08, "encoder"],
  [0x10, "shock"],
  [0x20, "overload"],
];
const TEMP_WARN_C = 60;
const TEMP_BAD_C = 70;
const VOLT_RANGE_V = [9.5, 12.8]; // 12 V supply; both servo models stop below ~9.5 V in practice
const LOAD_WARN_PCT = 80;

const ui = {
  state: null,
  gaits: ["lateral_undulation", "sidewinding", "rolling", "twisting"],
  lease: sessionStorage.getItem("milr_lease"),
  heartbeatTimer: null,
  lastMode: null,
  lastFaults: new Set(),
  lastWarnings: new Set(),
  lastHolder: undefined,
  renderPending: false,
  connected: false,
};

// ---------- event log ----------
function log(kind, text) {
  const li = document.createElement("li");
  li.className = kind;
  const t = document.createElement("span");
  t.className = "t";
  t.textContent = new Date().toLocaleTimeString();
  li.append(t, document.createTextNode(text));
  const list = $("log");
  list.prepend(li);
  while (list.children.length > LOG_MAX) list.lastElementChild.remove();
}

async function command(label, method, path, { body, needsLease = true } = {}) {
  try {
    const result = await api(method, path, { body, lease: needsLease ? ui.lease : undefined });
    log("info", `${label}: ok`);
    return result;
  } catch (err) {
    const hint = err instanceof ApiError && needsLease && !ui.lease ? " (take control first: L)" : "";
    log("error", `${label} refused: ${err.message}${hint}`);
    $("controls-hint").textContent = `${label} refused: ${err.message}`;
    return null;
  }
}

// ---------- actions ----------
const GAIT_KEYS = ["A_deg", "xi", "omega_hz", "G", "A_h_deg", "A_v_deg", "roll_speed_deg_s"];
function gaitParams() {
  const gait = (ui.state && ui.state.gait) || {};
  return Object.fromEntries(GAIT_KEYS.filter((k) => typeof gait[k] === "number").map((k) => [k, gait[k]]));
}

const actions = {
  estop: () => command("E-STOP", "POST", "/api/estop", { needsLease: false }),
  run: () => command("Run", "POST", "/api/run"),
  stop: () => command("Stop", "POST", "/api/stop"),
  home: () => command("Home", "POST", "/api/home"),
  reset: () => command("Reset", "POST", "/api/reset"),
  // PUT replaces the whole gait: carry the current parameters over so only the template changes.
  gait: (name) => command(`Gait ${name}`, "PUT", "/api/gait", { body: { ...gaitParams(), name } }),
  take: takeLease,
  release: releaseLease,
};

// ---------- lease and heartbeat ----------
function setLease(id) {
  ui.lease = id;
  if (id) sessionStorage.setItem("milr_lease", id);
  else sessionStorage.removeItem("milr_lease");
  clearInterval(ui.heartbeatTimer);
  ui.heartbeatTimer = id ? setInterval(heartbeat, HEARTBEAT_MS) : null;
  renderLease();
}

async function takeLease() {
  const name = $("lease-name").value.trim() || "console";
  try {
    const result = await api("POST", "/api/lease", { body: { name } });
    setLease(result.lease);
    log("info", `took control as ${result.holder ?? name}`);
  } catch (err) {
    log("error", `take control refused: ${err.message}`);
  }
}

async function releaseLease() {
  if (!ui.lease) return;
  const id = ui.lease;
  setLease(null);
  try {
    await api("DELETE", "/api/lease", { lease: id });
    log("info", "released control");
  } catch (err) {
    log("error", `release failed: ${err.message}`);
  }
}

let heartbeatInFlight = false;
async function heartbeat() {
  if (!ui.lease || heartbeatInFlight) return;
  heartbeatInFlight = true;
  try {
    await api("POST", "/api/lease/heartbeat", { lease: ui.lease });
  } catch (err) {
    // 0 = network error: keep the lease and keep trying; the server's deadman decides.
    if (err instanceof ApiError && err.status !== 0) {
      log("warning", `lost control: ${err.message}`);
      setLease(null);
    }
  } finally {
    heartbeatInFlight = false;
  }
}

// ---------- rendering ----------
function fmt(x, digits = 1) {
  return typeof x === "number" && Number.isFinite(x) ? x.toFixed(digits) : "–";
}

function holderOf(lease) {
  if (!lease) return null;
  if (typeof lease === "string") return lease;
  return lease.holder ?? lease.name ?? null;
}

function renderLease() {
  const holder = ui.state ? holderOf(ui.state.lease) : null;
  const mine = Boolean(ui.lease);
  $("lease-text").textContent = mine
    ? `you hold control${holder ? ` (${holder})` : ""}`
    : holder
      ? `control: ${holder}`
      : "control: free";
  $("lease-box").dataset.mine = String(mine);
  $("lease-take").disabled = mine || !ui.connected || Boolean(holder);
  $("lease-release").disabled = !mine;
}

function problemKey(p) {
  return `${p.code}|${p.motor_id ?? ""}|${p.message}`;
}

function describeProblem(p) {
  return `${p.code}${p.motor_id != null ? ` (motor ${p.motor_id})` : ""}: ${p.message}`;
}

function motorList(motors) {
  if (!motors) return [];
  if (Array.isArray(motors)) return motors;
  return Object.entries(motors).map(([id, m]) => ({ motor_id: Number(id), ...m }));
}

function motorLoad(m, joints) {
  if (typeof m.load === "number") return m.load;
  if (typeof m.load_pct === "number") return m.load_pct;
  if (!joints) return null;
  // Default ID plan (docs/hardware.md): joint i has left cable motor 2i+1 and right cable motor 2i+2.
  const id = m.motor_id ?? m.id;
  const n = (joints.load_left || []).length;
  if (id >= 1 && id <= 2 * n) {
    const i = Math.floor((id - 1) / 2);
    return (id % 2 === 1 ? joints.load_left : joints.load_right)[i];
  }
  return null;
}

function renderMotors(state) {
  const body = $("motors").tBodies[0];
  const rows = motorList(state.motors);
  while (body.rows.length > rows.length) body.deleteRow(-1);
  while (body.rows.length < rows.length) {
    const tr = body.insertRow();
    for (let c = 0; c < 6; c++) tr.insertCell();
  }
  rows.forEach((m, k) => {
    const tr = body.rows[k];
    const id = m.motor_id ?? m.id;
    const temp = m.temperature_c ?? m.temperature;
    const volt = m.voltage_v ?? m.voltage;
    const bits = m.error_bits ?? 0;
    const load = motorLoad(m, state.joints);
    const names = ERROR_BITS.filter(([b]) => bits & b).map(([, n]) => n);
    if (m.alert && names.length === 0) names.push("alert");
    const bad = bits !== 0 || m.alert || (typeof temp === "number" && temp >= TEMP_BAD_C);
    const warn =
      !bad &&
      ((typeof temp === "number" && temp >= TEMP_WARN_C) ||
        (typeof volt === "number" && (volt < VOLT_RANGE_V[0] || volt > VOLT_RANGE_V[1])) ||
        (typeof load === "number" && Math.abs(load) >= LOAD_WARN_PCT));
    tr.className = bad ? "bad" : warn ? "warn" : "";
    tr.dataset.motorId = String(id);
    const cells = [
      String(id),
      m.model ?? "–",
      fmt(temp, 0),
      fmt(volt, 1),
      fmt(load, 1),
      names.length ? `${names.join(", ")} (0x${bits.toString(16).padStart(2, "0")})` : "ok",
    ];
    cells.forEach((text, c) => {
      if (tr.cells[c].textContent !== text) tr.cells[c].textContent = text;
    });
  });
}

function renderStatus(state) {
  const mode = state.mode ?? "unknown";
  const modeEl = $("mode");
  modeEl.textContent = `mode: ${mode}`;
  modeEl.dataset.mode = mode;

  const gait = state.gait || {};
  const p = (k, d = 1, u = "") => (typeof gait[k] === "number" ? `${k}=${gait[k].toFixed(d)}${u}` : null);
  $("st-gait").textContent = [gait.name, p("A_deg", 0), p("xi", 2), p("omega_hz", 2), p("G", 2)]
    .filter(Boolean)
    .join("  ");
  const morph = state.morphology || {};
  const betas = Array.isArray(morph.beta_deg) ? ` β=[${morph.beta_deg.map((b) => b.toFixed(0)).join(", ")}]°` : "";
  $("st-morph").textContent = `${morph.name ?? "–"}${betas} (absolute, head frame)`;
  $("st-time").textContent = `${fmt(state.t, 2)} s / ${state.tick ?? "–"}`;
  const loop = state.loop || {};
  $("st-loop").textContent =
    `${fmt(loop.rate_hz, 1)} Hz, lateness p50 ${fmt(loop.lateness_p50_ms, 2)} / p99 ${fmt(loop.lateness_p99_ms, 2)} ms, ` +
    `overruns ${loop.overruns ?? "–"}`;

  const list = $("problems");
  list.replaceChildren();
  for (const f of state.faults || []) {
    const li = document.createElement("li");
    li.className = "fault";
    li.textContent = `FAULT ${describeProblem(f)}`;
    list.append(li);
  }
  for (const w of state.warnings || []) {
    const li = document.createElement("li");
    li.className = "warning";
    li.textContent = `warning ${describeProblem(w)}`;
    list.append(li);
  }

  // Motion controls are off in estop and fault, with the reason on the page.
  const blocked = MOTION_MODES_BLOCKED.has(mode);
  for (const b of document.querySelectorAll("button.motion, #gait-buttons button")) b.disabled = blocked;
  const banner = $("estop-banner");
  if (blocked) {
    const reasons = (state.faults || []).map(describeProblem);
    banner.textContent =
      mode === "estop"
        ? "E-STOP latched: cable torque is off. Motion controls are disabled until Reset (Shift+X)."
        : `FAULT: ${reasons.join("; ") || "see events"}. Motion controls are disabled until Reset.`;
    banner.hidden = false;
  } else {
    banner.hidden = true;
  }
  for (const b of document.querySelectorAll("#gait-buttons button")) {
    b.classList.toggle("active", b.dataset.gait === gait.name);
  }
}

function logChanges(state) {
  if (state.mode !== ui.lastMode) {
    log(state.mode === "estop" || state.mode === "fault" ? "fault" : "info", `mode ${ui.lastMode ?? "–"} → ${state.mode}`);
    ui.lastMode = state.mode;
  }
  const faults = new Map((state.faults || []).map((f) => [problemKey(f), f]));
  for (const [k, f] of faults) if (!ui.lastFaults.has(k)) log("fault", `fault ${describeProblem(f)}`);
  for (const k of ui.lastFaults) if (!faults.has(k)) log("info", `fault cleared: ${k.split("|")[0]}`);
  ui.lastFaults = new Set(faults.keys());
  const warnings = new Map((state.warnings || []).map((w) => [problemKey(w), w]));
  for (const [k, w] of warnings) if (!ui.lastWarnings.has(k)) log("warning", `warning ${describeProblem(w)}`);
  ui.lastWarnings = new Set(warnings.keys());
  const holder = holderOf(state.lease);
  if (holder !== ui.lastHolder) {
    if (ui.lastHolder !== undefined) log("info", holder ? `control taken by ${holder}` : "control released");
    ui.lastHolder = holder;
  }
}

function onState(state) {
  ui.state = state;
  logChanges(state);
  if (ui.renderPending) return;
  ui.renderPending = true;
  requestAnimationFrame(() => {
    ui.renderPending = false;
    renderStatus(ui.state);
    renderMotors(ui.state);
    renderLease();
  });
}

function onStatus(status, detail) {
  const el = $("conn");
  el.dataset.state = status;
  el.textContent = status === "connected" ? "connected" : status;
  const wasConnected = ui.connected;
  ui.connected = status === "connected";
  $("offline").hidden = status !== "offline" && status !== "reconnecting";
  $("offline-detail").textContent = detail;
  if (wasConnected && !ui.connected) log("error", `connection lost: ${detail}`);
  if (!wasConnected && ui.connected) {
    log("info", "connected to the server");
    loadSceneOnce();
  }
  document.body.dataset.conn = status;
  renderLease();
}

// The 3D view loads once the server answers; viser's client reconnects its own socket after that.
// ?scene=off leaves it out (a low-power status console: software WebGL costs a whole CPU core).
const SCENE_ON = new URLSearchParams(window.location.search).get("scene") !== "off";
let sceneLoadedOnce = false;
function loadSceneOnce() {
  if (!SCENE_ON || sceneLoadedOnce) return;
  $("viser").src = withToken("/viser/");
  sceneLoadedOnce = true;
}

// ---------- keyboard ----------
const KEYS = [
  ["Space", "E-STOP (no lease needed)", () => actions.estop()],
  ["R", "Run", () => actions.run()],
  ["S", "Stop (controlled)", () => actions.stop()],
  ["H", "Home (straight, planes aligned)", () => actions.home()],
  ["Shift+X", "Reset after e-stop / fault", () => actions.reset()],
  ["L", "Take control (lease)", () => actions.take()],
  ["Shift+L", "Release control", () => actions.release()],
];

function keyName(event) {
  if (event.code === "Space") return "Space";
  const base = event.key.length === 1 ? event.key.toUpperCase() : event.key;
  return event.shiftKey && base !== "Shift" ? `Shift+${base}` : base;
}

function isTyping(target) {
  if (!target || !target.tagName) return false;
  const tag = target.tagName.toLowerCase();
  if (tag === "textarea" || target.isContentEditable) return true;
  if (tag !== "input") return false;
  return !["button", "checkbox", "radio", "range", "submit"].includes((target.type || "").toLowerCase());
}

function onKeyDown(event) {
  if (event.ctrlKey || event.metaKey || event.altKey) return;
  const name = keyName(event);
  // E-STOP wins everywhere except while typing into a text field.
  if (name === "Space" && !isTyping(event.target)) {
    event.preventDefault();
    if (!event.repeat) actions.estop();
    return;
  }
  if (isTyping(event.target) || event.repeat) return;
  const entry = KEYS.find(([k]) => k === name);
  if (entry) {
    event.preventDefault();
    entry[2]();
  }
}

// A space on a focused button would also "click" it on keyup; the E-STOP already fired on keydown.
function onKeyUp(event) {
  if (event.code === "Space" && !isTyping(event.target)) event.preventDefault();
}

function attachKeys(win) {
  win.addEventListener("keydown", onKeyDown, true);
  win.addEventListener("keyup", onKeyUp, true);
}

function renderKeys() {
  const table = $("keys");
  table.replaceChildren();
  for (const [k, what] of KEYS) {
    const tr = table.insertRow();
    const kbd = document.createElement("kbd");
    kbd.textContent = k;
    tr.insertCell().append(kbd);
    tr.insertCell().textContent = what;
  }
}

function buildGaitButtons() {
  const row = $("gait-buttons");
  row.replaceChildren();
  ui.gaits.forEach((name, k) => {
    const b = document.createElement("button");
    b.type = "button";
    b.dataset.gait = name;
    b.innerHTML = `${name.replace(/_/g, " ")} <kbd>${k + 1}</kbd>`;
    b.addEventListener("click", () => actions.gait(name));
    row.append(b);
    KEYS.push([String(k + 1), `Gait: ${name.replace(/_/g, " ")}`, () => actions.gait(name)]);
  });
}

async function loadLimits() {
  try {
    const limits = await api("GET", "/api/limits");
    if (limits && Array.isArray(limits.gaits) && limits.gaits.length) ui.gaits = limits.gaits;
  } catch (err) {
    log("warning", `could not read /api/limits, using the built-in gait list: ${err.message}`);
  }
}

async function main() {
  $("estop").addEventListener("click", () => actions.estop());
  $("lease-take").addEventListener("click", () => actions.take());
  $("lease-release").addEventListener("click", () => actions.release());
  for (const b of document.querySelectorAll("#motion-buttons button")) {
    b.addEventListener("click", () => actions[b.dataset.action]());
  }
  attachKeys(window);
  // The viser view is same-origin: its keys reach the same handlers, so space stops the robot there too.
  $("viser").addEventListener("load", () => {
    try {
      const win = $("viser").contentWindow;
      if (win && win.location.href !== "about:blank") attachKeys(win);
    } catch (err) {
      console.warn("cannot attach shortcuts to the 3D view", err);
    }
  });
  if (!SCENE_ON) {
    $("scene-pane").classList.add("off");
    $("scene-pane").dataset.note = "3D view off (?scene=off)";
  }
  await loadLimits();
  buildGaitButtons();
  renderKeys();
  if (ui.lease) setLease(ui.lease); // resume the heartbeat after a reload; the server refuses a stale id
  const stream = new StateStream({ onState, onStatus });
  stream.connect();
  window.milrConsole = { ui, actions, stream }; // for the browser tests and the devtools console
}

main();
