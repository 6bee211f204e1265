// Ring buffers of typed arrays, one column per series, read as contiguous views.
//
// Each value is written twice, at h and at h + capacity, in a Float64Array of 2 x capacity:
// the newest n values in time order are then always the contiguous range
// [h + capacity - n, h + capacity), so a chart gets a zero-copy subarray instead of a copy.
// Views alias the buffer: they stay valid until the next push overwrites their oldest slot,
// so a caller that keeps data (a paused chart) must copy it (snapshot()).

export class ColumnStore {
  /** @param {string[]} names column names; @param {number} capacity rows kept */
  constructor(names, capacity) {
    this.capacity = capacity;
    this.names = names;
    this.index = new Map(names.map((n, i) => [n, i]));
    this.columns = names.map(() => new Float64Array(2 * capacity));
    this.head = 0; // next write slot, 0..capacity-1
    this.length = 0; // rows held, <= capacity
    this.pushed = 0; // rows ever pushed
  }

  clear() {
    this.head = 0;
    this.length = 0;
  }

  /** The column array for a name (throws on a typo: a chart must not silently plot zeros). */
  col(name) {
    const i = this.index.get(name);
    if (i === undefined) throw new Error(`no column ${name}`);
    return i;
  }

  /** Append one row; values[i] goes to column i. */
  push(values) {
    const h = this.head;
    const cap = this.capacity;
    const cols = this.columns;
    for (let i = 0; i < cols.length; i++) {
      const v = values[i];
      cols[i][h] = v;
      cols[i][h + cap] = v;
    }
    this.head = h + 1 === cap ? 0 : h + 1;
    if (this.length < cap) this.length++;
    this.pushed++;
  }

  /** Start (inclusive) and end (exclusive) offsets of all rows in the doubled buffer. */
  range() {
    const end = this.head + this.capacity;
    return [end - this.length, end];
  }

  /** The newest value of a column (NaN when empty). */
  last(i) {
    if (this.length === 0) return NaN;
    return this.columns[i][this.head + this.capacity - 1];
  }

  /** The first offset whose time (column tcol, non-decreasing) is >= t, or the end. */
  lowerBound(tcol, t) {
    let [lo, hi] = this.range();
    const col = this.columns[tcol];
    while (lo < hi) {
      const mid = (lo + hi) >>> 1;
      if (col[mid] < t) lo = mid + 1; else hi = mid;
    }
    return lo;
  }

  /** Offsets [i0, i1) of the rows with t >= t0 (to the newest). */
  since(tcol, t0) {
    return [this.lowerBound(tcol, t0), this.range()[1]];
  }

  /** Offsets [i0, i1) of the rows with t0 <= t <= t1. */
  between(tcol, t0, t1) {
    const i0 = this.lowerBound(tcol, t0);
    let i1 = this.lowerBound(tcol, t1);
    const [, end] = this.range();
    const col = this.columns[tcol];
    while (i1 < end && col[i1] <= t1) i1++; // include the rows at exactly t1
    return [i0, Math.max(i0, i1)];
  }

  /** A zero-copy view of column i over [i0, i1). */
  view(i, i0, i1) {
    return this.columns[i].subarray(i0, i1);
  }
}
