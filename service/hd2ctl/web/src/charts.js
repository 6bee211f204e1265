// The time-series charts (uPlot), their specs, and one redraw that feeds them all.
//
// Every chart reads its columns straight out of the ColumnStore as subarrays (no copies) and
// gets at most one setData per animation frame, inside u.batch() so uPlot draws right there
// (not in a later microtask) and the frame's cost is measurable around redraw().

import uPlot from "/vendor/uplot/uPlot.esm.js";
import { REAL, IDENT, REF, SECOND, THIRD, FOURTH, GREY } from "./palette.js";
import { LINK_STATES } from "./frames.js";

// Lines are 1 px wide: in a software-rasterised canvas (no GPU) a wider stroke costs several
// times more to draw than a 1 px one (docs/benchmarks.md, "Dashboard").
const ref = (label, col, extra = {}) => ({ label, col, stroke: REF, dash: [6, 4], ...extra });
const real = (label, col, extra = {}) => ({ label, col, stroke: REAL, ...extra });
const ident = (label, col, extra = {}) => ({ label, col, stroke: IDENT, ...extra });

/** What each chart shows: id (also the DOM id suffix), title, y axes, series. */
export const CHART_SPECS = [
  { id: "x", title: "x (m)", series: [ref("reference", "x_r"), ident("identified", "x_h"), real("real", "x")] },
  { id: "y", title: "y (m)", series: [ref("reference", "y_r"), ident("identified", "y_h"), real("real", "y")] },
  { id: "theta", title: "θ (rad)", series: [ref("reference", "th_r"), ident("identified", "th_h"), real("real", "th")] },
  { id: "v1", title: "v1, left sprocket speed (rad/s)", series: [ref("reference χ2,ref", "v1_r"), ident("identified", "v1_h"), real("real", "v1")] },
  { id: "v2", title: "v2, right sprocket speed (rad/s)", series: [ref("reference χ2,ref", "v2_r"), ident("identified", "v2_h"), real("real", "v2")] },
  { id: "i1", title: "i1, left motor current (A)", series: [ident("identified", "i1_h"), real("real", "i1")] },
  { id: "i2", title: "i2, right motor current (A)", series: [ident("identified", "i2_h"), real("real", "i2")] },
  { id: "u", title: "u, motor voltages (V)", series: [
    { label: "u1", col: "u1", stroke: REAL },
    { label: "u2", col: "u2", stroke: SECOND },
    { label: "saturated", col: "sat", stroke: THIRD, scale: "flag", width: 1 },
  ], axes: [{ label: "V" }, { scale: "flag", show: false }] },
  { id: "e_track", title: "tracking error (reference − state, one instant)", note: true, series: [
    { label: "ex (m)", col: "ex", stroke: REAL },
    { label: "ey (m)", col: "ey", stroke: SECOND },
    { label: "eθ (rad)", col: "eth", stroke: THIRD, scale: "rad" },
  ], axes: [{ label: "m" }, { scale: "rad", label: "rad", side: 1 }] },
  { id: "e_ident", title: "identification error (real − identified)", series: [
    { label: "x (m)", col: "ei_x", stroke: REAL },
    { label: "y (m)", col: "ei_y", stroke: SECOND },
    { label: "θ (rad)", col: "ei_th", stroke: THIRD },
    { label: "v1 (rad/s)", col: "ei_v1", stroke: IDENT, scale: "dyn" },
    { label: "v2 (rad/s)", col: "ei_v2", stroke: FOURTH, scale: "dyn" },
    { label: "i1 (A)", col: "ei_i1", stroke: REF, scale: "dyn" },
    { label: "i2 (A)", col: "ei_i2", stroke: GREY, scale: "dyn" },
  ], axes: [{ label: "pose" }, { scale: "dyn", label: "speed, current", side: 1 }] },
  { id: "link", title: "link", series: [
    { label: "RTT (ms)", col: "rtt", stroke: REAL },
    { label: "jitter (ms)", col: "jitter", stroke: SECOND },
    { label: "sample age (ms)", col: "age", stroke: GREY, show: false },
    { label: "loss down (%)", col: "loss_down", stroke: IDENT, scale: "pct" },
    { label: "loss up (%)", col: "loss_up", stroke: THIRD, scale: "pct" },
    { label: "state", col: "link", stroke: FOURTH, scale: "state", width: 1,
      value: (u, v) => (v == null ? "–" : LINK_STATES[v] || String(v)) },
  ], axes: [{ label: "ms" }, { scale: "pct", label: "%", side: 1 }, { scale: "state", show: false }],
    scales: { pct: { range: (u, lo, hi) => [0, Math.max(5, hi)] }, state: { range: [-0.2, 2.2] } } },
  { id: "loop", title: "loop", series: [
    { label: "lateness (ms)", col: "lateness", stroke: REAL },
    { label: "missed deadlines (total)", col: "missed", stroke: THIRD, scale: "count" },
  ], axes: [{ label: "ms" }, { scale: "count", label: "missed", side: 1 }] },
];

const fmt = (v) => {
  if (v == null || !Number.isFinite(v)) return "–";
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(2);
  return v.toFixed(a < 1 ? 4 : a < 100 ? 3 : 1);
};

/** An axis tick label: plain digits from 1e-3 to 1e6, else exponent notation. */
function tick(v) {
  const a = Math.abs(v);
  if (a >= 1e6) return v.toExponential(2);
  if (v !== 0 && a < 1e-3) return v.toExponential(1);
  return String(+v.toPrecision(6));
}

