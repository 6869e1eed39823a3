// The Controls card: motion buttons, the transition mode, the gait and morphology buttons built from
// GET /api/limits, and the page's actions (the requests every button and key sends).
import { api, ApiError } from "./api.js";
import { describeError, gaitLabel, motionBlocked } from "./format.js";
import { STEER_FIELD } from "./params.js";

/** @typedef {import("./state").State} State */
/** @typedef {import("./state").Gait} Gait */
/** @typedef {import("./format.js").Param} Param */
/** @typedef {import("./keys.js").Shortcut} Shortcut */

/**
 * The transition mode the operator chose, as request fields: none for "default" (the server's setting).
 * @param {string} mode
 * @returns {{transition?: string}}
 */
export function transitionBody(mode) {
  return mode ? { transition: mode } : {};
}

/**
 * A command's log label, naming the transition mode when one is chosen.
 * @param {string} label
 * @param {string | undefined} mode
 */
export function labelWithMode(label, mode) {
  return mode ? `${label} (transition ${mode})` : label;
}

/**
 * PUT replaces the whole gait: every parameter of the table, at its current target, under `name`.
 * @param {Pick<Param, "field">[]} params
 * @param {Partial<Gait>} gait
 * @param {string} name
 */
export function wholeGaitBody(params, gait, name) {
  return { name, ...Object.fromEntries(params.map((p) => [p.field, gait[p.field]])) };
}

/**
 * The keys 1..9 select the first nine gaits.
 * @param {string[]} gaits
 * @param {{gait: (name: string) => unknown}} actions
 * @returns {Shortcut[]}
 */
export function gaitKeys(gaits, actions) {
  return gaits.slice(0, 9).map((name, k) => ({ key: String(k + 1), what: `Gait: ${gaitLabel(name)}`, run: () => actions.gait(name) }));
}

/**
 * One API call on behalf of the operator: logged, and a refusal shown in the controls' hint line.
 * @param {{lease: () => string | null, log: (kind: string, text: string) => void, hint: {textContent: string}}} deps
 */
export function createCommand({ lease, log, hint }) {
  /**
   * @param {string} label
   * @param {string} method
   * @param {string} path
   * @param {{body?: unknown, needsLease?: boolean, quiet?: boolean}} [options]
   * @returns {Promise<{ok: true, result: any} | {ok: false, error: unknown}>}
   */
  return async function command(label, method, path, { body, needsLease = true, quiet = false } = {}) {
    try {
      const result = await api(method, path, { body, lease: needsLease ? lease() : undefined });
      if (!quiet) log("info", `${label}: ok`);
      return { ok: true, result };
    } catch (err) {
      const text = describeError(err);
      const why = err instanceof ApiError && err.status !== 0 && needsLease && !lease() ? " (take control first: L)" : "";
      log("error", `${label} refused: ${text}${why}`);
      hint.textContent = `${label} refused: ${text}`;
      return { ok: false, error: err };
    }
  };
}

/**
 * The page's actions, by name: what the buttons, the keys and the browser tests call.
 * @param {object} deps
 * @param {ReturnType<typeof createCommand>} deps.command
 * @param {() => string} deps.transitionMode the transition select's value ("" for the server's default)
 * @param {() => Param[]} deps.params the table's parameters (none before /api/limits answers)
 * @param {() => Partial<Gait>} deps.gait the gait's current targets
 * @param {{by: (direction: number) => void, clear: () => void}} deps.steering
 * @param {{take: () => Promise<void>, release: () => Promise<void>}} deps.lease
 */
