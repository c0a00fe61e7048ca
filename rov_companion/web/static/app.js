// ROV Companion page: state from api/events (server-sent events), commands to api/command/NAME
// and api/upload with the access token. Every URL is relative (the page also lives under
// BlueOS's /extension/<name>/). Plots are drawn on canvases; no library.
"use strict";

const HISTORY = 900;
const COLORS = ["#2b6cb0", "#dd6b20", "#38a169"];
// The telemetry's source codes (rov_companion/ground/protocol.py, ACTUATION_SOURCES and
// LAG_SOURCES, in their order).
const ACT_SOURCES = ["not measured yet", "measured", "margin.actuation_delay_s",
  "compensation.actuation_latency_s"];
const LAG_SOURCES = ["not known", "margin.thruster_lag_s", "vehicle file", "identified"];
const HEALTH = [
  ["ready", "vehicle ready", (v) => (v ? "yes" : "no")],
  ["pilot", "pilot input (sticks)", (v) => (v ? "seen" : "none")],
  ["solve_ms", "QP solve [ms]", (v) => v.toFixed(2)],
  ["fails", "fallbacks in a row", (v) => v.toFixed(0)],
  ["fallbacks", "fallbacks since start", (v) => v.toFixed(0)],
  ["state_age", "state age [ms]", (v) => v.toFixed(0)],
  ["pos_rate", "position rate [Hz]", (v) => v.toFixed(1)],
  ["transport", "transport latency [ms]", (v) => v.toFixed(1)],
  ["rtt", "TIMESYNC round trip [ms]", (v) => v.toFixed(1)],
  ["actuation", "actuation latency [ms]", (v) => v.toFixed(1)],
  ["horizon", "prediction horizon [ms]", (v) => v.toFixed(0)],
  ["margin_ms", "delay margin [ms]", (v) => (v < 0 ? "not computed" : v.toFixed(0))],
  ["loop_dly", "total delay, margin computed for [ms]", (v) => (v < 0 ? "-" : v.toFixed(0))],
  ["mrg_act", "actuation, margin computed for [ms]", (v) => v.toFixed(0)],
  ["act_src", "its source", (v) => ACT_SOURCES[v] || "?"],
  ["mrg_lag", "thruster lag, margin computed for [ms]", (v) => v.toFixed(0)],
  ["lag_src", "its source", (v) => LAG_SOURCES[v] || "?"],
  ["hb_age", "autopilot heartbeat age [s]", (v) => v.toFixed(1)],
  ["rejects", "state samples rejected", (v) => v.toFixed(0)],
  ["rx_errors", "undecodable bytes", (v) => v.toFixed(0)],
  ["refused", "frames refused (signing, sender)", (v) => v.toFixed(0)],
  ["err_xy", "position error [m]", (v) => v.toFixed(4)],
];
const $ = (id) => document.getElementById(id);
let rounds = [];
let shownMode = "";
// Each mode shown and when [ms, Unix time]: how late the page is, for a test to measure.
window.modeChanges = [];

function token() {
  return $("token").value.trim();
}

function initToken() {
  const fromUrl = new URLSearchParams(location.search).get("token");
  $("token").value = fromUrl || localStorage.getItem("rov-companion-token") || "";
  $("token").addEventListener("change", () => localStorage.setItem("rov-companion-token", token()));
}

function showMode(mode) {
  if (mode === shownMode) return;
  shownMode = mode;
  const el = $("mode");
  el.textContent = mode;
  el.className = "mode mode-" + mode;
  el.dataset.changedMs = String(Date.now());
  window.modeChanges.push([mode, Date.now()]);
}

function showLink(snap) {
  const el = $("link");
  const age = snap.heard_age_s;
  if (age === null) {
    el.textContent = "no data from the daemon at " + snap.daemon.endpoint;
    el.className = "link bad";
  } else if (age > 3) {
    el.textContent = "daemon silent for " + age.toFixed(0) + " s";
    el.className = "link bad";
  } else {
    el.textContent = "daemon link ok" + (snap.signed ? " (signed)" : "");
    el.className = "link";
  }
}

function showTrajectory(snap) {
  const v = snap.values;
  const m = /traj=(\S+)/.exec(snap.status || "");
  $("traj").textContent = m ? m[1] : "none";
  const t = v.traj_t || 0, dur = v.traj_dur || 0;
  $("traj-time").textContent = "t = " + t.toFixed(1) + " / " + dur.toFixed(1) + " s";
  $("progress-bar").style.width = (dur > 0 ? Math.min(100, (100 * t) / dur) : 0) + "%";
  // The summary's own t= is as old as the summary: the live time is above.
  $("status").textContent = (snap.status || "").replace(/ t=\S+/, "");
}

function showHealth(values) {
  const body = $("health").tBodies[0];
  body.textContent = "";
  for (const [key, label, fmt] of HEALTH) {
    const row = body.insertRow();
    row.insertCell().textContent = label;
    row.insertCell().textContent = key in values ? fmt(values[key]) : "-";
  }
}

function showMessages(list) {
  const ol = $("messages");
  for (const m of list) {
    const li = document.createElement("li");
    li.className = m.severity;
    li.textContent = new Date(m.t_s * 1000).toLocaleTimeString() + " " + m.severity + ": " + m.text;
    ol.insertBefore(li, ol.firstChild);
  }
  while (ol.children.length > 100) ol.removeChild(ol.lastChild);
}

