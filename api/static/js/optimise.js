// Step 5, optimise: the seed's SPI wizard (5.1.2, Fig. 5.3) in four parts -- dataset, training,
// evaluation, optimisation -- in a guided mode (sensible defaults, explanations) or an expert mode
// (every setting). Dataset: executions in the scene (POST /v1/runs); training and evaluation: a
// shadow skill learnt from executions with its parameters varied (POST /v1/shadow-models);
// optimisation: SPI (POST /v1/optimizations) with the trained skill or the default models, and
// the before/after re-executed in the scene. Every job is followed again after a page reload.

import { api, followJob } from "./api.js";
import { axis, color, plot, resizePlots } from "./plots.js";
import { drawTraces, outcomeLine, skillTable } from "./run.js";
import { set, state } from "./state.js";
import { clear, el, errorMessage, message, num, progressBar, table } from "./ui.js";

export const id = "optimise";
export const title = "Optimise";

const OBJECTIVES = [
  { value: "fail+cycle", label: "reliable and fast", why: "the predicted failure probability plus the cycle time in seconds" },
  { value: "fail", label: "reliable", why: "the predicted failure probability only" },
  { value: "cycle", label: "fast", why: "the predicted cycle time (s) only: without trained shadow skills nothing stops it from shortening motions until they fail" },
  { value: "fail+0.1*wrench", label: "reliable and gentle", why: "failure plus a tenth of the largest predicted force (N)" },
];
const UNITS = { fail: "probability (0..1)", cycle: "s", path: "m", wrench: "N", contact: "N²", demo: "m" };
const TERMS = [["fail", "failure (0..1)"], ["cycle", "cycle time (s)"], ["path", "path length (m)"], ["wrench", "peak force (N)"]];
const GUIDED_TRAINING = { executions: 24, held_out: 0.25, hidden: 128, layers: 4, epochs: 100, lr: 0.001, stride: 10, seed: 0 };

let section;
let program = null;         // the program being optimised (GET /v1/programs/{id})
let following = [];

function mode() {
  return section.querySelector('input[name="spi-mode"]:checked').value;
}

export function mount(node) {
  section = node;
  const tabs = [["dataset", "Dataset"], ["training", "Training"], ["evaluation", "Evaluation"], ["optimisation", "Optimisation"]];
  const tablist = el("div", { role: "tablist", class: "tabs", "aria-label": "SPI workflow" }, tabs.map(([key, label], i) =>
    el("button", { type: "button", role: "tab", id: `tab-${key}`, "aria-controls": `panel-${key}`, "aria-selected": String(i === 3),
      tabindex: i === 3 ? "0" : "-1", onclick: () => selectTab(key) }, `${String.fromCharCode(97 + i)}. ${label}`)));
  tablist.addEventListener("keydown", (e) => {          // arrow keys move between the tabs
    const all = [...tablist.querySelectorAll('[role="tab"]')];
    const at = all.indexOf(document.activeElement);
    if (at < 0 || !["ArrowLeft", "ArrowRight"].includes(e.key)) return;
    const next = all[(at + (e.key === "ArrowRight" ? 1 : all.length - 1)) % all.length];
    next.focus();
    next.click();
  });
  section.append(
    el("p", { class: "lead" }, "Shadow Program Inversion optimises the program's parameters by gradient descent ",
      "through its shadow program, the differentiable twin that predicts the trajectory, success and forces. ",
      "Guided mode uses defaults and explains each choice; expert mode shows every setting."),
    el("fieldset", { class: "mode" }, el("legend", {}, "Mode"),
      el("label", {}, el("input", { type: "radio", name: "spi-mode", value: "guided", checked: true }), " guided"),
      el("label", {}, el("input", { type: "radio", name: "spi-mode", value: "expert" }), " expert")),
    tablist,
    ...tabs.map(([key], i) => el("div", { role: "tabpanel", id: `panel-${key}`, "aria-labelledby": `tab-${key}`,
      hidden: i !== 3, tabindex: "0" })));
  section.querySelectorAll('input[name="spi-mode"]').forEach((r) => r.addEventListener("change", () => show()));
}

