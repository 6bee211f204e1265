// Form helpers: parse the editors' text, send, and put the API's 422 messages next to the
// field that caused them (detail[].loc -> the input whose data-loc is the longest prefix).

/** Remove every error shown in a form. */
export function clearErrors(form) {
  for (const el of form.querySelectorAll(".field-error")) el.textContent = "";
  for (const el of form.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
  const fe = form.querySelector(".form-error");
  if (fe) fe.textContent = "";
}

/** Show one message at the input with data-loc === loc, or at the form's .form-error. */
export function showError(form, loc, msg) {
  const input = loc ? form.querySelector(`[data-loc="${CSS.escape(loc)}"]`) : null;
  const slot = input ? form.querySelector(`.field-error[data-for="${CSS.escape(loc)}"]`) : null;
  if (input && slot) {
    input.setAttribute("aria-invalid", "true");
    slot.textContent = slot.textContent ? `${slot.textContent}; ${msg}` : msg;
    return;
  }
  const fe = form.querySelector(".form-error");
  if (fe) fe.textContent = fe.textContent ? `${fe.textContent}; ${msg}` : msg;
}

/**
 * Map FastAPI's detail list onto a form. loc is ["body", ...path]; the longest prefix of the
 * path that names an input wins (pydantic adds union-member names, list indices, ...).
 * ``rewrite(path, msg)`` may return [loc, msg] for special cases (the points textarea).
 */
export function showDetail(form, detail, rewrite) {
  for (const d of detail) {
    let path = (d.loc || []).slice(d.loc && d.loc[0] === "body" ? 1 : 0).map(String);
    let msg = d.msg || "invalid";
    if (rewrite) {
      const r = rewrite(path, msg);
      if (r) [path, msg] = [r[0].split("."), r[1]];
    }
    let placed = false;
    for (let n = path.length; n > 0 && !placed; n--) {
      const loc = path.slice(0, n).join(".");
      if (form.querySelector(`[data-loc="${CSS.escape(loc)}"]`)) {
        showError(form, loc, msg);
        placed = true;
      }
    }
    if (!placed) showError(form, null, path.length ? `${path.join(".")}: ${msg}` : msg);
  }
}

export class ParseError extends Error {
  constructor(loc, message) {
    super(message);
    this.loc = loc;
  }
}

/** A finite number from an input's text, or ParseError at that input. */
export function number(input) {
  const text = input.value.trim();
  const v = Number(text);
  if (text === "" || !Number.isFinite(v)) throw new ParseError(input.dataset.loc, "must be a number");
  return v;
}

/** "s" (s times the identity), "a b; c d" or "[[a, b], [c, d]]": a number or a 2x2 list. */
export function matrix(input) {
  const text = input.value.trim();
  if (text.startsWith("[")) {
    try {
      return JSON.parse(text);
    } catch {
      throw new ParseError(input.dataset.loc, "not valid JSON: write s, \"a b; c d\" or [[a, b], [c, d]]");
    }
  }
  const rows = text.split(/[;\n]/).map((r) => r.trim()).filter(Boolean);
  const nums = rows.map((r) => r.split(/[\s,]+/).map(Number));
  if (nums.length === 1 && nums[0].length === 1 && Number.isFinite(nums[0][0])) return nums[0][0];
  if (nums.length === 0 || nums.some((r) => r.some((v) => !Number.isFinite(v)))) {
    throw new ParseError(input.dataset.loc, "write a number s (s·I) or a 2x2 matrix \"a b; c d\"");
  }
  return nums; // the API checks the shape, the symmetry and the definiteness
}

/** A matrix for display: "s" when it is s·I, else "a b; c d". */
export function formatMatrix(m) {
  if (typeof m === "number") return String(m);
  if (Array.isArray(m) && m.length === 2 && m[0][1] === 0 && m[1][0] === 0 && m[0][0] === m[1][1]) {
    return String(m[0][0]);
  }
  return m.map((r) => r.join(" ")).join("; ");
}

/**
 * Piecewise-linear points from a textarea: one "t v omega" per line; blank lines and lines
 * starting with # are skipped. Returns {points, lines} where lines[i] is the textarea line
 * (1-based) of points[i], for error messages.
 */
export function points(textarea) {
  const pts = [];
  const lines = [];
  textarea.value.split("\n").forEach((raw, i) => {
    const line = raw.trim();
    if (!line || line.startsWith("#")) return;
    const vals = line.split(/[\s,]+/).map(Number);
    if (vals.length !== 3 || vals.some((v) => !Number.isFinite(v))) {
      throw new ParseError(textarea.dataset.loc, `line ${i + 1}: expected three numbers "t v omega"`);
    }
    pts.push(vals);
    lines.push(i + 1);
  });
  if (pts.length === 0) throw new ParseError(textarea.dataset.loc, "at least one line \"t v omega\"");
  return { points: pts, lines };
}

/**
 * Waypoints from a textarea: one "x y" or "x y heading" per line (m, m, rad); blank lines and
 * lines starting with # are skipped. Returns {points, lines} as points() does.
 */
export function pathPoints(textarea) {
  const pts = [];
  const lines = [];
  textarea.value.split("\n").forEach((raw, i) => {
    const line = raw.trim();
    if (!line || line.startsWith("#")) return;
    const vals = line.split(/[\s,]+/).map(Number);
    if (vals.length < 2 || vals.length > 3 || vals.some((v) => !Number.isFinite(v))) {
      throw new ParseError(textarea.dataset.loc, `line ${i + 1}: expected "x y" or "x y heading"`);
    }
    pts.push(vals);
    lines.push(i + 1);
  });
  if (pts.length === 0) throw new ParseError(textarea.dataset.loc, "at least one line \"x y\"");
  return { points: pts, lines };
}
