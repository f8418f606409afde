// Step 3, grounding and program: synthesize for a scene, read the grounding report (objects
// chosen, type relaxations, why each rejected candidate was rejected), read the program text with
// each line's provenance (hover, or move the caret), edit it and have it validated (it must parse
// back), and store the edit as a new program.

import { api } from "./api.js";
import { set, state } from "./state.js";
import { busy, chip, clear, el, errorMessage, message, num, table } from "./ui.js";

export const id = "program";
export const title = "Grounding and program";

let section;
let current = null;       // the program shown: GET /v1/programs/{id}
let outline = [];         // its text's parts with their provenance

export function mount(node) {
  section = node;
  const scenes = el("select", { id: "scene-select", "aria-label": "scene" });
  section.append(
    el("p", { class: "lead" }, "Grounding resolves each task's objects in the workcell (relaxing a type along the ",
      "class hierarchy when the scene has no object of the demonstrated type) and checks every motion in a ",
      "kinematic world; an infeasible one makes the search backtrack to the next grounding or candidate."),
    el("div", { class: "pickers" }, el("div", { class: "field" }, el("label", { for: "scene-select" }, "Scene"), scenes,
      el("button", { type: "button", id: "synthesize", onclick: () => synthesize(scenes.value) }, "Synthesize"))),
    el("div", { id: "program-status", "aria-live": "polite" }),
    el("div", { id: "grounding-view" }),
    el("div", { id: "program-view" }));
  api("/v1/scenes").then(({ scenes: list }) => {
    clear(scenes, list.map((s) => el("option", { value: s.name }, s.name)));
    scenes.value = list.some((s) => s.name === "lab") ? "lab" : list[0]?.name;
  }).catch((e) => section.querySelector("#program-status").append(errorMessage(e, "scenes")));
}

async function synthesize(scene) {
  const status = section.querySelector("#program-status");
  if (!state.trace) {
    clear(status, message("info", "Choose a demonstration in step 1 first."));
    return;
  }
  try {
    const answer = await busy(status, `synthesizing for ${scene}…`, api("/v1/programs", { body: { trace: state.trace, scene } }));
    clear(status, message("ok", `program ${answer.name} (${answer.cache === "hit" ? "from the cache" : "synthesized now"}); `,
      `${answer.programs.length} program(s)`));
    set({ program: answer.id, scene, run: null, optimization: null, runs: null });
    show();
  } catch (e) {
    clear(status, errorMessage(e, "synthesis"));
    if (e.detail && e.detail.report) clear(section.querySelector("#grounding-view"), groundingView(e.detail.report));
  }
}

function groundingView(report) {
  const attempts = report.attempts || [];
  return el("section", { "aria-labelledby": "grounding-h" },
    el("h3", { id: "grounding-h" }, "Grounding report"),
    el("p", {}, `${report.candidates} candidate task sequence(s); ${report.grounded_candidates} grounded; `,
      `${attempts.length} attempt(s) in ${num((report.timings || {}).total, 2)} s `,
      `(NEEM ${num((report.timings || {}).neem, 2)} s, abstraction ${num((report.timings || {}).abstraction, 2)} s, `,
      `grounding ${num((report.timings || {}).grounding, 2)} s).`),
    report.failure ? message("error", report.failure) : null,
    table([
      { head: "cand.", cell: (a) => a.candidate, class: "num" },
      { head: "tasks", cell: (a) => a.tasks.join(" → ") },
      { head: "objects chosen (demonstration → scene)", cell: (a) => Object.entries(a.assignment).map(([k, v]) => chip(`${k} → ${v}`)) },
      { head: "type relaxations", cell: (a) => (a.relaxations.length ? a.relaxations.join("; ") : "none") },
      { head: "outcome", cell: (a) => el("span", { class: a.ok ? "good" : "bad" }, a.ok ? "grounded" : "rejected") },
      { head: "why rejected", cell: (a) => a.reason || "–" },
    ], attempts, { caption: "Each candidate and object assignment tried, in order" }));
}

export async function show() {
  const view = section.querySelector("#program-view");
  const grounding = section.querySelector("#grounding-view");
  if (!state.program) {
    clear(grounding);
    clear(view, message("info", state.trace ? "Synthesize a program for a scene." : "Choose a demonstration in step 1 first."));
    return;
  }
  try {
    current = await busy(view, "loading the program…", api(`/v1/programs/${state.program}`));
    outline = current.outline;
    clear(grounding, current.source === "synthesis" ? groundingView(current.report) :
      message("info", `Program ${current.id} is ${current.source === "edit" ? "an edit" : "an optimisation"} of `,
        `${current.parent}.`));
    clear(view, editorView(current));
  } catch (e) {
    clear(view, errorMessage(e, "program"));
  }
}

function provenanceView(part) {
  if (!part) return el("p", { class: "hint" }, "Rest the pointer on a line (or move the caret) to see where it came from.");
  const p = part.provenance;
  const rows = [
    ["part", `${part.kind} ${part.path || current.name}`],
    ["task type", p.task_type || "–"],
    ["actions", p.actions.join(", ") || "–"],
    ["trace states", p.trace_states.join(", ") || "–"],
    ["knowledge", p.kb_facts.length ? el("ul", {}, p.kb_facts.map((f) => el("li", {}, f))) : "–"],
    ["note", p.note || "–"],
  ];
  return el("dl", { class: "facts" }, rows.map(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));
}

