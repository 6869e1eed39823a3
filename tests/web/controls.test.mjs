// The controls' requests (what each action sends, with which lease), steering steps and the per-joint line.
import assert from "node:assert/strict";
import { afterEach, test } from "node:test";

import { createActions, createCommand, gaitKeys, labelWithMode, transitionBody, wholeGaitBody } from "../../web/controls.js";
import { createSteering, perJointText, STEER_FIELD, steerKeys, steerTarget } from "../../web/params.js";

const realFetch = globalThis.fetch;
afterEach(() => {
  globalThis.fetch = realFetch;
});

/** Answer every request with `status` and `body`; returns the requests, as {method, path, lease, body}. */
function server(status = 200, body = "{}") {
  const sent = [];
  globalThis.fetch = async (path, init) => {
    sent.push({
      method: init.method,
      path,
      lease: init.headers["X-Lease"] ?? null,
      body: init.body === undefined ? undefined : JSON.parse(init.body),
    });
    return new Response(body, { status });
  };
  return sent;
}

/** The page's actions over a fake page: a lease id, a transition select, the limits' parameters. */
function page({ lease = "L-1", mode = "", params = [{ field: "A_deg" }, { field: "offset_deg" }] } = {}) {
  const lines = [];
  const hint = { textContent: "" };
  const log = (kind, text) => lines.push([kind, text]);
  const command = createCommand({ lease: () => lease, log, hint });
  const steered = [];
  const leaseCalls = [];
  const actions = createActions({
    command,
    transitionMode: () => mode,
    params: () => params,
    gait: () => ({ name: "lateral_undulation", A_deg: 30, offset_deg: 5, xi: 1 }),
    steering: { by: (d) => steered.push(d), clear: () => steered.push("clear") },
    lease: { take: async () => leaseCalls.push("take"), release: async () => leaseCalls.push("release") },
  });
  return { actions, lines, hint, steered, leaseCalls };
}

test("E-STOP and Stop need no lease; Run, Home and Reset send the page's lease in X-Lease", async () => {
  const sent = server();
  const { actions, lines } = page();
  await actions.estop();
  await actions.stop();
  await actions.run();
  await actions.home();
  await actions.reset();
  assert.deepEqual(
    sent.map((r) => [r.method, r.path, r.lease, r.body]),
    [
      ["POST", "/api/estop", null, undefined],
      ["POST", "/api/stop", null, undefined],
      ["POST", "/api/run", "L-1", undefined],
      ["POST", "/api/home", "L-1", undefined],
      ["POST", "/api/reset", "L-1", undefined],
    ],
  );
  assert.deepEqual(lines.map(([, t]) => t), ["E-STOP: ok", "Stop: ok", "Run: ok", "Home: ok", "Reset: ok"]);
});

test("a chosen transition mode goes into Run, Home, a gait and a morphology, and into their log lines", async () => {
  const sent = server();
  const { actions, lines } = page({ mode: "compliant" });
  await actions.run();
  await actions.home();
  await actions.gait("sidewinding");
  await actions.morphology("planar");
  assert.deepEqual(sent[0].body, { transition: "compliant" });
  assert.deepEqual(sent[1].body, { transition: "compliant" });
  assert.deepEqual([sent[2].method, sent[2].path], ["PUT", "/api/gait"]);
  assert.deepEqual(sent[2].body, { name: "sidewinding", A_deg: 30, offset_deg: 5, transition: "compliant" });
  assert.deepEqual([sent[3].method, sent[3].path, sent[3].body], ["PUT", "/api/morphology", { name: "planar", transition: "compliant" }]);
  assert.equal(lines[2][1], "Gait sidewinding (transition compliant): ok");
});

test("a parameter is one PATCH of that field; a typed offset cancels the steering in flight", async () => {
  const sent = server();
  const { actions, steered } = page();
  await actions.param("A_deg", 42);
  assert.deepEqual(steered, []);
  await actions.param(STEER_FIELD, 3);
  assert.deepEqual(steered, ["clear"]);
  assert.deepEqual(sent.map((r) => [r.method, r.path, r.lease, r.body]), [
    ["PATCH", "/api/gait", "L-1", { A_deg: 42 }],
    ["PATCH", "/api/gait", "L-1", { offset_deg: 3 }],
  ]);
  actions.steer(-1);
  assert.deepEqual(steered, ["clear", -1]);
});

test("a refusal is logged and shown in the hint with the server's reason, and says to take control without a lease", async () => {
  server(409, JSON.stringify({ detail: "no lease: take the lease first" }));
  const held = page();
  const r = await held.actions.run();
  assert.equal(r.ok, false);
  assert.equal(r.error.status, 409);
  assert.deepEqual(held.lines, [["error", "Run refused: no lease: take the lease first"]]);
  assert.equal(held.hint.textContent, "Run refused: no lease: take the lease first");

  const free = page({ lease: null });
  await free.actions.reset();
  assert.deepEqual(free.lines, [["error", "Reset refused: no lease: take the lease first (take control first: L)"]]);
  assert.equal(free.hint.textContent, "Reset refused: no lease: take the lease first");
  await free.actions.stop(); // no lease needed: no hint to take control
  assert.equal(free.lines[1][1], "Stop refused: no lease: take the lease first");
});

