// The service's JSON API as the page uses it: the token (kept in this tab's sessionStorage and sent
// as "Authorization: Bearer"), errors as ApiError with the server's {type, message, place}, jobs
// polled until they end, binary answers (frames) as object URLs.

const TOKEN_KEY = "nrp.workbench.token";

export function token() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

export class ApiError extends Error {
  constructor(status, error) {
    super(error.message || `HTTP ${status}`);
    this.status = status;
    this.type = error.type || "error";
    this.place = error.place || "";
    this.detail = error;
  }
}

// Listeners told when the server answers 401 (the page then asks for the token).
const unauthorized = new Set();
export function onUnauthorized(listener) {
  unauthorized.add(listener);
}

function headers(extra = {}) {
  const h = { ...extra };
  if (token()) h.Authorization = `Bearer ${token()}`;
  return h;
}

async function failure(response) {
  let error = { message: `${response.status} ${response.statusText}` };
  try {
    const body = await response.json();
    if (body && body.error) error = body.error;
  } catch (_) { /* not JSON */ }
  if (response.status === 401) unauthorized.forEach((f) => f(error));
  return new ApiError(response.status, error);
}

// GET (no body) or POST/PUT (a JSON body) a path of the API; the parsed JSON answer.
export async function api(path, { method, body, text } = {}) {
  const init = { method: method || (body !== undefined ? "POST" : "GET"), headers: headers() };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = typeof body === "string" ? body : JSON.stringify(body);
  }
  const response = await fetch(path, init);
  if (!response.ok) throw await failure(response);
  return text ? response.text() : response.json();
}

// A binary answer (an image) as an object URL the page can put in <img src>.
export async function blobURL(path) {
  const response = await fetch(path, { headers: headers() });
  if (!response.ok) throw await failure(response);
  return URL.createObjectURL(await response.blob());
}

const FINAL = new Set(["done", "failed", "cancelled", "interrupted"]);
export const isFinal = (job) => FINAL.has(job.state);

// Poll GET /v1/jobs/{id} until the job ends; onUpdate(job) after every answer. Returns the final
// job. Stops early (returning null) when signal.aborted is set.
export async function followJob(id, onUpdate, signal = { aborted: false }, interval = 400) {
  for (;;) {
    if (signal.aborted) return null;
    const job = await api(`/v1/jobs/${id}`);
    onUpdate(job);
    if (isFinal(job)) return job;
    await new Promise((resolve) => setTimeout(resolve, interval));
  }
}

// Which endpoints the server has ("/v1/runs", ...), from its OpenAPI description (open without token).
let paths = null;
export async function endpoints() {
  if (!paths) {
    const response = await fetch("/openapi.json");
    paths = response.ok ? new Set(Object.keys((await response.json()).paths || {})) : new Set();
  }
  return paths;
}
