// The daemon's HTTP API (the README's examples, /openapi.json) as small async functions. Paths are relative to the page,
// so the page also works behind a reverse proxy that mounts snapd under a prefix.

const TOKEN_KEY = "snapd.apiToken";
const BASE = "api/v1/";

/** An answer with a 4xx/5xx status; `message` is the daemon's `error` (and `detail`) when it sent one. */
export class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

/** The API token kept for this browser tab only (sessionStorage), or "" when none was entered. */
export function getToken() {
  try {
    return sessionStorage.getItem(TOKEN_KEY) || "";
  } catch {
    return ""; // storage disabled: the token lives only as long as the input holds it
  }
}

export function setToken(token) {
  try {
    if (token) sessionStorage.setItem(TOKEN_KEY, token);
    else sessionStorage.removeItem(TOKEN_KEY);
  } catch {
    // storage disabled: nothing to keep
  }
}

async function errorOf(response) {
  let message = `${response.status} ${response.statusText}`;
  try {
    const body = await response.json();
    // `error` is a short code (conflict, unauthorized); `detail`, when it is text, says it for a person.
    if (body && typeof body.detail === "string" && body.detail) message = body.detail;
    else if (body && body.error) {
      message = body.detail ? `${body.error}: ${JSON.stringify(body.detail)}` : body.error;
    }
  } catch {
    // not JSON: keep the status line
  }
  return new ApiError(response.status, message);
}

/** GET a JSON resource; null on 404 (an optional resource such as the simulator's truth). */
export async function getJson(path) {
  const response = await fetch(BASE + path, { headers: { Accept: "application/json" }, cache: "no-store" });
  if (response.status === 404) return null;
  if (!response.ok) throw await errorOf(response);
  return response.json();
}

/** POST JSON with the bearer token when one is stored; throws ApiError (status 401: token needed). */
export async function postJson(path, body) {
  const headers = { Accept: "application/json", "Content-Type": "application/json" };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  const response = await fetch(BASE + path, { method: "POST", headers, body: JSON.stringify(body ?? {}) });
  if (!response.ok) throw await errorOf(response);
  const text = await response.text();
  return text ? JSON.parse(text) : null;
}

/** The list inside an answer that is either a bare list or {key: list}. */
export function listOf(body, key) {
  if (Array.isArray(body)) return body;
  if (body && Array.isArray(body[key])) return body[key];
  return [];
}

export const eventsUrl = BASE + "events";
