// The page's formatting: numbers, parameters, problems and errors as the operator reads them.
import assert from "node:assert/strict";
import { test } from "node:test";

import { ApiError } from "../../web/api.js";
import {
  appliesTo,
  decimals,
  describeError,
  describeProblem,
  fmt,
  fmtParam,
  gaitLabel,
  holderOf,
  listText,
  motionBlocked,
  problemKey,
  secs,
} from "../../web/format.js";

test("fmt shows finite numbers at the digits asked and a dash for anything else", () => {
  assert.equal(fmt(3.14159), "3.1");
  assert.equal(fmt(3.14159, 3), "3.142");
  assert.equal(fmt(42, 0), "42");
  assert.equal(fmt(-0.25, 2), "-0.25");
  for (const x of [null, undefined, NaN, Infinity, -Infinity, "3", [1]]) assert.equal(fmt(x), "–", String(x));
});

test("secs drops trailing zeros and rounds to hundredths", () => {
  assert.equal(secs(0.5), "0.5");
  assert.equal(secs(2), "2");
  assert.equal(secs(1.5), "1.5");
  assert.equal(secs(0.333333), "0.33");
  assert.equal(secs(0.999), "1");
});

test("decimals counts a step's decimals, exponent form included, and is 0 for no step", () => {
  assert.equal(decimals(1), 0);
  assert.equal(decimals(5), 0);
  assert.equal(decimals(0.5), 1);
  assert.equal(decimals(0.05), 2);
  assert.equal(decimals(0.125), 3);
  assert.equal(decimals(1e-7), 7);
  assert.equal(decimals(2.5e-7), 7);
  for (const s of [0, -1, NaN, undefined, null]) assert.equal(decimals(s), 0, String(s));
});

test("fmtParam shows a value at its step's decimals, a per-joint list in brackets, a dash when unknown", () => {
  const p = { step: 0.05 };
  assert.equal(fmtParam(p, 1), "1.00");
  assert.equal(fmtParam(p, 0.123), "0.12");
  assert.equal(fmtParam({ step: 1 }, 29.6), "30");
  assert.equal(fmtParam({ step: 0.5 }, [0, 0.5, 1]), "[0.0 · 0.5 · 1.0]");
  assert.equal(fmtParam({ step: 0.5 }, [0, null]), "[0.0 · –]");
  for (const v of [null, undefined, NaN, "1"]) assert.equal(fmtParam(p, v), "–", String(v));
});

test("listText joins a per-joint list with middle dots", () => {
  assert.equal(listText([1, 2.25, 3], 1), "1.0 · 2.3 · 3.0");
  assert.equal(listText([], 1), "");
  assert.equal(listText([Infinity, 0], 0), "– · 0");
});

test("gaitLabel spells every underscore as a space", () => {
  assert.equal(gaitLabel("lateral_undulation"), "lateral undulation");
  assert.equal(gaitLabel("side_winding_fast"), "side winding fast");
  assert.equal(gaitLabel("rolling"), "rolling");
});

test("appliesTo is true only for the gaits a parameter lists", () => {
  const p = { field: "amplitude_deg", gaits: ["serpentine", "sidewinding"] };
  assert.equal(appliesTo(p, "serpentine"), true);
  assert.equal(appliesTo(p, "sidewinding"), true);
  assert.equal(appliesTo(p, "rolling"), false);
  assert.equal(appliesTo({ gaits: [] }, "serpentine"), false);
});

test("holderOf reads the lease holder, null without a lease or a state", () => {
  assert.equal(holderOf({ lease: { holder: "alice", heartbeat_age_s: 0.1 } }), "alice");
  assert.equal(holderOf({ lease: null }), null);
  assert.equal(holderOf(null), null);
});

test("problemKey tells problems apart by code, motor and message", () => {
  const a = { code: "overheat", motor_id: 3, message: "73 °C" };
  assert.equal(problemKey(a), "overheat|3|73 °C");
  assert.equal(problemKey({ code: "bus", motor_id: null, message: "timeout" }), "bus||timeout");
  assert.notEqual(problemKey(a), problemKey({ ...a, motor_id: 4 }));
  assert.notEqual(problemKey(a), problemKey({ ...a, message: "74 °C" }));
  assert.equal(problemKey({ code: "x", motor_id: 0, message: "m" }), "x|0|m");
});

test("describeProblem names the motor when there is one (motor 0 too)", () => {
  assert.equal(describeProblem({ code: "overheat", motor_id: 3, message: "73 °C" }), "overheat (motor 3): 73 °C");
  assert.equal(describeProblem({ code: "overheat", motor_id: 0, message: "hot" }), "overheat (motor 0): hot");
  assert.equal(describeProblem({ code: "bus", motor_id: null, message: "timeout" }), "bus: timeout");
});

test("describeError keeps the server's detail and adds only the field errors it does not spell out", () => {
  const err = new ApiError(422, "amplitude_deg out of range", {
    errors: [
      { field: "amplitude_deg", message: "out of range" },
      { field: "frequency_hz", message: "must be at most 2" },
    ],
  });
  assert.equal(describeError(err), "amplitude_deg out of range (frequency_hz: must be at most 2)");
  assert.equal(describeError(new ApiError(409, "lease held by bob")), "lease held by bob");
  const two = new ApiError(422, "invalid body", {
    errors: [{ field: "a", message: "missing" }, { field: "b", message: "not a number" }, null, { field: "c" }],
  });
  assert.equal(describeError(two), "invalid body (a: missing; b: not a number)");
});

test("describeError shows a plain error's message, or the value itself", () => {
  assert.equal(describeError(new Error("boom")), "boom");
  assert.equal(describeError(new TypeError("bad")), "bad");
  assert.equal(describeError("just text"), "just text");
  assert.equal(describeError(null), "null");
});

test("motionBlocked is true in estop and fault only", () => {
  assert.equal(motionBlocked("estop"), true);
  assert.equal(motionBlocked("fault"), true);
  for (const mode of ["idle", "running", "homing", "stopping", undefined]) assert.equal(motionBlocked(mode), false, mode);
});