function selectTab(key) {
  section.querySelectorAll('[role="tab"]').forEach((t) => {
    const on = t.id === `tab-${key}`;
    t.setAttribute("aria-selected", String(on));
    t.tabIndex = on ? 0 : -1;
  });
  section.querySelectorAll('[role="tabpanel"]').forEach((p) => { p.hidden = p.id !== `panel-${key}`; });
  resizePlots(section.querySelector(`#panel-${key}`));
}

export async function show() {
  following.forEach((f) => { f.aborted = true; });
  following = [];
  const panels = ["dataset", "training", "evaluation", "optimisation"].map((k) => section.querySelector(`#panel-${k}`));
  if (!state.program) {
    panels.forEach((p) => clear(p, message("info", "Make a program in step 3 first.")));
    return;
  }
  try {
    program = await api(`/v1/programs/${state.program}`);
  } catch (e) {
    panels.forEach((p) => clear(p, errorMessage(e, "program")));
    return;
  }
  datasetPanel(panels[0]);
  evaluationPanel(panels[2]);
  trainingPanel(panels[1]);
  optimisationPanel(panels[3]);
}

// ------------------------------------------------------------------ dataset
function datasetPanel(panel) {
  const count = el("input", { type: "number", id: "dataset-count", min: "1", max: "32", value: "4", size: "4" });
  clear(panel,
    el("h3", {}, "Dataset: executions and their quality"),
    el("p", { class: "hint" }, "Shadow skills learn from executions of the program in varied conditions. Here: ",
      "executions in the scene, each with the bars and products shifted by a seed (up to 1 cm), with their outcome, ",
      "cycle time, peak force and the position and force trajectories."),
    el("div", { class: "pickers" }, el("div", { class: "field" },
      el("label", { for: "dataset-count" }, "Executions (perturbation seeds 0, 1, ...)"), count,
      el("button", { type: "button", id: "dataset-start", onclick: () => collect(Number(count.value)) }, "Execute"))),
    el("div", { id: "dataset-view" }));
  if (state.runs && state.runs.program === state.program) followRuns(state.runs.jobs);
}

async function collect(n) {
  const jobs = [];
  try {
    for (let seed = 0; seed < n; seed++) {
      jobs.push((await api("/v1/runs", { body: { program: state.program, perturb_seed: seed, render: false } })).id);
    }
  } catch (e) {
    clear(section.querySelector("#dataset-view"), errorMessage(e, "executions"));
    return;
  }
  set({ runs: { program: state.program, jobs } });
  followRuns(jobs);
}