export function createActions({ command, transitionMode, params, gait, steering, lease }) {
  const fields = () => transitionBody(transitionMode());
  // Body of POST /api/run and /api/home: only when a transition mode was chosen.
  const motionBody = () => (Object.keys(fields()).length ? fields() : undefined);
  const withMode = (label) => labelWithMode(label, fields().transition);
  return {
    estop: () => command("E-STOP", "POST", "/api/estop", { needsLease: false }),
    run: () => command(withMode("Run"), "POST", "/api/run", { body: motionBody() }),
    stop: () => command("Stop", "POST", "/api/stop", { needsLease: false }),
    home: () => command(withMode("Home"), "POST", "/api/home", { body: motionBody() }),
    reset: () => command("Reset", "POST", "/api/reset"),
    gait: (name) =>
      command(withMode(`Gait ${name}`), "PUT", "/api/gait", { body: { ...wholeGaitBody(params(), gait(), name), ...fields() } }),
    morphology: (name) =>
      command(withMode(`Morphology ${name}`), "PUT", "/api/morphology", { body: { name, ...fields() } }),
    param: (field, value) => {
      if (field === STEER_FIELD) steering.clear(); // a typed offset replaces any steering in flight
      return command(`${field}=${value}`, "PATCH", "/api/gait", { body: { [field]: value } });
    },
    steer: (direction) => steering.by(direction),
    take: () => lease.take(),
    release: () => lease.release(),
  };
}

/**
 * Mount the Controls card's buttons (the parameters are params.js's).
 * @param {HTMLElement} card
 * @param {{actions: ReturnType<typeof createActions>, log: (kind: string, text: string) => void}} deps
 */
export function mountControls(card, { actions, log }) {
  const gaitRow = card.querySelector("#gait-buttons");
  const morphRow = card.querySelector("#morph-buttons");
  const select = /** @type {HTMLSelectElement} */ (card.querySelector("#transition-mode"));

  for (const b of /** @type {NodeListOf<HTMLButtonElement>} */ (card.querySelectorAll("#motion-buttons button"))) {
    b.addEventListener("click", () => actions[b.dataset.action]());
  }
  // A focused select counts as typing (no shortcuts): hand the keys, the space bar's E-STOP first, back.
  select.addEventListener("change", () => {
    select.blur();
    log("info", `transition mode: ${select.value || "default (server setting)"}`);
  });

  /** One button per gait, the first nine with their key. @param {string[]} gaits */
  function buildGaits(gaits) {
    gaitRow.replaceChildren();
    gaits.forEach((name, k) => {
      const b = document.createElement("button");
      b.type = "button";
      b.dataset.gait = name;
      b.append(`${gaitLabel(name)} `);
      if (k < 9) {
        const kbd = document.createElement("kbd");
        kbd.textContent = String(k + 1);
        b.append(kbd);
      }
      b.addEventListener("click", () => actions.gait(name));
      gaitRow.append(b);
    });
  }

  /** One button per named morphology. @param {Record<string, number[]>} morphologies */
  function buildMorphologies(morphologies) {
    morphRow.replaceChildren();
    for (const [name, beta] of Object.entries(morphologies)) {
      const b = document.createElement("button");
      b.type = "button";
      b.dataset.morphology = name;
      b.textContent = `planes: ${gaitLabel(name)}`;
      b.title = `β = [${beta.join(", ")}]° (absolute, head frame)`;
      b.addEventListener("click", () => actions.morphology(name));
      morphRow.append(b);
    }
  }

  /** Motion controls are off in estop and fault (the banner says why); the current gait and planes lit. @param {State} state */
  function render(state) {
    const blocked = motionBlocked(state.mode);
    for (const b of /** @type {NodeListOf<HTMLButtonElement>} */ (card.querySelectorAll("button.motion, #gait-buttons button, #morph-buttons button"))) {
      b.disabled = blocked;
    }
    for (const b of /** @type {NodeListOf<HTMLButtonElement>} */ (gaitRow.querySelectorAll("button"))) {
      b.classList.toggle("active", b.dataset.gait === state.gait.name);
    }
    for (const b of /** @type {NodeListOf<HTMLButtonElement>} */ (morphRow.querySelectorAll("button"))) {
      b.classList.toggle("active", b.dataset.morphology === state.morphology.name);
    }
  }

  return { buildGaits, buildMorphologies, render };
}
