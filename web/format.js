// The page's formatting and small decisions about the state: pure functions, no DOM (Node tests them).
import { ApiError } from "./api.js";

/** @typedef {import("./state").State} State */
/** @typedef {import("./state").Issue} Issue */

/**
 * One parameter of GET /api/limits (server.core.bounds.limits_dict), in user units.
 * @typedef {object} Param
 * @property {string} field
 * @property {number} lo
 * @property {number} hi
 * @property {number} default
 * @property {number} step
 * @property {string} unit
 * @property {string} label
 * @property {string} description
 * @property {string} why_lo
 * @property {string} why_hi
 * @property {string[]} gaits
 */

/**
 * GET /api/limits: the table the page builds its controls from.
 * @typedef {object} Limits
 * @property {string[]} gaits
 * @property {Record<string, Param>} params
 * @property {Record<string, number[]>} morphologies
 * @property {number} bend_limit_deg
 */

/** Modes in which every motion control is off (the page says why). */
export const MOTION_MODES_BLOCKED = new Set(["estop", "fault"]);

/** @param {string} mode */
export function motionBlocked(mode) {
  return MOTION_MODES_BLOCKED.has(mode);
}

/** A finite number at `digits` decimals, else a dash. */
export function fmt(x, digits = 1) {
  return typeof x === "number" && Number.isFinite(x) ? x.toFixed(digits) : "–";
}

/** Seconds as the shortest text to a hundredth: 0.5, 2, 0.33. */
export function secs(x) {
  return String(Number(x.toFixed(2)));
}

/** How many decimals a slider step has (1e-7 included); 0 for no step. */
export function decimals(step) {
  if (!(step > 0)) return 0;
  const s = String(step);
  if (s.includes("e")) return Math.max(0, Math.ceil(-Math.log10(step)));
  const dot = s.indexOf(".");
  return dot < 0 ? 0 : s.length - dot - 1;
}

/** A per-joint parameter (G as a list) as text: "0 · 0.5 · 1". */
export function listText(values, digits) {
  return values.map((v) => (typeof v === "number" && Number.isFinite(v) ? v.toFixed(digits) : "–")).join(" · ");
}

/**
 * A parameter's value at its step's decimals; a per-joint list in brackets.
 * @param {{step: number}} p
 * @param {unknown} value
 */
export function fmtParam(p, value) {
  if (Array.isArray(value)) return `[${listText(value, decimals(p.step))}]`; // per joint (G)
  return typeof value === "number" && Number.isFinite(value) ? value.toFixed(decimals(p.step)) : "–";
}

/** @param {string} name */
export function gaitLabel(name) {
  return name.replace(/_/g, " ");
}

/**
 * Whether a parameter is used by a gait.
 * @param {{gaits: string[]}} p
 * @param {string} gaitName
 */
export function appliesTo(p, gaitName) {
  return p.gaits.includes(gaitName);
}

/** @param {State | null} state */
export function holderOf(state) {
  return state && state.lease ? state.lease.holder : null;
}

/** @param {Issue} p */
export function problemKey(p) {
  return `${p.code}|${p.motor_id ?? ""}|${p.message}`;
}

/** @param {Issue} p */
export function describeProblem(p) {
  return `${p.code}${p.motor_id !== null ? ` (motor ${p.motor_id})` : ""}: ${p.message}`;
}

/** The server's detail verbatim, plus any 422 field error it does not already spell out. */
export function describeError(err) {
  if (!(err instanceof ApiError)) return String((err && err.message) || err);
  const extra = err.errors
    .filter((e) => e && typeof e.message === "string" && !err.detail.includes(e.message))
    .map((e) => `${e.field}: ${e.message}`);
  return extra.length ? `${err.detail} (${extra.join("; ")})` : err.detail;
}
