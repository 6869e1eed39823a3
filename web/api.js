// The console's only way to the robot over HTTP. The /ws state stream lives in link.worker.js.

// The access token (non-loopback binds) never appears in a URL the page makes: the server answers the
// first load of /?token=... with the milr_token cookie (HttpOnly) and a redirect to the same URL
// without it, and the browser then sends the cookie with every fetch, the /ws socket and the viser
// iframe. So the page itself needs no token at all. (Nothing here touches the page when loaded: Node
// tests this module.)

/** A same-origin path as is: kept for callers; the cookie carries the token. */
export function withToken(path) {
  return path;
}

/** The absolute ws:// URL of a same-origin path (a worker cannot read the page URL). */
export function wsUrl(path) {
  const proto = window.location.protocol === "https:" ? "wss:" : "ws:";
  return `${proto}//${window.location.host}${path}`;
}

/**
 * An HTTP error from the API. `detail` is the server's own text, verbatim; `errors` the per-field
 * list of a 422 ([{field, message}]), `holder` the lease holder of a 409 on POST /api/lease.
 */
export class ApiError extends Error {
  /**
   * @param {number} status the HTTP status (0: no answer)
   * @param {string} detail
   * @param {{errors?: {field: string, message: string}[], holder?: string | null}} [extra]
   */
  constructor(status, detail, { errors = [], holder = null } = {}) {
    super(detail);
    this.status = status;
    this.detail = detail;
    this.errors = errors;
    this.holder = holder;
  }
}

/**
 * Call the API. `lease` adds X-Lease (ids travel in that header only, never in a URL).
 * Resolves to the parsed JSON body (or null), rejects with ApiError.
 * @param {string} method
 * @param {string} path
 * @param {{body?: unknown, lease?: string | null}} [options]
 * @returns {Promise<any>}
 */
export async function api(method, path, { body, lease } = {}) {
  /** @type {Record<string, string>} */
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (lease) headers["X-Lease"] = lease;
  let response;
  try {
    response = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      cache: "no-store",
    });
  } catch (err) {
    throw new ApiError(0, `server unreachable (${err.message})`);
  }
  const text = await response.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!response.ok) {
    if (data && typeof data === "object" && typeof data.detail === "string") {
      throw new ApiError(response.status, data.detail, {
        errors: Array.isArray(data.errors) ? data.errors : [],
        holder: data.holder ?? null,
      });
    }
    // Not the API's error shape (a proxy, a crash page): show what came back.
    throw new ApiError(response.status, `${response.status} ${text || response.statusText}`);
  }
  return data;
}