/** Auto range: uPlot's, but a flat series gets +-10 % (or +-1) instead of [0, 100]. */
function autoRange(u, lo, hi) {
  if (lo == null || hi == null) return [0, 1];
  if (lo === hi) {
    const d = Math.abs(lo) * 0.1 || 1;
    return [lo - d, hi + d];
  }
  return uPlot.rangeNum(lo, hi, 0.1, true);
}

function axisOpts(a) {
  return {
    scale: a.scale || "y",
    label: a.label,
    side: a.side ?? 3,
    show: a.show ?? true,
    size: 52,
    labelSize: 14,
    gap: 3,
    grid: { show: (a.side ?? 3) === 3, stroke: "rgba(128,128,128,0.18)", width: 1 },
    ticks: { show: false },
    values: (u, splits) => splits.map(tick),
    font: "11px system-ui, sans-serif",
    labelFont: "11px system-ui, sans-serif",
  };
}

export class ChartSet {
  /** @param {HTMLElement} grid container of the chart cards; @param store ColumnStore */
  constructor(grid, store, specs = CHART_SPECS) {
    this.store = store;
    this.windowS = 10;
    this.paused = false;
    this.shown = null; // [t0, t1] of the last redraw
    this.frozenEnd = null; // while paused: the end of the frozen window
    this.charts = new Map(); // id -> uPlot
    this.cols = new Map(); // id -> column indices (t first)
    this.tcol = store.col("t");
    // charts scrolled out of view are not fed (and not drawn) until they come back
    this.visible = new Set();
    this.onShow = () => {};
    this._observer = new IntersectionObserver((entries) => {
      for (const e of entries) {
        if (e.isIntersecting) this.visible.add(e.target.dataset.chart);
        else this.visible.delete(e.target.dataset.chart);
      }
      this.onShow();
    });
    for (const spec of specs) this._make(grid, spec);
  }

  _make(grid, spec) {
    const card = document.createElement("section");
    card.className = "card chart";
    card.id = `chart-${spec.id}`;
    card.dataset.chart = spec.id;
    grid.appendChild(card);
    this._observer.observe(card);
    if (spec.note) { // a line under the chart, set by the page (what the error is against)
      const note = document.createElement("p");
      note.className = "chart-note";
      note.id = `note-${spec.id}`;
      card.appendChild(note);
    }
    const body = document.createElement("div");
    body.className = "plot";
    card.appendChild(body);
    const scales = { x: { time: false }, y: { range: autoRange } };
    for (const sr of spec.series) if (sr.scale && !scales[sr.scale]) scales[sr.scale] = { range: autoRange };
    Object.assign(scales, spec.scales || {});
    const axes = [
      { ...axisOpts({ label: "t (s)" }), scale: "x", side: 2, size: 30, label: undefined,
        grid: { stroke: "rgba(128,128,128,0.18)", width: 1 }, values: undefined },
      ...(spec.axes || [{}]).map(axisOpts),
    ];
    const series = [
      { label: "t (s)", value: (u, v) => (v == null ? "–" : v.toFixed(2)) },
      ...spec.series.map((s) => ({
        label: s.label,
        scale: s.scale || "y",
        stroke: s.stroke,
        width: s.width ?? 1,
        dash: s.dash,
        show: s.show ?? true,
        points: { show: false },
        value: s.value || ((u, v) => fmt(v)),
      })),
    ];
    const opts = {
      title: spec.title,
      width: Math.max(200, body.clientWidth || 400),
      height: 190,
      pxAlign: false,
      scales,
      axes,
      series,
      legend: { live: true },
      cursor: { drag: { x: true, y: false, setScale: true } },
    };
    const empty = [new Float64Array(0), ...spec.series.map(() => new Float64Array(0))];
    const u = new uPlot(opts, empty, body);
    this.charts.set(spec.id, u);
    this.cols.set(spec.id, [this.tcol, ...spec.series.map((s) => this.store.col(s.col))]);
  }

  /**
   * Feed every visible chart (all of them with ``all``) the last windowS seconds, one
   * setData each. Returns the number of charts drawn.
   */
  redraw(all = false) {
    const st = this.store;
    if (st.length === 0) return 0;
    const tEnd = st.last(this.tcol);
    const t0 = tEnd - this.windowS;
    return this._feed(st.since(this.tcol, t0), t0, tEnd, all, false);
  }

  _feed([i0, i1], t0, t1, all, copy) {
    const st = this.store;
    this.shown = [t0, t1];
    let drawn = 0;
    for (const [id, u] of this.charts) {
      if (!all && !this.visible.has(id)) continue;
      drawn++;
      const cols = this.cols.get(id);
      const data = new Array(cols.length);
      for (let j = 0; j < cols.length; j++) {
        const v = st.view(cols[j], i0, i1);
        data[j] = copy ? Float64Array.from(v) : v;
      }
      u.batch(() => {
        u.setData(data, false);
        u.setScale("x", { min: t0, max: t1 });
      });
    }
    return drawn;
  }

  /**
   * Freeze every chart on the window that ends at tEnd (the newest row by default). Each
   * gets its own copy of the data: the live views alias the ring buffer, which keeps filling.
   */
  freeze(tEnd = this.store.last(this.tcol)) {
    this.paused = true;
    this.frozenEnd = tEnd;
    const t0 = tEnd - this.windowS;
    this._feed(this.store.between(this.tcol, t0, tEnd), t0, tEnd, true, true);
  }

  resume() {
    this.paused = false;
    this.frozenEnd = null;
  }

  clear() {
    for (const u of this.charts.values()) u.setData(u.data.map(() => new Float64Array(0)), true);
  }

  resize() {
    for (const u of this.charts.values()) {
      const w = u.root.parentElement.clientWidth;
      if (w > 0 && Math.abs(w - u.width) > 1) u.setSize({ width: w, height: u.height });
    }
  }
}
