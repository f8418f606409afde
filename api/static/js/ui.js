// Small DOM helpers shared by the steps: elements, tables, number formats, messages, progress.

// el("div", {class: "x", onclick: f}, "text", child, ...) -> HTMLElement.
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith("on") && typeof value === "function") node.addEventListener(key.slice(2), value);
    else if (key === "class") node.className = value;
    else if (key === "dataset") Object.assign(node.dataset, value);
    else if (value === true) node.setAttribute(key, "");
    else node.setAttribute(key, value);
  }
  for (const child of children.flat(Infinity)) {
    if (child === undefined || child === null || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

export function clear(node, ...children) {
  node.replaceChildren(...children.flat(Infinity).filter((c) => c !== null && c !== undefined && c !== false));
  return node;
}

// A table: columns [{head, cell: row => value or Node, class}], rows; caption optional.
export function table(columns, rows, { caption, rowClass } = {}) {
  return el("table", { class: "grid" },
    caption ? el("caption", {}, caption) : null,
    el("thead", {}, el("tr", {}, columns.map((c) => el("th", { scope: "col", class: c.class }, c.head)))),
    el("tbody", {}, rows.map((row, i) => el("tr", { class: rowClass ? rowClass(row, i) : null },
      columns.map((c) => el("td", { class: c.class }, c.cell(row, i)))))));
}

// Fixed decimals without exponent notation; "–" for missing values.
export function num(value, digits = 3) {
  if (value === null || value === undefined || Number.isNaN(value)) return "–";
  return Number(value).toFixed(digits);
}

export const seconds = (v) => `${num(v, 2)} s`;

// A status line: kind "info" | "ok" | "error" | "busy".
export function message(kind, ...content) {
  return el("p", { class: `msg ${kind}`, role: kind === "error" ? "alert" : "status" }, ...content);
}

// An ApiError (or any Error) as an error line naming the place.
export function errorMessage(error, what = "") {
  const place = error.place ? ` (at ${error.place})` : "";
  return message("error", what ? `${what}: ` : "", error.message || String(error), place);
}

// A progress bar with its message, for a job: update(job) keeps it current.
export function progressBar(label) {
  const bar = el("progress", { max: "1", value: "0", "aria-label": label });
  const text = el("span", { class: "progress-text" }, "queued");
  const node = el("div", { class: "progress", role: "group", "aria-label": label }, bar, text);
  return {
    node,
    update(job) {
      bar.value = job.progress || 0;
      text.textContent = `${job.state}: ${Math.round((job.progress || 0) * 100)} %` + (job.message ? ` – ${job.message}` : "");
    },
  };
}

// Text shown while something loads (busy message) until the promise settles.
export async function busy(container, text, promise) {
  clear(container, message("busy", text));
  try {
    return await promise;
  } finally {
    if (container.firstChild && container.firstChild.classList.contains("busy")) clear(container);
  }
}

export function chip(text, attrs = {}) {
  return el("span", { class: "chip", ...attrs }, text);
}

// A short IRI or CURIE: the part after '#' or ':'.
export function local(name) {
  if (!name) return "";
  const i = Math.max(name.lastIndexOf("#"), name.lastIndexOf(":"));
  return i >= 0 && name.startsWith("http") ? name.slice(i + 1) : name;
}
