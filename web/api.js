// The console's only way to the robot: the REST API and the /ws state stream.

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

/** An HTTP error from the API, with the server's own message. */
export class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

function describeDetail(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    // FastAPI/pydantic 422: [{loc, msg, ...}]
    return detail
      .map((d) => (d && d.msg ? `${(d.loc || []).slice(1).join(".") || "body"}: ${d.msg}` : JSON.stringify(d)))
      .join("; ");
  }
  return JSON.stringify(detail);
}

/**
 * Call the API. `lease` adds X-Lease. Resolves to the parsed JSON body (or null), rejects with ApiError.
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
    const detail = data && typeof data === "object" && "detail" in data ? describeDetail(data.detail) : text;
    throw new ApiError(response.status, `${method} ${path}: ${response.status} ${detail || response.statusText}`);
  }
  return data;
}

/**
 * The /ws state stream, reconnecting by itself with a capped backoff.
 * Callbacks: onState(state), onStatus(status, detail) with status connecting|connected|reconnecting|offline.
 */
export class StateStream {
  constructor({ onState, onStatus }) {
    this.onState = onState;
    this.onStatus = onStatus;
    this.ws = null;
    this.attempt = 0;
    this.lastMessageAt = 0;
    this.closedByUs = false;
    this.watchdog = setInterval(() => this.checkStale(), 500);
  }

  url() {
    const proto = window.location.protocol === "https:" ? "wss:" : "ws:";
    return `${proto}//${window.location.host}${withToken("/ws")}`;
  }

  connect() {
    this.onStatus(this.attempt === 0 ? "connecting" : "reconnecting", `attempt ${this.attempt + 1}`);
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch (err) {
      this.scheduleReconnect(String(err));
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.attempt = 0;
      this.lastMessageAt = performance.now();
      this.onStatus("connected", "");
    };
    ws.onmessage = (event) => {
      this.lastMessageAt = performance.now();
      let msg;
      try {
        msg = JSON.parse(event.data);
      } catch (err) {
        console.error("bad /ws message", err);
        return;
      }
      // The stream sends bare state snapshots; accept a {type: "state", state} envelope too.
      if (msg && msg.type === "state" && msg.state) msg = msg.state;
      if (msg && msg.mode !== undefined) this.onState(msg);
    };
    ws.onclose = (event) => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.scheduleReconnect(`closed (${event.code}${event.reason ? ` ${event.reason}` : ""})`);
    };
    ws.onerror = () => {
      // onclose follows and handles the reconnect.
    };
  }

  scheduleReconnect(detail) {
    this.attempt += 1;
    const delay = Math.min(250 * 2 ** Math.min(this.attempt - 1, 4), 3000);
    this.onStatus("offline", `${detail}; retry ${this.attempt} in ${(delay / 1000).toFixed(1)} s`);
    setTimeout(() => this.connect(), delay);
  }

  // A half-open TCP connection never fires onclose; a 20 Hz stream silent for 3 s is dead.
  checkStale() {
    if (this.ws && this.ws.readyState === WebSocket.OPEN && performance.now() - this.lastMessageAt > 3000) {
      const ws = this.ws;
      this.ws = null;
      ws.close();
      this.scheduleReconnect("no state for 3 s");
    }
  }

  send(obj) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) {
      this.ws.send(JSON.stringify(obj));
      return true;
    }
    return false;
  }
}
