// The REST API: JSON in and out, the bearer token from sessionStorage, errors as ApiError.

const TOKEN_KEY = "hd2ctl.token";

export class ApiError extends Error {
  /** @param {number} status @param {string} message @param {Array|undefined} detail */
  constructor(status, message, detail) {
    super(message);
    this.status = status;
    this.detail = detail; // FastAPI's 422 list: [{loc, msg, type}]
  }
}

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) sessionStorage.setItem(TOKEN_KEY, token);
  else sessionStorage.removeItem(TOKEN_KEY);
}

/** Listeners told when the API answers 401 (the page then shows the token field). */
export const onUnauthorized = new Set();

export async function api(method, path, body) {
  const headers = { Accept: "application/json" };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let res;
  try {
    res = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      cache: "no-store",
    });
  } catch (err) {
    throw new ApiError(0, `the service did not answer (${err.message})`);
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch { data = text; }
  }
  if (!res.ok) {
    if (res.status === 401) for (const cb of onUnauthorized) cb();
    const detail = data && typeof data === "object" ? data.detail : undefined;
    const message = Array.isArray(detail)
      ? detail.map((d) => `${(d.loc || []).slice(1).join(".") || "body"}: ${d.msg}`).join("; ")
      : (typeof detail === "string" ? detail : `HTTP ${res.status}`);
    throw new ApiError(res.status, message, Array.isArray(detail) ? detail : undefined);
  }
  return data;
}

export const get = (path) => api("GET", path);
export const put = (path, body) => api("PUT", path, body);
export const post = (path, body) => api("POST", path, body);
