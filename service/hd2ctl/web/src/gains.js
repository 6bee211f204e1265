// The gain editor, built from the controller registry (GET /api/controllers): the
// controller choice, and one form per gains block with an input per gain, its unit and its
// bounds. A controller registered on the server appears here without a change to the page.

const SYMBOLS = { k_theta: "k_θ", eta: "η" };

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "dataset") Object.assign(node.dataset, v);
    else node.setAttribute(k, v);
  }
  node.append(...children);
  return node;
}

function bounds(f) {
  const lo = f.low_closed ? "[" : "(";
  return f.matrix
    ? `a number s (s·I) or a 2×2 SPD matrix, eigenvalues ≤ ${f.high}`
    : `${lo}${f.low}, ${f.high}]${f.unit ? ` ${f.unit}` : ""}`;
}

/** One block's form: <details><summary>title</summary><form class="gains" ...>. */
function blockForm(block, open) {
  const form = el("form", {
    class: "gains",
    id: `form-${block.name}`,
    novalidate: "",
    dataset: { group: block.name },
  });
  if (block.fields.some((f) => f.matrix)) {
    form.append(el("p", { class: "hint" }, "P, R: a number s (s·I) or a 2×2 SPD matrix \"a b; c d\"."));
  }
  for (const f of block.fields) {
    const input = el("input", { name: f.name, spellcheck: "false", title: bounds(f) });
    if (f.matrix) input.dataset.kind = "matrix";
    else input.setAttribute("inputmode", "decimal");
    const label = SYMBOLS[f.name] || f.name;
    form.append(
      el("label", {}, `${label}${f.unit && !f.matrix ? ` (${f.unit})` : ""} `, input),
      el("span", { class: "field-error", dataset: { for: `${block.name}.${f.name}` } }),
    );
  }
  form.append(el("p", { class: "form-error" }), el("button", { type: "submit" }, "Apply"));
  const details = el("details", {}, el("summary", {}, block.title), form);
  details.open = open;
  return details;
}

/**
 * Fill the controller choice and build a form for every gains block: the identifier's (ekf)
 * into ``identifierSlot``, the others into ``slot`` (the first controller's own block open).
 * Returns the forms built.
 */
export function buildGainForms(registry, select, slot, identifierSlot) {
  select.replaceChildren(...registry.controllers.map((c) => new Option(c.title, c.name)));
  const first = registry.controllers.length ? registry.controllers[0].name : null;
  const forms = [];
  const blocks = [...registry.blocks].sort((a, b) => Number(a.shared) - Number(b.shared));
  for (const block of blocks) {
    const details = blockForm(block, block.name === first);
    (block.name === "ekf" ? identifierSlot : slot).append(details);
    forms.push(details.querySelector("form"));
  }
  return forms;
}
