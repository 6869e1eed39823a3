// The Events card: the page's log, and what is news in each new state (mode, faults, warnings, lease).
import { describeProblem, holderOf, problemKey } from "./format.js";

/** @typedef {import("./state").State} State */

const LOG_MAX = 300;

/**
 * What the log has seen: the mode, the fault and warning keys, the lease holder (undefined: no state yet).
 * @typedef {{mode: string | null, faults: Set<string>, warnings: Set<string>, holder: string | null | undefined}} Seen
 */

/** @returns {Seen} */
export function nothingSeen() {
  return { mode: null, faults: new Set(), warnings: new Set(), holder: undefined };
}

/**
 * The log lines a state brings after `seen`, as [kind, text], and what has been seen since.
 * @param {Seen} seen
 * @param {Pick<State, "mode" | "faults" | "warnings" | "lease">} state
 * @returns {{lines: [string, string][], seen: Seen}}
 */
export function stateChanges(seen, state) {
  /** @type {[string, string][]} */
  const lines = [];
  if (state.mode !== seen.mode) {
    lines.push([state.mode === "estop" || state.mode === "fault" ? "fault" : "info", `mode ${seen.mode ?? "–"} → ${state.mode}`]);
  }
  const faults = new Map(state.faults.map((f) => [problemKey(f), f]));
  for (const [k, f] of faults) if (!seen.faults.has(k)) lines.push(["fault", `fault ${describeProblem(f)}`]);
  for (const k of seen.faults) if (!faults.has(k)) lines.push(["info", `fault cleared: ${k.split("|")[0]}`]);
  const warnings = new Map(state.warnings.map((w) => [problemKey(w), w]));
  for (const [k, w] of warnings) if (!seen.warnings.has(k)) lines.push(["warning", `warning ${describeProblem(w)}`]);
  const holder = holderOf(/** @type {State} */ (state));
  if (holder !== seen.holder && seen.holder !== undefined) {
    lines.push(["info", holder ? `control taken by ${holder}` : "control released"]);
  }
  return {
    lines,
    seen: { mode: state.mode, faults: new Set(faults.keys()), warnings: new Set(warnings.keys()), holder },
  };
}

/**
 * Mount the log on its list: returns log(kind, text), newest first, at most LOG_MAX lines.
 * @param {HTMLElement} list
 */
export function mountLog(list) {
  return function log(kind, text) {
    const li = document.createElement("li");
    li.className = kind;
    const t = document.createElement("span");
    t.className = "t";
    t.textContent = new Date().toLocaleTimeString();
    li.append(t, document.createTextNode(text));
    list.prepend(li);
    while (list.children.length > LOG_MAX) list.lastElementChild.remove();
  };
}
