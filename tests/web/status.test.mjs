// The Status card's lines and the e-stop banner's text.
import assert from "node:assert/strict";
import { test } from "node:test";

import { blockedText } from "../../web/banners.js";
import { gaitText, loopText, morphologyText, transitionText } from "../../web/status.js";

const PARAMS = [
  { field: "amplitude_deg", step: 1, gaits: ["serpentine", "sidewinding"] },
  { field: "frequency_hz", step: 0.05, gaits: ["serpentine"] },
  { field: "G", step: 0.5, gaits: ["sidewinding"] },
];

test("the gait line lists only the parameters the gait uses, at their steps' decimals", () => {
  const gait = { name: "serpentine", amplitude_deg: 30.4, frequency_hz: 0.5, G: 1 };
  assert.equal(gaitText(gait, PARAMS), "serpentine  amplitude_deg=30  frequency_hz=0.50");
  const side = { name: "sidewinding", amplitude_deg: 20, frequency_hz: 0.5, G: [0, 0.5] };
  assert.equal(gaitText(side, PARAMS), "sidewinding  amplitude_deg=20  G=[0.0 · 0.5]");
  assert.equal(gaitText({ name: "rolling" }, PARAMS), "rolling");
  assert.equal(gaitText({ name: "serpentine" }, []), "serpentine");
});

test("the morphology line rounds β to degrees and says its frame", () => {
  assert.equal(morphologyText({ name: "planar", beta_deg: [0, 0.4, 45.5] }), "planar β=[0, 0, 46]° (absolute, head frame)");
  assert.equal(morphologyText({ name: "helix", beta_deg: [0, 89.6, 180] }), "helix β=[0, 90, 180]° (absolute, head frame)");
});

test("the transition line names its phase in words, its time and its target planes", () => {
  const tr = { mode: "home", phase: "confirm", elapsed_s: 1.24, duration_s: 4, target_beta_deg: [0, 90.4] };
  assert.equal(
    transitionText(tr),
    "home: confirm: waiting for the measurement to show the joints straight 1.2/4.0 s to β=[0, 90]°",
  );
  assert.equal(
    transitionText({ ...tr, mode: "compliant", phase: "comply", elapsed_s: null }),
    "compliant: raising G –/4.0 s to β=[0, 90]°",
  );
  assert.equal(transitionText({ ...tr, phase: "new_phase" }).split(" 1.2/")[0], "home: new_phase");
  assert.equal(transitionText(null), "none");
});

test("the loop line has the rate, the lateness percentiles and the overruns", () => {
  const loop = { rate_hz: 99.94, nominal_rate_hz: 100, lateness_p50_ms: 0.123, lateness_p99_ms: 1.5, lateness_max_ms: 7.25, overruns: 3 };
  assert.equal(loopText(loop), "99.9 of 100 Hz, lateness p50 0.12 / p99 1.50 / max 7.3 ms, overruns 3");
  assert.equal(
    loopText({ ...loop, rate_hz: null, lateness_max_ms: undefined }),
    "– of 100 Hz, lateness p50 0.12 / p99 1.50 / max – ms, overruns 3",
  );
});

test("the e-stop banner says how to get out, and a fault's banner gives its reasons", () => {
  assert.equal(blockedText("estop", []), "E-STOP latched: cable torque is off. Motion controls are disabled until Reset (Shift+X).");
  const faults = [
    { code: "overheat", motor_id: 3, message: "73 °C" },
    { code: "bus", motor_id: null, message: "timeout" },
  ];
  assert.equal(blockedText("fault", faults), "FAULT: overheat (motor 3): 73 °C; bus: timeout. Motion controls are disabled until Reset.");
  assert.equal(blockedText("fault", []), "FAULT: see events. Motion controls are disabled until Reset.");
});
