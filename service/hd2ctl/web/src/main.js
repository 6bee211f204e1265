// The dashboard: telemetry in, charts out, forms to the REST API (docs/dashboard.md).
//
// Data path: WebSocket message -> FrameDecoder -> ColumnStore (typed-array rings) and a
// "dirty" flag; one requestAnimationFrame loop redraws every chart from the store at most
// once per frame, and only when new data came in (and the view is not paused).

import { api, get, post, put, ApiError, getToken, setToken, onUnauthorized } from "./api.js";
import { ChartSet } from "./charts.js";
import { TeleopClient } from "./drive.js";
import { COLUMNS, FrameDecoder } from "./frames.js";
import {
  clearErrors, formatMatrix, matrix, number, ParseError, pathPoints, points, showDetail, showError,
} from "./forms.js";
import { buildGainForms } from "./gains.js";
import { PagePerf } from "./perf.js";
import { ColumnStore } from "./ring.js";
import { TelemetryClient } from "./telemetry.js";
import { XYPlot } from "./xyplot.js";

const RATE_HZ = 50;
// At most this many redraws a second: smooth enough for telemetry, and on a small laptop that
// also runs the service (software-rasterised canvases) it leaves the CPU to the control loop.
const MAX_REDRAW_HZ = 30;
const CAPACITY = 4096; // rows: 60 s at 50 Hz (3000) with room to spare

const $ = (sel) => document.querySelector(sel);

// --- data -----------------------------------------------------------------------------------
const store = new ColumnStore(COLUMNS, CAPACITY);
const decoder = new FrameDecoder();
const perf = new PagePerf();
const charts = new ChartSet($("#charts"), store);
const xy = new XYPlot($("#chart-xy"), store);
let dirty = false; // new rows since the last redraw
let badgesDue = false; // a new frame for the badges (updated even while paused)
let lastFrame = null;
charts.onShow = () => { dirty = true; }; // a chart scrolled into view: draw it now

function ingest(frames) {
  const tcol = 0;
  for (const f of frames) {
    if (store.length && f.t < store.last(tcol)) { // time went back: the service restarted
      store.clear();
      decoder.seen.fill(0);
    }
    store.push(decoder.decode(f));
    lastFrame = f;
  }
  dirty = true;
  badgesDue = true;
}

const telemetry = new TelemetryClient({
  rate: RATE_HZ,
  onFrames: ingest,
  stats: perf.ingest,
  onHello: () => refreshAll(),
  onState: (state, delay) => {
    const b = $("#conn-badge");
    b.dataset.conn = state;
    b.textContent = state === "open" ? "live"
      : state === "connecting" ? "connecting…"
        : `disconnected, retry in ${(delay / 1000).toFixed(1)} s`;
  },
});

// --- one redraw loop ------------------------------------------------------------------------
function redraw() {
  if (!dirty || charts.paused) return;
  dirty = false;
  const t0 = performance.now();
  perf.chartsDrawn = charts.redraw();
  xy.draw(store.since(0, store.last(0) - charts.windowS));
  if (perf.flushCanvases) flushCanvases(); // benchmark only: rasterise now, inside the timing
  perf.redraw.add(performance.now() - t0);
}

// Chromium records canvas 2D calls and rasterises them later, when the frame is committed;
// reading one pixel back forces that work to happen here (docs/benchmarks.md, "Dashboard").
function flushCanvases() {
  for (const u of charts.charts.values()) u.ctx.getImageData(0, 0, 1, 1);
  xy.ctx.getImageData(0, 0, 1, 1);
}

let resizeDue = false;
let lastRedraw = -Infinity;
function loop(now) {
  requestAnimationFrame(loop);
  if (resizeDue) {
    resizeDue = false;
    charts.resize();
    xy.resize();
  }
  perf.frames++;
  if (badgesDue) {
    badgesDue = false;
    updateFrameBadges();
  }
  // (4 ms of slack: animation frames come every 16.7 ms, give or take)
  if (now - lastRedraw < 1000 / MAX_REDRAW_HZ - 4) return;
  if (dirty && !charts.paused) lastRedraw = now;
  redraw();
}

new ResizeObserver(() => { resizeDue = true; }).observe($("#charts"));

// --- badges ---------------------------------------------------------------------------------
/** What the frames' e_track is measured against (docs/method.md §6.6), from t_used: the
 * instant of the state the controller acted on, in s from the tick (null: not placed). */
