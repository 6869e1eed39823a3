// The page's status banners (role="alert" in index.html): the e-stop / fault banner and the notice of a
// background tab that holds control. The offline banner is the link's (link.js), the 3D view's the
// scene's (scene.js).
import { describeProblem, motionBlocked, secs } from "./format.js";

/** @typedef {import("./state").State} State */
/** @typedef {import("./state").Issue} Issue */

/**
 * The e-stop / fault banner's text: what is latched and how to get out.
 * @param {string} mode
 * @param {Issue[]} faults
 */
export function blockedText(mode, faults) {
  const reasons = faults.map(describeProblem);
  return mode === "estop"
    ? "E-STOP latched: cable torque is off. Motion controls are disabled until Reset (Shift+X)."
    : `FAULT: ${reasons.join("; ") || "see events"}. Motion controls are disabled until Reset.`;
}

/**
 * The holder's tab in the background: what the page and the tab strip say a stall would do.
 * @param {{hidden: boolean, holding: boolean, deadmanS: number | null, baseTitle: string}} tab
 * @returns {{show: boolean, text: string | null, title: string}}
 */
export function backgroundNotice({ hidden, holding, deadmanS, baseTitle }) {
  const show = hidden && holding && deadmanS > 0;
  if (!show) return { show, text: null, title: baseTitle };
  return {
    show,
    text:
      `This tab is in the background and holds control. If the browser stops its heartbeats, ` +
      `the deadman makes a controlled stop of the robot within ${secs(deadmanS)} s.`,
    title: `⚠ robot stops within ${secs(deadmanS)} s if heartbeats stop – ${baseTitle}`,
  };
}

/**
 * Show the e-stop / fault banner in estop and fault, hide it otherwise.
 * @param {HTMLElement} banner
 * @param {Pick<State, "mode" | "faults">} state
 */
export function renderEstopBanner(banner, state) {
  if (motionBlocked(state.mode)) {
    banner.textContent = blockedText(state.mode, state.faults);
    banner.hidden = false;
  } else {
    banner.hidden = true;
  }
}

/**
 * The background notice: its banner and the document's title.
 * @param {HTMLElement} banner
 * @param {Document} doc
 * @param {{holding: boolean, deadmanS: number | null, baseTitle: string}} tab
 */
export function renderBackgroundNotice(banner, doc, { holding, deadmanS, baseTitle }) {
  const notice = backgroundNotice({ hidden: doc.visibilityState === "hidden", holding, deadmanS, baseTitle });
  if (notice.show && banner.textContent !== notice.text) banner.textContent = notice.text;
  banner.hidden = !notice.show;
  if (doc.title !== notice.title) doc.title = notice.title;
}
