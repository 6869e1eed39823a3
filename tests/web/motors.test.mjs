// The Motors card: rows in the order of the state's ID plan, and what each row shows.
import assert from "node:assert/strict";
import { test } from "node:test";

import { motorRows, motorView } from "../../web/motors.js";

function motor(id, extra = {}) {
  return { motor_id: id, model: "XL430", temperature_c: 40, voltage_v: 12, error_bits: 0, alert: false, ...extra };
}

const STATE = {
  joints: {
    cable_left_ids: [1, 4],
    cable_right_ids: [2, 5],
    roll_ids: [3, 6],
    load_left: [10, 90],
    load_right: [-20, 5],
  },
  // 6 never reported; 99 is on the bus but not in the plan.
  motors: [motor(99), motor(5), motor(4), motor(3), motor(2), motor(1)],
};

test("rows follow the ID plan joint by joint (left, right, roll), then motors outside it", () => {
  const rows = motorRows(STATE);
  assert.deepEqual(rows.map((r) => r.id), [1, 2, 3, 4, 5, 6, 99]);
  assert.deepEqual(rows.map((r) => r.joint), [0, 0, 0, 1, 1, 1, null]);
  assert.deepEqual(rows.map((r) => (r.drive ? r.drive.role : null)), ["left", "right", "roll", "left", "right", "roll", null]);
  assert.deepEqual(rows.map((r) => r.load), [10, -20, null, 90, 5, null, null]);
  assert.equal(rows[5].motor, null, "motor 6 sent no report");
  assert.equal(rows[6].motor.motor_id, 99);
});

test("a healthy row shows its values and marks the first motor of each joint", () => {
  const rows = motorRows(STATE);
  const first = motorView(rows, 0);
  assert.equal(first.className, "joint-start");
  assert.deepEqual(first.cells, ["0", "L cable", "1", "XL430", "40", "12.0", "10.0", "ok"]);
  assert.equal(first.motorId, "1");
  assert.equal(first.joint, "0");
  assert.equal(first.drive, "left");
  const second = motorView(rows, 1);
  assert.equal(second.className, "");
  assert.deepEqual(second.cells.slice(0, 3), ["", "R cable", "2"]);
  assert.equal(motorView(rows, 2).cells[6], "–", "a roll base has no load column");
  assert.equal(motorView(rows, 3).cells[0], "1");
});

test("a load of 80 % or more warns", () => {
  const rows = motorRows(STATE);
  assert.equal(motorView(rows, 3).className, "warn joint-start"); // joint 1's left cable at 90 %
  assert.equal(motorView(rows, 4).className, "");
});

test("a motor that never reported is bad, and one outside the plan says so", () => {
  const rows = motorRows(STATE);
  const missing = motorView(rows, 5);
  assert.equal(missing.className, "bad");
  assert.deepEqual(missing.cells, ["", "roll base", "6", "–", "–", "–", "–", "no report"]);
  const stray = motorView(rows, 6);
  assert.deepEqual(stray.cells.slice(0, 3), ["–", "not in ID plan", "99"]);
  assert.equal(stray.joint, "");
  assert.equal(stray.drive, "");
  assert.equal(stray.className, "");
});

function single(extra) {
  const state = {
    joints: { cable_left_ids: [1], cable_right_ids: [2], roll_ids: [3], load_left: [0], load_right: [0] },
    motors: [motor(1, extra), motor(2), motor(3)],
  };
  return motorView(motorRows(state), 0);
}

test("error bits are named with their hex value, and any bit is bad", () => {
  const v = single({ error_bits: 0x05 });
  assert.equal(v.className, "bad joint-start");
  assert.equal(v.cells[7], "voltage, overheat (0x05)");
  assert.equal(single({ error_bits: 0x38 }).cells[7], "encoder, shock, overload (0x38)");
  assert.equal(single({ error_bits: 0x02 }).className, "bad joint-start", "a bit without a name is bad too");
  const alert = single({ alert: true });
  assert.equal(alert.cells[7], "alert (0x00)");
  assert.equal(alert.className, "bad joint-start");
});

test("temperature warns from 60 °C and is bad from 70 °C; voltage warns outside 9.5-12.8 V", () => {
  assert.equal(single({ temperature_c: 59.9 }).className, "joint-start");
  assert.equal(single({ temperature_c: 60 }).className, "warn joint-start");
  assert.equal(single({ temperature_c: 70 }).className, "bad joint-start");
  assert.equal(single({ temperature_c: 70 }).cells[4], "70");
  assert.equal(single({ voltage_v: 9.4 }).className, "warn joint-start");
  assert.equal(single({ voltage_v: 9.5 }).className, "joint-start");
  assert.equal(single({ voltage_v: 12.9 }).className, "warn joint-start");
  assert.equal(single({ voltage_v: null }).className, "joint-start");
});
