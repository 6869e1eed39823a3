// The Motors card: one row per motor, joint by joint from the state's ID plan, with its health.
import { fmt } from "./format.js";

/** @typedef {import("./state").State} State */
/** @typedef {import("./state").MotorState} MotorState */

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
// What a joint's three motors drive, keyed to the ID plan and loads of the state's `joints`.
/** @typedef {import("./state").JointsState} JointsState */
/**
 * @type {{role: string, label: string, ids: keyof Pick<JointsState, "cable_left_ids" | "cable_right_ids" | "roll_ids">,
 *   load: keyof Pick<JointsState, "load_left" | "load_right"> | null}[]}
 */
const DRIVES = [
  { role: "left", label: "L cable", ids: "cable_left_ids", load: "load_left" },
  { role: "right", label: "R cable", ids: "cable_right_ids", load: "load_right" },
  { role: "roll", label: "roll base", ids: "roll_ids", load: null },
];
const MOTOR_COLS = 8;

/**
 * A row of the table: the joint and drive from the ID plan (null: a motor outside it), the motor's last
 * report (null: none yet) and the drive's load.
 * @typedef {{joint: number | null, drive: typeof DRIVES[number] | null, id: number, motor: MotorState | null, load: number | null}} MotorRow
 */

/**
 * One row per motor, joint by joint from the state's ID plan; motors outside the plan last.
 * @param {Pick<State, "joints" | "motors">} state
 * @returns {MotorRow[]}
 */
export function motorRows(state) {
  const joints = state.joints;
  const byId = new Map(state.motors.map((m) => [m.motor_id, m]));
  const planned = new Set();
  /** @type {MotorRow[]} */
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

/**
 * What row k shows: its class (bad, warn, joint-start), its data attributes and its cells' text.
 * @param {MotorRow[]} rows
 * @param {number} k
 */
export function motorView(rows, k) {
  const row = rows[k];
  const m = row.motor;
  const temp = m ? m.temperature_c : null;
  const volt = m ? m.voltage_v : null;
  const bits = m ? m.error_bits : 0;
  const names = ERROR_BITS.filter(([b]) => bits & /** @type {number} */ (b)).map(([, n]) => n);
  if (m && m.alert && names.length === 0) names.push("alert");
  const bad = !m || bits !== 0 || m.alert || (typeof temp === "number" && temp >= TEMP_BAD_C);
  const warn =
    !bad &&
    ((typeof temp === "number" && temp >= TEMP_WARN_C) ||
      (typeof volt === "number" && (volt < VOLT_RANGE_V[0] || volt > VOLT_RANGE_V[1])) ||
      (typeof row.load === "number" && Math.abs(row.load) >= LOAD_WARN_PCT));
  const firstOfJoint = row.joint !== null && (k === 0 || rows[k - 1].joint !== row.joint);
  const errors = !m
    ? "no report"
    : names.length
      ? `${names.join(", ")} (0x${bits.toString(16).padStart(2, "0")})`
      : "ok";
  return {
    className: [bad ? "bad" : warn ? "warn" : "", firstOfJoint ? "joint-start" : ""].filter(Boolean).join(" "),
    motorId: String(row.id),
    joint: row.joint === null ? "" : String(row.joint),
    drive: row.drive ? row.drive.role : "",
    cells: [
      row.joint === null ? "–" : firstOfJoint ? String(row.joint) : "",
      row.drive ? row.drive.label : "not in ID plan",
      String(row.id),
      m ? m.model : "–",
      fmt(temp, 0),
      fmt(volt, 1),
      fmt(row.load, 1),
      errors,
    ],
  };
}

/**
 * Fill the motors table from the state.
 * @param {HTMLTableElement} table
 * @param {State} state
 */
export function renderMotors(table, state) {
  const body = table.tBodies[0];
  const rows = motorRows(state);
  while (body.rows.length > rows.length) body.deleteRow(-1);
  while (body.rows.length < rows.length) {
    const tr = body.insertRow();
    for (let c = 0; c < MOTOR_COLS; c++) tr.insertCell();
  }
  rows.forEach((_, k) => {
    const tr = body.rows[k];
    const view = motorView(rows, k);
    tr.className = view.className;
    tr.dataset.motorId = view.motorId;
    tr.dataset.joint = view.joint;
    tr.dataset.drive = view.drive;
    view.cells.forEach((text, c) => {
      if (tr.cells[c].textContent !== text) tr.cells[c].textContent = text;
    });
  });
}