function trackingBasis(tUsed) {
  if (tUsed == null || !Number.isFinite(tUsed)) {
    return "against the newest sample and the reference of now (no time alignment)";
  }
  const ms = Math.round(tUsed * 1e3);
  if (ms > 0) {
    return `state advanced to the command's action instant and the reference there (+${ms} ms)`;
  }
  return `newest sample and the reference of its instant (${ms} ms)`;
}

let shownState = "";
function setStateBadge(state) {
  if (state === shownState) return;
  shownState = state;
  const b = $("#state-badge");
  b.dataset.state = state;
  b.textContent = state || "state …";
}

let shownLink = "";
let linkShownAt = 0;
function updateFrameBadges() {
  const f = lastFrame;
  if (!f) return;
  setStateBadge(f.state);
  const link = f.link || {};
  const state = String(link.state || "").toLowerCase();
  const b = $("#link-badge");
  const now = performance.now();
  // the state at once; the RTT figure at most 4 times a second (it changes every frame)
  if (state !== b.dataset.link || now - linkShownAt > 250) {
    const rtt = link.rtt_s == null ? "–" : `${(link.rtt_s * 1e3).toFixed(1)} ms`;
    const text = `link ${state || "?"} · RTT ${rtt}`;
    if (text !== shownLink) {
      shownLink = text;
      b.dataset.link = state;
      b.textContent = text;
    }
    linkShownAt = now;
  }
  const c = $("#controller-badge");
  if (c.textContent !== f.controller) c.textContent = f.controller;
  const note = $("#note-e_track");
  const basis = trackingBasis(f.t_used);
  if (note && note.textContent !== basis) note.textContent = basis;
}

async function pollStatus() {
  try {
    const s = await get("/api/status");
    if (!telemetry.ws) setStateBadge(s.state); // else the frames keep it (they are newer)
    $("#state-reason").textContent = s.reason ? `(${s.reason})` : "";
    if (!telemetry.ws) {
      const b = $("#link-badge");
      b.dataset.link = String(s.link_state || "").toLowerCase();
      b.textContent = `link ${s.link_state}`;
    }
    $("#controller-badge").textContent = s.controller;
    if (JSON.stringify(s.teleop) !== JSON.stringify(deadMan)) {
      deadMan = s.teleop || null;
      showDrive();
    }
    followRecorder(s.recording, s.recording_id);
    showFoxgloveLive(s.foxglove_url);
    const v = $("#viewer-link");
    if (s.viewer_url) {
      const port = new URL(s.viewer_url).port;
      v.href = `${location.protocol}//${location.hostname}:${port}/`;
      v.hidden = false;
    } else {
      v.hidden = true;
    }
  } catch {
    // the connection badge already says the service is away
  }
}

// --- messages -------------------------------------------------------------------------------
let toastTimer = null;
function toast(text, kind = "info") {
  const t = $("#toast");
  t.textContent = text;
  t.dataset.kind = kind;
  t.classList.add("shown");
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => t.classList.remove("shown"), kind === "error" ? 8000 : 3000);
}

/** Run an API call for a button or form; errors become a message (and field errors). */
async function act(label, fn, form) {
  if (form) clearErrors(form);
  try {
    const r = await fn();
    toast(`${label}: done`);
    pollStatus();
    return r;
  } catch (err) {
    if (err instanceof ParseError && form) {
      showError(form, err.loc, err.message);
      toast(`${label}: fix the marked field`, "error");
    } else if (err instanceof ApiError && err.status === 422 && err.detail && form) {
      showDetail(form, err.detail, form.rewriteLoc);
      toast(`${label}: rejected (see the marked field)`, "error");
    } else if (err instanceof ApiError && err.status === 401) {
      toast(`${label}: a token is needed`, "error");
    } else {
      if (form) showError(form, null, err.message);
      toast(`${label}: ${err.message}`, "error");
    }
    return undefined;
  }
}

// --- run control ----------------------------------------------------------------------------
async function estop() {
  try {
    await post("/api/estop");
    toast("E-STOP sent: zero volts", "error");
  } catch (err) {
    toast(`E-STOP FAILED: ${err.message}`, "error");
  }
  pollStatus();
}

$("#estop").addEventListener("click", estop);
document.addEventListener("keydown", (e) => {
  if (e.key === "Escape") estop();
});
$("#btn-start").addEventListener("click", () => act("start", () => post("/api/run", { action: "start" })));
$("#btn-stop").addEventListener("click", () => act("stop", () => post("/api/run", { action: "stop" })));
$("#btn-reset").addEventListener("click", () => act("reset", () => post("/api/estop/reset")));
$("#btn-reset-identifier").addEventListener("click",
  () => act("reset identifier", () => post("/api/run", { action: "reset_identifier" })));