async function followRuns(jobs) {
  const view = section.querySelector("#dataset-view");
  const bar = progressBar("executions");
  clear(view, bar.node);
  const signal = { aborted: false };
  following.push(signal);
  const done = [];
  for (const [i, jobId] of jobs.entries()) {
    const job = await followJob(jobId, (j) => bar.update({ ...j, progress: (i + (j.progress || 0)) / jobs.length,
      message: `execution ${i + 1}/${jobs.length}: ${j.message}` }), signal);
    if (!job) return;
    done.push(job);
  }
  const rows = done.filter((j) => j.state === "done").map((j) => {
    const r = j.result;
    const force = r.trace.fx.map((fx, k) => Math.hypot(fx, r.trace.fy[k], r.trace.fz[k]));
    let pathLength = 0;
    for (let k = 1; k < r.trace.t.length; k++) {
      pathLength += Math.hypot(r.trace.x[k] - r.trace.x[k - 1], r.trace.y[k] - r.trace.y[k - 1], r.trace.z[k] - r.trace.z[k - 1]);
    }
    return { seed: r.perturb_seed, r, ok: r.success && r.task_success !== false, cycle: r.sim_time,
      peak: Math.max(0, ...force), path: pathLength * 1000, failed: r.failed };
  });
  const failures = rows.filter((x) => !x.ok).length;
  const mean = (k) => rows.reduce((s, x) => s + x[k], 0) / Math.max(1, rows.length);
  clear(view,
    message(failures ? "error" : "ok", `${rows.length} executions: ${failures} failed (failure rate ${num(failures / Math.max(1, rows.length), 2)}), `,
      `mean cycle time ${num(mean("cycle"), 2)} s, mean peak force ${num(mean("peak"), 1)} N, mean path ${num(mean("path"), 0)} mm.`),
    table([
      { head: "seed", cell: (x) => x.seed, class: "num" },
      { head: "outcome", cell: (x) => el("span", { class: x.ok ? "good" : "bad" }, x.ok ? "task achieved" : `failed${x.failed ? ` at ${x.failed}` : ""}`) },
      { head: "cycle time (s)", cell: (x) => num(x.cycle, 2), class: "num" },
      { head: "peak force (N)", cell: (x) => num(x.peak, 1), class: "num" },
      { head: "TCP path (mm)", cell: (x) => num(x.path, 0), class: "num" },
    ], rows, { caption: "Executions of the program in the perturbed scene" }),
    el("div", { class: "two" }, el("div", { id: "dataset-position" }), el("div", { id: "dataset-force" })));
  plot(document.getElementById("dataset-position"), rows.map((x, i) => ({ type: "scatter", mode: "lines",
    name: `seed ${x.seed}`, x: x.r.trace.t, y: x.r.trace.z.map((v) => v * 1000), line: { color: color(i), width: 1.2 },
    hovertemplate: `seed ${x.seed}: z %{y:.1f} mm<br>t %{x:.2f} s<extra></extra>` })),
  { height: 300, xaxis: axis("time (s)"), yaxis: axis("TCP height z (mm)") });
  plot(document.getElementById("dataset-force"), rows.map((x, i) => ({ type: "scatter", mode: "lines",
    name: `seed ${x.seed}`, x: x.r.trace.t, y: x.r.trace.fz, line: { color: color(i), width: 1.2 },
    hovertemplate: `seed ${x.seed}: Fz %{y:.2f} N<br>t %{x:.2f} s<extra></extra>` })),
  { height: 300, xaxis: axis("time (s)"), yaxis: axis("wrist force Fz (N, tared)") });
}

// ----------------------------------------------------------------- training
const TRAIN_FIELDS = [["executions", "executions in the scene", 1], ["held_out", "held-out share", 0.05],
  ["hidden", "GRU width", 1], ["layers", "GRU layers", 1], ["epochs", "epochs", 1], ["lr", "learning rate", 0.0001],
  ["stride", "adapter stride (steps)", 1], ["seed", "seed", 1]];

function trainingPanel(panel) {
  const expert = mode() === "expert";
  const skills = skillPaths();
  const critical = criticalSkill(skills);
  clear(panel,
    el("h3", {}, "Training: a shadow skill"),
    el("p", { class: "hint" }, "The shadow skill of the critical skill learns from executions of the whole program in the ",
      "scene: each with the scene perturbed by its own seed (bars and products shifted up to 1 cm) and the skill's ",
      "parameters drawn over their declared domains, so it sees what they do. ",
      expert ? "Expert: every hyperparameter of the GRU adapter (Eq. 2.1, AdamW with linear decay)."
        : "Guided: 24 executions (a quarter held out for the evaluation) and the seed's adapter, 4 GRUs of 128, " +
          "with a larger learning rate and linear decay over 100 epochs. Each execution takes about 10 s here, so the " +
          "collection takes a few minutes."),
    el("div", { class: "field" }, el("label", { for: "train-skill" }, "Skill to learn"),
      el("select", { id: "train-skill" }, skills.map((s) => el("option", { value: s.path, selected: s === critical }, `${s.path} (${s.type})`)))),
    el("form", { class: "settings", id: "training-form", onsubmit: (e) => e.preventDefault() }, TRAIN_FIELDS.map(([key, label, step]) =>
      el("div", { class: "field" }, el("label", { for: `train-${key}` }, label),
        el("input", { type: "number", id: `train-${key}`, value: GUIDED_TRAINING[key], step, readonly: !expert })))),
    el("button", { type: "button", id: "train-start", onclick: () => startTraining() }, "Collect and train"),
    el("div", { id: "training-status", "aria-live": "polite" }),
    el("div", { id: "training-view" }));
  if (state.training && state.training.program === state.program) followTraining(state.training.job);
}

