// The Status card (gait, morphology, time, transition, loop, problems) and the mode pill of the top bar.
import { PHASE_TEXT } from "./joints.js";
import { appliesTo, describeProblem, fmt, fmtParam } from "./format.js";

/** @typedef {import("./state").State} State */
/** @typedef {import("./state").Gait} Gait */
/** @typedef {import("./state").MorphologyState} MorphologyState */
/** @typedef {import("./state").TransitionState} TransitionState */
/** @typedef {import("./state").LoopState} LoopState */
/** @typedef {import("./format.js").Param} Param */

/**
 * The gait line: its name and the parameters it uses, at their steps' decimals.
 * @param {Partial<Gait>} gait
 * @param {Pick<Param, "field" | "step" | "gaits">[]} params
 */
export function gaitText(gait, params) {
  const shown = params.filter((p) => appliesTo(p, gait.name)).map((p) => `${p.field}=${fmtParam(p, gait[p.field])}`);
  return [gait.name, ...shown].join("  ");
}

/** @param {Pick<MorphologyState, "name" | "beta_deg">} morph */
export function morphologyText(morph) {
  const betas = ` β=[${morph.beta_deg.map((b) => b.toFixed(0)).join(", ")}]°`;
  return `${morph.name}${betas} (absolute, head frame)`;
}

/** @param {Pick<TransitionState, "mode" | "phase" | "elapsed_s" | "duration_s" | "target_beta_deg"> | null} tr */
export function transitionText(tr) {
  return tr
    ? `${tr.mode}: ${PHASE_TEXT[tr.phase] ?? tr.phase} ${fmt(tr.elapsed_s, 1)}/${fmt(tr.duration_s, 1)} s ` +
        `to β=[${tr.target_beta_deg.map((b) => b.toFixed(0)).join(", ")}]°`
    : "none";
}

/** @param {Pick<LoopState, "rate_hz" | "nominal_rate_hz" | "lateness_p50_ms" | "lateness_p99_ms" | "lateness_max_ms" | "overruns">} loop */
export function loopText(loop) {
  return (
    `${fmt(loop.rate_hz, 1)} of ${fmt(loop.nominal_rate_hz, 0)} Hz, lateness p50 ${fmt(loop.lateness_p50_ms, 2)} / ` +
    `p99 ${fmt(loop.lateness_p99_ms, 2)} / max ${fmt(loop.lateness_max_ms, 1)} ms, overruns ${loop.overruns}`
  );
}

/**
 * Mount the Status card and the mode pill; returns render(state, params).
 * @param {HTMLElement} card the Status card
 * @param {HTMLElement} modeEl the mode pill
 */
export function mountStatus(card, modeEl) {
  const $ = (id) => /** @type {HTMLElement} */ (card.querySelector(`#${id}`));
  const gaitEl = $("st-gait");
  const morphEl = $("st-morph");
  const timeEl = $("st-time");
  const transEl = $("st-trans");
  const loopEl = $("st-loop");
  const problems = $("problems");

  /**
   * @param {State} state
   * @param {Param[]} params
   */
  return function render(state, params) {
    modeEl.textContent = `mode: ${state.mode}`;
    modeEl.dataset.mode = state.mode;
    modeEl.title = `motion: ${state.motion}, safety: ${state.safety}`;
    gaitEl.textContent = gaitText(state.gait, params);
    morphEl.textContent = morphologyText(state.morphology);
    const tr = state.transition;
    transEl.textContent = transitionText(tr);
    transEl.dataset.mode = tr ? tr.mode : "";
    transEl.dataset.phase = tr ? tr.phase : "";
    timeEl.textContent = `${fmt(state.t, 2)} s / ${state.tick}`;
    loopEl.textContent = loopText(state.loop);

    problems.replaceChildren();
    for (const f of state.faults) {
      const li = document.createElement("li");
      li.className = "fault";
      li.textContent = `FAULT ${describeProblem(f)}`;
      problems.append(li);
    }
    for (const w of state.warnings) {
      const li = document.createElement("li");
      li.className = "warning";
      li.textContent = `warning ${describeProblem(w)}`;
      problems.append(li);
    }
  };
}
