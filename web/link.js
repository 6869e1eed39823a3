// The page's side of the /ws link: it starts the link worker (link.worker.js, which owns the socket and
// the lease heartbeat), turns its messages into callbacks, and shows the connection pill and the
// offline banner.
import { withToken, wsUrl } from "./api.js";

/** @typedef {import("./state").State} State */

/**
 * The connection pill's state for a worker "link" message.
 * @param {{state: string, attempt: number}} msg
 * @returns {"connected" | "offline" | "connecting" | "reconnecting"}
 */
export function linkStatus(msg) {
  return msg.state === "open" ? "connected" : msg.state === "closed" ? "offline" : msg.attempt === 0 ? "connecting" : "reconnecting";
}

/**
 * The connection pill and the offline banner (role="alert").
 * @param {{conn: HTMLElement, offline: HTMLElement, offlineDetail: HTMLElement}} els
 * @param {string} status
 * @param {string} detail
 */
export function renderLink({ conn, offline, offlineDetail }, status, detail) {
  conn.dataset.state = status;
  conn.textContent = status;
  offline.hidden = status !== "offline" && status !== "reconnecting";
  offlineDetail.textContent = detail;
}

/**
 * Start the link worker and connect it to /ws.
 * @param {object} handlers
 * @param {(state: State) => void} handlers.onState one state snapshot
 * @param {(status: string, detail: string) => void} handlers.onStatus the link's status changed
 * @param {(detail: string, lease: string | null) => void} handlers.onError a server error, with the lease the worker was heartbeating
 * @param {(detail: string) => void} handlers.onFailure the worker itself failed
 */
export function startLink({ onState, onStatus, onError, onFailure }) {
  const worker = new Worker(new URL(withToken("link.worker.js"), import.meta.url), { type: "module" });
  worker.addEventListener("message", (event) => {
    const msg = event.data;
    if (msg.type === "state") {
      onState(msg.state);
    } else if (msg.type === "link") {
      onStatus(linkStatus(msg), msg.detail);
    } else if (msg.type === "error") {
      onError(msg.detail, msg.lease);
    }
  });
  worker.addEventListener("error", (event) => {
    onFailure(event.message || "could not load link.worker.js");
  });
  worker.postMessage({ type: "connect", url: wsUrl("/ws") });
  return {
    worker,
    /** Heartbeat this lease id from now on (null: stop). @param {string | null} lease */
    setLease(lease) {
      worker.postMessage({ type: "lease", lease });
    },
  };
}
