// Script-time statistics kept inside the page (read by the browser tests, shown in the footer).

export class Stats {
  constructor(capacity = 4096) {
    this.buf = new Float64Array(capacity);
    this.n = 0; // samples held
    this.total = 0; // samples ever
    this.sum = 0;
  }

  add(ms) {
    this.buf[this.total % this.buf.length] = ms;
    this.total++;
    this.sum += ms;
    if (this.n < this.buf.length) this.n++;
  }

  reset() {
    this.n = 0;
    this.total = 0;
    this.sum = 0;
  }

  /** {n, median, p95, max, mean} in ms over the samples held. */
  summary() {
    const a = Float64Array.from(this.buf.subarray(0, this.n)).sort();
    const q = (p) => (a.length ? a[Math.min(a.length - 1, Math.floor(p * a.length))] : NaN);
    return {
      n: a.length,
      median: q(0.5),
      p95: q(0.95),
      max: a.length ? a[a.length - 1] : NaN,
      mean: a.length ? a.reduce((s, v) => s + v, 0) / a.length : NaN,
    };
  }
}

export class PagePerf {
  constructor() {
    this.redraw = new Stats(); // one animation frame's chart updates and drawing
    this.ingest = new Stats(); // one WebSocket message: JSON.parse + decode + push
    this.longTasks = 0;
    this.longTaskMs = 0;
    this.flushCanvases = false; // benchmark switch: time the rasterisation with the redraw
    this.frames = 0; // animation frames seen (for the achieved frame rate)
    try {
      new PerformanceObserver((list) => {
        for (const e of list.getEntries()) {
          this.longTasks++;
          this.longTaskMs += e.duration;
        }
      }).observe({ type: "longtask", buffered: false });
    } catch {
      // no long-task API in this browser: counts stay 0
    }
  }

  reset() {
    this.redraw.reset();
    this.ingest.reset();
    this.longTasks = 0;
    this.longTaskMs = 0;
    this.frames = 0;
  }

  summary() {
    return {
      redraw: this.redraw.summary(),
      ingest: this.ingest.summary(),
      frames: this.frames,
      longTasks: this.longTasks,
      longTaskMs: this.longTaskMs,
    };
  }
}
