// The workbench page: five steps (demonstration, why these tasks, grounding and program, run,
// optimise), one shown at a time (the URL's #hash names it), the API token asked for when the
// server wants one, the context (trace, program) in the header.

import { api, onUnauthorized, setToken, token } from "./api.js";
import * as demo from "./demo.js";
import * as optimise from "./optimise.js";
import * as program from "./program.js";
import * as run from "./run.js";
import { loadPlotly } from "./plots.js";
import { state, subscribe } from "./state.js";
import { clear, el } from "./ui.js";
import * as why from "./why.js";

const STEPS = [demo, why, program, run, optimise];
const mounted = new Set();

function stepFromHash() {
  const key = location.hash.replace(/^#/, "");
  return STEPS.find((s) => s.id === key) || STEPS[0];
}

function showStep(step, { focus = false } = {}) {
  for (const s of STEPS) {
    const section = document.getElementById(`step-${s.id}`);
    section.hidden = s !== step;
    document.querySelector(`#steps a[data-step="${s.id}"]`).toggleAttribute("aria-current", s === step);
  }
  const section = document.getElementById(`step-${step.id}`);
  if (!mounted.has(step.id)) {
    step.mount(section.querySelector(".body"));
    mounted.add(step.id);
  }
  document.title = `${step.title} · nrp workbench`;
  const shown = step.show();
  if (focus) section.querySelector("h2").focus();
  return shown;
}

function context() {
  const node = document.getElementById("context");
  clear(node,
    el("span", {}, "trace ", el("code", {}, state.trace ? `${state.trace.slice(0, 12)}…` : "none")),
    el("span", {}, " · program ", el("code", {}, state.program ? `${state.program.slice(0, 12)}…` : "none")));
}

function tokenDialog(reason = "") {
  const dialog = document.getElementById("token-dialog");
  const input = dialog.querySelector("input");
  dialog.querySelector(".reason").textContent = reason;
  input.value = token();
  if (!dialog.open) dialog.showModal();
  input.focus();
}

function setUp() {
  const nav = document.getElementById("steps");
  clear(nav, STEPS.map((s, i) => el("li", {}, el("a", { href: `#${s.id}`, dataset: { step: s.id } },
    el("span", { class: "n" }, String(i + 1)), ` ${s.title}`))));
  const main = document.getElementById("main");
  clear(main, STEPS.map((s, i) => el("section", { id: `step-${s.id}`, class: "step", hidden: true, "aria-labelledby": `h-${s.id}` },
    el("h2", { id: `h-${s.id}`, tabindex: "-1" }, `${i + 1} ${s.title}`), el("div", { class: "body" }),
    el("nav", { class: "next", "aria-label": "step navigation" },
      i > 0 ? el("a", { href: `#${STEPS[i - 1].id}` }, `← ${STEPS[i - 1].title}`) : el("span"),
      i < STEPS.length - 1 ? el("a", { href: `#${STEPS[i + 1].id}`, class: "primary" }, `${STEPS[i + 1].title} →`) : null))));

  const dialog = document.getElementById("token-dialog");
  dialog.querySelector("form").addEventListener("submit", (e) => {
    e.preventDefault();
    setToken(dialog.querySelector("input").value.trim());
    dialog.close();
    location.reload();
  });
  dialog.querySelector(".forget").addEventListener("click", () => { setToken(""); dialog.close(); location.reload(); });
  document.getElementById("token-button").addEventListener("click", () => tokenDialog());
  onUnauthorized(() => tokenDialog("The server needs its API token (nrp serve --token, or NRP_API_TOKEN)."));

  window.addEventListener("hashchange", () => showStep(stepFromHash(), { focus: true }));
  subscribe(context);
  context();
  // 401 here opens the token dialog before any step asks for data
  api("/v1/scenes").catch(() => {}).finally(async () => {
    try {
      await showStep(stepFromHash());
    } finally {
      setTimeout(loadPlotly, 0);        // the plotting library once the first step is usable
    }
  });
}

window.addEventListener("error", (e) => {
  const box = document.getElementById("page-errors");
  if (box) box.append(el("p", { class: "msg error", role: "alert" }, `page error: ${e.message}`));
});

setUp();