async function startTraining() {
  const value = (k) => Number(section.querySelector(`#train-${k}`).value);
  const body = { program: state.program, skill: section.querySelector("#train-skill").value,
    ...Object.fromEntries(TRAIN_FIELDS.map(([k]) => [k, value(k)])) };
  try {
    const job = await api("/v1/shadow-models", { body });
    set({ training: { program: state.program, job: job.id } });
    followTraining(job.id);
  } catch (e) {
    clear(section.querySelector("#training-status"), errorMessage(e, "training"));
  }
}

async function followTraining(jobId) {
  const status = section.querySelector("#training-status");
  const bar = progressBar("training progress");
  clear(status, el("p", { class: "hint" }, `job ${jobId}`), bar.node);
  clear(section.querySelector("#training-view"));
  const signal = { aborted: false };
  following.push(signal);
  try {
    const job = await followJob(jobId, (j) => bar.update(j), signal);
    if (!job) return;
    if (job.state !== "done") {
      clear(status, message("error", `The training ${job.state}: ${job.error ? job.error.message : job.message}`));
      return;
    }
    clear(status, message("ok", `Shadow skill of ${job.result.skill} trained (job ${jobId}); the optimisation can use it.`));
    if (state.training && state.training.job === jobId && !state.training.skill) set({ training: { ...state.training, skill: job.result.skill } });
    trainingResult(job);
    evaluationResult(job);
    const models = section.querySelector("#spi-models");
    if (models && ![...models.options].some((o) => o.value === jobId)) {
      models.append(modelOption(jobId, job.result.skill));
      models.value = jobId;
    }
  } catch (e) {
    clear(status, errorMessage(e, "training"));
  }
}

function trainingResult(job) {
  const r = job.result;
  const view = section.querySelector("#training-view");
  const held = new Set(r.held_out);
  const varied = r.vary.map((p) => p.split(".").pop());
  const units = unitsOf(r.skill);
  clear(view,
    el("p", {}, `${r.executions.length} executions, ${r.train.length} to train and ${r.held_out.length} held out; `,
      `${r.skill} (${r.skill_type}) over ${r.steps} steps of ${num(r.dt, 2)} s; adapter ${r.config.layers} × GRU ${r.config.hidden}, `,
      `${r.config.epochs} epochs at learning rate ${r.config.lr}.`),
    el("div", { id: "training-loss", class: "narrow" }),
    el("div", { class: "scroll" }, table([
      { head: "#", cell: (x) => x.index, class: "num" },
      { head: "use", cell: (x) => (held.has(x.index) ? "held out" : x.reached ? "train" : "–") },
      { head: "outcome", cell: (x) => el("span", { class: x.success ? "good" : "bad" }, x.success ? "achieved" : `failed${x.failed ? ` at ${x.failed}` : ""}`) },
      { head: "cycle (s)", cell: (x) => num(x.duration, 2), class: "num" },
      { head: "peak force (N)", cell: (x) => num(x.peak_force, 1), class: "num" },
      ...varied.map((v, i) => ({ head: units[v] ? `${v} (${units[v]})` : v, cell: (x) => fmt(x.values[r.vary[i]]), class: "num" })),
    ], r.executions, { caption: "The executions (each with perturbation seed = its number + the seed): use, quality and the parameters drawn" })));
  plot(document.getElementById("training-loss"), [{ type: "scatter", mode: "lines+markers", name: "training loss",
    x: r.losses.map((_, i) => i + 1), y: r.losses, line: { color: color(0) }, marker: { size: 4 },
    hovertemplate: "epoch %{x}<br>loss %{y:.4g}<extra></extra>" }],
  { height: 300, xaxis: axis("epoch"), yaxis: axis("loss (Eq. 2.1, normalised states)", { type: "log" }) });
}

