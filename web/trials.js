// The console's trial panel: start and stop a recording, the trials list, downloads and the report.
// REST only (docs/trials.md): it polls the newest page of GET /api/trials, so the /ws stream carries
// nothing more; older pages load on request ("Show older trials"), following X-Next-Before.
// Every string that comes from a user or the server (names, notes, reasons) is set as textContent.
import { api, ApiError } from "./api.js";

const POLL_RECORDING_MS = 1000; // the live line's "dropped" comes from the server
const POLL_IDLE_MS = 5000; // another tab or a script may start one
const TICK_MS = 1000; // elapsed, between polls
const VERDICT_TEXT = { pass: "✓ pass", fail: "✗ fail", not_checkable: "? not checkable" };
const RESULT_TEXT = { pass: "pass", fail: "FAIL", not_checkable: "not checkable" };
const FIELDS = ["name", "notes"];
const COLUMNS = ["trial", "status", "verdict", "files"];
const PAGE = 50; // trials per page of GET /api/trials (the server's default; its maximum is 200)

/** One page of the listing: its trials and the `before` of the next page (null on the last one). */
async function fetchPage(before) {
  const query = new URLSearchParams({ limit: String(PAGE) });
  if (before) query.set("before", before);
  let response;
  try {
    response = await fetch(`/api/trials?${query}`, { cache: "no-store" });
  } catch (err) {
    throw new ApiError(0, `server unreachable (${err.message})`);
  }
  let data;
  try {
    data = await response.json();
  } catch {
    data = null;
  }
  if (!response.ok) {
    const detail = data && typeof data.detail === "string" ? data.detail : `${response.status} ${response.statusText}`;
    throw new ApiError(response.status, detail);
  }
  return { trials: Array.isArray(data) ? data : [], next: response.headers.get("X-Next-Before") };
}

function el(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(props)) {
    if (k === "dataset") Object.assign(node.dataset, v);
    else if (k in node) node[k] = v;
    else node.setAttribute(k, v);
  }
  node.append(...children);
  return node;
}

function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
}

/** A duration in seconds as "12.3 s", "4 min 05 s" or "1 h 02 min". */
export function fmtDuration(s) {
  if (typeof s !== "number" || !Number.isFinite(s) || s < 0) return "–";
  if (s < 60) return `${s.toFixed(1)} s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m} min ${String(Math.floor(s % 60)).padStart(2, "0")} s`;
  return `${Math.floor(m / 60)} h ${String(m % 60).padStart(2, "0")} min`;
}

function fmtStart(iso) {
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? String(iso ?? "–") : d.toLocaleString(undefined, { dateStyle: "short", timeStyle: "medium" });
}

/** A number at about three significant digits (a frequency tolerance may be 0.002 Hz), never "-0". */
function num(x) {
  const v = Math.abs(x) >= 100 ? Number(x.toFixed(1)) : Number(x.toPrecision(3));
  return String(v === 0 ? 0 : v);
}

function fmtValue(x, unit) {
  if (typeof x !== "number" || !Number.isFinite(x)) return "–";
  return `${num(x)}${unit ? ` ${unit}` : ""}`;
}

function trialPath(id, tail = "") {
  return `/api/trials/${encodeURIComponent(id)}${tail}`;
}

/** Newest first: ISO 8601 UTC start times sort as strings; the id (which starts with it) breaks ties. */
function newestFirst(a, b) {
  const ka = `${a.started_at ?? ""}|${a.id}`;
  const kb = `${b.started_at ?? ""}|${b.id}`;
  return ka < kb ? 1 : ka > kb ? -1 : 0;
}

function checkName(c) {
  return c.joint === null || c.joint === undefined ? String(c.check) : `joint ${c.joint} ${c.check}`;
}

/** One check of a report as a short line: "joint 2 amplitude: 21.3 of 30 deg (±5): FAIL: <reason>". */
function checkLine(c) {
  const tol = typeof c.tolerance === "number" ? ` (±${num(c.tolerance)})` : "";
  const reason = c.reason ? `: ${c.reason}` : "";
  return `${checkName(c)}: ${fmtValue(c.measured, c.unit)} of ${fmtValue(c.commanded, c.unit)}${tol}: ` +
    `${RESULT_TEXT[c.result] ?? c.result}${reason}`;
}

/** The checks that could not be made, one line per reason: "not checkable (<reason>): joint 0 amplitude, ...". */
function uncheckedLines(checks) {
  const byReason = new Map();
  for (const c of checks) {
    if (c.result !== "not_checkable") continue;
    const reason = c.reason || "no reason given";
    if (!byReason.has(reason)) byReason.set(reason, []);
    byReason.get(reason).push(checkName(c));
  }
  return [...byReason].map(([reason, names]) => `not checkable (${reason}): ${names.join(", ")}`);
}

