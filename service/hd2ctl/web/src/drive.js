// Teleoperation from the page: the WebSocket /ws/teleop, the keyboard and a gamepad
// (docs/dashboard.md, "Drive"; the protocol is docs/api.md, "Teleop").
//
// One page holds the teleop at a time. While this page holds it, it sends
// {"type":"drive","seq":n,"v":..,"omega":..} at the rate the service asks (hello.rate_hz),
// and at once on every key change; the service's dead-man brings the reference to zero when
// they stop coming. A hidden page or a closed socket stops the robot at once; a lost window
// focus (keys released where the page cannot see it) sends zero.

const KEYS = {
  ArrowUp: "up", KeyW: "up",
  ArrowDown: "down", KeyS: "down",
  ArrowLeft: "left", KeyA: "left",
  ArrowRight: "right", KeyD: "right",
};
// a key or a full stick asks this share of the limits; with Shift (or the gamepad's right
// bumper, button 5) all of it
export const NORMAL_SHARE = 0.4;
const DEADZONE = 0.15;

function typingIn(target) {
  const tag = target && target.tagName;
  return tag === "INPUT" || tag === "TEXTAREA" || tag === "SELECT" || (target && target.isContentEditable);
}

function stick(value) {
  const a = Math.abs(value);
  if (!Number.isFinite(value) || a < DEADZONE) return 0;
  return Math.sign(value) * Math.min(1, (a - DEADZONE) / (1 - DEADZONE));
}

export class TeleopClient {
  constructor({ name = "dashboard", getToken, onChange }) {
    this.name = name;
    this.getToken = getToken || (() => "");
    this.onChange = onChange || (() => {});
    this.ws = null;
    this.connected = false;
    this.session = null; // this page's name at the service ("dashboard#3")
    this.holder = null; // who drives (null: nobody)
    this.you = false; // this page drives
    this.lostTo = null; // who took the teleop from this page (until it takes it again)
    this.error = ""; // the service's last refusal
    this.rateHz = 20;
    this.timeoutS = 0.25;
    this.limits = { v_max: 0.8, omega_max: 2.0 };
    this.keys = new Set();
    this.shift = false;
    this.source = "none"; // "keys" | "gamepad" | "none": what the last command came from
    this.v = 0;
    this.omega = 0;
    this.seq = 0;
    this.sent = 0;
    this.ignoredKeys = 0; // drive keys pressed while this page did not hold the teleop
    this.timer = null;
    this.retry = null;
    this.hidden = document.visibilityState === "hidden";
  }

  start() {
    this._connect();
    document.addEventListener("keydown", (e) => this._key(e, true));
    document.addEventListener("keyup", (e) => this._key(e, false));
    window.addEventListener("blur", () => this._releaseKeys());
    document.addEventListener("visibilitychange", () => this._visibility());
  }

