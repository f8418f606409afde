// Step 1, the demonstration: pick a bundled demo, upload a trace or choose a stored one; see its
// states and actions on a timeline, its objects and types, and the tracked poses.

import { api } from "./api.js";
import { axis, color, gantt, plot } from "./plots.js";
import { set, state } from "./state.js";
import { busy, clear, el, errorMessage, message, num, table } from "./ui.js";

export const id = "demo";
export const title = "Demonstration";

let section;

function roleText(s) {
  return Object.entries(s.roles).map(([k, v]) => `${k}: ${Array.isArray(v) ? v.join(", ") : v}`).join("<br>");
}

function spanText(start, end, open) {
  return `${num(start, 2)}–${open ? "end" : num(end, 2)} s`;
}

export function mount(node) {
  section = node;
  const examples = el("select", { id: "example-select", "aria-label": "bundled demonstration" });
  const stored = el("select", { id: "stored-select", "aria-label": "stored trace" });
  const upload = el("input", { type: "file", id: "trace-file", accept: ".json,application/json" });
  const status = el("div", { id: "demo-status", "aria-live": "polite" });
  section.append(
    el("p", { class: "lead" }, "A demonstration is an nrp-trace/1 recording: the objects, the force-dynamic ",
      "states (contact, support, grasp, containment) with their times, the actions and the tracked poses. ",
      "It becomes a NEEM in the knowledge base; the next step asks which tasks it shows."),
    el("div", { class: "pickers" },
      el("div", { class: "field" }, el("label", { for: "example-select" }, "Bundled demonstration"), examples,
        el("button", { type: "button", id: "example-use", onclick: () => useExample(examples.value) }, "Use it")),
      el("div", { class: "field" }, el("label", { for: "trace-file" }, "Upload a trace (JSON)"), upload),
      el("div", { class: "field" }, el("label", { for: "stored-select" }, "Stored traces"), stored,
        el("button", { type: "button", onclick: () => stored.value && choose(stored.value) }, "Show"))),
    status,
    el("div", { id: "demo-view" }));
  upload.addEventListener("change", () => upload.files[0] && uploadFile(upload.files[0]));
  loadExamples(examples, status);
  refreshStored();
}

// The bundled demonstrations into the select; a failed answer (the service still starting, a
// dropped connection) is asked again a few times before the error is shown.
async function loadExamples(examples, status, attempts = 5) {
  for (let attempt = 1; ; attempt++) {
    try {
      const { examples: list } = await api("/v1/examples");
      clear(examples, list.map((e) => el("option", { value: e.name }, `${e.name}${e.group === "special" ? " (special)" : ""}`)));
      const preferred = list.find((e) => e.name === "hang_healingsalve_00");
      if (preferred) examples.value = preferred.name;
      return;
    } catch (e) {
      if (attempt >= attempts || (e.status && e.status < 500 && e.status !== 429)) {
        status.append(errorMessage(e, "bundled demonstrations"));
        return;
      }
      await new Promise((resolve) => setTimeout(resolve, 1000 * attempt));
    }
  }
}

async function refreshStored() {
  try {
    const { traces } = await api("/v1/traces");
    clear(section.querySelector("#stored-select"),
      traces.map((t) => el("option", { value: t.id }, `${t.trace_id} (${t.id.slice(0, 10)}…)`)));
  } catch (_) { /* shown by the other calls */ }
}

async function useExample(name) {
  const status = section.querySelector("#demo-status");
  try {
    const stored = await busy(status, `storing ${name}…`, api(`/v1/examples/${encodeURIComponent(name)}`, { method: "POST" }));
    clear(status, message("ok", `${stored.trace_id}: ${stored.states} states, ${stored.objects} objects, `,
      `${num(stored.duration, 2)} s (${stored.created ? "stored now" : "stored before"})`));
    choose(stored.id);
    refreshStored();
  } catch (e) {
    clear(status, errorMessage(e, name));
  }
}

