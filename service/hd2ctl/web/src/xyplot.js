// The XY path on a canvas: real, identified and reference, equal scales on both axes (a circle
// stays a circle), fitted to the window's data, with the current poses as arrowheads.

import { REAL, IDENT, REF, GREY, SECOND } from "./palette.js";

// drawn in this order: the real path on top, the identified one under it, the reference
// (dashed, wider) under both, so that where they agree all three still show
const TRACES = [
  { key: "ref", label: "reference", x: "x_r", y: "y_r", th: "th_r", color: REF, dash: [6, 4], width: 3 },
  { key: "ident", label: "identified", x: "x_h", y: "y_h", th: "th_h", color: IDENT, dash: [], width: 2.2 },
  { key: "real", label: "real", x: "x", y: "y", th: "th", color: REAL, dash: [], width: 1.2 },
];

function niceStep(span, target) {
  const raw = span / target;
  const p = 10 ** Math.floor(Math.log10(raw));
  const m = raw / p;
  return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
}

export class XYPlot {
  constructor(card, store) {
    this.store = store;
    this.tcol = store.col("t");
    this.traces = TRACES.map((t) => ({
      ...t, show: true, cx: store.col(t.x), cy: store.col(t.y), cth: store.col(t.th),
    }));
    const title = document.createElement("div");
    title.className = "u-title";
    title.textContent = "XY path (m)";
    card.appendChild(title);
    this.canvas = document.createElement("canvas");
    this.canvas.className = "xy-canvas";
    card.appendChild(this.canvas);
    const legend = document.createElement("div");
    legend.className = "xy-legend";
    for (const t of this.traces) {
      const b = document.createElement("button");
      b.type = "button";
      b.className = "xy-toggle";
      b.dataset.trace = t.key;
      b.setAttribute("aria-pressed", "true");
      b.innerHTML = `<span class="swatch" style="border-color:${t.color}"></span>${t.label}`;
      b.addEventListener("click", () => {
        t.show = !t.show;
        b.setAttribute("aria-pressed", String(t.show));
        this.draw(this.lastRange);
      });
      legend.appendChild(b);
    }
    card.appendChild(legend);
    this.ctx = this.canvas.getContext("2d");
    this.lastRange = null;
    this.frozen = null; // a copy of the window while paused
    // waypoint paths drawn over the traces: the one in force and the one being edited,
    // [[x, y], ...] in m (docs/dashboard.md, "Paths")
    this.paths = { active: [], draft: [] };
    this.view = null; // the last drawing's transform, for toWorld()
    this.resize();
  }

  /** Show a path: kind "active" (in force, grey) or "draft" (being edited, dashed purple). */
  setPath(kind, points) {
    this.paths[kind] = points || [];
    this.draw(this.lastRange);
  }

  /** The point (m) under a mouse event on the canvas, from the last drawing's transform. */
  toWorld(ev) {
    if (!this.view) return null;
    const rect = this.canvas.getBoundingClientRect();
    const { W, H, cx, cy, s } = this.view;
    const X = ((ev.clientX - rect.left) * W) / rect.width;
    const Y = ((ev.clientY - rect.top) * H) / rect.height;
    return [cx + (X - W / 2) / s, cy - (Y - H / 2) / s];
  }

  resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = this.canvas.clientWidth || 400;
    const h = this.canvas.clientHeight || 300;
    this.canvas.width = Math.round(w * dpr);
    this.canvas.height = Math.round(h * dpr);
    this.dpr = dpr;
    this.draw(this.lastRange);
  }

  pause(range) {
    const [i0, i1] = range;
    const st = this.store;
    this.frozen = this.traces.map((t) => [t.cx, t.cy, t.cth].map((c) => Float64Array.from(st.view(c, i0, i1))));
  }

  resume() {
    this.frozen = null;
  }

  /** Draw the rows [i0, i1) of the store (or the frozen copy while paused). */
  draw(range) {
    this.lastRange = range;
    const ctx = this.ctx;
    const { width: W, height: H } = this.canvas;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, W, H);
    let data;
    if (this.frozen) data = this.frozen;
    else if (range) data = this.traces.map((t) => [t.cx, t.cy, t.cth].map((c) => this.store.view(c, range[0], range[1])));
    else data = this.traces.map(() => [[], [], []]);
    let xmin = Infinity, xmax = -Infinity, ymin = Infinity, ymax = -Infinity;
    this.traces.forEach((t, k) => {
      if (!t.show) return;
      const [xs, ys] = data[k];
      for (let i = 0; i < xs.length; i++) {
        const x = xs[i], y = ys[i];
        if (x < xmin) xmin = x; if (x > xmax) xmax = x;
        if (y < ymin) ymin = y; if (y > ymax) ymax = y;
      }
    });
    for (const pts of [this.paths.active, this.paths.draft]) {
      for (const [x, y] of pts) {
        if (x < xmin) xmin = x; if (x > xmax) xmax = x;
        if (y < ymin) ymin = y; if (y > ymax) ymax = y;
      }
    }
    if (!Number.isFinite(xmin)) { xmin = -1; xmax = 1; ymin = -1; ymax = 1; }
    const pad = 28 * this.dpr;
    const span = Math.max(xmax - xmin, ymax - ymin, 1.0) * 1.1;
    const s = Math.max(1e-9, Math.min(W - 2 * pad, H - 2 * pad) / span);
    const cx = (xmin + xmax) / 2, cy = (ymin + ymax) / 2;
    const px = (x) => W / 2 + (x - cx) * s;
    const py = (y) => H / 2 - (y - cy) * s;
    this.view = { W, H, cx, cy, s };
    // grid and labels
    const step = niceStep(Math.max(W, H) / s, 8);
    ctx.lineWidth = 1;
    ctx.strokeStyle = "rgba(128,128,128,0.2)";
    ctx.fillStyle = getComputedStyle(this.canvas).color || "#888";
    ctx.font = `${11 * this.dpr}px system-ui, sans-serif`;
    ctx.beginPath();
    const xa = cx - W / 2 / s, xb = cx + W / 2 / s, ya = cy - H / 2 / s, yb = cy + H / 2 / s;
    for (let g = Math.ceil(xa / step) * step; g <= xb; g += step) { ctx.moveTo(px(g), 0); ctx.lineTo(px(g), H); }
    for (let g = Math.ceil(ya / step) * step; g <= yb; g += step) { ctx.moveTo(0, py(g)); ctx.lineTo(W, py(g)); }
    ctx.stroke();
    const decimals = Math.max(0, -Math.floor(Math.log10(step)));
    const label = (v) => (Math.abs(v) < step / 2 ? 0 : v).toFixed(decimals);
    ctx.textBaseline = "bottom";
    for (let g = Math.ceil(xa / step) * step; g <= xb; g += step) {
      const text = label(g);
      ctx.fillText(text, Math.min(px(g) + 2, W - ctx.measureText(text).width - 2), H - 2);
    }
    ctx.textBaseline = "top";
    for (let g = Math.ceil(ya / step) * step; g <= yb; g += step) ctx.fillText(label(g), 2, py(g) + 2);
    // waypoint paths under the traces
    this._drawPath(this.paths.active, GREY, [], px, py, false);
    this._drawPath(this.paths.draft, SECOND, [4, 4], px, py, true);
    // paths and poses
    this.traces.forEach((t, k) => {
      if (!t.show) return;
      const [xs, ys, ths] = data[k];
      const n = xs.length;
      if (n === 0) return;
      ctx.strokeStyle = t.color;
      ctx.lineWidth = t.width * this.dpr;
      ctx.setLineDash(t.dash.map((d) => d * this.dpr));
      ctx.beginPath();
      ctx.moveTo(px(xs[0]), py(ys[0]));
      for (let i = 1; i < n; i++) ctx.lineTo(px(xs[i]), py(ys[i]));
      ctx.stroke();
      ctx.setLineDash([]);
      const X = px(xs[n - 1]), Y = py(ys[n - 1]), th = ths[n - 1];
      const r = 9 * this.dpr;
      ctx.fillStyle = t.color;
      ctx.beginPath();
      ctx.moveTo(X + r * Math.cos(th), Y - r * Math.sin(th));
      ctx.lineTo(X + r * Math.cos(th + 2.5), Y - r * Math.sin(th + 2.5));
      ctx.lineTo(X + r * Math.cos(th - 2.5), Y - r * Math.sin(th - 2.5));
      ctx.closePath();
      ctx.globalAlpha = 0.8;
      ctx.fill();
      ctx.globalAlpha = 1;
    });
  }

  _drawPath(pts, color, dash, px, py, numbered) {
    if (!pts.length) return;
    const ctx = this.ctx;
    const d = this.dpr;
    ctx.strokeStyle = color;
    ctx.fillStyle = color;
    ctx.lineWidth = 1.5 * d;
    ctx.setLineDash(dash.map((v) => v * d));
    ctx.beginPath();
    ctx.moveTo(px(pts[0][0]), py(pts[0][1]));
    for (const [x, y] of pts.slice(1)) ctx.lineTo(px(x), py(y));
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.textBaseline = "bottom";
    pts.forEach(([x, y], i) => {
      ctx.beginPath();
      ctx.arc(px(x), py(y), 3.5 * d, 0, 2 * Math.PI);
      ctx.fill();
      if (numbered) ctx.fillText(String(i + 1), px(x) + 5 * d, py(y) - 3 * d);
    });
  }
}
