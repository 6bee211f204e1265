// Telemetry frames (docs/api.md, "Telemetry frame") to rows of numbers for the ColumnStore.
//
// State order: x, y, theta, v1, v2, i1, i2. "Real" is the tick's sample (frame.x); when the
// tick had none (frame.lost) or a value is null (NaN on the wire), the column holds its
// previous value, so charts invent no data (lost samples show in the link chart). A real
// column that has had no sample yet starts from x_used (the loop's value), other columns
// from 0.

export const LINK_STATES = ["ok", "degraded", "lost"];

const STATE = ["x", "y", "th", "v1", "v2", "i1", "i2"];

export const COLUMNS = [
  "t",
  ...STATE, // real
  ...STATE.map((s) => s + "_h"), // identified
  "x_r", "y_r", "th_r", "v_r", "w_r", // reference robot
  "v1_r", "v2_r", // chi2_ref: the speed references of the inner loop
  "u1", "u2", "sat",
  "ex", "ey", "eth",
  ...STATE.map((s) => "ei_" + s),
  "rtt", "jitter", "age", "loss_down", "loss_up", "link", "lost",
  "lateness", "missed",
];

export class FrameDecoder {
  constructor() {
    this.row = new Float64Array(COLUMNS.length); // also the held values
    this.seen = new Uint8Array(COLUMNS.length);
  }

  _put(i, v, scale = 1) {
    if (v === null || v === undefined || !Number.isFinite(v)) return; // hold
    this.row[i] = v * scale;
    this.seen[i] = 1;
  }

  _vec(start, values, n, scale = 1) {
    if (!values) return;
    for (let j = 0; j < n; j++) this._put(start + j, values[j], scale);
  }

  /** The row for one frame (a shared array: push it before decoding the next). */
  decode(f) {
    const r = this.row;
    r[0] = f.t;
    if (f.x) this._vec(1, f.x, 7);
    else if (!this.seen[1] && f.x_used) this._vec(1, f.x_used, 7);
    this._vec(8, f.xhat, 7);
    this._vec(15, f.ref, 5);
    this._vec(20, f.chi2_ref, 2);
    this._vec(22, f.u, 2);
    r[24] = f.saturated ? 1 : 0;
    this._vec(25, f.e_track, 3);
    this._vec(28, f.e_ident, 7);
    const link = f.link || {};
    this._put(35, link.rtt_s, 1e3);
    this._put(36, link.jitter_s, 1e3);
    this._put(37, link.age_s, 1e3);
    this._put(38, link.loss_down, 100);
    this._put(39, link.loss_up, 100);
    const ls = LINK_STATES.indexOf(String(link.state || "").toLowerCase());
    if (ls >= 0) r[40] = ls;
    r[41] = f.lost ? 1 : 0;
    const loop = f.loop || {};
    this._put(42, loop.lateness_s, 1e3);
    this._put(43, loop.missed);
    return r;
  }
}