/** The report's segments, compactly: one line each, then its failures and the checks it could not make. */
function renderReport(box, info) {
  const report = info.report;
  box.replaceChildren();
  if (info.notes) box.append(el("p", { className: "trial-notes", textContent: `notes: ${info.notes}` }));
  if (info.error) box.append(el("p", { className: "trial-error", textContent: `error: ${info.error}` }));
  if (!report || !Array.isArray(report.segments)) {
    const why = info.report_error ? `no report: ${info.report_error}` : "no report yet";
    box.append(el("p", { className: info.report_error ? "trial-error" : "hint", textContent: why }));
    return;
  }
  const list = el("ol", { className: "segments", start: 0 });
  for (const seg of report.segments) {
    const checks = Array.isArray(seg.checks) ? seg.checks : [];
    const count = (r) => checks.filter((c) => c.result === r).length;
    const gait = seg.gait && seg.gait.name ? seg.gait.name.replace(/_/g, " ") : "gait ?";
    const morph = seg.morphology && seg.morphology.name ? `, ${seg.morphology.name}` : "";
    const cycles = typeof seg.cycles === "number" ? `, ${Number(seg.cycles.toFixed(1))} cycles` : "";
    const li = el("li", { dataset: { verdict: seg.verdict ?? "" } });
    li.append(
      el("span", { className: "verdict", dataset: { verdict: seg.verdict ?? "" }, textContent: VERDICT_TEXT[seg.verdict] ?? "–" }),
      ` ${gait}${morph}, ${fmtValue(seg.t_start_s)}–${fmtValue(seg.t_end_s, "s")}${cycles}: ` +
        `${count("pass")} pass, ${count("fail")} fail, ${count("not_checkable")} not checkable`,
    );
    // Each failure with its reason, then what could not be checked and why (never counted as passed).
    const failures = Array.isArray(seg.failures) && seg.failures.length
      ? seg.failures.map((text) => ({ result: "fail", text: String(text) }))
      : checks.filter((c) => c.result === "fail").map((c) => ({ result: "fail", text: checkLine(c) }));
    const unchecked = uncheckedLines(checks).map((text) => ({ result: "not_checkable", text }));
    if (failures.length || unchecked.length) {
      const ul = el("ul");
      for (const f of [...failures, ...unchecked]) ul.append(el("li", { dataset: { result: f.result }, textContent: f.text }));
      li.append(ul);
    }
    list.append(li);
  }
  const tol = typeof report.tolerance_deg === "number" ? ` tolerance ±${num(report.tolerance_deg)} deg` : "";
  box.append(list, el("p", { className: "hint", textContent: `${report.segments.length} segment(s);${tol}` }));
}

/**
 * Mount the panel into `root` (an empty element). `lease()` returns the page's lease id or null;
 * call the returned `leaseChanged()` whenever it changes, so Start and Stop follow it at once.
 * @param {HTMLElement} root
 * @param {{lease: () => string | null, log?: (kind: string, text: string) => void}} options
 */
