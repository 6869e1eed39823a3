// Morphing MILR operator console. Plain ES modules: no build step, no CDN, REST + /ws only.
// Everything the page shows about gaits, parameters, ranges and motor IDs comes from the server
// (GET /api/limits, the state stream): a parameter added to the server's table appears here unchanged.
//
// This module only wires the cards together; each card is mounted by the module that owns it:
// link.js (the /ws link worker, the connection pill, the offline banner), lease.js, controls.js,
// params.js (the parameters and steering), status.js, banners.js, joints.js, motors.js, keys.js,
// scene.js (the 3D view), events.js (the log), trials.js. Their pure parts are tested under Node
// (tests/web/); format.js holds the formatting they share.
import { api } from "./api.js";
import { renderBackgroundNotice, renderEstopBanner } from "./banners.js";
import { createActions, createCommand, gaitKeys, mountControls } from "./controls.js";
import { mountLog, nothingSeen, stateChanges } from "./events.js";
import { describeError } from "./format.js";
import { renderJoints } from "./joints.js";
import { attachKeys, baseKeys, renderKeys } from "./keys.js";
import { mountLease } from "./lease.js";
import { renderLink, startLink } from "./link.js";
import { renderMotors } from "./motors.js";
import { createSteering, mountParams, STEER_FIELD, steerKeys } from "./params.js";
import { mountScene, sceneWanted } from "./scene.js";
import { mountStatus } from "./status.js";
import { mountTrials } from "./trials.js";

/** @typedef {import("./state").State} State */
/** @typedef {import("./format.js").Limits} Limits */

/** @param {string} id */
const $ = (id) => document.getElementById(id);
const BASE_TITLE = document.title;

sessionStorage.removeItem("milr_token"); // left by an older version of this page (the cookie carries it now)

/** The page's shared state; the browser tests read `lease` (window.milrConsole.ui). */
const ui = {
  /** @type {State | null} */
  state: null,
  /** @type {Limits | null} */
  limits: null,
  /** @type {string | null} */
  lease: null,
  /** @type {number | null} */
  deadmanS: null,
  /** @type {Worker | null} */
  worker: null,
  seen: nothingSeen(),
  renderPending: false,
  connected: false,
  leaseSync: { busy: false, again: false, taking: false },
};

const log = mountLog($("log"));
const paramList = () => (ui.limits ? Object.values(ui.limits.params) : []);

const lease = mountLease($("lease-box"), { ui, log, onChange: leaseChanged });
const command = createCommand({ lease: () => ui.lease, log, hint: $("controls-hint") });
const steering = createSteering({ ui, command });
const actions = createActions({
  command,
  transitionMode: () => /** @type {HTMLSelectElement} */ ($("transition-mode")).value,
  params: paramList,
  gait: () => (ui.state ? ui.state.gait : {}),
  steering,
  lease,
});
const keys = baseKeys(actions);
const controls = mountControls($("controls-card"), { actions, log });
const params = mountParams($("params"), { state: () => ui.state, commit: actions.param, log });
const renderStatus = mountStatus($("status-card"), $("mode"));
const scene = mountScene(
  { pane: $("scene-pane"), frame: /** @type {HTMLIFrameElement} */ ($("viser")), banner: $("scene-banner") },
  {
    wanted: sceneWanted(window.location.search),
    connected: () => ui.connected,
    log,
    // The viser view is same-origin: its keys reach the same handlers, so space stops the robot there too.
    onFrame: (win) => attachKeys(win, { inFrame: true, estop: actions.estop, keys }),
  },
);
let trials = null;
let link = null;

function showBackgroundNotice() {
  renderBackgroundNotice($("background-banner"), document, {
    holding: Boolean(ui.lease),
    deadmanS: ui.deadmanS,
    baseTitle: BASE_TITLE,
  });
}

/** @param {string | null} id */
function leaseChanged(id) {
  if (link) link.setLease(id);
  if (trials) trials.leaseChanged();
  lease.render();
  showBackgroundNotice();
}

/** @param {State} state */
function logChanges(state) {
  const { lines, seen } = stateChanges(ui.seen, state);
  const holderChanged = seen.holder !== ui.seen.holder;
  ui.seen = seen;
  for (const [kind, text] of lines) log(kind, text);
  if (holderChanged && seen.holder && !ui.lease) lease.adopt();
}

/** @param {State} state */
function onState(state) {
  ui.state = state;
  steering.settle(state);
  ui.deadmanS = state.deadman_s;
  logChanges(state);
  // Not deferred to an animation frame: a hidden tab runs none, and that is when this notice matters.
  showBackgroundNotice();
  if (ui.renderPending) return;
  ui.renderPending = true;
  requestAnimationFrame(() => {
    ui.renderPending = false;
    const s = ui.state;
    renderStatus(s, paramList());
    controls.render(s);
    renderEstopBanner($("estop-banner"), s);
    params.render(s, paramList());
    renderMotors(/** @type {HTMLTableElement} */ ($("motors")), s);
    renderJoints(/** @type {HTMLTableElement} */ ($("joints")), s);
    lease.render();
  });
}

/**
 * @param {string} status
 * @param {string} detail
 */
function onStatus(status, detail) {
  const wasConnected = ui.connected;
  ui.connected = status === "connected";
  renderLink({ conn: $("conn"), offline: $("offline"), offlineDetail: $("offline-detail") }, status, detail);
  if (wasConnected && !ui.connected) log("error", `connection lost: ${detail}`);
  if (!wasConnected && ui.connected) {
    log("info", "connected to the server");
    scene.loadOnce();
    lease.adopt();
  }
  document.body.dataset.conn = status;
  lease.render();
}

/**
 * @param {string} detail
 * @param {string | null} heartbeating
 */
function onLinkError(detail, heartbeating) {
  // The worker tags each error with the lease it was heartbeating; an error about an id the page
  // has since dropped or replaced must not cost the current one.
  if (heartbeating && heartbeating === ui.lease) {
    lease.set(null);
    log("warning", `lost control: ${detail}`);
  } else {
    log("warning", `server: ${detail}`);
  }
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
  controls.buildGaits(ui.limits.gaits);
  keys.push(...gaitKeys(ui.limits.gaits, actions));
  params.build(paramList());
  controls.buildMorphologies(ui.limits.morphologies);
  const steer = ui.limits.params[STEER_FIELD];
  if (steer) keys.push(...steerKeys(steer, steering.by));
  renderKeys(/** @type {HTMLTableElement} */ ($("keys")), keys);
  if (ui.state) onState(ui.state);
}

function main() {
  $("estop").addEventListener("click", () => actions.estop());
  $("lease-take").addEventListener("click", () => actions.take());
  $("lease-release").addEventListener("click", () => actions.release());
  attachKeys(window, { estop: actions.estop, keys });
  document.addEventListener("visibilitychange", showBackgroundNotice);
  renderKeys(/** @type {HTMLTableElement} */ ($("keys")), keys);
  trials = mountTrials($("trials-card"), { lease: () => ui.lease, log });
  link = startLink({
    onState,
    onStatus,
    onError: onLinkError,
    onFailure: (why) => {
      log("error", `state link worker failed: ${why}`);
      onStatus("offline", "the state link worker failed; reload the page");
    },
  });
  ui.worker = link.worker;
  lease.adopt();
  loadLimits();
  scene.poll();
  /** @type {any} */ (window).milrConsole = { ui, actions, worker: ui.worker }; // for the browser tests and the devtools console
}

main();
