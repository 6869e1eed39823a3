// The 3D view's banner and the link's connection status.
import assert from "node:assert/strict";
import { test } from "node:test";

import { linkStatus } from "../../web/link.js";
import { sceneBannerText, sceneChangeLine, sceneWanted } from "../../web/scene.js";

test("the 3D view is on unless the page asks ?scene=off", () => {
  assert.equal(sceneWanted(""), true);
  assert.equal(sceneWanted("?scene=on"), true);
  assert.equal(sceneWanted("?token=abc"), true);
  assert.equal(sceneWanted("?scene=off"), false);
  assert.equal(sceneWanted("?a=1&scene=off"), false);
});

test("the scene banner says the robot is not affected, unless the detail already does", () => {
  assert.equal(sceneBannerText({ state: "starting", detail: "" }), "3D view starting. The robot is not affected.");
  assert.equal(
    sceneBannerText({ state: "restarting", detail: "exit code 1" }),
    "3D view stopped: exit code 1. The robot is not affected.",
  );
  assert.equal(
    sceneBannerText({ state: "not_responding", detail: "no answer for 5 s; the robot is not affected" }),
    "3D view not responding: no answer for 5 s; the robot is not affected",
  );
  assert.equal(sceneBannerText({ state: "failed", detail: "gave up" }), "3D view failed: gave up. The robot is not affected.");
  assert.equal(sceneBannerText({ state: "running", detail: "" }), null);
  assert.equal(sceneBannerText({ state: "off", detail: "" }), null);
});

test("a scene state change is logged as info when running and as a warning otherwise", () => {
  assert.deepEqual(sceneChangeLine({ state: "running", detail: "" }), ["info", "3D scene: running"]);
  assert.deepEqual(sceneChangeLine({ state: "failed", detail: "gave up" }), ["warning", "3D scene: failed (gave up)"]);
});

test("the connection pill follows the worker's link messages", () => {
  assert.equal(linkStatus({ state: "open", attempt: 0 }), "connected");
  assert.equal(linkStatus({ state: "closed", attempt: 3 }), "offline");
  assert.equal(linkStatus({ state: "connecting", attempt: 0 }), "connecting");
  assert.equal(linkStatus({ state: "connecting", attempt: 2 }), "reconnecting");
});
