// The console's /ws link, in a dedicated worker. The lease heartbeat rides on this socket from this
// worker's own timer: a main thread busy rendering (software WebGL, a long task, a throttled
// background tab) must not starve the server's deadman, which stops the robot after deadman_s.
//
// Page -> worker:
//   {type: "connect", url}       open /ws at url (absolute ws:// URL, token included) and keep it open
//   {type: "lease", lease}       heartbeat this lease id from now on (null: stop heartbeating)
// Worker -> page:
//   {type: "link", state, attempt, detail}   state: "connecting" | "open" | "closed"
//   {type: "state", state}                   one /ws state snapshot, as the server sent it
//   {type: "error", detail, lease}           a server error reply, with the lease being heartbeated then

const HEARTBEAT_MS = 200; // 2.5 beats per default 0.5 s deadman: one lost or late beat is not a stop
const STALE_MS = 3000; // the stream sends 20 snapshots/s: 3 s of silence is a dead (half-open) socket
const BACKOFF_MS = [250, 500, 1000, 2000, 3000];

let url = null;
let ws = null;
let attempt = 0;
let lastMessageAt = 0;
let reconnectTimer = null;
let lease = null;
let heartbeatTimer = null;

function post(msg) {
  self.postMessage(msg);
}

function connect() {
  reconnectTimer = null;
  post({ type: "link", state: "connecting", attempt, detail: `attempt ${attempt + 1}` });
  let sock;
  try {
    sock = new WebSocket(url);
  } catch (err) {
    retry(String(err));
    return;
  }
  ws = sock;
  sock.onopen = () => {
    if (ws !== sock) return;
    attempt = 0;
    lastMessageAt = performance.now();
    post({ type: "link", state: "open", attempt, detail: "" });
    // A reconnect may come after a gap close to the deadman: beat now, not a period from now.
    heartbeat();
  };
  sock.onmessage = (event) => {
    if (ws !== sock) return;
    lastMessageAt = performance.now();
    let msg;
    try {
      msg = JSON.parse(event.data);
    } catch (err) {
      console.error("bad /ws message", err);
      return;
    }
    if (msg && msg.type === "error") {
      post({ type: "error", detail: String(msg.detail), lease });
    } else if (msg && msg.type === undefined) {
      post({ type: "state", state: msg });
    } else {
      console.warn("unexpected /ws message type", msg && msg.type);
    }
  };
  sock.onclose = (event) => {
    if (ws !== sock) return;
    ws = null;
    retry(`closed (${event.code}${event.reason ? ` ${event.reason}` : ""})`);
  };
  sock.onerror = () => {
    // onclose follows and schedules the reconnect.
  };
}

function retry(detail) {
  attempt += 1;
  const delay = BACKOFF_MS[Math.min(attempt - 1, BACKOFF_MS.length - 1)];
  post({ type: "link", state: "closed", attempt, detail: `${detail}; retry ${attempt} in ${(delay / 1000).toFixed(1)} s` });
  clearTimeout(reconnectTimer);
  reconnectTimer = setTimeout(connect, delay);
}

function checkStale() {
  if (ws && ws.readyState === WebSocket.OPEN && performance.now() - lastMessageAt > STALE_MS) {
    const sock = ws;
    ws = null;
    sock.close();
    retry(`no state for ${STALE_MS / 1000} s`);
  }
}

function heartbeat() {
  if (lease && ws && ws.readyState === WebSocket.OPEN) {
    ws.send(JSON.stringify({ type: "heartbeat", lease }));
  }
}

function setLease(id) {
  lease = id || null;
  clearInterval(heartbeatTimer);
  heartbeatTimer = null;
  if (lease) {
    heartbeat();
    heartbeatTimer = setInterval(heartbeat, HEARTBEAT_MS);
  }
}

self.onmessage = (event) => {
  const msg = event.data;
  if (msg.type === "connect") {
    if (url) return; // one link per page
    url = msg.url;
    setInterval(checkStale, 500);
    connect();
  } else if (msg.type === "lease") {
    setLease(msg.lease);
  }
};
