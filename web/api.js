// The console's only way to the robot over HTTP. The /ws state stream lives in link.worker.js.

const params = new URLSearchParams(window.location.search);

/** The access token: ?token= on the page URL (kept for this tab), else none (loopback, auth off). */
export const token = (() => {
  const fromUrl = params.get("token");
  if (fromUrl) {
    sessionStorage.setItem("milr_token", fromUrl);
    return fromUrl;
  }
  return sessionStorage.getItem("milr_token");
})();

/** Append ?token= to a same-origin path when a token is in use. */
export function withToken(path) {
  if (!token) return path;
  const sep = path.includes("?") ? "&" : "?";
  return `${path}${sep}token=${encodeURIComponent(token)}`;
}

/** The absolute ws:// URL of a same-origin path, token included (a worker cannot read the page URL). */
export function wsUrl(path) {
  const proto = window.location.protocol === "https:" ? "wss:" : "ws:";
  return `${proto}//${window.location.host}${withToken(path)}`;
}

/**
 * An HTTP error from the API. `detail` is the server's own text, verbatim; `errors` the per-field
 * list of a 422 ([{field, message}]), `holder` the lease holder of a 409 on POST /api/lease.
 */
export class ApiError extends Error {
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
 */
export async function api(method, path, { body, lease } = {}) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (lease) headers["X-Lease"] = lease;
  if (token) headers["X-Token"] = token;
  let response;
  try {
    response = await fetch(withToken(path), {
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
