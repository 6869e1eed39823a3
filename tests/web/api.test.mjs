// The page's one way to the API over HTTP: the request it sends and the errors it turns answers into.
import assert from "node:assert/strict";
import { afterEach, test } from "node:test";

import { api, ApiError, withToken } from "../../web/api.js";

const realFetch = globalThis.fetch;
afterEach(() => {
  globalThis.fetch = realFetch;
});

function answer(status, body, { statusText = "" } = {}) {
  const calls = [];
  globalThis.fetch = async (path, init) => {
    calls.push({ path, init });
    return new Response(body, { status, statusText });
  };
  return calls;
}

test("a body is sent as JSON and the lease in X-Lease, never in the URL", async () => {
  const calls = answer(200, JSON.stringify({ ok: 1 }));
  const result = await api("PATCH", "/api/gait", { body: { amplitude_deg: 30 }, lease: "L-123" });
  assert.deepEqual(result, { ok: 1 });
  assert.equal(calls.length, 1);
  const { path, init } = calls[0];
  assert.equal(path, "/api/gait");
  assert.equal(init.method, "PATCH");
  assert.deepEqual(init.headers, { "Content-Type": "application/json", "X-Lease": "L-123" });
  assert.equal(init.body, '{"amplitude_deg":30}');
  assert.equal(init.cache, "no-store");
});

test("without a body or a lease, neither header is sent", async () => {
  const calls = answer(200, "");
  assert.equal(await api("POST", "/api/estop"), null, "an empty answer is null");
  assert.deepEqual(calls[0].init.headers, {});
  assert.equal(calls[0].init.body, undefined);
});

test("a non-JSON success is returned as its text", async () => {
  answer(200, "plain");
  assert.equal(await api("GET", "/x"), "plain");
});

test("an API error keeps the server's detail, its field errors and the lease holder", async () => {
  answer(422, JSON.stringify({ detail: "amplitude_deg out of range", errors: [{ field: "amplitude_deg", message: "at most 90" }] }));
  const err = await api("PATCH", "/api/gait", { body: {} }).catch((e) => e);
  assert.ok(err instanceof ApiError);
  assert.equal(err.status, 422);
  assert.equal(err.detail, "amplitude_deg out of range");
  assert.equal(err.message, "amplitude_deg out of range");
  assert.deepEqual(err.errors, [{ field: "amplitude_deg", message: "at most 90" }]);
  assert.equal(err.holder, null);

  answer(409, JSON.stringify({ detail: "the lease is held", holder: "bob", errors: "not a list" }));
  const held = await api("POST", "/api/lease", { body: { name: "me" } }).catch((e) => e);
  assert.equal(held.status, 409);
  assert.equal(held.holder, "bob");
  assert.deepEqual(held.errors, []);
});

test("an error that is not the API's shape shows what came back", async () => {
  answer(502, "Bad gateway from the proxy");
  const err = await api("GET", "/api/state").catch((e) => e);
  assert.ok(err instanceof ApiError);
  assert.equal(err.status, 502);
  assert.equal(err.detail, "502 Bad gateway from the proxy");

  answer(500, "", { statusText: "Internal Server Error" });
  assert.equal((await api("GET", "/api/state").catch((e) => e)).detail, "500 Internal Server Error");

  answer(404, JSON.stringify({ detail: { nested: true } }));
  assert.equal((await api("GET", "/api/x").catch((e) => e)).detail, '404 {"detail":{"nested":true}}');
});

test("a server that cannot be reached is status 0", async () => {
  globalThis.fetch = async () => {
    throw new TypeError("Failed to fetch");
  };
  const err = await api("GET", "/api/state").catch((e) => e);
  assert.ok(err instanceof ApiError);
  assert.equal(err.status, 0);
  assert.equal(err.detail, "server unreachable (Failed to fetch)");
});

test("withToken leaves a path alone (the cookie carries the token)", () => {
  assert.equal(withToken("/viser/"), "/viser/");
});