// The units of a skill's parameters in the program (name -> "m/s"), as its text form writes them.
function unitsOf(path) {
  const [subName, skillName] = path.split("/");
  const sub = program.program.subprograms.find((s) => s.name === subName);
  const skill = sub && sub.skills.find((s) => s.name === skillName);
  return Object.fromEntries(Object.entries((skill && skill.params) || {}).map(([k, p]) => [k, (p && p.unit) || ""]));
}

function fmt(v) {
  return Array.isArray(v) ? v.map((x) => num(x, 4)).join(", ") : num(v, 4);
}

// --------------------------------------------------------------- evaluation
function evaluationPanel(panel) {
  clear(panel,
    el("h3", {}, "Evaluation: held-out ground truth against prediction"),
    el("p", { class: "hint" }, "The trained shadow skill predicts the held-out executions it never saw: their recorded ",
      "TCP path and wrist force beside the prediction, with the trajectory error and the success accuracy."),
    el("div", { id: "evaluation-view" }, message("info", "Train a shadow skill first (b. Training).")));
}

function evaluationResult(job) {
  const r = job.result;
  const m = r.metrics;
  const view = section.querySelector("#evaluation-view");
  if (!view) return;
  const rows = [["TCP position RMSE", num(m.position_rmse_mm, 2), "mm"], ["success accuracy", num(m.success_accuracy, 2), "0..1"],
    ["success rate of the held-out executions", num(m.success_rate, 2), "0..1"], ["end-of-skill (EOS) accuracy", num(m.eos_accuracy, 3), "0..1"],
    ["duration error (mean absolute)", num(m.duration_mae_s, 3), "s"], ["state MSE (normalised)", num(m.trajectory_mse, 5), ""]];
  clear(view,
    table([{ head: "held-out metric", cell: (x) => x[0] }, { head: "value", cell: (x) => x[1], class: "num" }, { head: "unit", cell: (x) => x[2] }],
      rows, { caption: `${r.held_out.length} held-out executions of ${r.skill}` }),
    el("div", { class: "two" }, el("div", { id: "eval-z" }), el("div", { id: "eval-f" })));
  const traces = (key, scale) => r.samples.flatMap((s, i) => [
    { type: "scatter", mode: "lines", name: `#${s.index} executed`, x: s.executed.t, y: s.executed[key].map((v) => v * scale),
      line: { color: color(i) }, legendgroup: `s${i}`, hovertemplate: `#${s.index} executed: %{y:.2f}<br>t %{x:.2f} s<extra></extra>` },
    { type: "scatter", mode: "lines", name: `#${s.index} predicted`, x: s.predicted.t, y: s.predicted[key].map((v) => v * scale),
      line: { color: color(i), dash: "dot" }, legendgroup: `s${i}`, hovertemplate: `#${s.index} predicted: %{y:.2f}<br>t %{x:.2f} s<extra></extra>` }]);
  plot(document.getElementById("eval-z"), traces("z", 1000),
    { height: 320, xaxis: axis(`time from the skill's start (s)`), yaxis: axis("TCP height z (mm, world frame)") });
  plot(document.getElementById("eval-f"), traces("fz", 1),
    { height: 320, xaxis: axis(`time from the skill's start (s)`), yaxis: axis("wrist force Fz (N, tared)") });
}

// ------------------------------------------------------------- optimisation
function skillPaths() {
  return program.program.subprograms.flatMap((sub) => sub.skills.map((s) => ({ path: `${sub.name}/${s.name}`, type: s.type })));
}