// --- view controls --------------------------------------------------------------------------
$("#window-select").addEventListener("change", (e) => {
  charts.windowS = Number(e.target.value);
  dirty = true;
  if (charts.paused) pauseView(charts.frozenEnd ?? store.last(0)); // ending where it froze
});

function pauseView(tEnd = store.last(0)) {
  if (store.length === 0) { // nothing to freeze yet: just stop drawing
    charts.paused = true;
    return;
  }
  xy.pause(store.between(0, tEnd - charts.windowS, tEnd));
  charts.freeze(tEnd);
}

$("#btn-pause").addEventListener("click", (e) => {
  const b = e.currentTarget;
  if (charts.paused) {
    charts.resume();
    xy.resume();
    dirty = true;
    b.textContent = "Pause";
    b.setAttribute("aria-pressed", "false");
  } else {
    pauseView();
    b.textContent = "Resume";
    b.setAttribute("aria-pressed", "true");
  }
});

// --- reference editor -----------------------------------------------------------------------
const refForm = $("#reference-form");
let pointLines = [];

function refMode() {
  return refForm.querySelector("input[name=mode]:checked").value;
}

function showRefMode() {
  const mode = refMode();
  for (const fs of refForm.querySelectorAll("fieldset[data-mode]")) fs.hidden = fs.dataset.mode !== mode;
}
for (const r of refForm.querySelectorAll("input[name=mode]")) r.addEventListener("change", showRefMode);

// points[i][j] errors name the textarea, with the textarea's line number
refForm.rewriteLoc = (path, msg) => {
  const isPath = refMode() === "path";
  const field = isPath ? "path_points" : "points";
  if (path[0] === "points" && path.length > 1) {
    const i = Number(path[1]);
    const line = pointLines[i] ?? i + 1;
    const what = (isPath ? ["x", "y", "heading"] : ["t", "v", "ω"])[Number(path[2])] || "";
    return [field, `line ${line}${what ? ` (${what})` : ""}: ${msg}`];
  }
  if (path[0] === "points") return [field, msg];
  return null;
};

function referenceBody() {
  const mode = refMode();
  const f = refForm.elements;
  if (mode === "constant") return { mode, v: number(f.v), omega: number(f.omega) };
  if (mode === "profile") return { mode, profile: f.profile.value };
  if (mode === "path") {
    const { points: pts, lines } = pathPoints(f.path_points);
    pointLines = lines;
    return { mode, points: pts, speed: number(f.speed), lookahead: number(f.lookahead), loop: f.loop.checked };
  }
  const { points: pts, lines } = points(f.points);
  pointLines = lines;
  return { mode, points: pts };
}

// --- paths on the XY chart --------------------------------------------------------------------
/** The waypoints of the path editor as [[x, y], ...], the lines that do not parse left out. */
function draftPoints() {
  const out = [];
  for (const raw of refForm.elements.path_points.value.split("\n")) {
    const vals = raw.trim().split(/[\s,]+/).map(Number);
    if (vals.length >= 2 && vals.length <= 3 && vals.every(Number.isFinite)) out.push([vals[0], vals[1]]);
  }
  return out;
}

function showDraft() {
  xy.setPath("draft", refMode() === "path" ? draftPoints() : []);
}

refForm.elements.path_points.addEventListener("input", showDraft);
for (const r of refForm.querySelectorAll("input[name=mode]")) r.addEventListener("change", showDraft);

const clickButton = $("#btn-path-click");
function setClickAdding(on) {
  clickButton.setAttribute("aria-pressed", String(on));
  xy.canvas.classList.toggle("adding", on);
}
clickButton.addEventListener("click", () => setClickAdding(clickButton.getAttribute("aria-pressed") !== "true"));
$("#btn-path-clear").addEventListener("click", () => {
  refForm.elements.path_points.value = "";
  showDraft();
});
xy.canvas.addEventListener("click", (ev) => {
  if (clickButton.getAttribute("aria-pressed") !== "true") return;
  const p = xy.toWorld(ev);
  if (!p) return;
  const ta = refForm.elements.path_points;
  const line = `${p[0].toFixed(3)} ${p[1].toFixed(3)}`;
  ta.value = ta.value.trim() ? `${ta.value.replace(/\s+$/, "")}\n${line}` : line;
  showDraft();
});

