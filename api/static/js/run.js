// Step 4, run: execute the program in its scene's physics (a job in the worker pool) and watch
// it -- the rendered frames (workcell | close-up on the product) with a player, the per-skill
// table, and the TCP position, wrench and gripper traces with the skills marked.

import { api, blobURL, followJob } from "./api.js";
import { axis, color, plot, vlines } from "./plots.js";
import { set, state } from "./state.js";
import { clear, el, errorMessage, message, num, progressBar, table } from "./ui.js";

export const id = "run";
export const title = "Run";

let section;
let following = null;        // {aborted} of the job being followed
let player = null;

export function mount(node) {
  section = node;
  const seed = el("input", { type: "number", id: "perturb-seed", min: "0", placeholder: "nominal", size: "8" });
  const fps = el("select", { id: "run-fps" }, [1, 2, 4].map((f) => el("option", { value: f, selected: f === 2 }, `${f} per s`)));
  section.append(
    el("p", { class: "lead" }, "The program runs in MuJoCo with the seed's skill semantics (joint-space and Cartesian ",
      "force control); execution stops at the first failing skill, and the goal inferred from the program (the ",
      "product on, in or hanging on its target) is checked in the physics afterwards."),
    el("div", { class: "pickers" },
      el("div", { class: "field" }, el("label", { for: "perturb-seed" }, "Perturbation seed (bars and products shifted up to 1 cm)"), seed),
      el("div", { class: "field" }, el("label", { for: "run-fps" }, "Frames"), fps),
      el("div", { class: "field" }, el("button", { type: "button", id: "run-start", onclick: () => start() }, "Run in the scene"))),
    el("div", { id: "run-status", "aria-live": "polite" }),
    el("div", { id: "run-view" }));
}

async function start() {
  const status = section.querySelector("#run-status");
  if (!state.program) {
    clear(status, message("info", "Make a program in step 3 first."));
    return;
  }
  const seed = section.querySelector("#perturb-seed").value;
  const body = { program: state.program, fps: Number(section.querySelector("#run-fps").value),
    perturb_seed: seed === "" ? null : Number(seed) };
  try {
    const job = await api("/v1/runs", { body });
    set({ run: job.id });
    show();
  } catch (e) {
    clear(status, errorMessage(e, "run"));
  }
}

export async function show() {
  const status = section.querySelector("#run-status");
  const view = section.querySelector("#run-view");
  if (!state.run) {
    clear(status, message("info", state.program ? `Program ${state.program.slice(0, 10)}… is ready to run.` :
      "Make a program in step 3 first."));
    clear(view);
    return;
  }
  if (following) following.aborted = true;
  const signal = (following = { aborted: false });
  const bar = progressBar("run progress");
  clear(status, bar.node);
  clear(view);
  try {
    const job = await followJob(state.run, (j) => bar.update(j), signal);
    if (!job) return;
    if (job.state !== "done") {
      clear(status, message("error", `The run ${job.state}: ${job.error ? job.error.message : job.message}`));
      return;
    }
    clear(status);
    showResult(view, job);
  } catch (e) {
    clear(status, errorMessage(e, "run"));
  }
}

// Exported for the optimisation step, which compares runs before and after.
export function outcomeLine(r) {
  const kind = r.success && r.task_success !== false ? "ok" : "error";
  return message(kind, r.success ? "Every skill succeeded" : `Failed at ${r.failed}`,
    r.task_success === null ? "; no goal to check." : `; task ${r.task_success ? "achieved" : "NOT achieved"}: ${r.goal.reason}.`,
    ` Simulated ${num(r.sim_time, 2)} s in ${num(r.wall_time, 2)} s.`);
}

export function skillTable(r, caption = "Skills as executed") {
  return table([
    { head: "#", cell: (s, i) => i + 1, class: "num" },
    { head: "skill", cell: (s) => s.path },
    { head: "type", cell: (s) => s.skill },
    { head: "outcome", cell: (s) => el("span", { class: s.success ? "good" : "bad" }, s.success ? "ok" : "FAILED") },
    { head: "start (s)", cell: (s) => num(s.start, 2), class: "num" },
    { head: "duration (s)", cell: (s) => num(s.duration, 2), class: "num" },
    { head: "what happened", cell: (s) => s.reason },
  ], r.skills, { caption: `${caption}: ${r.skills.length} of ${r.planned}` });
}

function showResult(view, job) {
  const r = job.result;
  const frames = r.frames || [];
  clear(view,
    outcomeLine(r),
    frames.length ? playerView(frames, r.views) : message("info", "No frames were rendered for this run."),
    el("h3", {}, "Per skill"), skillTable(r),
    el("h3", {}, "Traces"),
    el("p", { class: "hint" }, "Recorded at 50 Hz; dotted lines mark where each skill starts (hover for its name). ",
      "The solid grey line is the frame shown above."),
    el("div", { id: "run-position" }), el("div", { id: "run-force" }), el("div", { id: "run-gripper" }));
  drawTraces(r);
  if (frames.length) loadFrames(job.id, frames);
}

