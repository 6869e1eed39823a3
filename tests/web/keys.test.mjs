// The keyboard: key names, what counts as typing, and which key runs what (E-STOP on Space first).
import assert from "node:assert/strict";
import { test } from "node:test";

import { baseKeys, isTyping, keyHandlers, keyName } from "../../web/keys.js";

function keyEvent(key, { code = "", shiftKey = false, repeat = false, target = { tagName: "BODY" }, ...mods } = {}) {
  return {
    key, code, shiftKey, repeat, target, ctrlKey: false, metaKey: false, altKey: false, ...mods,
    prevented: false,
    preventDefault() {
      this.prevented = true;
    },
  };
}

test("keyName spells keys as the shortcut table does", () => {
  assert.equal(keyName(keyEvent(" ", { code: "Space" })), "Space");
  assert.equal(keyName(keyEvent(" ", { code: "Space", shiftKey: true })), "Space");
  assert.equal(keyName(keyEvent("r")), "R");
  assert.equal(keyName(keyEvent("R", { shiftKey: true })), "Shift+R");
  assert.equal(keyName(keyEvent("x", { shiftKey: true })), "Shift+X");
  assert.equal(keyName(keyEvent("ArrowLeft")), "ArrowLeft");
  assert.equal(keyName(keyEvent("ArrowLeft", { shiftKey: true })), "Shift+ArrowLeft");
  assert.equal(keyName(keyEvent("Shift", { shiftKey: true })), "Shift");
  assert.equal(keyName(keyEvent("1")), "1");
});

test("isTyping: text fields, text areas, selects and editable elements take the keys; buttons do not", () => {
  assert.equal(isTyping({ tagName: "INPUT", type: "text" }), true);
  assert.equal(isTyping({ tagName: "INPUT", type: "number" }), true);
  assert.equal(isTyping({ tagName: "INPUT" }), true); // no type: a text field
  assert.equal(isTyping({ tagName: "TEXTAREA" }), true);
  assert.equal(isTyping({ tagName: "SELECT" }), true);
  assert.equal(isTyping({ tagName: "DIV", isContentEditable: true }), true);
  for (const type of ["button", "checkbox", "radio", "range", "submit", "CHECKBOX"]) {
    assert.equal(isTyping({ tagName: "INPUT", type }), false, type);
  }
  assert.equal(isTyping({ tagName: "BUTTON" }), false);
  assert.equal(isTyping({ tagName: "BODY" }), false);
  assert.equal(isTyping(null), false);
  assert.equal(isTyping({}), false);
});

function harness({ inFrame = false } = {}) {
  const calls = [];
  const actions = Object.fromEntries(
    ["estop", "run", "stop", "home", "reset", "take", "release"].map((name) => [name, () => calls.push(name)]),
  );
  const keys = [
    ...baseKeys(actions),
    { key: "1", what: "Gait: serpentine", run: () => calls.push("gait 1") },
    { key: "ArrowLeft", what: "Steer", run: (e) => calls.push(`left${e.repeat ? " repeat" : ""}`), repeat: true, pageOnly: true },
  ];
  const { onKeyDown, onKeyUp } = keyHandlers({ inFrame, estop: () => calls.push("ESTOP"), keys });
  return { calls, onKeyDown, onKeyUp };
}

test("the base keys are the page's seven shortcuts, in the help table's order", () => {
  const keys = baseKeys({});
  assert.deepEqual(keys.map((k) => k.key), ["Space", "R", "S", "H", "Shift+X", "L", "Shift+L"]);
  assert.equal(keys[0].what, "E-STOP (no lease needed)");
});

test("each base key runs its action", () => {
  const { calls, onKeyDown } = harness();
  onKeyDown(keyEvent("r"));
  onKeyDown(keyEvent("s"));
  onKeyDown(keyEvent("h"));
  onKeyDown(keyEvent("X", { shiftKey: true }));
  onKeyDown(keyEvent("l"));
  onKeyDown(keyEvent("L", { shiftKey: true }));
  onKeyDown(keyEvent("1"));
  assert.deepEqual(calls, ["run", "stop", "home", "reset", "take", "release", "gait 1"]);
});

test("Space is the E-STOP once per press, even from a focused button, but not while typing", () => {
  const { calls, onKeyDown, onKeyUp } = harness();
  const press = keyEvent(" ", { code: "Space", target: { tagName: "BUTTON" } });
  onKeyDown(press);
  assert.deepEqual(calls, ["ESTOP"]);
  assert.equal(press.prevented, true);
  const held = keyEvent(" ", { code: "Space", repeat: true });
  onKeyDown(held);
  assert.deepEqual(calls, ["ESTOP"], "auto-repeat does not send another E-STOP");
  assert.equal(held.prevented, true);
  const up = keyEvent(" ", { code: "Space", target: { tagName: "BUTTON" } });
  onKeyUp(up);
  assert.equal(up.prevented, true, "the keyup would click the focused button");
  const typed = keyEvent(" ", { code: "Space", target: { tagName: "INPUT", type: "text" } });
  onKeyDown(typed);
  onKeyUp(typed);
  assert.deepEqual(calls, ["ESTOP"]);
  assert.equal(typed.prevented, false);
});

test("no shortcut while typing, with Ctrl, Alt or Meta, or for a key not in the table", () => {
  const { calls, onKeyDown } = harness();
  const typed = keyEvent("r", { target: { tagName: "TEXTAREA" } });
  onKeyDown(typed);
  onKeyDown(keyEvent("r", { ctrlKey: true }));
  onKeyDown(keyEvent("r", { altKey: true }));
  onKeyDown(keyEvent("r", { metaKey: true }));
  onKeyDown(keyEvent(" ", { code: "Space", ctrlKey: true }));
  const unknown = keyEvent("q");
  onKeyDown(unknown);
  assert.deepEqual(calls, []);
  assert.equal(typed.prevented, false);
  assert.equal(unknown.prevented, false);
});

test("held keys repeat only where the table says so", () => {
  const { calls, onKeyDown } = harness();
  const heldRun = keyEvent("r", { repeat: true });
  onKeyDown(heldRun);
  assert.equal(heldRun.prevented, false);
  onKeyDown(keyEvent("ArrowLeft"));
  onKeyDown(keyEvent("ArrowLeft", { repeat: true }));
  assert.deepEqual(calls, ["left", "left repeat"]);
});

test("in the 3D view the page-only keys (the arrows) are left to viser, the others still work", () => {
  const { calls, onKeyDown } = harness({ inFrame: true });
  const arrow = keyEvent("ArrowLeft");
  onKeyDown(arrow);
  assert.equal(arrow.prevented, false);
  onKeyDown(keyEvent("r"));
  onKeyDown(keyEvent(" ", { code: "Space" }));
  assert.deepEqual(calls, ["run", "ESTOP"]);
});