function showReference(r) {
  let text = `in force: ${r.mode}`;
  if (r.mode === "constant") text += ` v = ${r.v} m/s, ω = ${r.omega} rad/s`;
  if (r.mode === "profile") text += ` "${r.profile}"`;
  if (r.mode === "piecewise_linear") text += `, ${r.points.length} points`;
  if (r.mode === "path" && r.path) {
    text += `, ${r.path.points.length} points at ${r.path.speed} m/s${r.path.loop ? ", loop" : ""}`;
  }
  referenceMode = r.mode;
  const active = r.mode === "path" && r.path ? r.path.points.map((p) => [p[0], p[1]]) : [];
  if (JSON.stringify(active) !== JSON.stringify(xy.paths.active)) xy.setPath("active", active);
  showDrive();
  if (r.limits) text += ` (limits |v| ≤ ${r.limits.v_max}, |ω| ≤ ${r.limits.omega_max})`;
  const el = $("#reference-current");
  if (el.textContent !== text) el.textContent = text;
}

async function pollSettings() { // what another client may have changed
  try {
    showReference(await get("/api/reference"));
    showGains(await get("/api/gains"));
  } catch {
    // the connection badge says why
  }
}

refForm.addEventListener("submit", async (e) => {
  e.preventDefault();
  const r = await act("reference", () => put("/api/reference", referenceBody()), refForm);
  if (r) showReference(r);
});

async function loadProfiles() {
  // the schema lists the profiles: the enum of the profile variant's "profile"
  let names = [];
  try {
    const spec = await get("/openapi.json");
    names = spec.components.schemas.ProfileReference.properties.profile.enum || [];
  } catch {
    // leave the list empty; the API's 422 then says what it accepts
  }
  const sel = refForm.elements.profile;
  sel.replaceChildren(...names.map((n) => new Option(n, n)));
}

async function loadReference() {
  try {
    const r = await get("/api/reference");
    const f = refForm.elements;
    refForm.querySelector(`input[name=mode][value="${r.mode}"]`).checked = true;
    f.v.value = r.v;
    f.omega.value = r.omega;
    if (r.profile) f.profile.value = r.profile;
    if (r.points && r.points.length) f.points.value = r.points.map((p) => p.join(" ")).join("\n");
    if (r.path) {
      f.path_points.value = r.path.points.map((p) => p.join(" ")).join("\n");
      f.speed.value = r.path.speed;
      f.lookahead.value = r.path.lookahead;
      f.loop.checked = r.path.loop;
    }
    showRefMode();
    showDraft();
    showReference(r);
  } catch {
    // shown again on the next hello
  }
}

// --- gains ----------------------------------------------------------------------------------
// the forms of the gains blocks come from the registry (GET /api/controllers, src/gains.js)
function wireGainForm(form) {
  const group = form.dataset.group;
  if (group !== "controller" && group !== "delay") {
    for (const el of form.querySelectorAll("[name]")) el.dataset.loc = `${group}.${el.name}`;
  }
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const r = await act(group.replace("_", " "), () => put("/api/gains", gainsBody(form)), form);
    if (r) showGains(r, form);
  });
  // An input the user has typed into keeps its text until its form is applied: the periodic
  // refresh from GET /api/gains (another client may change them) only updates the others.
  for (const el of form.querySelectorAll("[name]")) {
    el.addEventListener("input", () => { el.dataset.edited = "1"; });
  }
}
for (const form of document.querySelectorAll("form.gains")) wireGainForm(form);

async function loadControllers() {
  try {
    const registry = await get("/api/controllers");
    const forms = buildGainForms(
      registry, $("#form-controller").elements.controller, $("#gain-blocks"), $("#gain-blocks-identifier"),
    );
    for (const form of forms) wireGainForm(form);
  } catch (err) {
    $("#form-controller .form-error").textContent = `could not read the controllers: ${err.message}`;
  }
}

function gainsBody(form) {
  const group = form.dataset.group;
  const f = form.elements;
  if (group === "controller") return { controller: f.controller.value };
  if (group === "delay") return { delay: number(f.delay) };
  const body = {};
  for (const el of form.querySelectorAll("input[name]")) {
    body[el.name] = el.dataset.kind === "matrix" ? matrix(el) : number(el);
  }
  return { [group]: body };
}

