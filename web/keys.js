// The keyboard: the shortcut table, its help card, and the handlers for the page and the 3D view inside it.
// The E-STOP (space bar) wins everywhere except while typing into a text field.

/**
 * A shortcut: `key` as keyName spells it, `shows` the key as printed in the help table (default: key),
 * `repeat` whether a held key repeats it, `pageOnly` keys are left to the 3D view inside the page (viser's
 * sliders and camera use the arrows).
 * @typedef {{key: string, shows?: string, what: string, run: (event: KeyboardEvent) => unknown, repeat?: boolean, pageOnly?: boolean}} Shortcut
 */

/**
 * The page's own seven shortcuts, in the help table's order; the gait and steering keys follow once
 * GET /api/limits has answered.
 * @param {Record<string, () => unknown>} actions
 * @returns {Shortcut[]}
 */
export function baseKeys(actions) {
  return [
    { key: "Space", what: "E-STOP (no lease needed)", run: () => actions.estop() },
    { key: "R", what: "Run", run: () => actions.run() },
    { key: "S", what: "Stop (controlled)", run: () => actions.stop() },
    { key: "H", what: "Home (straight, planes aligned)", run: () => actions.home() },
    { key: "Shift+X", what: "Reset after e-stop / fault", run: () => actions.reset() },
    { key: "L", what: "Take control (lease)", run: () => actions.take() },
    { key: "Shift+L", what: "Release control", run: () => actions.release() },
  ];
}

/**
 * A key as the shortcut table spells it: "Space", "R", "Shift+X", "ArrowLeft".
 * @param {{code: string, key: string, shiftKey: boolean}} event
 */
export function keyName(event) {
  if (event.code === "Space") return "Space";
  const base = event.key.length === 1 ? event.key.toUpperCase() : event.key;
  return event.shiftKey && base !== "Shift" ? `Shift+${base}` : base;
}

/** Whether the keys go to a text field (or a select, or an editable element) rather than the shortcuts. */
export function isTyping(target) {
  if (!target || !target.tagName) return false;
  const tag = target.tagName.toLowerCase();
  if (tag === "textarea" || tag === "select" || target.isContentEditable) return true;
  if (tag !== "input") return false;
  return !["button", "checkbox", "radio", "range", "submit"].includes((target.type || "").toLowerCase());
}

/**
 * The keydown / keyup handlers. `keys` is read at each press (the gait keys join it later).
 * @param {{inFrame: boolean, estop: () => unknown, keys: Shortcut[]}} options
 */
export function keyHandlers({ inFrame, estop, keys }) {
  function onKeyDown(event) {
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    const name = keyName(event);
    // E-STOP wins everywhere except while typing into a text field.
    if (name === "Space" && !isTyping(event.target)) {
      event.preventDefault();
      if (!event.repeat) estop();
      return;
    }
    if (isTyping(event.target)) return;
    const entry = keys.find((k) => k.key === name && !(inFrame && k.pageOnly));
    if (!entry || (event.repeat && !entry.repeat)) return;
    event.preventDefault();
    entry.run(event);
  }
  // A space on a focused button would also "click" it on keyup; the E-STOP already fired on keydown.
  function onKeyUp(event) {
    if (event.code === "Space" && !isTyping(event.target)) event.preventDefault();
  }
  return { onKeyDown, onKeyUp };
}

/**
 * Listen on a window (the page's, or the same-origin 3D view's), capturing, before anything inside it.
 * @param {Window} win
 * @param {{inFrame?: boolean, estop: () => unknown, keys: Shortcut[]}} options
 */
export function attachKeys(win, { inFrame = false, estop, keys }) {
  const { onKeyDown, onKeyUp } = keyHandlers({ inFrame, estop, keys });
  win.addEventListener("keydown", onKeyDown, true);
  win.addEventListener("keyup", onKeyUp, true);
}

/**
 * The Keyboard card: one row per shortcut.
 * @param {HTMLTableElement} table
 * @param {Shortcut[]} keys
 */
export function renderKeys(table, keys) {
  table.replaceChildren();
  for (const k of keys) {
    const tr = table.insertRow();
    const kbd = document.createElement("kbd");
    kbd.textContent = k.shows ?? k.key;
    tr.insertCell().append(kbd);
    tr.insertCell().textContent = k.what;
  }
}