function range(values) {
  let lo = Infinity, hi = -Infinity;
  for (const v of values) if (Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!Number.isFinite(lo)) return [-1, 1];
  if (hi - lo < 1e-9) return [lo - 1e-3, hi + 1e-3];
  const pad = 0.05 * (hi - lo);
  return [lo - pad, hi + pad];
}

// Lines on a canvas: series = [{x: [...], y: [...], color}], equal: same scale on both axes.
function plot(canvas, series, equal) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, m = 36;
  ctx.clearRect(0, 0, w, h);
  let [x0, x1] = range(series.flatMap((s) => s.x));
  let [y0, y1] = range(series.flatMap((s) => s.y));
  let sx = (w - 2 * m) / (x1 - x0), sy = (h - 2 * m) / (y1 - y0);
  if (equal) {
    const s = Math.min(sx, sy);
    const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    sx = sy = s;
    x0 = cx - (w - 2 * m) / (2 * s); y0 = cy - (h - 2 * m) / (2 * s);
    x1 = cx + (w - 2 * m) / (2 * s); y1 = cy + (h - 2 * m) / (2 * s);
  }
  const px = (x) => m + (x - x0) * sx, py = (y) => h - m - (y - y0) * sy;
  ctx.strokeStyle = "#c8d0d6"; ctx.fillStyle = "#555"; ctx.font = "10px sans-serif";
  ctx.strokeRect(m, m, w - 2 * m, h - 2 * m);
  ctx.fillText(y1.toPrecision(3), 2, m + 4); ctx.fillText(y0.toPrecision(3), 2, h - m);
  ctx.fillText(x0.toPrecision(3), m, h - m + 12); ctx.fillText(x1.toPrecision(3), w - m - 24, h - m + 12);
  for (const s of series) {
    ctx.strokeStyle = s.color; ctx.lineWidth = s.width || 1.5; ctx.beginPath();
    let pen = false;
    for (let i = 0; i < s.x.length; i++) {
      if (!Number.isFinite(s.x[i]) || !Number.isFinite(s.y[i])) { pen = false; continue; }
      if (pen) ctx.lineTo(px(s.x[i]), py(s.y[i])); else ctx.moveTo(px(s.x[i]), py(s.y[i]));
      pen = true;
    }
    ctx.stroke();
  }
  canvas.dataset.draws = String(Number(canvas.dataset.draws) + 1);
  canvas.dataset.points = String(series.length ? series[0].x.length : 0);
}

function drawPlots() {
  const flying = rounds.filter((r) => r.mode === 1 || r.mode === 2);
  const col = (list, key) => list.map((r) => r[key]);
  // North up, east right: x (north) is the vertical axis.
  plot($("path"), [
    { x: col(flying, "ref_y"), y: col(flying, "ref_x"), color: "#999", width: 3 },
    { x: col(flying, "est_y"), y: col(flying, "est_x"), color: COLORS[0] },
  ], true);
  const t = rounds.map((r) => r.t_s - (rounds.length ? rounds[rounds.length - 1].t_s : 0));
  const lines = (keys) => keys.map((k, i) => ({ x: t, y: col(rounds, k), color: COLORS[i] }));
  // Time axis: seconds before the latest round.
  plot($("errors"), lines(["err_x", "err_y", "err_yaw"]), false);
  plot($("dhat"), lines(["dhat_x", "dhat_y", "dhat_yaw"]), false);
}

function apply(snap) {
  if (snap.mode) showMode(snap.mode);
  showLink(snap);
  showTrajectory(snap);
  showHealth(snap.values);
  showMessages(snap.messages);
  showCommission(snap.commission);
  if (snap.rounds.length) {
    rounds = rounds.concat(snap.rounds).slice(-HISTORY);
    drawPlots();
  }
}

function showCommission(c) {
  if (!c) return;
  const el = $("commission-progress");
  el.textContent = c.lines.join("\n");
  el.className = "result" + (c.ok === true ? " ok" : c.ok === false ? " error" : "");
  $("commission").disabled = c.running;
}

function say(ok, text) {
  const el = $("result");
  el.textContent = text;
  el.className = "result " + (ok ? "ok" : "error");
}

async function post(url, body) {
  say(true, "...");
  try {
    const r = await fetch(url, { method: "POST", body, headers: { Authorization: "Bearer " + token() } });
    const answer = await r.json();
    say(answer.ok, answer.text);
  } catch (e) {
    say(false, "no answer from the page's server: " + e);
  }
}

function initCommands() {
  for (const name of ["start", "hold", "hold-here", "continue", "stop"]) {
    $(name).addEventListener("click", () => post("api/command/" + name, null));
  }
  $("restore").addEventListener("click", () => {
    if (window.confirm("Give ArduSub its motor functions back and reboot the autopilot?")) {
      post("api/restore", null);
    }
  });
  $("commission").addEventListener("click", () => {
    if (window.confirm("Commission: the vehicle flies the identification programme and a small circle. Clear water around it?")) {
      post("api/commission", null);
    }
  });
  $("upload").addEventListener("click", () => {
    const file = $("file").files[0];
    if (!file) { say(false, "choose a trajectory file first"); return; }
    const form = new FormData();
    form.append("file", file, file.name);
    post("api/upload", form);
  });
}

function connect() {
  const events = new EventSource("api/events");
  events.onopen = () => { rounds = []; $("messages").textContent = ""; };
  events.onmessage = (e) => apply(JSON.parse(e.data));
  events.onerror = () => { $("link").textContent = "page server unreachable"; $("link").className = "link bad"; };
}

initToken();
initCommands();
drawPlots();
connect();
