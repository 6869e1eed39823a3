// The joints card and the honest measured angle: a joint whose bend the cables cannot tell (both slack)
// shows "not observable" and the interval its readings allow, never a number it does not know.
// Every value is read from the state's `joints` field by field; nothing is derived from the command.

/** @typedef {import("./state").State} State */
/** @typedef {import("./state").JointsState} JointsState */

export const NOT_OBSERVABLE_HELP =
  "Not observable: both cables of this joint are slack (inside the compliance band), so the spool " +
  "encoders cannot tell its bend. Only the interval the two cable readings allow is known (lo…hi).";
const ESTOP_HELP = "While the e-stop is latched the cable torque is off: no joint is observable.";
const TAUT_TEXT = { left: "left taut", right: "right taut", both: "both taut", none: "both slack" };

/** How the status names each transition phase (the state's `transition.phase`). */
export const PHASE_TEXT = {
  straighten: "straightening the joints",
  confirm: "confirm: waiting for the measurement to show the joints straight",
  home: "homing",
  comply: "raising G",
  roll: "rolling the bases",
};

function num(x, digits) {
  return typeof x === "number" && Number.isFinite(x) ? x.toFixed(digits) : null;
}

/**
 * One joint's measured bend as shown: {text, title, observable} (observable null: no read yet).
 * @param {Partial<JointsState>} joints
 * @param {number} i
 */
export function measuredAlpha(joints, i, { estop = false } = {}) {
  const obs = Array.isArray(joints.observable) ? joints.observable[i] : null;
  const alpha = Array.isArray(joints.alpha_meas_deg) ? joints.alpha_meas_deg[i] : null;
  const lo = Array.isArray(joints.alpha_meas_lo_deg) ? joints.alpha_meas_lo_deg[i] : null;
  const hi = Array.isArray(joints.alpha_meas_hi_deg) ? joints.alpha_meas_hi_deg[i] : null;
  if (obs === null || obs === undefined) return { text: "–", title: "no measurement yet", observable: null };
  if (obs === true && num(alpha, 1) !== null) return { text: `${num(alpha, 1)}°`, title: "", observable: true };
  const range = num(lo, 0) !== null && num(hi, 0) !== null ? ` (${num(lo, 0)}…${num(hi, 0)}°)` : "";
  const title = estop ? `${NOT_OBSERVABLE_HELP}\n${ESTOP_HELP}` : NOT_OBSERVABLE_HELP;
  return { text: `– not observable${range}`, title, observable: false };
}

const COLS = 5;

/**
 * Fill the joints table: joint, α commanded, α measured (or not observable + interval), cables, β.
 * @param {HTMLTableElement} table
 * @param {Pick<State, "joints" | "safety">} state
 */
export function renderJoints(table, state) {
  const j = state.joints;
  const body = table.tBodies[0];
  const n = Array.isArray(j.alpha_cmd_deg) ? j.alpha_cmd_deg.length : 0;
  while (body.rows.length > n) body.deleteRow(-1);
  while (body.rows.length < n) {
    const tr = body.insertRow();
    for (let c = 0; c < COLS; c++) tr.insertCell();
  }
  const estop = state.safety === "estop";
  for (let i = 0; i < n; i++) {
    const tr = body.rows[i];
    const meas = measuredAlpha(j, i, { estop });
    const side = Array.isArray(j.taut_side) ? j.taut_side[i] : null;
    const beta = Array.isArray(j.beta_meas_deg) ? j.beta_meas_deg[i] : null;
    const cells = [
      String(i),
      `${num(j.alpha_cmd_deg[i], 1) ?? "–"}°`,
      meas.text,
      side ? TAUT_TEXT[side] ?? side : "–",
      num(beta, 0) !== null ? `${num(beta, 0)}°` : "–",
    ];
    cells.forEach((text, c) => {
      if (tr.cells[c].textContent !== text) tr.cells[c].textContent = text;
    });
    tr.dataset.joint = String(i);
    tr.dataset.observable = meas.observable === null ? "" : String(meas.observable);
    tr.classList.toggle("unobservable", meas.observable === false);
    if (tr.cells[2].title !== meas.title) tr.cells[2].title = meas.title;
    tr.cells[3].title = side === "none" ? NOT_OBSERVABLE_HELP : "";
  }
}