  url() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    return `${proto}//${location.host}/ws/teleop?name=${encodeURIComponent(this.name)}`;
  }

  _connect() {
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch {
      this._scheduleRetry();
      return;
    }
    this.ws = ws;
    ws.onmessage = (ev) => this._message(JSON.parse(ev.data));
    ws.onclose = () => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.connected = false;
      this.you = false; // the service released it when the socket closed
      this._stopTimer();
      this.onChange(this);
      this._scheduleRetry();
    };
    ws.onerror = () => {};
  }

  _scheduleRetry() {
    clearTimeout(this.retry);
    this.retry = setTimeout(() => this._connect(), 1000);
  }

  _send(msg) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) {
      this.ws.send(JSON.stringify(msg));
      return true;
    }
    return false;
  }

  _message(msg) {
    if (msg.type === "hello") {
      this.connected = true;
      this.session = msg.session;
      this.rateHz = msg.rate_hz;
      this.timeoutS = msg.timeout_s;
      this.limits = msg.limits;
      this.holder = msg.holder;
      this.you = msg.you;
    } else if (msg.type === "holder") {
      const had = this.you;
      this.holder = msg.holder;
      this.you = msg.you;
      if (this.you) {
        this.lostTo = null;
        this.error = "";
      }
      if (this.you && !had) this._startTimer();
      if (!this.you) this._stopTimer();
    } else if (msg.type === "lost") {
      this.lostTo = msg.by;
      this.you = false;
      this._stopTimer();
    } else if (msg.type === "error") {
      this.error = msg.msg;
    }
    this.onChange(this);
  }

  /** Take the teleop (takeover: from the page that holds it). */
  claim(takeover = false) {
    this.error = "";
    this._send({ type: "claim", token: this.getToken() || null, takeover });
  }

  /** Give the teleop up: the service stops the reference at once. */
  release() {
    this._releaseKeys();
    this._send({ type: "stop", reason: "released" });
  }

  _startTimer() {
    this._stopTimer();
    this.timer = setInterval(() => this._tick(), 1000 / this.rateHz);
    this._tick();
  }

  _stopTimer() {
    clearInterval(this.timer);
    this.timer = null;
  }

  /** The command the keys or the gamepad ask now: [v, omega, source]. */
  command() {
    const { v_max: vMax, omega_max: wMax } = this.limits;
    if (this.keys.size) {
      const share = this.shift ? 1 : NORMAL_SHARE;
      const fwd = (this.keys.has("up") ? 1 : 0) - (this.keys.has("down") ? 1 : 0);
      const turn = (this.keys.has("left") ? 1 : 0) - (this.keys.has("right") ? 1 : 0);
      return [fwd * share * vMax, turn * share * wMax, "keys"];
    }
    const pad = this._gamepad();
    if (pad) {
      const share = pad.buttons[5] && pad.buttons[5].pressed ? 1 : NORMAL_SHARE;
      const fwd = -stick(pad.axes[1] || 0);
      const turn = -stick(pad.axes[0] || 0);
      if (fwd || turn) return [fwd * share * vMax, turn * share * wMax, "gamepad"];
    }
    return [0, 0, "none"];
  }

  _gamepad() {
    if (!navigator.getGamepads) return null;
    for (const pad of navigator.getGamepads()) if (pad && pad.connected) return pad;
    return null;
  }

  _tick() {
    if (!this.you || this.hidden) return;
    const [v, omega, source] = this.command();
    // a JSON number keeps 4 decimals here: the service takes m/s and rad/s
    this.v = Math.round(v * 1e4) / 1e4;
    this.omega = Math.round(omega * 1e4) / 1e4;
    this.source = source;
    this.seq += 1;
    // t: when it was sent (s, this page's clock): the service drops a backlog of old ones
    const t = Math.round(performance.now()) / 1000;
    if (this._send({ type: "drive", seq: this.seq, v: this.v, omega: this.omega, t })) this.sent++;
    this.onChange(this);
  }

  _key(e, down) {
    if (e.key === "Shift") {
      this.shift = down;
      if (this.keys.size) this._tick();
      return;
    }
    if (down && e.code === "Space" && !typingIn(e.target) && this.you) {
      e.preventDefault();
      this._releaseKeys(); // brake: zero now
      return;
    }
    const key = KEYS[e.code];
    if (!key || typingIn(e.target) || e.ctrlKey || e.metaKey || e.altKey) return;
    this.shift = e.shiftKey;
    if (!this.you) {
      if (down && !e.repeat) {
        this.ignoredKeys++;
        this.onChange(this);
      }
      return;
    }
    e.preventDefault(); // the arrows would scroll the page
    const had = this.keys.has(key);
    if (down) this.keys.add(key);
    else this.keys.delete(key);
    if (had !== down) this._tick(); // at once, not at the next period
  }

  _releaseKeys() {
    const any = this.keys.size > 0;
    this.keys.clear();
    this.shift = false;
    if (any) this._tick();
  }

  _visibility() {
    this.hidden = document.visibilityState === "hidden";
    if (this.hidden) {
      this.keys.clear();
      if (this.you) this._send({ type: "stop", reason: "hidden" });
    } else if (this.you) {
      this._tick();
    }
    this.onChange(this);
  }
}