export function mountTrials(root, { lease, log = () => {} }) {
  const ids = (s) => `trial-${s}`;
  const nameInput = el("input", { type: "text", id: ids("name"), placeholder: "e.g. sidewinding A60" });
  const notesInput = el("textarea", { id: ids("notes"), rows: 2, placeholder: "optional" });
  const fieldErr = Object.fromEntries(
    FIELDS.map((f) => [f, el("p", { className: "field-error", id: ids(`${f}-error`), hidden: true, "aria-live": "polite" })]),
  );
  nameInput.setAttribute("aria-describedby", fieldErr.name.id);
  notesInput.setAttribute("aria-describedby", fieldErr.notes.id);
  const startBtn = el("button", { type: "button", id: ids("start"), textContent: "● Start recording" });
  const stopBtn = el("button", { type: "button", id: ids("stop"), textContent: "■ Stop recording" });
  const actionErr = el("p", { className: "field-error", id: ids("action-error"), hidden: true, "aria-live": "polite" });
  startBtn.setAttribute("aria-describedby", actionErr.id);
  stopBtn.setAttribute("aria-describedby", actionErr.id);
  const hint = el("p", { className: "hint", id: ids("hint") });
  const live = el("p", { id: ids("live"), className: "trial-live", hidden: true, role: "status" });
  const listErr = el("p", { className: "field-error", id: ids("list-error"), hidden: true, "aria-live": "polite" });
  const body = el("tbody");
  const table = el(
    "table",
    { className: "grid", id: ids("list") },
    el("caption", { className: "hint", textContent: "Trials, newest first" }),
    el("thead", {}, el("tr", {}, ...COLUMNS.map((h) => el("th", { scope: "col", textContent: h })))),
    body,
  );
  const empty = el("p", { className: "hint", id: ids("empty"), textContent: "No trials yet." });
  const olderBtn = el("button", { type: "button", id: ids("older"), hidden: true, textContent: "Show older trials" });

  root.replaceChildren(
    el("h2", { textContent: "Trials" }),
    el("div", { className: "trial-form" },
      el("label", { htmlFor: nameInput.id, textContent: "name" }), nameInput, fieldErr.name,
      el("label", { htmlFor: notesInput.id, textContent: "notes" }), notesInput, fieldErr.notes),
    el("div", { className: "row" }, startBtn, stopBtn),
    actionErr, hint, live, listErr,
    el("div", { className: "trial-scroll" }, table), empty, olderBtn,
  );

  const st = {
    trials: [], // every trial loaded, newest first (the newest page, polled, and the older pages asked for)
    known: new Map(), // id -> info, for every page loaded
    next: null, // the `before` of the next older page, null when the oldest is loaded
    olderLoaded: false,
    current: null,
    fetchedAt: 0,
    busy: false,
    timer: null,
    inFlight: false,
    made: 0,
    rows: new Map(), // id -> {tr, cells, detailTr, box, toggle, links}
    open: new Set(), // ids whose segment summary is shown
    details: new Map(), // id -> {status, info}
  };

  function showError(node, text) {
    node.hidden = !text;
    setText(node, text || "");
  }

  function clearErrors() {
    for (const f of FIELDS) showError(fieldErr[f], "");
    nameInput.removeAttribute("aria-invalid");
    notesInput.removeAttribute("aria-invalid");
    showError(actionErr, "");
  }

  /** A refusal next to what caused it: 422 field errors under their field, anything else under the buttons. */
  function showRefusal(label, err) {
    if (err instanceof ApiError && err.errors.length) {
      const rest = [];
      for (const e of err.errors) {
        const field = String(e.field ?? "").split(/[.[]/)[0];
        if (FIELDS.includes(field)) {
          const node = fieldErr[field];
          showError(node, node.hidden ? `${e.field}: ${e.message}` : `${node.textContent}; ${e.message}`);
          (field === "name" ? nameInput : notesInput).setAttribute("aria-invalid", "true");
        } else {
          rest.push(`${e.field}: ${e.message}`);
        }
      }
      if (rest.length) showError(actionErr, `${label} refused: ${rest.join("; ")}`);
    } else {
      const detail = err instanceof ApiError ? err.detail : String((err && err.message) || err);
      const noLease = err instanceof ApiError && err.status === 409 && !lease() && !/take control/i.test(detail);
      const why = noLease ? " (take control first: L)" : "";
      showError(actionErr, `${label} refused: ${detail}${why}`);
    }
    log("error", `${label} refused: ${err instanceof ApiError ? err.detail : err}`);
  }

  function renderButtons() {
    const mine = Boolean(lease());
    const recording = Boolean(st.current);
    startBtn.disabled = st.busy || !mine || recording;
    stopBtn.disabled = st.busy || !mine || !recording;
    const why = !mine ? "Take control (L) to start or stop a recording." : "";
    startBtn.title = why || (recording ? "A recording is running: stop it first." : "Start recording a trial");
    stopBtn.title = why || (recording ? "Stop the recording: the file is finished and the report computed" : "Nothing is recording.");
    setText(hint, why);
  }

  function renderLive() {
    const cur = st.current;
    live.hidden = !cur;
    if (!cur) return;
    // The server's duration at the last poll, advanced by the local clock since (no clock-skew guess).
    const base = typeof cur.duration_s === "number" ? cur.duration_s : (Date.now() - Date.parse(cur.started_at)) / 1000;
    const elapsed = base + (typeof cur.duration_s === "number" ? (performance.now() - st.fetchedAt) / 1000 : 0);
    setText(live, `● recording: ${cur.name}, ${fmtDuration(elapsed)}, dropped ${cur.dropped ?? 0}`);
    live.dataset.dropped = String(cur.dropped ?? 0);
  }

  function makeRow(info) {
    const cells = Object.fromEntries(COLUMNS.map((k) => [k, el("td", { className: `c-${k}` })]));
    const tr = el("tr", { dataset: { id: info.id } }, ...Object.values(cells));
    const name = el("span", { className: "t-name" });
    const when = el("small", { className: "t-when" });
    cells.trial.append(name, el("br"), when);
    const verdict = el("span", { className: "verdict" });
    const toggle = el("button", { type: "button", className: "seg-toggle", textContent: "details" });
    toggle.setAttribute("aria-expanded", "false");
    const box = el("div", { className: "trial-detail", id: `trial-detail-${++st.made}` });
    toggle.setAttribute("aria-controls", box.id);
    cells.verdict.append(verdict);
    const detailTr = el("tr", { className: "detail", hidden: true }, el("td", { colSpan: COLUMNS.length }, box));
    const link = (tail, text, title, extra = {}) =>
      el("a", { href: trialPath(info.id, tail), textContent: text, title, ...extra });
    // Plain same-origin links: the milr_token cookie goes with them, so no token is ever in a URL.
    const links = el("span", { className: "trial-links" },
      link("/mcap", "MCAP", "download the recording (MCAP, opens in Foxglove)", { download: "" }), " ",
      link("/csv", "CSV", "download one row per tick (CSV)", { download: "" }), " ",
      link("/report.html", "Report", "the report with plots, in a new tab", { target: "_blank", rel: "noopener" }));
    toggle.addEventListener("click", () => {
      if (st.open.has(info.id)) st.open.delete(info.id);
      else st.open.add(info.id);
      renderRow(st.rows.get(info.id), st.trials.find((t) => t.id === info.id) ?? info);
    });
    return { tr, cells, name, when, verdict, detailTr, box, toggle, links, kind: null };
  }

  function renderRow(row, info) {
    const c = row.cells;
    setText(row.name, info.name);
    row.name.title = info.notes ? `notes: ${info.notes}` : "";
    const duration = info.status === "recording" ? "" : `, ${fmtDuration(info.duration_s)}`;
    setText(row.when, `${fmtStart(info.started_at)}${duration}`);
    row.when.title = `started ${info.started_at ?? "–"} (UTC); id ${info.id}`;
    setText(c.status, info.status);
    row.tr.dataset.status = info.status;
    const verdict = info.verdict ?? "";
    row.verdict.dataset.verdict = verdict;
    setText(row.verdict, VERDICT_TEXT[verdict] ?? "–");
    c.status.title = info.error ? `error: ${info.error}` : info.report_error ? `no report: ${info.report_error}` : "";
    // Files once the recording is finished; a failed one has no file to offer, only its reason.
    const kind = info.status === "done" || info.status === "recovered" ? "files" : info.status === "failed" || info.status === "damaged" ? "failed" : "none";
    if (row.kind !== kind) {
      row.kind = kind;
      c.files.replaceChildren(...(kind === "files" ? [row.links] : []));
      if (kind === "none") row.toggle.remove();
      else c.verdict.append(" ", row.toggle);
    }
    const open = st.open.has(info.id) && kind !== "none";
    row.toggle.setAttribute("aria-expanded", String(open));
    setText(row.toggle, open ? "hide details" : "details");
    row.toggle.title = "the verdict of each gait segment, its failures and what could not be checked";
    row.detailTr.hidden = !open;
    if (open) loadDetail(row, info);
  }

  async function loadDetail(row, info) {
    const cached = st.details.get(info.id);
    if (cached && cached.status === info.status) {
      if (!row.box.dataset.shown) {
        renderReport(row.box, cached.info);
        row.box.dataset.shown = "1";
      }
      return;
    }
    if (cached && cached.loading) return;
    st.details.set(info.id, { status: null, loading: true });
    setText(row.box, "loading the report…");
    try {
      const full = await api("GET", trialPath(info.id));
      st.details.set(info.id, { status: full.status, info: full });
      renderReport(row.box, full);
      row.box.dataset.shown = "1";
    } catch (err) {
      st.details.delete(info.id);
      row.box.replaceChildren(el("p", { className: "field-error", textContent: `report: ${err instanceof ApiError ? err.detail : err}` }));
    }
  }

  /** Fold one page into what is known: ids in the range it covers but not in it are gone. */
  function mergePage(page, { before = null } = {}) {
    const low = page.next ?? "";
    const seen = new Set(page.trials.map((t) => t.id));
    for (const id of [...st.known.keys()]) {
      if (id >= low && (before === null || id < before) && !seen.has(id)) st.known.delete(id);
    }
    for (const t of page.trials) st.known.set(t.id, t);
    st.trials = [...st.known.values()].sort(newestFirst);
  }

  function renderOlder() {
    olderBtn.hidden = !st.next;
    olderBtn.title = st.next ? `load the ${PAGE} trials before ${st.next}` : "";
  }

  olderBtn.addEventListener("click", async () => {
    if (!st.next || olderBtn.disabled) return;
    olderBtn.disabled = true;
    const before = st.next;
    try {
      const page = await fetchPage(before);
      st.olderLoaded = true;
      st.next = page.next;
      mergePage(page, { before });
      showError(listErr, "");
      renderList();
    } catch (err) {
      showError(listErr, `older trials: ${err instanceof ApiError ? err.detail : err}`);
    } finally {
      olderBtn.disabled = false;
      renderOlder();
    }
  });

  function renderList() {
    const order = [...st.trials].sort(newestFirst);
    const seen = new Set();
    let changedOrder = body.rows.length !== order.length * 2;
    order.forEach((info, k) => {
      seen.add(info.id);
      let row = st.rows.get(info.id);
      if (!row) {
        row = makeRow(info);
        st.rows.set(info.id, row);
        changedOrder = true;
      }
      if (body.rows[2 * k] !== row.tr) changedOrder = true;
      renderRow(row, info);
    });
    for (const [id, row] of st.rows) {
      if (!seen.has(id)) {
        row.tr.remove();
        row.detailTr.remove();
        st.rows.delete(id);
      }
    }
    // Moving a row would blur a focused link in it: only when the order really changed.
    if (changedOrder) for (const info of order) body.append(st.rows.get(info.id).tr, st.rows.get(info.id).detailTr);
    empty.hidden = order.length > 0;
    table.hidden = order.length === 0;
  }

  function schedule(ms) {
    clearTimeout(st.timer);
    st.timer = setTimeout(refresh, ms);
  }

  async function refresh() {
    if (st.inFlight) return;
    st.inFlight = true;
    try {
      const page = await fetchPage(null);
      mergePage(page);
      if (!st.olderLoaded) st.next = page.next;
      const was = st.current;
      st.current = st.trials.find((t) => t.status === "recording") ?? null;
      // A recording that failed on its own (a full disk, a directory it cannot write): say so here.
      const ended = was && !st.current ? st.trials.find((t) => t.id === was.id) : null;
      if (ended && ended.status === "failed") {
        showError(actionErr, `Recording ${ended.name} failed: ${ended.error ?? "no reason given"}`);
        log("error", `recording ${ended.name} failed: ${ended.error ?? "no reason given"}`);
      }
      st.fetchedAt = performance.now();
      showError(listErr, "");
      renderList();
    } catch (err) {
      showError(listErr, `trials list: ${err instanceof ApiError ? err.detail : err}`);
    } finally {
      st.inFlight = false;
      renderOlder();
      renderButtons();
      renderLive();
      schedule(st.current ? POLL_RECORDING_MS : POLL_IDLE_MS);
    }
  }

  async function act(label, path, bodyJson) {
    clearErrors();
    st.busy = true;
    renderButtons();
    try {
      const info = await api("POST", path, { body: bodyJson, lease: lease() });
      log("info", `${label}: ${info.name} (${info.status})`);
      return info;
    } catch (err) {
      showRefusal(label, err);
      return null;
    } finally {
      st.busy = false;
      await refresh();
    }
  }

  startBtn.addEventListener("click", async () => {
    const info = await act("Start recording", "/api/trials", { name: nameInput.value, notes: notesInput.value });
    // Disabled while the request was out, the button lost the focus: give it back where it helps.
    if (info) stopBtn.focus();
    else if (!fieldErr.name.hidden) nameInput.focus();
    else if (!fieldErr.notes.hidden) notesInput.focus();
    else if (!startBtn.disabled) startBtn.focus();
  });
  stopBtn.addEventListener("click", async () => {
    const info = await act("Stop recording", "/api/trials/current/stop");
    if (info) {
      // The trial just stopped: show its segment summary at once.
      st.open.add(info.id);
      renderList();
      if (!startBtn.disabled) startBtn.focus();
      else nameInput.focus();
    } else if (!stopBtn.disabled) {
      stopBtn.focus();
    }
  });
  nameInput.addEventListener("keydown", (event) => {
    if (event.key === "Enter" && !startBtn.disabled) startBtn.click();
  });
  for (const input of [nameInput, notesInput]) {
    input.addEventListener("input", () => {
      const f = input === nameInput ? "name" : "notes";
      showError(fieldErr[f], "");
      input.removeAttribute("aria-invalid");
    });
  }

  setInterval(renderLive, TICK_MS);
  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "visible") refresh();
  });
  renderButtons();
  refresh();
  return { leaseChanged: renderButtons, refresh };
}
