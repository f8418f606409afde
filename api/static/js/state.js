// What the workbench is working on -- the trace, the program, the run and optimisation jobs --
// kept in this tab's sessionStorage, so a page reload resumes where it was (running jobs go on
// in the server's worker pool and are followed again).

const KEY = "nrp.workbench.state";
const listeners = new Set();

function load() {
  try {
    return JSON.parse(sessionStorage.getItem(KEY) || "{}");
  } catch (_) {
    return {};
  }
}

export const state = load();

// Change some fields and tell the listeners: set({trace: "t-..."}).
export function set(changes) {
  Object.assign(state, changes);
  for (const [k, v] of Object.entries(changes)) if (v === null || v === undefined) delete state[k];
  sessionStorage.setItem(KEY, JSON.stringify(state));
  listeners.forEach((f) => f(state, changes));
}

export function subscribe(listener) {
  listeners.add(listener);
}