async function uploadFile(file) {
  const status = section.querySelector("#demo-status");
  try {
    const text = await file.text();
    const stored = await busy(status, `checking ${file.name}…`, api("/v1/traces", { body: text }));
    clear(status, message("ok", `${file.name}: trace ${stored.trace_id}, ${stored.states} states`));
    choose(stored.id);
    refreshStored();
  } catch (e) {
    clear(status, errorMessage(e, file.name));
  }
}

function choose(traceId) {
  if (traceId !== state.trace) set({ trace: traceId, program: null, run: null, optimization: null, runs: null, training: null, reexecution: null });
  show();
}

export async function show() {
  const view = section.querySelector("#demo-view");
  if (!state.trace) {
    clear(view, message("info", "Choose a demonstration above."));
    return;
  }
  try {
    const [timeline, poses] = await busy(view, "reading the trace…", Promise.all([
      api(`/v1/traces/${state.trace}/timeline`), api(`/v1/traces/${state.trace}/poses?max_samples=300`)]));
    clear(view, summary(timeline), timelineView(timeline), objectsView(timeline), posesView(poses));
    drawTimeline(timeline);
    drawPoses(poses);
  } catch (e) {
    clear(view, errorMessage(e, "trace"));
  }
}

function summary(t) {
  return el("dl", { class: "facts", id: "trace-facts" },
    el("dt", {}, "trace"), el("dd", {}, t.trace_id),
    el("dt", {}, "task"), el("dd", {}, t.task || "–"),
    el("dt", {}, "duration"), el("dd", {}, `${num(t.duration, 2)} s`),
    el("dt", {}, "recorded in"), el("dd", {}, t.environment || "–"),
    el("dt", {}, "content"), el("dd", {}, `${t.objects.length} objects, ${t.states.length} states, `,
      `${t.actions.filter((a) => a.recorded).length} recorded actions (${t.actions.length} in the NEEM)`),
    t.description ? [el("dt", {}, "description"), el("dd", {}, t.description)] : null);
}

function timelineView(t) {
  return el("section", { "aria-labelledby": "timeline-h" },
    el("h3", { id: "timeline-h" }, "Timeline: states and actions"),
    el("p", { class: "hint" }, "Bars: when each state held and each action of the NEEM ran (anonymous actions fill ",
      "the gaps between recorded ones). Hover a bar for its id, roles and times."),
    el("div", { id: "timeline-plot", role: "img", "aria-label": "Gantt chart of the trace's states and actions" }),
    el("details", {}, el("summary", {}, "The same as a table"),
      table([
        { head: "id", cell: (s) => s.id },
        { head: "kind", cell: (s) => s.kind },
        { head: "what", cell: (s) => s.what },
        { head: "start (s)", cell: (s) => num(s.start, 2), class: "num" },
        { head: "end (s)", cell: (s) => (s.open ? "end" : num(s.end, 2)), class: "num" },
      ], [
        ...t.states.map((s) => ({ id: s.id, kind: `state: ${s.type}`, what: roleText(s).replaceAll("<br>", "; "),
          start: s.start, end: s.until, open: s.end === null })),
        ...t.actions.map((a) => ({ id: a.id, kind: a.recorded ? "action" : "anonymous action",
          what: a.type || `initial ${a.initial.join(", ") || "–"}; terminal ${a.terminal.join(", ") || "–"}`,
          start: a.start, end: a.end })),
      ], { caption: "States and actions" })));
}

function drawTimeline(t) {
  const rows = [
    ...t.actions.map((a) => ({
      label: `${a.id}${a.type ? ` ${a.type}` : ""}`, start: a.start, end: a.end,
      group: a.recorded ? "action (recorded)" : "action (anonymous)",
      hover: `<b>${a.id}</b> ${a.type || "anonymous action"}<br>${spanText(a.start, a.end)}` +
        `<br>initial: ${a.initial.join(", ") || "–"}<br>runtime: ${a.runtime.join(", ") || "–"}` +
        `<br>terminal: ${a.terminal.join(", ") || "–"}`,
    })),
    ...t.states.map((s) => ({
      label: `${s.id} ${s.type}`, start: s.start, end: s.until, group: `state: ${s.type}`,
      hover: `<b>${s.id}</b> ${s.type}<br>${roleText(s)}<br>${spanText(s.start, s.until, s.end === null)}`,
    })),
  ];
  gantt(section.querySelector("#timeline-plot"), rows);
}

