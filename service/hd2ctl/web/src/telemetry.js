// The WebSocket telemetry client: /ws/telemetry?rate=HZ, reconnecting with exponential backoff.
//
// Messages: {"type":"hello", period_s, every, ...} once, then
// {"type":"frames", frames:[...], dropped:n}. onFrames gets each frames array as it arrives;
// onState gets "connecting" | "open" | "closed" with the delay before the next attempt.

export class TelemetryClient {
  constructor({ rate = 50, onHello, onFrames, onState, stats, minDelay = 250, maxDelay = 10000 }) {
    this.stats = stats; // optional Stats: script time per message
    this.rate = rate;
    this.onHello = onHello || (() => {});
    this.onFrames = onFrames || (() => {});
    this.onState = onState || (() => {});
    this.minDelay = minDelay;
    this.maxDelay = maxDelay;
    this.delay = minDelay;
    this.ws = null;
    this.timer = null;
    this.stopped = false;
    this.dropped = 0;
    this.messages = 0;
    this.reconnects = 0;
  }

  url() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    return `${proto}//${location.host}/ws/telemetry?rate=${this.rate}`;
  }

  start() {
    this.stopped = false;
    this._connect();
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    if (this.ws) this.ws.close();
  }

  _connect() {
    this.onState("connecting", 0);
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch {
      this._retry();
      return;
    }
    this.ws = ws;
    ws.onmessage = (ev) => {
      const t0 = performance.now();
      const msg = JSON.parse(ev.data);
      this.messages++;
      if (msg.type === "frames") {
        this.dropped = msg.dropped;
        this.onFrames(msg.frames);
      } else if (msg.type === "hello") {
        this.delay = this.minDelay; // a real answer: the next outage starts from the minimum
        this.onState("open", 0);
        this.onHello(msg);
      }
      if (this.stats) this.stats.add(performance.now() - t0);
    };
    ws.onclose = () => {
      if (this.ws === ws) this.ws = null;
      if (!this.stopped) this._retry();
    };
    ws.onerror = () => {}; // onclose follows and schedules the retry
  }

  _retry() {
    const delay = this.delay;
    this.delay = Math.min(this.maxDelay, this.delay * 2);
    this.reconnects++;
    this.onState("closed", delay);
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this._connect(), delay);
  }
}
