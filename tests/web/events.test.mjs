// What the Events card logs as the state changes.
import assert from "node:assert/strict";
import { test } from "node:test";

import { nothingSeen, stateChanges } from "../../web/events.js";

const FIRST = nothingSeen();

function state(extra = {}) {
  return { mode: "idle", faults: [], warnings: [], lease: null, ...extra };
}

test("the first state logs its mode, and a free lease is not news", () => {
  const { lines, seen } = stateChanges(FIRST, state());
  assert.deepEqual(lines, [["info", "mode – → idle"]]);
  assert.equal(seen.mode, "idle");
  assert.equal(seen.holder, null);
});

test("the same state again logs nothing", () => {
  const { seen } = stateChanges(FIRST, state());
  const again = stateChanges(seen, state());
  assert.deepEqual(again.lines, []);
  assert.deepEqual(again.seen, seen);
});

test("a fault is logged once when raised and once when cleared; its mode change is a fault line", () => {
  const fault = { code: "overheat", motor_id: 3, message: "73 °C" };
  const idle = stateChanges(FIRST, state()).seen;
  const raised = stateChanges(idle, state({ mode: "fault", faults: [fault] }));
  assert.deepEqual(raised.lines, [
    ["fault", "mode idle → fault"],
    ["fault", "fault overheat (motor 3): 73 °C"],
  ]);
  const still = stateChanges(raised.seen, state({ mode: "fault", faults: [fault] }));
  assert.deepEqual(still.lines, []);
  const cleared = stateChanges(still.seen, state({ mode: "idle" }));
  assert.deepEqual(cleared.lines, [
    ["info", "mode fault → idle"],
    ["info", "fault cleared: overheat"],
  ]);
  assert.equal(cleared.seen.faults.size, 0);
});

test("an e-stop is a fault line; a new warning is logged, its going away is not", () => {
  const idle = stateChanges(FIRST, state()).seen;
  assert.deepEqual(stateChanges(idle, state({ mode: "estop" })).lines, [["fault", "mode idle → estop"]]);
  const warning = { code: "voltage", motor_id: null, message: "9.6 V" };
  const warned = stateChanges(idle, state({ warnings: [warning] }));
  assert.deepEqual(warned.lines, [["warning", "warning voltage: 9.6 V"]]);
  assert.deepEqual(stateChanges(warned.seen, state()).lines, []);
  const other = stateChanges(warned.seen, state({ warnings: [{ ...warning, message: "9.4 V" }] }));
  assert.deepEqual(other.lines, [["warning", "warning voltage: 9.4 V"]], "a new message is a new warning");
});

test("the lease changing hands is logged after the first state", () => {
  const idle = stateChanges(FIRST, state()).seen;
  const taken = stateChanges(idle, state({ lease: { holder: "alice" } }));
  assert.deepEqual(taken.lines, [["info", "control taken by alice"]]);
  assert.equal(taken.seen.holder, "alice");
  assert.deepEqual(stateChanges(taken.seen, state({ lease: { holder: "bob" } })).lines, [["info", "control taken by bob"]]);
  assert.deepEqual(stateChanges(taken.seen, state()).lines, [["info", "control released"]]);
  const heldAtStart = stateChanges(FIRST, state({ lease: { holder: "alice" } }));
  assert.deepEqual(heldAtStart.lines, [["info", "mode – → idle"]]);
});
