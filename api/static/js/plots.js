// Plots with the conventions a robotics engineer keeps: every axis titled with its unit, no
// exponent or offset notation on ticks, the legend above the plotting area (never over the
// data), hover for the exact values. plotly.js (vendored, MIT) draws them.

const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
  "#bcbd22", "#17becf"];
export const color = (i) => COLORS[i % COLORS.length];

// An axis titled "quantity (unit)", plain tick numbers.
export function axis(title, extra = {}) {
  return {
    title: { text: title, standoff: 8 }, exponentformat: "none", showexponent: "none", separatethousands: false,
    ticks: "outside", showline: true, linecolor: "#666", mirror: false, zeroline: false, gridcolor: "#e6e6e6",
    automargin: true, ...extra,
  };
}

const BASE = {
  margin: { l: 60, r: 18, t: 10, b: 48 },
  font: { family: "system-ui, -apple-system, 'Segoe UI', sans-serif", size: 12, color: "#1b1b1b" },
  legend: { orientation: "h", x: 0, xanchor: "left", y: 1.0, yanchor: "bottom", bgcolor: "rgba(0,0,0,0)" },
  hovermode: "closest",
  paper_bgcolor: "#fff",
  plot_bgcolor: "#fff",
};

// plotly.min.js (4.8 MB, about 3 s to compile on a busy core) is loaded once the first step is
// on screen (main.js) or by the first plot, whichever comes first; plots wait for it.
let plotly = null;
export function loadPlotly() {
  plotly = plotly || new Promise((resolve, reject) => {
    const script = Object.assign(document.createElement("script"), { src: "/static/vendor/plotly/plotly.min.js", async: true });
    script.addEventListener("load", () => resolve(window.Plotly));
    script.addEventListener("error", () => reject(new Error("plotly.min.js did not load")));
    document.head.append(script);
  });
  return plotly;
}

const CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };

// Draw traces into node (its previous plot replaced); layout merged over BASE. Legends sit above
// the plot: the top margin grows with the number of legend entries so they never overlap data.
export function plot(node, traces, layout = {}) {
  const named = traces.filter((t) => t.showlegend !== false && t.name).length;
  const top = named ? 28 + 20 * Math.ceil(named / 4) : 10;
  const merged = { ...BASE, ...layout, margin: { ...BASE.margin, t: top, ...(layout.margin || {}) },
    legend: { ...BASE.legend, ...(layout.legend || {}) } };
  node.classList.add("plot");
  return loadPlotly().then((Plotly) => Plotly.react(node, traces, merged, CONFIG));
}

// Fit the plots inside node to their containers again: a plot drawn while its panel was hidden
// has plotly's default width until then.
export function resizePlots(node) {
  if (window.Plotly) node.querySelectorAll(".plot").forEach((p) => window.Plotly.Plots.resize(p));
}

// Vertical lines (shapes) at the given x values, e.g. skill boundaries.
export function vlines(xs, { color: c = "#999", dash = "dot" } = {}) {
  return xs.map((x) => ({ type: "line", xref: "x", yref: "paper", x0: x, x1: x, y0: 0, y1: 1,
    line: { color: c, width: 1, dash } }));
}

// A Gantt chart: rows [{label, start, end, group, hover}], one bar each, coloured by group.
export function gantt(node, rows, { xTitle = "time (s)", height } = {}) {
  const groups = [...new Set(rows.map((r) => r.group))];
  const traces = groups.map((g, i) => {
    const mine = rows.filter((r) => r.group === g);
    return {
      type: "bar", orientation: "h", name: g, marker: { color: color(i), line: { color: "#333", width: 0.5 } },
      y: mine.map((r) => r.label), x: mine.map((r) => r.end - r.start), base: mine.map((r) => r.start),
      hovertext: mine.map((r) => r.hover), hovertemplate: "%{hovertext}<extra></extra>", textposition: "none",
    };
  });
  return plot(node, traces, {
    barmode: "overlay", bargap: 0.35,
    height: height || Math.max(220, 70 + 26 * rows.length),
    xaxis: axis(xTitle, { rangemode: "tozero" }),
    yaxis: axis("", { autorange: "reversed", type: "category", ticks: "", showline: false }),
  });
}