function criticalSkill(skills) {
  return skills.find((s) => s.type === "spiral_search_relative") || skills.find((s) => s.type === "insert") || skills[0];
}

function modelOption(jobId, skill) {
  return el("option", { value: jobId }, `the shadow skill of ${skill} trained in job ${jobId}`);
}

function optimisationPanel(panel) {
  const expert = mode() === "expert";
  const skills = skillPaths();
  const critical = criticalSkill(skills);
  const trained = state.training && state.training.program === state.program && state.training.skill ? state.training : null;
  const models = el("select", { id: "spi-models" },
    el("option", { value: "" }, "the default models (trained skills from $NRP_SHADOW_MODELS, else the priors)"),
    trained ? modelOption(trained.job, trained.skill) : null);
  if (trained) models.value = trained.job;
  const objective = el("select", { id: "objective" }, OBJECTIVES.map((o) => el("option", { value: o.value }, `${o.label}: ${o.value}`)));
  const why = el("p", { class: "hint", id: "objective-why" }, OBJECTIVES[0].why);
  objective.addEventListener("change", () => { why.textContent = OBJECTIVES.find((o) => o.value === objective.value).why; });
  const guided = el("div", {},
    el("div", { class: "field" }, el("label", { for: "critical-skill" }, "Critical skill (its parameters are optimised, the others kept)"),
      el("select", { id: "critical-skill" }, skills.map((s) => el("option", { value: s.path, selected: s === critical }, `${s.path} (${s.type})`)))),
    el("div", { class: "field" }, el("label", { for: "objective" }, "Objective"), objective), why);
  const expertForm = el("div", {},
    el("fieldset", {}, el("legend", {}, "Skills to optimise"), el("div", { class: "checks" }, skills.map((s) =>
      el("label", {}, el("input", { type: "checkbox", class: "opt-skill", value: s.path, checked: s === critical }), ` ${s.path}`)))),
    el("fieldset", {}, el("legend", {}, "Objective weights"), el("div", { class: "settings" }, TERMS.map(([k, label]) =>
      el("div", { class: "field" }, el("label", { for: `w-${k}` }, label),
        el("input", { type: "number", id: `w-${k}`, step: "0.01", min: "0", value: k === "fail" || k === "cycle" ? "1" : "0" }))))),
    el("div", { class: "settings" },
      ...[["iterations", 100, 1], ["starts", 8, 1], ["lr", 0.01, 0.001], ["seed", 0, 1]].map(([k, v, step]) =>
        el("div", { class: "field" }, el("label", { for: `spi-${k}` }, k === "lr" ? "update rate (lr)" : k),
          el("input", { type: "number", id: `spi-${k}`, value: v, step })))));
  clear(panel,
    el("h3", {}, "Optimisation"),
    el("p", { class: "hint" }, expert ? "Adam over the chosen skills' parameters, inside their domains, from several starts."
      : "Guided: 100 iterations of Adam from 8 starting points (the program's values and random points of the domain), update rate 0.01."),
    el("div", { class: "field" }, el("label", { for: "spi-models" }, "Shadow skills"), models),
    expert ? expertForm : guided,
    el("button", { type: "button", id: "spi-start", onclick: () => startOptimisation() }, "Optimise"),
    el("div", { id: "spi-status", "aria-live": "polite" }),
    el("div", { id: "spi-view" }));
  if (state.optimization && state.optimization.program === state.program) followOptimisation(state.optimization.job);
}

function request() {
  const all = skillPaths().map((s) => s.path);
  const models = section.querySelector("#spi-models").value || null;
  if (mode() === "expert") {
    const chosen = [...section.querySelectorAll(".opt-skill:checked")].map((c) => c.value);
    const weights = TERMS.map(([k]) => [k, Number(section.querySelector(`#w-${k}`).value)]).filter(([, w]) => w > 0);
    const value = (k) => Number(section.querySelector(`#spi-${k}`).value);
    return { program: state.program, freeze: all.filter((p) => !chosen.includes(p)),
      objective: weights.map(([k, w]) => (w === 1 ? k : `${w}*${k}`)).join("+") || "fail",
      iterations: value("iterations"), starts: value("starts"), lr: value("lr"), seed: value("seed"), models, verify: 3 };
  }
  const critical = section.querySelector("#critical-skill").value;
  return { program: state.program, freeze: all.filter((p) => p !== critical), objective: section.querySelector("#objective").value,
    iterations: 100, starts: 8, lr: 0.01, seed: 0, models, verify: 3 };
}

