// The JSON API, called with the token kept in this tab's session storage.
const TOKEN_KEY = "bodycomp.token";

/** The service root: the dashboard lives at <root>/dashboard/, the API at <root>/v1/. */
export const API_ROOT = new URL("../", document.baseURI);

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(token) {
  sessionStorage.setItem(TOKEN_KEY, token);
}

export function clearToken() {
  sessionStorage.removeItem(TOKEN_KEY);
}

/** A failed request: ``problem`` is the RFC 9457 document when the API sent one. */
export class ApiError extends Error {
  constructor(status, problem) {
    super(problem?.detail || problem?.title || `The request failed (HTTP ${status}).`);
    this.name = "ApiError";
    this.status = status;
    this.problem = problem ?? null;
  }
}

/**
 * Call the API and return the parsed JSON (``null`` for an empty body).
 * A 401 while signed in fires ``auth-lost`` on window, so the app can ask for a token again.
 */
export async function api(path, { method = "GET", body, headers = {}, token = getToken() } = {}) {
  const init = { method, headers: { Accept: "application/json", ...headers } };
  if (token) init.headers.Authorization = `Bearer ${token}`;
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let response;
  try {
    response = await fetch(new URL(path.replace(/^\//, ""), API_ROOT), init);
  } catch {
    throw new ApiError(0, { title: "Network error", detail: "The service could not be reached." });
  }
  const type = response.headers.get("Content-Type") || "";
  const data = type.includes("json") ? await response.json() : null;
  if (!response.ok) {
    if (response.status === 401 && token && token === getToken()) {
      window.dispatchEvent(new CustomEvent("auth-lost"));
    }
    throw new ApiError(response.status, data);
  }
  return data;
}

/** The largest page of a subject's history the API serves (days, estimates, ...). */
export const HISTORY_PAGE = 1000;

/** Every item of a paginated list (``{items, total, limit, offset}``). */
export async function listAll(path, pageSize = 100) {
  // the server may cap ``limit`` lower than asked: step by what each page holds
  const items = [];
  const sep = path.includes("?") ? "&" : "?";
  for (;;) {
    const page = await api(`${path}${sep}limit=${pageSize}&offset=${items.length}`);
    items.push(...page.items);
    if (page.items.length === 0 || items.length >= page.total) return items;
  }
}

/** Run ``task`` over ``items`` with at most ``limit`` requests in flight. */
export async function eachLimited(items, limit, task) {
  let next = 0;
  async function worker() {
    while (next < items.length) {
      const index = next++;
      await task(items[index], index);
    }
  }
  await Promise.all(Array.from({ length: Math.min(limit, items.length) }, worker));
}

/** A random Idempotency-Key (works outside secure contexts, unlike randomUUID). */
export function idempotencyKey() {
  const bytes = crypto.getRandomValues(new Uint8Array(16));
  return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}