function showGains(g, appliedForm = null) {
  if (appliedForm) for (const el of appliedForm.querySelectorAll("[name]")) delete el.dataset.edited;
  for (const el of document.querySelectorAll("form.gains [name]")) {
    if (el.dataset.edited) continue;
    const group = el.form.dataset.group;
    const v = group === "controller" || group === "delay" ? g[group] : g[group] && g[group][el.name];
    if (v === undefined || v === null) continue;
    const text = el.dataset.kind === "matrix" ? formatMatrix(v) : String(v);
    if (el.value !== text && document.activeElement !== el) el.value = text;
  }
}

async function loadGains() {
  try {
    showGains(await get("/api/gains"));
  } catch {
    // shown again on the next hello
  }
}

// --- recordings -----------------------------------------------------------------------------
let recordings = [];
function showRecording() {
  const id = $("#recording-select").value;
  const rec = recordings.find((r) => r.id === id);
  const mcap = $("#dl-mcap");
  const csv = $("#dl-csv");
  mcap.hidden = csv.hidden = !rec;
  if (!rec) return;
  const base = `/api/recordings/${encodeURIComponent(rec.id)}`;
  mcap.href = base;
  csv.href = `${base}?format=csv`;
  const parts = [];
  if (rec.started_at) parts.push(`started ${rec.started_at}`);
  if (rec.size_bytes != null) parts.push(`${(rec.size_bytes / 1e6).toFixed(2)} MB`);
  if (rec.tick_count != null) parts.push(`${rec.tick_count} ticks`);
  if (rec.recording) parts.push("recording now");
  else if (rec.complete === false) parts.push("cut short (readable up to where it stopped)");
  $("#recording-info").textContent = parts.join(", ");
}

let recordingPicked = ""; // a recording the user chose: kept while it is listed
let recordingOff = false; // GET /api/status's recording is null: recording is off
async function loadRecordings() {
  lastListed = Date.now();
  try {
    recordings = await get("/api/recordings");
  } catch (err) {
    recordings = [];
    $("#recording-info").textContent = `could not list: ${err.message}`;
  }
  const sel = $("#recording-select");
  if (!Array.isArray(recordings) || recordings.length === 0) {
    recordings = [];
    sel.replaceChildren(new Option("no recordings yet", ""));
    sel.disabled = true;
    $("#recording-info").textContent = recordingOff
      ? "Recording is off (service.record = false)."
      : "Nothing recorded yet: a run is recorded from its start.";
    showRecording();
    return;
  }
  // the API lists the newest first
  sel.replaceChildren(...recordings.map((r, i) => new Option(i === 0 ? `${r.id} (latest)` : r.id, r.id)));
  sel.disabled = false;
  const kept = recordings.some((r) => r.id === recordingPicked);
  sel.value = kept ? recordingPicked : recordings[0].id;
  showRecording();
}
$("#recording-select").addEventListener("change", () => {
  const sel = $("#recording-select");
  recordingPicked = sel.selectedIndex > 0 ? sel.value : ""; // the latest: follow the runs
  showRecording();
});
$("#btn-recordings").addEventListener("click", loadRecordings);

let foxgloveShown;
function showFoxgloveLive(url) {
  if (url === foxgloveShown) return;
  foxgloveShown = url;
  const li = $("#foxglove-live");
  if (!url) {
    li.textContent = "Live: set service.foxglove_port, then Open connection, Foxglove WebSocket, ws://this-host:port.";
    return;
  }
  const port = new URL(url).port;
  li.textContent = `Live: Open connection, Foxglove WebSocket, ws://${location.hostname}:${port}`;
}

// The card follows the runs by itself: the list is read again when the status names another
// recording (a run starts, is split, stops, fails), every 2 s while one is being written (its
// size), and for 5 s after a change (the file gets its footer just after the run leaves it).
let recorderSeen = null;
let recorderChanged = 0;
let lastListed = 0;
function followRecorder(health, recordingId) {
  recordingOff = health == null;
  const w = $("#recording-warning");
  const failed = health != null && health.state === "failed";
  w.hidden = !failed;
  if (failed) w.textContent = `Recording failed: ${health.error || "see the service log"}`;
  const key = health == null ? "off" : `${recordingId}|${health.state}|${health.splits}|${health.removed}`;
  const now = Date.now();
  if (recorderSeen !== null && key !== recorderSeen) recorderChanged = now;
  const changed = key !== recorderSeen;
  recorderSeen = key;
  const growing = recordingId != null || now - recorderChanged < 5000;
  if (changed || (growing && now - lastListed >= 2000)) loadRecordings();
}