function objectsView(t) {
  const agents = t.agents.flatMap((a) => [{ id: a.id, type: a.type, frame: "–", size: null, features: [] },
    ...a.parts.map((p) => ({ id: p.id, type: p.type, frame: p.frame, size: null, features: [] }))]);
  return el("section", { "aria-labelledby": "objects-h" },
    el("h3", { id: "objects-h" }, "Objects and their types"),
    table([
      { head: "id", cell: (o) => o.id },
      { head: "type", cell: (o) => o.type },
      { head: "TF frame", cell: (o) => o.frame },
      { head: "size (mm)", cell: (o) => (o.size ? o.size.map((v) => num(v * 1000, 0)).join(" × ") : "–"), class: "num" },
      { head: "features", cell: (o) => o.features.map((f) => `${f.id} (${f.type})`).join(", ") || "–" },
    ], [...agents, ...t.objects], { caption: "Agents, their parts, and the objects of the demonstration" }));
}

function posesView() {
  return el("section", { "aria-labelledby": "poses-h" },
    el("h3", { id: "poses-h" }, "Tracked poses"),
    el("p", { class: "hint" }, "Positions of the TF frames in the world frame (z up): paths of the frames that ",
      "moved, points for the static ones. Drag to turn the 3D view."),
    el("div", { class: "two" },
      el("div", { id: "poses-3d", role: "img", "aria-label": "3D plot of the tracked positions" }),
      el("div", { id: "poses-z", role: "img", "aria-label": "height of the moving frames over time" })));
}

function drawPoses(p) {
  const moving = p.tracks.filter((t) => t.moved);
  // static frames near the motion (within 0.6 m of the moving frames' box): the floor's origin
  // metres away would squeeze the paths into a corner
  const lo = ["x", "y", "z"].map((k) => Math.min(...moving.flatMap((t) => t[k])) - 0.6);
  const hi = ["x", "y", "z"].map((k) => Math.max(...moving.flatMap((t) => t[k])) + 0.6);
  const near = (t) => ["x", "y", "z"].every((k, i) => t[k][0] >= lo[i] && t[k][0] <= hi[i]);
  const still = p.tracks.filter((t) => !t.moved && (!moving.length || near(t)));
  const traces = moving.map((t, i) => ({
    type: "scatter3d", mode: "lines", name: t.of || t.frame, x: t.x, y: t.y, z: t.z,
    line: { width: 5, color: color(i) }, customdata: t.t,
    hovertemplate: `${t.of || t.frame}<br>t %{customdata:.2f} s<br>x %{x:.3f} m<br>y %{y:.3f} m<br>z %{z:.3f} m<extra></extra>`,
  }));
  traces.push({
    type: "scatter3d", mode: "markers+text", name: "static frames (near the motion)", x: still.map((t) => t.x[0]),
    y: still.map((t) => t.y[0]), z: still.map((t) => t.z[0]), text: still.map((t) => t.of || t.frame),
    textfont: { size: 9, color: "#555" }, marker: { size: 3, color: "#555" },
    hovertemplate: "%{text}<br>x %{x:.3f} m<br>y %{y:.3f} m<br>z %{z:.3f} m<extra></extra>",
  });
  plot(document.getElementById("poses-3d"), traces, {
    height: 420, margin: { l: 0, r: 0, b: 0 },
    scene: { xaxis: axis("x (m)"), yaxis: axis("y (m)"), zaxis: axis("z (m)"), aspectmode: "data",
      camera: { eye: { x: 1.4, y: -1.4, z: 0.9 } } },
  });
  plot(document.getElementById("poses-z"), moving.map((t, i) => ({
    type: "scatter", mode: "lines", name: `${t.of || t.frame} z`, x: t.t, y: t.z, line: { color: color(i) },
    hovertemplate: `${t.of || t.frame}<br>t %{x:.2f} s<br>z %{y:.3f} m<extra></extra>`,
  })), { height: 420, xaxis: axis("time (s)"), yaxis: axis("height z (m)") });
}