async function startOptimisation() {
  const status = section.querySelector("#spi-status");
  try {
    const job = await api("/v1/optimizations", { body: request() });
    set({ optimization: { program: state.program, job: job.id }, reexecution: null });
    followOptimisation(job.id);
  } catch (e) {
    clear(status, errorMessage(e, "optimisation"));
  }
}

async function followOptimisation(jobId) {
  const status = section.querySelector("#spi-status");
  const view = section.querySelector("#spi-view");
  const bar = progressBar("optimisation progress");
  clear(status, el("p", { class: "hint" }, `job ${jobId}`), bar.node);
  clear(view);
  const signal = { aborted: false };
  following.push(signal);
  try {
    const job = await followJob(jobId, (j) => bar.update(j), signal);
    if (!job) return;
    const refused = job.state === "failed" && job.error && job.error.type === "refused" && job.result && job.result.spi;
    if (job.state !== "done" && !refused) {
      clear(status, message("error", `The optimisation ${job.state}: ${job.error ? job.error.message : job.message}`));
      return;
    }
    clear(status, refused
      ? message("error", `Executed in the scene, the optimised program did worse than its input, so it was not stored: ${job.error.message}`)
      : message("ok", `Optimised program ${job.result.program} stored (job ${jobId}).`));
    spiResult(view, job);
  } catch (e) {
    clear(status, errorMessage(e, "optimisation"));
  }
}