// --- drive (teleop) --------------------------------------------------------------------------
let referenceMode = "";
let deadMan = null; // GET /api/status's teleop: the control process's dead-man

const teleop = new TeleopClient({ name: "dashboard", getToken, onChange: () => showDrive() });

function showDrive() {
  const t = teleop;
  const el = $("#drive-status");
  let state;
  let text;
  if (!t.connected) {
    state = "off";
    text = "not connected to the teleop socket (retrying)";
  } else if (t.you) {
    state = "you";
    text = `you drive (this page is ${t.session})`;
    if (referenceMode && referenceMode !== "teleop") {
      text += `; the reference is in mode ${referenceMode}, so your commands do not move it: Take the wheel sets teleop`;
    }
  } else if (t.lostTo) {
    state = "lost";
    text = `you lost the wheel: ${t.lostTo} took it over; your keys do nothing here`;
  } else if (t.holder) {
    state = "other";
    text = `${t.holder} drives; this page's keys do nothing until you take over`;
  } else {
    state = "free";
    text = "nobody drives";
  }
  if (t.error) text += ` (${t.error})`;
  if (el.dataset.drive !== state) el.dataset.drive = state;
  if (el.textContent !== text) el.textContent = text;
  const btn = $("#btn-drive");
  btn.hidden = t.you;
  btn.disabled = !t.connected;
  btn.textContent = t.holder && !t.you ? `Take over from ${t.holder}` : "Take the wheel";
  $("#btn-drive-release").hidden = !t.you;
  const cmd = t.you
    ? `command: v ${t.v.toFixed(2)} m/s, ω ${t.omega.toFixed(2)} rad/s (${t.source === "none" ? "no key" : t.source}), ${t.sent} sent`
    : (t.ignoredKeys ? `${t.ignoredKeys} drive key presses ignored: this page does not hold the wheel` : "");
  if ($("#drive-command").textContent !== cmd) $("#drive-command").textContent = cmd;
  let dm = `dead-man: zero after ${Math.round(t.timeoutS * 1000)} ms without a command`;
  if (deadMan && deadMan.trips) {
    const trips = Object.entries(deadMan.trips).filter(([, n]) => n > 0).map(([k, n]) => `${k} ${n}`);
    dm += trips.length ? `; trips: ${trips.join(", ")}` : "; no trips";
  }
  if ($("#drive-deadman").textContent !== dm) $("#drive-deadman").textContent = dm;
}

$("#btn-drive").addEventListener("click", async () => {
  const r = await act("take the wheel", () => put("/api/reference", { mode: "teleop" }));
  if (!r) return;
  showReference(r);
  teleop.claim(Boolean(teleop.holder) && !teleop.you);
});
$("#btn-drive-release").addEventListener("click", () => teleop.release());

// --- token ----------------------------------------------------------------------------------
function showTokenCard() {
  $("#token-card").hidden = false;
}
onUnauthorized.add(showTokenCard);
if (getToken()) showTokenCard();
$("#token-form").addEventListener("submit", (e) => {
  e.preventDefault();
  setToken($("#token-input").value.trim());
  $("#token-input").value = "";
  toast(getToken() ? "token saved for this tab" : "token cleared");
});
$("#token-clear").addEventListener("click", () => {
  setToken("");
  toast("token forgotten");
});

// --- start ----------------------------------------------------------------------------------
function refreshAll() {
  pollStatus();
  loadReference();
  loadGains();
  loadRecordings();
}

function showPerf() {
  const s = perf.summary();
  const r = s.redraw;
  $("#perf-line").textContent = r.n
    ? `redraw ${r.median.toFixed(2)} ms median, ${r.p95.toFixed(2)} ms p95 over ${r.n} frames; ` +
      `${store.length} rows held, ${telemetry.dropped} frames dropped by the server`
    : "waiting for telemetry";
}

loadProfiles().then(loadReference);
loadControllers().then(loadGains);
loadRecordings();
pollStatus();
setInterval(pollStatus, 500);
setInterval(pollSettings, 2000);
setInterval(showPerf, 2000);
telemetry.start();
teleop.start();
showDrive();
requestAnimationFrame(loop);

// for the browser tests and the console
// (ingest lets the benchmark replay frames at an exact rate, with the socket stopped)
window.__hd2 = { store, charts: charts.charts, chartSet: charts, xy, perf, telemetry, teleop, api, ingest };
