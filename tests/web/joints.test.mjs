// The Joints card's honest measured angle: a number only when the cables can tell it.
import assert from "node:assert/strict";
import { test } from "node:test";

import { measuredAlpha, NOT_OBSERVABLE_HELP, PHASE_TEXT } from "../../web/joints.js";

const JOINTS = {
  observable: [true, false, null, true],
  alpha_meas_deg: [12.34, null, null, null],
  alpha_meas_lo_deg: [null, -4.4, null, null],
  alpha_meas_hi_deg: [null, 6.6, null, null],
};

test("an observable joint shows its measured bend to a tenth of a degree", () => {
  assert.deepEqual(measuredAlpha(JOINTS, 0), { text: "12.3°", title: "", observable: true });
});

test("a joint with both cables slack is not observable and shows the interval its readings allow", () => {
  const m = measuredAlpha(JOINTS, 1);
  assert.equal(m.text, "– not observable (-4…7°)");
  assert.equal(m.title, NOT_OBSERVABLE_HELP);
  assert.equal(m.observable, false);
  assert.match(measuredAlpha(JOINTS, 1, { estop: true }).title, /e-stop is latched/);
});

test("no measurement yet is a dash, and an observable joint without a number is not shown as one", () => {
  assert.deepEqual(measuredAlpha(JOINTS, 2), { text: "–", title: "no measurement yet", observable: null });
  assert.deepEqual(measuredAlpha({}, 0), { text: "–", title: "no measurement yet", observable: null });
  const noNumber = measuredAlpha(JOINTS, 3);
  assert.equal(noNumber.observable, false);
  assert.equal(noNumber.text, "– not observable");
});

test("every transition phase has words of its own", () => {
  const phases = ["straighten", "confirm", "home", "comply", "roll"];
  for (const phase of phases) assert.ok(typeof PHASE_TEXT[phase] === "string" && PHASE_TEXT[phase].length > 0, phase);
  assert.equal(new Set(phases.map((p) => PHASE_TEXT[p])).size, phases.length);
  assert.equal(PHASE_TEXT.comply, "raising G");
});