function playerView(frames, views) {
  const img = el("img", { id: "run-frame", alt: `frame 1 of ${frames.length}: ${views.join(" | ")}`, width: "960", height: "360" });
  const slider = el("input", { type: "range", id: "frame-slider", min: "0", max: String(frames.length - 1), value: "0",
    "aria-label": "frame" });
  const label = el("span", { id: "frame-time" }, `t = ${num(frames[0].time, 1)} s`);
  const play = el("button", { type: "button", id: "frame-play", "aria-pressed": "false" }, "Play");
  const strip = el("div", { class: "strip", id: "frame-strip", role: "list", "aria-label": "frame strip" });
  player = { frames, urls: new Array(frames.length), img, slider, label, play, strip, timer: null, index: 0 };
  slider.addEventListener("input", () => showFrame(Number(slider.value)));
  play.addEventListener("click", () => togglePlay());
  return el("section", { "aria-labelledby": "player-h" },
    el("h3", { id: "player-h" }, `Execution: ${views.join(" | ")}`),
    el("figure", { class: "player" }, img,
      el("figcaption", {}, play, slider, label, el("span", { class: "hint" }, ` ${frames.length} frames`))),
    strip);
}

async function loadFrames(jobId, frames) {
  const mine = player;
  for (let i = 0; i < frames.length; i++) {
    if (player !== mine) return;
    try {
      mine.urls[i] = await blobURL(`/v1/jobs/${jobId}/frames/${frames[i].number}`);
    } catch (_) {
      continue;
    }
    if (i === mine.index) showFrame(i);
    const every = Math.max(1, Math.round(frames.length / 16));
    if (i % every === 0) {
      mine.strip.append(el("button", { type: "button", class: "thumb", role: "listitem", onclick: () => showFrame(i),
        "aria-label": `frame at ${num(frames[i].time, 1)} s` }, el("img", { src: mine.urls[i], alt: "", width: "120", height: "45" }),
      el("span", {}, `${num(frames[i].time, 1)} s`)));
    }
  }
}

function showFrame(i) {
  if (!player) return;
  player.index = i;
  if (player.urls[i]) player.img.src = player.urls[i];        // else shown when it has loaded
  player.img.alt = `frame ${i + 1} of ${player.frames.length} at ${num(player.frames[i].time, 1)} s`;
  player.slider.value = String(i);
  player.label.textContent = `t = ${num(player.frames[i].time, 1)} s`;
  for (const id of ["run-position", "run-force", "run-gripper"]) {
    const node = document.getElementById(id);
    if (node && node.layout) window.Plotly.relayout(node, { "shapes[0].x0": player.frames[i].time, "shapes[0].x1": player.frames[i].time });
  }
}

function togglePlay() {
  if (!player) return;
  if (player.timer) {
    clearInterval(player.timer);
    player.timer = null;
    player.play.textContent = "Play";
    player.play.setAttribute("aria-pressed", "false");
    return;
  }
  player.play.textContent = "Pause";
  player.play.setAttribute("aria-pressed", "true");
  const dt = player.frames.length > 1 ? (player.frames[1].time - player.frames[0].time) * 1000 / 2 : 250;  // 2x real time
  player.timer = setInterval(() => {
    const next = (player.index + 1) % player.frames.length;
    if (player.urls[next]) showFrame(next);
  }, Math.max(60, dt));
}

// The position, force and gripper plots of one run (or of several, for the comparison in step 5).
export function drawTraces(r, { prefix = "run", others = [], label = "" } = {}) {
  const tr = r.trace;
  const paths = tr.skill.map((k) => r.skills[k].path);
  const starts = r.skills.map((s) => s.start).slice(1);
  const cursor = { type: "line", xref: "x", yref: "paper", x0: 0, x1: 0, y0: 0, y1: 1, line: { color: "#444", width: 1.5 } };
  const shapes = [cursor, ...vlines(starts)];
  const series = (keys, scale, unit) => keys.map(([k, base], i) => ({
    type: "scatter", mode: "lines", name: label ? `${base} (${label})` : base, x: tr.t, y: tr[k].map((v) => v * scale), line: { color: color(i), width: 1.4 },
    customdata: paths, hovertemplate: `${base}: %{y:.2f} ${unit}<br>t %{x:.2f} s<br>%{customdata}<extra></extra>`,
  }));
  const extra = (keys, scale, unit) => others.flatMap((o, j) => keys.map(([k, name], i) => ({
    type: "scatter", mode: "lines", name: `${name} (${o.label})`, x: o.result.trace.t,
    y: o.result.trace[k].map((v) => v * scale), line: { color: color(i), width: 1.2, dash: j ? "dash" : "dot" },
    hovertemplate: `${name} (${o.label}): %{y:.2f} ${unit}<br>t %{x:.2f} s<extra></extra>`,
  })));
  const pos = [["x", "x"], ["y", "y"], ["z", "z"]];
  const force = [["fx", "Fx"], ["fy", "Fy"], ["fz", "Fz"]];
  plot(document.getElementById(`${prefix}-position`), [...series(pos, 1000, "mm"), ...extra(pos, 1000, "mm")],
    { height: 300, shapes, xaxis: axis("time (s)"), yaxis: axis("TCP position (mm, world frame)") });
  plot(document.getElementById(`${prefix}-force`), [...series(force, 1, "N"), ...extra(force, 1, "N")],
    { height: 300, shapes, xaxis: axis("time (s)"), yaxis: axis("force at the wrist (N, tared)") });
  plot(document.getElementById(`${prefix}-gripper`), [...series([["gripper", "opening"]], 1000, "mm"),
    ...extra([["gripper", "opening"]], 1000, "mm")],
  { height: 220, shapes, xaxis: axis("time (s)"), yaxis: axis("gripper opening (mm)", { rangemode: "tozero" }) });
}
