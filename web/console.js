// Morphing MILR operator console. Plain ES module: no build step, no CDN, REST + /ws only.
// Everything the page shows about gaits, parameters, ranges and motor IDs comes from the server
// (GET /api/limits, the state stream): a parameter added to the server's table appears here unchanged.
import { api, ApiError, withToken, wsUrl } from "./api.js";
import { listText, PHASE_TEXT, renderJoints } from "./joints.js";
import { mountTrials } from "./trials.js";

const $ = (id) => document.getElementById(id);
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
const STEER_FIELD = "offset_deg";
// What a joint's three motors drive, keyed to the ID plan and loads of the state's `joints`.
const DRIVES = [
  { role: "left", label: "L cable", ids: "cable_left_ids", load: "load_left" },
  { role: "right", label: "R cable", ids: "cable_right_ids", load: "load_right" },
  { role: "roll", label: "roll base", ids: "roll_ids", load: null },
];
const BASE_TITLE = document.title;

const ui = {
  state: null,
  limits: null,
  lease: null,
  deadmanS: null,
  worker: null,
  lastMode: null,
  lastFaults: new Set(),
  lastWarnings: new Set(),
  lastHolder: undefined,
  renderPending: false,
  connected: false,
  leaseSync: { busy: false, again: false, taking: false },
  steer: { target: null, sending: false, sentAt: 0, refused: false },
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

/** The server's detail verbatim, plus any 422 field error it does not already spell out. */
function describeError(err) {
  if (!(err instanceof ApiError)) return String((err && err.message) || err);
  const extra = err.errors
    .filter((e) => e && typeof e.message === "string" && !err.detail.includes(e.message))
    .map((e) => `${e.field}: ${e.message}`);
  return extra.length ? `${err.detail} (${extra.join("; ")})` : err.detail;
}

async function command(label, method, path, { body, needsLease = true, quiet = false } = {}) {
  try {
    const result = await api(method, path, { body, lease: needsLease ? ui.lease : undefined });
    if (!quiet) log("info", `${label}: ok`);
    return { ok: true, result };
  } catch (err) {
    const text = describeError(err);
    const hint = err instanceof ApiError && err.status !== 0 && needsLease && !ui.lease ? " (take control first: L)" : "";
    log("error", `${label} refused: ${text}${hint}`);
    $("controls-hint").textContent = `${label} refused: ${text}`;
    return { ok: false, error: err };
  }
}

// ---------- actions ----------
function paramList() {
  return ui.limits ? Object.values(ui.limits.params) : [];
}

/** PUT replaces the whole gait: every parameter of the table, at its current target, under `name`. */
function wholeGait(name) {
  const gait = ui.state ? ui.state.gait : {};
  return { name, ...Object.fromEntries(paramList().map((p) => [p.field, gait[p.field]])) };
}

/** The transition mode the operator chose, as request fields: none for "default" (the server's setting). */
function transitionFields() {
  const mode = $("transition-mode").value;
  return mode ? { transition: mode } : {};
}

/** Body of POST /api/run and /api/home: only when a transition mode was chosen. */
function motionBody() {
  const fields = transitionFields();
  return Object.keys(fields).length ? fields : undefined;
}

function withMode(label) {
  const mode = transitionFields().transition;
  return mode ? `${label} (transition ${mode})` : label;
}

const actions = {
  estop: () => command("E-STOP", "POST", "/api/estop", { needsLease: false }),
  run: () => command(withMode("Run"), "POST", "/api/run", { body: motionBody() }),
  stop: () => command("Stop", "POST", "/api/stop", { needsLease: false }),
  home: () => command(withMode("Home"), "POST", "/api/home", { body: motionBody() }),
  reset: () => command("Reset", "POST", "/api/reset"),
  gait: (name) =>
    command(withMode(`Gait ${name}`), "PUT", "/api/gait", { body: { ...wholeGait(name), ...transitionFields() } }),
  morphology: (name) =>
    command(withMode(`Morphology ${name}`), "PUT", "/api/morphology", { body: { name, ...transitionFields() } }),
  param: (field, value) => {
    if (field === STEER_FIELD) ui.steer.target = null; // a typed offset replaces any steering in flight
    return command(`${field}=${value}`, "PATCH", "/api/gait", { body: { [field]: value } });
  },
  steer: (direction) => steerBy(direction),
  take: takeLease,
  release: releaseLease,
};

// ---------- lease (the heartbeat itself is the link worker's) ----------
function setLease(id) {
  ui.lease = id || null;
  ui.worker.postMessage({ type: "lease", lease: ui.lease });
  if (ui.trials) ui.trials.leaseChanged();
  renderLease();
  renderBackgroundNotice();
}

async function takeLease() {
  const name = $("lease-name").value.trim() || "console";
  ui.leaseSync.taking = true;
  try {
    const result = await api("POST", "/api/lease", { body: { name } });
    ui.deadmanS = result.deadman_s;
    setLease(result.lease);
    log("info", `took control as ${result.holder}`);
  } catch (err) {
    const holder = err instanceof ApiError && err.holder && !err.detail.includes(err.holder) ? ` (held by ${err.holder})` : "";
    log("error", `take control refused: ${describeError(err)}${holder}`);
  } finally {
    ui.leaseSync.taking = false;
  }
}

async function releaseLease() {
  if (!ui.lease) return;
  const id = ui.lease;
  setLease(null); // stop the heartbeats first: a beat after the DELETE would only earn an error
  try {
    await api("DELETE", "/api/lease", { lease: id });
    log("info", "released control");
  } catch (err) {
    log("error", `release failed: ${describeError(err)}`);
  }
}

/**
 * The page and the embedded 3D panel are one operator (one session cookie): if the lease is this
 * browser session's, GET /api/lease hands its id to the page, which then heartbeats and commands with it.
 */
async function adoptSessionLease() {
  const sync = ui.leaseSync;
  // The stream can show our own new holder before the POST answers: that take is not an adoption.
  if (sync.taking) return;
  if (sync.busy) {
    sync.again = true;
    return;
  }
  sync.busy = true;
  try {
    do {
      sync.again = false;
      if (ui.lease) break;
      let r;
      try {
        r = await api("GET", "/api/lease");
      } catch (err) {
        log("warning", `could not read the lease: ${describeError(err)}`);
        break;
      }
      ui.deadmanS = r.deadman_s;
      // A take of our own may have finished while the GET was out; that id is the newer one.
      if (!ui.lease && !sync.taking && r.yours && r.lease) {
        setLease(r.lease);
        log("info", `this browser holds control (${r.holder}): the page commands with it too`);
      }
    } while (sync.again);
  } finally {
    sync.busy = false;
  }
}

// ---------- steering ----------
function decimals(step) {
  if (!(step > 0)) return 0;
  const s = String(step);
  if (s.includes("e")) return Math.max(0, Math.ceil(-Math.log10(step)));
  const dot = s.indexOf(".");
  return dot < 0 ? 0 : s.length - dot - 1;
}

function fmtParam(p, value) {
  if (Array.isArray(value)) return `[${listText(value, decimals(p.step))}]`; // per joint (G)
  return typeof value === "number" && Number.isFinite(value) ? value.toFixed(decimals(p.step)) : "–";
}

/**
 * One step of the turning offset. Presses that come faster than the state stream build on the
 * value last sent, not on a state that has not caught up yet; held keys send one PATCH at a time.
 */
function steerBy(direction, { repeat = false } = {}) {
  const p = ui.limits && ui.limits.params[STEER_FIELD];
  if (!p || !ui.state) return;
  const steer = ui.steer;
  if (repeat && steer.refused) return; // one refusal per press, not one per auto-repeat
  steer.refused = false;
  const base = steer.target ?? ui.state.gait[STEER_FIELD];
  if (typeof base !== "number") return;
  const next = Math.min(p.hi, Math.max(p.lo, base + direction * p.step));
  steer.target = Number(next.toFixed(decimals(p.step)));
  if (!steer.sending) sendSteer(p);
}

async function sendSteer(p) {
  const steer = ui.steer;
  steer.sending = true;
  let sent = null;
  try {
    while (steer.target !== null && steer.target !== sent) {
      sent = steer.target;
      const { ok } = await command(`Steer ${p.label} ${fmtParam(p, sent)} ${p.unit}`.trim(), "PATCH", "/api/gait", {
        body: { [p.field]: sent },
        quiet: true,
      });
      steer.sentAt = performance.now();
      if (!ok) {
        steer.target = null;
        steer.refused = true;
      }
    }
  } finally {
    steer.sending = false;
  }
}

function settleSteer(state) {
  const steer = ui.steer;
  if (steer.sending || steer.target === null) return;
  // Once the stream carries the last PATCH (or has had time to), the server's value is the base
  // again: it may since have been changed from the parameter field, the 3D panel or a script.
  if (state.gait[STEER_FIELD] === steer.target || performance.now() - steer.sentAt > 300) steer.target = null;
}

// ---------- rendering ----------
function fmt(x, digits = 1) {
  return typeof x === "number" && Number.isFinite(x) ? x.toFixed(digits) : "–";
}

function secs(x) {
  return String(Number(x.toFixed(2)));
}

function holderOf(state) {
  return state && state.lease ? state.lease.holder : null;
}

function renderLease() {
  const holder = holderOf(ui.state);
  const mine = Boolean(ui.lease);
  $("lease-text").textContent = mine
    ? `you hold control${holder ? ` (${holder})` : ""}`
    : holder
      ? `control: ${holder}`
      : "control: free";
  const age = ui.state && ui.state.lease ? ui.state.lease.heartbeat_age_s : null;
  $("lease-text").title = typeof age === "number" ? `last heartbeat ${fmt(age, 2)} s ago (deadman ${ui.deadmanS} s)` : "";
  $("lease-box").dataset.mine = String(mine);
  $("lease-take").disabled = mine || !ui.connected || Boolean(holder);
  $("lease-release").disabled = !mine;
}

/** The holder's tab in the background: say, in the page and in the tab strip, what a stall would do. */
function renderBackgroundNotice() {
  const banner = $("background-banner");
  const show = document.visibilityState === "hidden" && Boolean(ui.lease) && ui.deadmanS > 0;
  const title = show ? `⚠ robot stops within ${secs(ui.deadmanS)} s if heartbeats stop – ${BASE_TITLE}` : BASE_TITLE;
  if (show) {
    const text =
      `This tab is in the background and holds control. If the browser stops its heartbeats, ` +
      `the deadman makes a controlled stop of the robot within ${secs(ui.deadmanS)} s.`;
    if (banner.textContent !== text) banner.textContent = text;
  }
  banner.hidden = !show;
  if (document.title !== title) document.title = title;
}

function problemKey(p) {
  return `${p.code}|${p.motor_id ?? ""}|${p.message}`;
}

function describeProblem(p) {
  return `${p.code}${p.motor_id !== null ? ` (motor ${p.motor_id})` : ""}: ${p.message}`;
}

/** One row per motor, joint by joint from the state's ID plan; motors outside the plan last. */
function motorRows(state) {
  const joints = state.joints;
  const byId = new Map(state.motors.map((m) => [m.motor_id, m]));
  const planned = new Set();
  const rows = [];
  joints.cable_left_ids.forEach((_, i) => {
    for (const d of DRIVES) {
      const id = joints[d.ids][i];
      planned.add(id);
      const loads = d.load ? joints[d.load] : null;
      rows.push({ joint: i, drive: d, id, motor: byId.get(id) ?? null, load: loads ? loads[i] : null });
    }
  });
  for (const m of state.motors) {
    if (!planned.has(m.motor_id)) rows.push({ joint: null, drive: null, id: m.motor_id, motor: m, load: null });
  }
  return rows;
}

const MOTOR_COLS = 8;

function renderMotors(state) {
  const body = $("motors").tBodies[0];
  const rows = motorRows(state);
  while (body.rows.length > rows.length) body.deleteRow(-1);
  while (body.rows.length < rows.length) {
    const tr = body.insertRow();
    for (let c = 0; c < MOTOR_COLS; c++) tr.insertCell();
  }
  rows.forEach((row, k) => {
    const tr = body.rows[k];
    const m = row.motor;
    const temp = m ? m.temperature_c : null;
    const volt = m ? m.voltage_v : null;
    const bits = m ? m.error_bits : 0;
    const names = ERROR_BITS.filter(([b]) => bits & b).map(([, n]) => n);
    if (m && m.alert && names.length === 0) names.push("alert");
    const bad = !m || bits !== 0 || m.alert || (typeof temp === "number" && temp >= TEMP_BAD_C);
    const warn =
      !bad &&
      ((typeof temp === "number" && temp >= TEMP_WARN_C) ||
        (typeof volt === "number" && (volt < VOLT_RANGE_V[0] || volt > VOLT_RANGE_V[1])) ||
        (typeof row.load === "number" && Math.abs(row.load) >= LOAD_WARN_PCT));
    const firstOfJoint = row.joint !== null && (k === 0 || rows[k - 1].joint !== row.joint);
    tr.className = [bad ? "bad" : warn ? "warn" : "", firstOfJoint ? "joint-start" : ""].filter(Boolean).join(" ");
    tr.dataset.motorId = String(row.id);
    tr.dataset.joint = row.joint === null ? "" : String(row.joint);
    tr.dataset.drive = row.drive ? row.drive.role : "";
    const errors = !m
      ? "no report"
      : names.length
        ? `${names.join(", ")} (0x${bits.toString(16).padStart(2, "0")})`
        : "ok";
    const cells = [
      row.joint === null ? "–" : firstOfJoint ? String(row.joint) : "",
      row.drive ? row.drive.label : "not in ID plan",
      String(row.id),
      m ? m.model : "–",
      fmt(temp, 0),
      fmt(volt, 1),
      fmt(row.load, 1),
      errors,
    ];
    cells.forEach((text, c) => {
      if (tr.cells[c].textContent !== text) tr.cells[c].textContent = text;
    });
  });
}

function appliesTo(p, gaitName) {
  return p.gaits.includes(gaitName);
}

function renderParams(state) {
  const blocked = MOTION_MODES_BLOCKED.has(state.mode);
  for (const p of paramList()) {
    const row = document.querySelector(`#params .param[data-field="${CSS.escape(p.field)}"]`);
    if (!row) continue;
    const input = row.querySelector("input");
    const applies = appliesTo(p, state.gait.name);
    row.classList.toggle("unused", !applies);
    row.title = applies ? "" : `not used by ${state.gait.name.replace(/_/g, " ")}`;
    input.disabled = blocked;
    const target = state.gait[p.field];
    const perJoint = Array.isArray(target);
    // Leave a field alone while the operator edits it or its PATCH is out; the echo follows after.
    if (document.activeElement !== input && !input.dataset.pending) {
      // A per-joint list has no one number: the field is left empty (typing one sets every joint).
      const text = perJoint ? "" : fmtParam(p, target);
      if (input.value !== text && text !== "–") input.value = text;
    }
    input.placeholder = perJoint ? "per joint" : "";
    const effective = state.gait_effective[p.field];
    const eff = row.querySelector(".eff");
    const now = Array.isArray(effective) ? "per joint" : fmtParam(p, effective);
    if (eff.textContent !== now) eff.textContent = now;
    const list = row.querySelector(".perjoint");
    list.hidden = !perJoint;
    if (perJoint) {
      const digits = decimals(p.step);
      const text = `${p.field} per joint (head first): ${listText(target, digits)}` +
        (Array.isArray(effective) ? `; now ${listText(effective, digits)}` : "");
      if (list.textContent !== text) list.textContent = text;
    }
  }
}

function renderStatus(state) {
  const mode = state.mode;
  const modeEl = $("mode");
  modeEl.textContent = `mode: ${mode}`;
  modeEl.dataset.mode = mode;
  modeEl.title = `motion: ${state.motion}, safety: ${state.safety}`;

  const gait = state.gait;
  const shown = paramList()
    .filter((p) => appliesTo(p, gait.name))
    .map((p) => `${p.field}=${fmtParam(p, gait[p.field])}`);
  $("st-gait").textContent = [gait.name, ...shown].join("  ");
  const morph = state.morphology;
  const betas = ` β=[${morph.beta_deg.map((b) => b.toFixed(0)).join(", ")}]°`;
  $("st-morph").textContent = `${morph.name}${betas} (absolute, head frame)`;
  const tr = state.transition;
  const trans = $("st-trans");
  trans.textContent = tr
    ? `${tr.mode}: ${PHASE_TEXT[tr.phase] ?? tr.phase} ${fmt(tr.elapsed_s, 1)}/${fmt(tr.duration_s, 1)} s ` +
      `to β=[${tr.target_beta_deg.map((b) => b.toFixed(0)).join(", ")}]°`
    : "none";
  trans.dataset.mode = tr ? tr.mode : "";
  trans.dataset.phase = tr ? tr.phase : "";
  $("st-time").textContent = `${fmt(state.t, 2)} s / ${state.tick}`;
  const loop = state.loop;
  $("st-loop").textContent =
    `${fmt(loop.rate_hz, 1)} of ${fmt(loop.nominal_rate_hz, 0)} Hz, lateness p50 ${fmt(loop.lateness_p50_ms, 2)} / ` +
    `p99 ${fmt(loop.lateness_p99_ms, 2)} / max ${fmt(loop.lateness_max_ms, 1)} ms, overruns ${loop.overruns}`;

  const list = $("problems");
  list.replaceChildren();
  for (const f of state.faults) {
    const li = document.createElement("li");
    li.className = "fault";
    li.textContent = `FAULT ${describeProblem(f)}`;
    list.append(li);
  }
  for (const w of state.warnings) {
    const li = document.createElement("li");
    li.className = "warning";
    li.textContent = `warning ${describeProblem(w)}`;
    list.append(li);
  }

  // Motion controls are off in estop and fault, with the reason on the page.
  const blocked = MOTION_MODES_BLOCKED.has(mode);
  for (const b of document.querySelectorAll("button.motion, #gait-buttons button, #morph-buttons button")) {
    b.disabled = blocked;
  }
  const banner = $("estop-banner");
  if (blocked) {
    const reasons = state.faults.map(describeProblem);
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
  for (const b of document.querySelectorAll("#morph-buttons button")) {
    b.classList.toggle("active", b.dataset.morphology === morph.name);
  }
}

function logChanges(state) {
  if (state.mode !== ui.lastMode) {
    log(state.mode === "estop" || state.mode === "fault" ? "fault" : "info", `mode ${ui.lastMode ?? "–"} → ${state.mode}`);
    ui.lastMode = state.mode;
  }
  const faults = new Map(state.faults.map((f) => [problemKey(f), f]));
  for (const [k, f] of faults) if (!ui.lastFaults.has(k)) log("fault", `fault ${describeProblem(f)}`);
  for (const k of ui.lastFaults) if (!faults.has(k)) log("info", `fault cleared: ${k.split("|")[0]}`);
  ui.lastFaults = new Set(faults.keys());
  const warnings = new Map(state.warnings.map((w) => [problemKey(w), w]));
  for (const [k, w] of warnings) if (!ui.lastWarnings.has(k)) log("warning", `warning ${describeProblem(w)}`);
  ui.lastWarnings = new Set(warnings.keys());
  const holder = holderOf(state);
  if (holder !== ui.lastHolder) {
    if (ui.lastHolder !== undefined) log("info", holder ? `control taken by ${holder}` : "control released");
    ui.lastHolder = holder;
    if (holder && !ui.lease) adoptSessionLease();
  }
}

function onState(state) {
  ui.state = state;
  settleSteer(state);
  ui.deadmanS = state.deadman_s;
  logChanges(state);
  // Not deferred to an animation frame: a hidden tab runs none, and that is when this notice matters.
  renderBackgroundNotice();
  if (ui.renderPending) return;
  ui.renderPending = true;
  requestAnimationFrame(() => {
    ui.renderPending = false;
    renderStatus(ui.state);
    renderParams(ui.state);
    renderMotors(ui.state);
    renderJoints($("joints"), ui.state);
    renderLease();
  });
}

function onStatus(status, detail) {
  const el = $("conn");
  el.dataset.state = status;
  el.textContent = status;
  const wasConnected = ui.connected;
  ui.connected = status === "connected";
  $("offline").hidden = status !== "offline" && status !== "reconnecting";
  $("offline-detail").textContent = detail;
  if (wasConnected && !ui.connected) log("error", `connection lost: ${detail}`);
  if (!wasConnected && ui.connected) {
    log("info", "connected to the server");
    loadSceneOnce();
    adoptSessionLease();
  }
  document.body.dataset.conn = status;
  renderLease();
}

// ---------- the link worker ----------
function onWorkerMessage(event) {
  const msg = event.data;
  if (msg.type === "state") {
    onState(msg.state);
  } else if (msg.type === "link") {
    const status =
      msg.state === "open" ? "connected" : msg.state === "closed" ? "offline" : msg.attempt === 0 ? "connecting" : "reconnecting";
    onStatus(status, msg.detail);
  } else if (msg.type === "error") {
    // The worker tags each error with the lease it was heartbeating; an error about an id the page
    // has since dropped or replaced must not cost the current one.
    if (msg.lease && msg.lease === ui.lease) {
      setLease(null);
      log("warning", `lost control: ${msg.detail}`);
    } else {
      log("warning", `server: ${msg.detail}`);
    }
  }
}

function startLink() {
  const worker = new Worker(new URL(withToken("link.worker.js"), import.meta.url), { type: "module" });
  worker.addEventListener("message", onWorkerMessage);
  worker.addEventListener("error", (event) => {
    log("error", `state link worker failed: ${event.message || "could not load link.worker.js"}`);
    onStatus("offline", "the state link worker failed; reload the page");
  });
  worker.postMessage({ type: "connect", url: wsUrl("/ws") });
  ui.worker = worker;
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
function reloadScene() {
  $("viser").src = withToken(`/viser/?restart=${Date.now()}`);
}

// The 3D scene runs in a process of its own: when it stops or freezes, the robot is unaffected and
// this banner says so (GET /api/scene). The iframe's viser client reconnects by itself once it is back.
const SCENE_POLL_MS = 2000;
const SCENE_TEXT = {
  starting: "3D view starting",
  not_responding: "3D view not responding",
  restarting: "3D view stopped",
  failed: "3D view failed",
};
async function pollScene() {
  let status = null;
  try {
    status = await api("GET", "/api/scene");
  } catch (err) {
    status = null; // the server itself is unreachable: the offline banner says so
  }
  const banner = $("scene-banner");
  const show = SCENE_ON && status !== null && status.state in SCENE_TEXT && ui.connected;
  if (show) {
    const head = SCENE_TEXT[status.state];
    const detail = status.detail ? `: ${status.detail}` : "";
    const note = status.detail.includes("not affected") ? "" : ". The robot is not affected.";
    const text = `${head}${detail}${note}`;
    if (banner.textContent !== text) banner.textContent = text;
    banner.dataset.state = status.state;
  }
  if (ui.sceneState !== undefined && status !== null && status.state !== ui.sceneState) {
    log(status.state === "running" ? "info" : "warning", `3D scene: ${status.state}${status.detail ? ` (${status.detail})` : ""}`);
    // A scene started again is a new viser server: load its client afresh rather than leave the old
    // one retrying a server that no longer exists.
    if (status.state === "running" && ui.sceneState !== "not_responding" && sceneLoadedOnce) reloadScene();
  }
  if (status !== null) ui.sceneState = status.state;
  banner.hidden = !show;
  setTimeout(pollScene, SCENE_POLL_MS);
}

// ---------- keyboard ----------
// {key, shows, what, run, repeat, pageOnly}: `shows` is the key as printed in the help table;
// `pageOnly` keys are left to the 3D view inside it (viser's sliders and camera use the arrows).
const KEYS = [
  { key: "Space", what: "E-STOP (no lease needed)", run: () => actions.estop() },
  { key: "R", what: "Run", run: () => actions.run() },
  { key: "S", what: "Stop (controlled)", run: () => actions.stop() },
  { key: "H", what: "Home (straight, planes aligned)", run: () => actions.home() },
  { key: "Shift+X", what: "Reset after e-stop / fault", run: () => actions.reset() },
  { key: "L", what: "Take control (lease)", run: () => actions.take() },
  { key: "Shift+L", what: "Release control", run: () => actions.release() },
];

function keyName(event) {
  if (event.code === "Space") return "Space";
  const base = event.key.length === 1 ? event.key.toUpperCase() : event.key;
  return event.shiftKey && base !== "Shift" ? `Shift+${base}` : base;
}

function isTyping(target) {
  if (!target || !target.tagName) return false;
  const tag = target.tagName.toLowerCase();
  if (tag === "textarea" || tag === "select" || target.isContentEditable) return true;
  if (tag !== "input") return false;
  return !["button", "checkbox", "radio", "range", "submit"].includes((target.type || "").toLowerCase());
}

function keyHandlers({ inFrame }) {
  function onKeyDown(event) {
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    const name = keyName(event);
    // E-STOP wins everywhere except while typing into a text field.
    if (name === "Space" && !isTyping(event.target)) {
      event.preventDefault();
      if (!event.repeat) actions.estop();
      return;
    }
    if (isTyping(event.target)) return;
    const entry = KEYS.find((k) => k.key === name && !(inFrame && k.pageOnly));
    if (!entry || (event.repeat && !entry.repeat)) return;
    event.preventDefault();
    entry.run(event);
  }
  // A space on a focused button would also "click" it on keyup; the E-STOP already fired on keydown.
  function onKeyUp(event) {
    if (event.code === "Space" && !isTyping(event.target)) event.preventDefault();
  }
  return { onKeyDown, onKeyUp };
}

function attachKeys(win, { inFrame = false } = {}) {
  const { onKeyDown, onKeyUp } = keyHandlers({ inFrame });
  win.addEventListener("keydown", onKeyDown, true);
  win.addEventListener("keyup", onKeyUp, true);
}

function renderKeys() {
  const table = $("keys");
  table.replaceChildren();
  for (const k of KEYS) {
    const tr = table.insertRow();
    const kbd = document.createElement("kbd");
    kbd.textContent = k.shows ?? k.key;
    tr.insertCell().append(kbd);
    tr.insertCell().textContent = k.what;
  }
}

// ---------- controls built from /api/limits ----------
function gaitLabel(name) {
  return name.replace(/_/g, " ");
}

function buildGaitButtons() {
  const row = $("gait-buttons");
  row.replaceChildren();
  ui.limits.gaits.forEach((name, k) => {
    const b = document.createElement("button");
    b.type = "button";
    b.dataset.gait = name;
    b.append(`${gaitLabel(name)} `);
    if (k < 9) {
      const kbd = document.createElement("kbd");
      kbd.textContent = String(k + 1);
      b.append(kbd);
      KEYS.push({ key: String(k + 1), what: `Gait: ${gaitLabel(name)}`, run: () => actions.gait(name) });
    }
    b.addEventListener("click", () => actions.gait(name));
    row.append(b);
  });
}

function buildMorphologyButtons() {
  const row = $("morph-buttons");
  row.replaceChildren();
  for (const [name, beta] of Object.entries(ui.limits.morphologies)) {
    const b = document.createElement("button");
    b.type = "button";
    b.dataset.morphology = name;
    b.textContent = `planes: ${gaitLabel(name)}`;
    b.title = `β = [${beta.join(", ")}]° (absolute, head frame)`;
    b.addEventListener("click", () => actions.morphology(name));
    row.append(b);
  }
}

function buildParams() {
  const box = $("params");
  box.replaceChildren();
  for (const p of paramList()) {
    const row = document.createElement("div");
    row.className = "param";
    row.dataset.field = p.field;
    const label = document.createElement("label");
    label.htmlFor = `param-${p.field}`;
    const range = document.createElement("small");
    range.textContent = `${p.lo}…${p.hi}`;
    label.append(`${p.label} `, range);
    label.title = `${p.field}: ${p.description}\nbelow ${p.lo}: ${p.why_lo}\nabove ${p.hi}: ${p.why_hi}`;
    const input = document.createElement("input");
    input.type = "number";
    input.id = `param-${p.field}`;
    input.dataset.field = p.field;
    input.min = String(p.lo);
    input.max = String(p.hi);
    input.step = String(p.step);
    input.title = label.title;
    const unit = document.createElement("span");
    unit.className = "unit";
    unit.textContent = p.unit;
    const eff = document.createElement("span");
    eff.className = "eff";
    eff.title = "commanded now (slew-limited, start/stop ramp)";
    eff.textContent = "–";
    input.addEventListener("change", () => commitParam(p, input));
    input.addEventListener("keydown", (event) => {
      if (event.key === "Enter") input.blur();
      if (event.key === "Escape") {
        input.value = ui.state ? fmtParam(p, ui.state.gait[p.field]) : "";
        input.blur();
      }
    });
    const perJoint = document.createElement("div");
    perJoint.className = "perjoint";
    perJoint.hidden = true;
    row.append(label, input, unit, eff, perJoint);
    box.append(row);
  }
}

async function commitParam(p, input) {
  const value = input.valueAsNumber;
  if (!Number.isFinite(value)) {
    log("error", `${p.field}: "${input.value}" is not a number`);
    return;
  }
  // Out-of-range values go to the server as typed: its 422 names the bound and the reason.
  input.dataset.pending = "1";
  try {
    await actions.param(p.field, value);
  } finally {
    delete input.dataset.pending;
  }
}

function buildLimitKeys() {
  const p = ui.limits.params[STEER_FIELD];
  if (!p) return;
  const step = `${p.step}${p.unit ? ` ${p.unit}` : ""}`;
  // Held arrows auto-repeat (steering by holding); steerBy stops a refused direction until a fresh press.
  KEYS.push(
    {
      key: "ArrowLeft", shows: "←", what: `Steer: ${p.label} −${step}`,
      run: (event) => steerBy(-1, { repeat: event.repeat }), repeat: true, pageOnly: true,
    },
    {
      key: "ArrowRight", shows: "→", what: `Steer: ${p.label} +${step}`,
      run: (event) => steerBy(+1, { repeat: event.repeat }), repeat: true, pageOnly: true,
    },
  );
}

/** The page has no gaits or parameters of its own: it waits for the server's table. */
async function loadLimits() {
  for (let attempt = 0; ; attempt++) {
    try {
      ui.limits = await api("GET", "/api/limits");
      break;
    } catch (err) {
      if (attempt === 0) log("warning", `waiting for /api/limits to build the gait controls: ${describeError(err)}`);
      await new Promise((resolve) => setTimeout(resolve, Math.min(500 * (attempt + 1), 3000)));
    }
  }
  buildGaitButtons();
  buildParams();
  buildMorphologyButtons();
  buildLimitKeys();
  renderKeys();
  if (ui.state) onState(ui.state);
}

function main() {
  $("estop").addEventListener("click", () => actions.estop());
  $("lease-take").addEventListener("click", () => actions.take());
  $("lease-release").addEventListener("click", () => actions.release());
  for (const b of document.querySelectorAll("#motion-buttons button")) {
    b.addEventListener("click", () => actions[b.dataset.action]());
  }
  // A focused select counts as typing (no shortcuts): hand the keys, the space bar's E-STOP first, back.
  $("transition-mode").addEventListener("change", () => {
    $("transition-mode").blur();
    log("info", `transition mode: ${$("transition-mode").value || "default (server setting)"}`);
  });
  attachKeys(window);
  // The viser view is same-origin: its keys reach the same handlers, so space stops the robot there too.
  $("viser").addEventListener("load", () => {
    try {
      const win = $("viser").contentWindow;
      if (win && win.location.href !== "about:blank") attachKeys(win, { inFrame: true });
    } catch (err) {
      console.warn("cannot attach shortcuts to the 3D view", err);
    }
  });
  if (!SCENE_ON) {
    $("scene-pane").classList.add("off");
    $("scene-pane").dataset.note = "3D view off (?scene=off)";
  }
  document.addEventListener("visibilitychange", renderBackgroundNotice);
  renderKeys();
  ui.trials = mountTrials($("trials-card"), { lease: () => ui.lease, log });
  startLink();
  adoptSessionLease();
  loadLimits();
  pollScene();
  window.milrConsole = { ui, actions, worker: ui.worker }; // for the browser tests and the devtools console
}

main();
