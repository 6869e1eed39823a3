// The control lease in the top bar: take, release, adopt this browser's lease, and the lease line.
// The heartbeat itself is the link worker's (link.worker.js); the page only tells it which id to beat.
import { api, ApiError } from "./api.js";
import { describeError, fmt, holderOf } from "./format.js";

/** @typedef {import("./state").State} State */

/**
 * The lease line: who holds control.
 * @param {boolean} mine
 * @param {string | null} holder
 */
export function leaseText(mine, holder) {
  return mine ? `you hold control${holder ? ` (${holder})` : ""}` : holder ? `control: ${holder}` : "control: free";
}

/**
 * The lease line's tooltip: the last heartbeat's age and the deadman ("" without a lease).
 * @param {number | null | undefined} age
 * @param {number | null} deadmanS
 */
export function leaseTitle(age, deadmanS) {
  return typeof age === "number" ? `last heartbeat ${fmt(age, 2)} s ago (deadman ${deadmanS} s)` : "";
}

/**
 * What the lease needs of the page's shared state (console.js's `ui`).
 * @typedef {object} LeaseUi
 * @property {string | null} lease the id this page commands and heartbeats with
 * @property {number | null} deadmanS
 * @property {State | null} state
 * @property {boolean} connected
 * @property {{busy: boolean, again: boolean, taking: boolean}} leaseSync
 */

/**
 * Mount the lease box; `onChange(id)` runs after every change of the page's lease id.
 * @param {HTMLElement} box
 * @param {{ui: LeaseUi, log: (kind: string, text: string) => void, onChange: (id: string | null) => void}} deps
 */
export function mountLease(box, { ui, log, onChange }) {
  const text = /** @type {HTMLElement} */ (box.querySelector("#lease-text"));
  const nameInput = /** @type {HTMLInputElement} */ (box.querySelector("#lease-name"));
  const takeButton = /** @type {HTMLButtonElement} */ (box.querySelector("#lease-take"));
  const releaseButton = /** @type {HTMLButtonElement} */ (box.querySelector("#lease-release"));

  /** @param {string | null} id */
  function set(id) {
    ui.lease = id || null;
    onChange(ui.lease);
  }

  function render() {
    const holder = holderOf(ui.state);
    const mine = Boolean(ui.lease);
    text.textContent = leaseText(mine, holder);
    const age = ui.state && ui.state.lease ? ui.state.lease.heartbeat_age_s : null;
    text.title = leaseTitle(age, ui.deadmanS);
    box.dataset.mine = String(mine);
    takeButton.disabled = mine || !ui.connected || Boolean(holder);
    releaseButton.disabled = !mine;
  }

  async function take() {
    const name = nameInput.value.trim() || "console";
    ui.leaseSync.taking = true;
    try {
      const result = await api("POST", "/api/lease", { body: { name } });
      ui.deadmanS = result.deadman_s;
      set(result.lease);
      log("info", `took control as ${result.holder}`);
    } catch (err) {
      const holder = err instanceof ApiError && err.holder && !err.detail.includes(err.holder) ? ` (held by ${err.holder})` : "";
      log("error", `take control refused: ${describeError(err)}${holder}`);
    } finally {
      ui.leaseSync.taking = false;
    }
  }

  async function release() {
    if (!ui.lease) return;
    const id = ui.lease;
    set(null); // stop the heartbeats first: a beat after the DELETE would only earn an error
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
  async function adopt() {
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
          set(r.lease);
          log("info", `this browser holds control (${r.holder}): the page commands with it too`);
        }
      } while (sync.again);
    } finally {
      sync.busy = false;
    }
  }

  return { set, render, take, release, adopt };
}
