// The 3D scene pane: the viser iframe and its banner. The scene runs in a process of its own: when it
// stops or freezes, the robot is unaffected and the banner (role="alert") says so (GET /api/scene). The
// iframe's viser client reconnects by itself once it is back.
import { api, withToken } from "./api.js";

const SCENE_POLL_MS = 2000;
const SCENE_TEXT = {
  starting: "3D view starting",
  not_responding: "3D view not responding",
  restarting: "3D view stopped",
  failed: "3D view failed",
};

/**
 * GET /api/scene.
 * @typedef {{state: string, detail: string}} SceneStatus
 */

/**
 * Whether the page loads the 3D view: ?scene=off leaves it out (a low-power status console: software
 * WebGL costs a whole CPU core).
 * @param {string} search the page URL's query
 */
export function sceneWanted(search) {
  return new URLSearchParams(search).get("scene") !== "off";
}

/**
 * The banner's text for a scene status, or null when there is nothing to say.
 * @param {SceneStatus} status
 */
export function sceneBannerText(status) {
  if (!(status.state in SCENE_TEXT)) return null;
  const head = SCENE_TEXT[status.state];
  const detail = status.detail ? `: ${status.detail}` : "";
  const note = status.detail.includes("not affected") ? "" : ". The robot is not affected.";
  return `${head}${detail}${note}`;
}

/**
 * The log line of a change of the scene's state, as [kind, text].
 * @param {SceneStatus} status
 * @returns {[string, string]}
 */
export function sceneChangeLine(status) {
  return [status.state === "running" ? "info" : "warning", `3D scene: ${status.state}${status.detail ? ` (${status.detail})` : ""}`];
}

/**
 * Mount the scene pane. `onFrame(win)` runs for each page the iframe loads (the 3D view is same-origin:
 * the page attaches its shortcuts there too, so space stops the robot from inside it).
 * @param {{pane: HTMLElement, frame: HTMLIFrameElement, banner: HTMLElement}} els
 * @param {{wanted: boolean, connected: () => boolean, log: (kind: string, text: string) => void, onFrame: (win: Window) => void}} deps
 */
export function mountScene({ pane, frame, banner }, { wanted, connected, log, onFrame }) {
  let loadedOnce = false;
  /** @type {string | undefined} */
  let lastState;

  frame.addEventListener("load", () => {
    try {
      const win = frame.contentWindow;
      if (win && win.location.href !== "about:blank") onFrame(win);
    } catch (err) {
      console.warn("cannot attach shortcuts to the 3D view", err);
    }
  });
  if (!wanted) {
    pane.classList.add("off");
    pane.dataset.note = "3D view off (?scene=off)";
  }

  /** The 3D view loads once the server answers; viser's client reconnects its own socket after that. */
  function loadOnce() {
    if (!wanted || loadedOnce) return;
    frame.src = withToken("/viser/");
    loadedOnce = true;
  }

  function reload() {
    frame.src = withToken(`/viser/?restart=${Date.now()}`);
  }

  async function poll() {
    /** @type {SceneStatus | null} */
    let status;
    try {
      status = await api("GET", "/api/scene");
    } catch {
      status = null; // the server itself is unreachable: the offline banner says so
    }
    const text = wanted && status !== null && connected() ? sceneBannerText(status) : null;
    const show = text !== null;
    if (show) {
      if (banner.textContent !== text) banner.textContent = text;
      banner.dataset.state = status.state;
    }
    if (lastState !== undefined && status !== null && status.state !== lastState) {
      log(...sceneChangeLine(status));
      // A scene started again is a new viser server: load its client afresh rather than leave the old
      // one retrying a server that no longer exists.
      if (status.state === "running" && lastState !== "not_responding" && loadedOnce) reload();
    }
    if (status !== null) lastState = status.state;
    banner.hidden = !show;
    setTimeout(poll, SCENE_POLL_MS);
  }

  return { loadOnce, poll };
}