test("take and release are the lease's own", async () => {
  const { actions, leaseCalls } = page();
  await actions.take();
  await actions.release();
  assert.deepEqual(leaseCalls, ["take", "release"]);
});

test("the keys 1..9 select the first nine gaits", () => {
  const names = ["a_b", "c", "d", "e", "f", "g", "h", "i", "j", "k"];
  const picked = [];
  const keys = gaitKeys(names, { gait: (n) => picked.push(n) });
  assert.deepEqual(keys.map((k) => k.key), ["1", "2", "3", "4", "5", "6", "7", "8", "9"]);
  assert.equal(keys[0].what, "Gait: a b");
  keys[8].run();
  assert.deepEqual(picked, ["j"], "key 9: the ninth gait");
});

test("a gait's PUT carries every parameter of the table at its current target, and nothing else", () => {
  const params = [{ field: "amplitude_deg" }, { field: "G" }];
  const gait = { name: "serpentine", amplitude_deg: 30, G: [0, 1], extra: 9 };
  assert.deepEqual(wholeGaitBody(params, gait, "sidewinding"), { name: "sidewinding", amplitude_deg: 30, G: [0, 1] });
  assert.deepEqual(wholeGaitBody([], gait, "rolling"), { name: "rolling" });
  assert.deepEqual(wholeGaitBody(params, {}, "rolling"), { name: "rolling", amplitude_deg: undefined, G: undefined });
});

test("the transition mode is sent only when one is chosen, and named in the log", () => {
  assert.deepEqual(transitionBody(""), {});
  assert.deepEqual(transitionBody("home"), { transition: "home" });
  assert.deepEqual(transitionBody("compliant"), { transition: "compliant" });
  assert.equal(labelWithMode("Run", undefined), "Run");
  assert.equal(labelWithMode("Gait serpentine", "home"), "Gait serpentine (transition home)");
});

test("a steering step stays inside the range and lands on the step's decimals", () => {
  const p = { lo: -30, hi: 30, step: 0.5 };
  assert.equal(steerTarget(p, 0, +1), 0.5);
  assert.equal(steerTarget(p, 0, -1), -0.5);
  assert.equal(steerTarget(p, 29.8, +1), 30);
  assert.equal(steerTarget(p, -30, -1), -30);
  assert.equal(steerTarget({ lo: -1, hi: 1, step: 0.1 }, 0.2, +1), 0.3, "no 0.30000000000000004");
  assert.equal(steerTarget({ lo: -1, hi: 1, step: 0.1 }, 0.7, -1), 0.6);
});

test("the steering keys are the arrows, held to repeat, left to the 3D view inside it", () => {
  assert.equal(STEER_FIELD, "offset_deg");
  const [left, right] = steerKeys({ label: "turn", step: 2, unit: "deg" });
  assert.deepEqual([left.key, left.shows, left.what], ["ArrowLeft", "←", "Steer: turn −2 deg"]);
  assert.deepEqual([right.key, right.shows, right.what], ["ArrowRight", "→", "Steer: turn +2 deg"]);
  assert.equal(left.repeat && left.pageOnly && right.repeat && right.pageOnly, true);
  assert.equal(steerKeys({ label: "turn", step: 2, unit: "" })[0].what, "Steer: turn −2");
});

test("a per-joint parameter's line lists its targets head first, and what is commanded now", () => {
  const p = { field: "G", step: 0.5 };
  assert.equal(perJointText(p, [0, 0.5, 1], [0, 0.25, 1]), "G per joint (head first): 0.0 · 0.5 · 1.0; now 0.0 · 0.3 · 1.0");
  assert.equal(perJointText(p, [1, 2], 1.5), "G per joint (head first): 1.0 · 2.0");
});

test("steering builds on the value last sent while the stream lags, one PATCH at a time, within the range", async () => {
  const p = { field: STEER_FIELD, label: "turn", lo: -2, hi: 2, step: 1, unit: "deg" };
  const ui = { limits: { params: { [STEER_FIELD]: p } }, state: { gait: { [STEER_FIELD]: 0 } } };
  const sent = [];
  let answer;
  const command = (label, method, path, { body }) => {
    sent.push([label, method, path, body]);
    return new Promise((resolve) => {
      answer = resolve;
    });
  };
  const steering = createSteering({ ui, command });
  steering.by(+1);
  steering.by(+1); // before the first PATCH answers, and before the state shows it
  steering.by(+1);
  assert.deepEqual(sent, [["Steer turn 1 deg", "PATCH", "/api/gait", { offset_deg: 1 }]]);
  answer({ ok: true });
  await new Promise((resolve) => setTimeout(resolve, 0));
  assert.deepEqual(sent[1], ["Steer turn 2 deg", "PATCH", "/api/gait", { offset_deg: 2 }], "the latest target, clamped to hi");
  assert.equal(sent.length, 2);
  answer({ ok: false }); // refused
  await new Promise((resolve) => setTimeout(resolve, 0));
  steering.by(+1, { repeat: true });
  assert.equal(sent.length, 2, "an auto-repeat of a refused direction sends nothing");
  steering.by(-1);
  assert.deepEqual(sent[2][3], { offset_deg: -1 }, "after a refusal a fresh press starts from the state again");
});
