// The gait parameters of the Controls card, one input per row of GET /api/limits, and steering: the
// arrow keys step the turning offset. A parameter added to the server's table appears here unchanged.
import { appliesTo, decimals, fmtParam, gaitLabel, listText, motionBlocked } from "./format.js";

/** @typedef {import("./state").State} State */
/** @typedef {import("./format.js").Param} Param */
/** @typedef {import("./format.js").Limits} Limits */
/** @typedef {import("./keys.js").Shortcut} Shortcut */

/**
 * The parameter the arrow keys step (lateral undulation's turning offset).
 * @type {keyof import("./state").Gait}
 */
export const STEER_FIELD = "offset_deg";
const SETTLE_MS = 300; // how long the stream may take to carry a steering PATCH back

/**
 * The turning offset one step from `base`, inside the range and on the step's decimals.
 * @param {Pick<Param, "lo" | "hi" | "step">} p
 * @param {number} base
 * @param {number} direction -1 or +1
 */
export function steerTarget(p, base, direction) {
  const next = Math.min(p.hi, Math.max(p.lo, base + direction * p.step));
  return Number(next.toFixed(decimals(p.step)));
}

/**
 * The arrow keys: held to steer (they auto-repeat), left to the 3D view inside it.
 * @param {Pick<Param, "label" | "step" | "unit">} p
 * @param {(direction: number, options: {repeat: boolean}) => void} [steerBy]
 * @returns {Shortcut[]}
 */
export function steerKeys(p, steerBy) {
  const step = `${p.step}${p.unit ? ` ${p.unit}` : ""}`;
  // Held arrows auto-repeat (steering by holding); steerBy stops a refused direction until a fresh press.
  return [
    {
      key: "ArrowLeft", shows: "←", what: `Steer: ${p.label} −${step}`,
      run: (event) => steerBy(-1, { repeat: event.repeat }), repeat: true, pageOnly: true,
    },
    {
      key: "ArrowRight", shows: "→", what: `Steer: ${p.label} +${step}`,
      run: (event) => steerBy(+1, { repeat: event.repeat }), repeat: true, pageOnly: true,
    },
  ];
}

/**
 * A per-joint parameter's line: its targets head first, and what is commanded now when that is per joint too.
 * @param {Pick<Param, "field" | "step">} p
 * @param {number[]} target
 * @param {unknown} effective
 */
export function perJointText(p, target, effective) {
  const digits = decimals(p.step);
  return `${p.field} per joint (head first): ${listText(target, digits)}` +
    (Array.isArray(effective) ? `; now ${listText(effective, digits)}` : "");
}

/**
 * What steering needs of the page's shared state (console.js's `ui`).
 * @typedef {{limits: Limits | null, state: State | null}} SteerUi
 */

/**
 * Steering: presses that come faster than the state stream build on the value last sent, not on a state
 * that has not caught up yet; held keys send one PATCH at a time.
 * @param {{ui: SteerUi, command: (label: string, method: string, path: string, options?: object) => Promise<{ok: boolean}>}} deps
 */
export function createSteering({ ui, command }) {
  const steer = { target: null, sending: false, sentAt: 0, refused: false };

  /** One step of the turning offset. */
  function by(direction, { repeat = false } = {}) {
    const p = ui.limits && ui.limits.params[STEER_FIELD];
    if (!p || !ui.state) return;
    if (repeat && steer.refused) return; // one refusal per press, not one per auto-repeat
    steer.refused = false;
    const base = steer.target ?? ui.state.gait[STEER_FIELD];
    if (typeof base !== "number") return;
    steer.target = steerTarget(p, base, direction);
    if (!steer.sending) send(p);
  }

  /** @param {Param} p */
  async function send(p) {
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

  /** @param {State} state */
  function settle(state) {
    if (steer.sending || steer.target === null) return;
    // Once the stream carries the last PATCH (or has had time to), the server's value is the base
    // again: it may since have been changed from the parameter field, the 3D panel or a script.
    if (state.gait[STEER_FIELD] === steer.target || performance.now() - steer.sentAt > SETTLE_MS) steer.target = null;
  }

  /** A typed offset replaces any steering in flight. */
  function clear() {
    steer.target = null;
  }

  return { by, settle, clear };
}

/**
 * Mount the parameter box of the Controls card.
 * @param {HTMLElement} box
 * @param {{state: () => State | null, commit: (field: string, value: number) => Promise<unknown>, log: (kind: string, text: string) => void}} deps
 */
export function mountParams(box, { state, commit, log }) {
  /** @param {Param} p @param {HTMLInputElement} input */
  async function commitParam(p, input) {
    const value = input.valueAsNumber;
    if (!Number.isFinite(value)) {
      log("error", `${p.field}: "${input.value}" is not a number`);
      return;
    }
    // Out-of-range values go to the server as typed: its 422 names the bound and the reason.
    input.dataset.pending = "1";
    try {
      await commit(p.field, value);
    } finally {
      delete input.dataset.pending;
    }
  }

  /** One row per parameter of the table, in its order. @param {Param[]} params */
  function build(params) {
    box.replaceChildren();
    for (const p of params) {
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
          const s = state();
          input.value = s ? fmtParam(p, s.gait[p.field]) : "";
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

  /**
   * Each row's target, what is commanded now, and whether the gait uses it.
   * @param {State} s
   * @param {Param[]} params
   */
  function render(s, params) {
    const blocked = motionBlocked(s.mode);
    for (const p of params) {
      const row = /** @type {HTMLElement | null} */ (box.querySelector(`.param[data-field="${CSS.escape(p.field)}"]`));
      if (!row) continue;
      const input = row.querySelector("input");
      const applies = appliesTo(p, s.gait.name);
      row.classList.toggle("unused", !applies);
      row.title = applies ? "" : `not used by ${gaitLabel(s.gait.name)}`;
      input.disabled = blocked;
      const target = s.gait[p.field];
      const perJoint = Array.isArray(target);
      // Leave a field alone while the operator edits it or its PATCH is out; the echo follows after.
      if (box.ownerDocument.activeElement !== input && !input.dataset.pending) {
        // A per-joint list has no one number: the field is left empty (typing one sets every joint).
        const text = perJoint ? "" : fmtParam(p, target);
        if (input.value !== text && text !== "–") input.value = text;
      }
      input.placeholder = perJoint ? "per joint" : "";
      const effective = s.gait_effective[p.field];
      const eff = row.querySelector(".eff");
      const now = Array.isArray(effective) ? "per joint" : fmtParam(p, effective);
      if (eff.textContent !== now) eff.textContent = now;
      const list = /** @type {HTMLElement} */ (row.querySelector(".perjoint"));
      list.hidden = !perJoint;
      if (perJoint) {
        const text = perJointText(p, target, effective);
        if (list.textContent !== text) list.textContent = text;
      }
    }
  }

  return { build, render };
}
