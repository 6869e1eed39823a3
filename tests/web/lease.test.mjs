// The lease line and the background-tab notice.
import assert from "node:assert/strict";
import { test } from "node:test";

import { backgroundNotice } from "../../web/banners.js";
import { leaseText, leaseTitle } from "../../web/lease.js";

test("the lease line says who holds control", () => {
  assert.equal(leaseText(true, "alice"), "you hold control (alice)");
  assert.equal(leaseText(true, null), "you hold control");
  assert.equal(leaseText(false, "bob"), "control: bob");
  assert.equal(leaseText(false, null), "control: free");
});

test("the lease line's tooltip gives the last heartbeat's age and the deadman", () => {
  assert.equal(leaseTitle(0.123, 0.5), "last heartbeat 0.12 s ago (deadman 0.5 s)");
  assert.equal(leaseTitle(null, 0.5), "");
  assert.equal(leaseTitle(undefined, 0.5), "");
});

const BASE = "Morphing MILR console";

test("a hidden tab holding the lease says what a stall does, in the page and in the title", () => {
  const n = backgroundNotice({ hidden: true, holding: true, deadmanS: 0.5, baseTitle: BASE });
  assert.equal(n.show, true);
  assert.equal(
    n.text,
    "This tab is in the background and holds control. If the browser stops its heartbeats, " +
      "the deadman makes a controlled stop of the robot within 0.5 s.",
  );
  assert.equal(n.title, "⚠ robot stops within 0.5 s if heartbeats stop – Morphing MILR console");
  assert.match(backgroundNotice({ hidden: true, holding: true, deadmanS: 2, baseTitle: BASE }).title, /within 2 s/);
});

test("no notice for a visible tab, a tab without the lease, or no deadman", () => {
  for (const args of [
    { hidden: false, holding: true, deadmanS: 0.5 },
    { hidden: true, holding: false, deadmanS: 0.5 },
    { hidden: true, holding: true, deadmanS: 0 },
    { hidden: true, holding: true, deadmanS: null },
  ]) {
    const n = backgroundNotice({ ...args, baseTitle: BASE });
    assert.equal(n.show, false, JSON.stringify(args));
    assert.equal(n.text, null);
    assert.equal(n.title, BASE);
  }
});