function spiResult(view, job) {
  const spi = job.result.spi;
  const changes = spi.diff.map((line) => {
    const [path, rest] = line.split(/: (.*)/s);
    const [before, after] = (rest || "").split(" -> ");
    const raw = spi.changes[path];
    const pct = raw && typeof raw[0] === "number" && raw[0] !== 0 ? (100 * (raw[1] - raw[0])) / Math.abs(raw[0]) : null;
    return { path, before, after, pct };
  });
  clear(view,
    el("p", {}, `Predicted objective ${spi.objective}: ${num(spi.initial, 4)} → ${num(spi.final, 4)} after `,
      `${spi.iterations} iterations from ${spi.starts} starts${spi.stopped ? " (stopped early)" : ""}.`),
    el("div", { class: "two" }, el("div", { id: "spi-history" }), el("div", {}, table([
      { head: "objective term", cell: ([k]) => k },
      { head: "unit", cell: ([k]) => UNITS[k] || "" },
      { head: "before", cell: ([, v]) => num(v[0], 4), class: "num" },
      { head: "after", cell: ([, v]) => num(v[1], 4), class: "num" },
    ], Object.entries(spi.parts), { caption: "Each term of the objective, predicted by the shadow program" }),
    el("p", { class: "hint" }, spi.start === "scene" ? "The shadow program starts at the robot's state in the scene." : ""))),
    el("h4", {}, "Parameters: before and after"),
    changes.length ? table([
      { head: "parameter", cell: (c) => el("code", {}, c.path) },
      { head: "before", cell: (c) => c.before, class: "num" },
      { head: "after", cell: (c) => c.after, class: "num" },
      { head: "change", cell: (c) => (c.pct === null ? "–" : `${c.pct > 0 ? "+" : ""}${num(c.pct, 0)} %`), class: "num" },
    ], changes, { caption: "Changed parameters (the diff of the source program)" }) : message("info", "No parameter changed."),
    el("h4", {}, "What the shadow program predicts"),
    el("div", { class: "two" }, el("div", { id: "spi-predicted-z" }), el("div", { id: "spi-predicted-f" })),
    el("h4", {}, "Before and after, executed in the scene"),
    el("p", { class: "hint" }, "The prediction is only as good as the shadow skills: execute both programs in the physics to check."),
    job.result.program ? el("button", { type: "button", id: "reexecute", onclick: () => reexecute(job) }, "Execute both")
      : message("info", "Not stored: nrp executed both on 3 seeded worlds of the scene (see above)."),
    el("div", { id: "reexec-view" }));
  plot(document.getElementById("spi-history"), [{ type: "scatter", mode: "lines", name: "best objective",
    x: spi.history.map((_, i) => i), y: spi.history, line: { color: color(0) },
    hovertemplate: "iteration %{x}<br>objective %{y:.4f}<extra></extra>" }],
  { height: 280, xaxis: axis("iteration"), yaxis: axis(`objective ${spi.objective} (predicted)`) });
  const pred = spi.predicted || {};
  const curves = [["initial", "before", "dot"], ["optimised", "after", "solid"], ["prior", "prior of the optimised", "dash"]]
    .filter(([k]) => pred[k]);
  plot(document.getElementById("spi-predicted-z"), curves.map(([k, label, dash], i) => ({ type: "scatter", mode: "lines",
    name: label, x: pred[k].t, y: pred[k].z.map((v) => v * 1000), line: { dash, color: color(i) },
    hovertemplate: `${label}: z %{y:.1f} mm<br>t %{x:.2f} s<extra></extra>` })),
  { height: 280, xaxis: axis("predicted time (s)"), yaxis: axis("TCP height z (mm)") });
  plot(document.getElementById("spi-predicted-f"), curves.filter(([k]) => k !== "prior").map(([k, label, dash], i) => ({
    type: "scatter", mode: "lines", name: `${label}: success token`, x: pred[k].t, y: pred[k].success,
    line: { dash, color: color(i) }, hovertemplate: `${label}: success %{y:.2f}<br>t %{x:.2f} s<extra></extra>` })),
  { height: 280, xaxis: axis("predicted time (s)"), yaxis: axis("predicted success (0..1)", { range: [-0.05, 1.05] }) });
  if (state.reexecution && state.reexecution.job === job.id) followReexecution(state.reexecution);
}

async function reexecute(job) {
  try {
    const seed = null;
    const before = await api("/v1/runs", { body: { program: job.params.program, perturb_seed: seed, render: false } });
    const after = await api("/v1/runs", { body: { program: job.result.program, perturb_seed: seed, render: false } });
    const record = { job: job.id, before: before.id, after: after.id };
    set({ reexecution: record });
    followReexecution(record);
  } catch (e) {
    clear(section.querySelector("#reexec-view"), errorMessage(e, "execution"));
  }
}

async function followReexecution(record) {
  const view = section.querySelector("#reexec-view");
  const bar = progressBar("executions before and after");
  clear(view, bar.node);
  const signal = { aborted: false };
  following.push(signal);
  const before = await followJob(record.before, (j) => bar.update({ ...j, progress: j.progress / 2, message: `before: ${j.message}` }), signal);
  const after = before && await followJob(record.after, (j) => bar.update({ ...j, progress: 0.5 + j.progress / 2, message: `after: ${j.message}` }), signal);
  if (!after) return;
  if (before.state !== "done" || after.state !== "done") {
    clear(view, message("error", `execution ${before.state}/${after.state}`));
    return;
  }
  clear(view,
    el("div", { class: "two" },
      el("div", {}, el("h4", {}, "before"), outcomeLine(before.result), skillTable(before.result, "before")),
      el("div", {}, el("h4", {}, "after"), outcomeLine(after.result), skillTable(after.result, "after"))),
    el("div", { id: "cmp-position" }), el("div", { id: "cmp-force" }), el("div", { id: "cmp-gripper" }));
  drawTraces(after.result, { prefix: "cmp", label: "after", others: [{ label: "before", result: before.result }] });
}
