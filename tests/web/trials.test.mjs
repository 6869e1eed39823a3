// The Trials card's durations.
import assert from "node:assert/strict";
import { test } from "node:test";

import { fmtDuration } from "../../web/trials.js";

test("durations read in seconds, then minutes, then hours", () => {
  assert.equal(fmtDuration(0), "0.0 s");
  assert.equal(fmtDuration(12.34), "12.3 s");
  assert.equal(fmtDuration(59.9), "59.9 s");
  assert.equal(fmtDuration(60), "1 min 00 s");
  assert.equal(fmtDuration(245.7), "4 min 05 s");
  assert.equal(fmtDuration(3599), "59 min 59 s");
  assert.equal(fmtDuration(3600), "1 h 00 min");
  assert.equal(fmtDuration(3725), "1 h 02 min");
});

test("no duration is a dash", () => {
  for (const s of [-1, null, undefined, NaN, Infinity, "12"]) assert.equal(fmtDuration(s), "–", String(s));
});