function partAt(line) {
  let found = null;
  for (const part of outline) if (part.first <= line) found = part;
  return found;
}

function editorView(program) {
  const lines = program.text.split("\n").length;
  const gutter = el("pre", { class: "gutter", "aria-hidden": "true" });
  const area = el("textarea", { id: "program-text", class: "code", spellcheck: "false", wrap: "off",
    "aria-label": "program text (editable)", "aria-describedby": "provenance-panel" });
  area.value = program.text;
  const panel = el("aside", { id: "provenance-panel", class: "provenance", "aria-live": "polite" }, provenanceView(null));
  const tip = document.getElementById("tooltip");
  const check = el("div", { id: "validation", "aria-live": "polite" });
  const numbers = (n, bad) => Array.from({ length: n }, (_, i) => (i + 1 === bad ? `▶${i + 1}` : `${i + 1}`)).join("\n");
  gutter.textContent = numbers(lines);
  let shown = null;

  const lineOfEvent = (e) => {
    const style = getComputedStyle(area);
    const height = parseFloat(style.lineHeight);
    return Math.floor((e.offsetY + area.scrollTop - parseFloat(style.paddingTop)) / height) + 1;
  };
  const showPart = (line, event) => {
    const part = partAt(line);
    if (part !== shown) {
      shown = part;
      clear(panel, provenanceView(part));
    }
    if (event && part) {
      const p = part.provenance;
      tip.textContent = `${part.path || program.name}: ${p.task_type ? p.task_type.split("#").pop() : ""}` +
        (p.note ? ` – ${p.note}` : "") + (p.trace_states.length ? ` [states ${p.trace_states.join(", ")}]` : "");
      tip.style.left = `${event.clientX + 14}px`;
      tip.style.top = `${event.clientY + 14}px`;
      tip.hidden = false;
    }
  };
  area.addEventListener("mousemove", (e) => showPart(lineOfEvent(e), e));
  area.addEventListener("mouseleave", () => { tip.hidden = true; });
  const caret = () => showPart(area.value.slice(0, area.selectionStart).split("\n").length);
  area.addEventListener("keyup", caret);
  area.addEventListener("click", caret);
  area.addEventListener("scroll", () => { gutter.scrollTop = area.scrollTop; });
  area.addEventListener("input", () => { gutter.textContent = numbers(area.value.split("\n").length); });

  const goTo = (line, column) => {
    const rows = area.value.split("\n");
    const at = rows.slice(0, line - 1).reduce((n, r) => n + r.length + 1, 0) + Math.max(0, column - 1);
    area.focus();
    area.setSelectionRange(at, at + 1);
    const height = parseFloat(getComputedStyle(area).lineHeight);
    area.scrollTop = Math.max(0, (line - 5) * height);
  };

  const validate = async () => {
    try {
      const answer = await busy(check, "validating…", api("/v1/programs/validate", { body: { text: area.value, base: program.id } }));
      gutter.textContent = numbers(area.value.split("\n").length);
      clear(check, message("ok", `Valid: the text parses back to a program of ${answer.skills} skills. `,
        answer.diff.length ? `Changes from ${program.id.slice(0, 10)}…:` : "No changes."),
      answer.diff.length ? el("ul", { class: "diff" }, answer.diff.map((d) => el("li", {}, d))) : null);
      return answer;
    } catch (e) {
      const detail = e.detail || {};
      gutter.textContent = numbers(area.value.split("\n").length, detail.line);
      clear(check, errorMessage(e, "not valid"),
        detail.line ? el("button", { type: "button", onclick: () => goTo(detail.line, detail.column) },
          `Go to line ${detail.line}, column ${detail.column}`) : null);
      return null;
    }
  };
  const save = async () => {
    if (!(await validate())) return;
    try {
      const stored = await api(`/v1/programs/${program.id}/edits`, { body: { text: area.value } });
      set({ program: stored.id, run: null, optimization: null, runs: null });
      await show();
      section.querySelector("#validation").replaceChildren(message("ok", `Stored as program ${stored.id}.`));
    } catch (e) {
      clear(check, errorMessage(e, "not stored"));
    }
  };

  return el("section", { "aria-labelledby": "program-h" },
    el("h3", { id: "program-h" }, `Program ${program.name}`),
    el("p", { class: "hint" }, `${program.id} · scene ${program.scene} · ${program.source}`,
      program.parent ? ` of ${program.parent}` : "", ". Every statement keeps its provenance: the task, the ",
      "demonstration's actions and states, and the knowledge it was made from."),
    el("div", { class: "editor" }, el("div", { class: "code-wrap" }, gutter, area), panel),
    el("div", { class: "buttons" },
      el("button", { type: "button", id: "validate", onclick: validate }, "Validate"),
      el("button", { type: "button", id: "save-edit", onclick: save }, "Store as a new program"),
      el("button", { type: "button", onclick: () => { area.value = program.text; clear(check); gutter.textContent = numbers(lines); } },
        "Revert")),
    check);
}
