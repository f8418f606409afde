// Step 2, why these tasks: the candidate task sequences of the demonstration, most specific first,
// each task with its proof -- which condition held in which situation, from which trace states --
// or, for a demonstration without a consistent interpretation, the action and the condition that
// failed per task type (seed 4.1.4 and 4.1.9: the reasoning behind the abstraction made visible).

import { api } from "./api.js";
import { state } from "./state.js";
import { busy, chip, clear, el, errorMessage, message, num, table } from "./ui.js";

export const id = "why";
export const title = "Why these tasks";

let section;
const SCOPES = { initial: "at the start", runtime: "throughout", terminal: "at the end", after: "right after the end" };

export function mount(node) {
  section = node;
  const max = el("input", { type: "number", id: "max-candidates", min: "1", max: "200", value: "20", size: "4" });
  section.append(
    el("p", { class: "lead" }, "Task abstraction interprets every action of the NEEM as a task type, most specific ",
      "first, by the task's pre-, runtime and postconditions. A candidate is one consistent interpretation of all ",
      "actions; each task carries its proof. Synthesis (next step) tries the candidates in this order."),
    el("div", { class: "pickers" }, el("div", { class: "field" },
      el("label", { for: "max-candidates" }, "Candidates to show at most"), max,
      el("button", { type: "button", onclick: () => show() }, "Show"))),
    el("div", { id: "why-view" }));
}

function stateChip(stateId, states) {
  const s = states.get(stateId);
  const detail = s ? `${s.type}: ${Object.entries(s.roles).map(([k, v]) => `${k} ${v}`).join(", ")}, ` +
    `${num(s.start, 2)}–${s.end === null ? "end" : num(s.end, 2)} s` : stateId;
  return chip(stateId, { title: detail, tabindex: "0", "aria-label": `trace state ${stateId}: ${detail}` });
}

function proofTable(task, states) {
  return table([
    { head: "when", cell: (p) => (p.scope ? SCOPES[p.scope] || p.scope : "–") },
    { head: "condition", cell: (p) => el("code", {}, p.condition) },
    { head: "how it holds", cell: (p) => ({ held: "held", absent: "held in no situation", fact: "fact about a parameter",
      measured: `measured ${num(p.value, 3)} m` })[p.kind] || p.kind },
    { head: "situation", cell: (p) => p.situation || "–" },
    { head: "trace states", cell: (p) => (p.trace_states.length ? p.trace_states.map((s) => stateChip(s, states)) : "–") },
  ], task.proof, { caption: `Proof of ${task.type} for ${task.action}` });
}

function taskCard(task, i, descriptions, states) {
  return el("article", { class: "task" },
    el("h4", {}, `${i + 1}. ${task.type} `, el("span", { class: "sub" },
      `by ${task.action}, ${num(task.start, 2)}–${num(task.end, 2)} s`)),
    descriptions[task.type] ? el("p", { class: "hint" }, descriptions[task.type]) : null,
    el("p", {}, "Parameters: ", task.parameters.map((p) => chip(`${p.role} = ${p.filler ?? "_"}`))),
    proofTable(task, states));
}

function candidateList(result, states) {
  return el("ol", { id: "candidate-list", class: "candidates" }, result.candidates.map((cand, i) => {
    const sequence = cand.map((t) => t.type).join(" → ");
    return el("li", { dataset: { sequence: cand.map((t) => t.type).join(",") } },
      el("details", { open: i === 0 },
        el("summary", {}, el("b", {}, `Candidate ${i + 1}: `), sequence),
        cand.map((t, k) => taskCard(t, k, result.descriptions, states))));
  }));
}

function failureView(f, descriptions) {
  return el("section", { id: "abstraction-failure" },
    message("error", `No consistent interpretation: no task type fits action ${f.action} (${num(f.start, 2)}–${num(f.end, 2)} s). `,
      "Below, per task type, the condition that failed."),
    table([
      { head: "task type", cell: (r) => el("span", { title: descriptions[r.task_type] || "" }, r.task_type) },
      { head: "failing condition", cell: (r) => el("code", {}, r.condition) },
      { head: "does not hold", cell: (r) => SCOPES[r.scope] || r.scope },
    ], f.reasons, { caption: `Why each task type does not fit ${f.action}` }));
}

export async function show() {
  const view = section.querySelector("#why-view");
  if (!state.trace) {
    clear(view, message("info", "Choose a demonstration in step 1 first."));
    return;
  }
  const max = section.querySelector("#max-candidates").value || 20;
  try {
    const [result, timeline] = await busy(view, "abstracting (a worker builds the NEEM and asks the knowledge base)…",
      Promise.all([api(`/v1/traces/${state.trace}/abstraction?max_candidates=${max}`),
        api(`/v1/traces/${state.trace}/timeline`)]));
    const states = new Map(timeline.states.map((s) => [s.id, s]));
    if (result.failure) {
      clear(view, failureView(result.failure, result.descriptions));
      return;
    }
    clear(view,
      message("ok", `${result.candidates.length} candidate task sequence(s) of ${result.trace_id}`,
        result.truncated ? ` shown; more exist (raise the limit to see them).` : "."),
      candidateList(result, states));
  } catch (e) {
    clear(view, errorMessage(e, "abstraction"));
  }
}
