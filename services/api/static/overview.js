// The overview: one tile per axle, live from the API's Server-Sent Events (/stream); the
// browser's EventSource reconnects by itself after the API restarts. No polling: the 1 s
// timer only ages what was received. On load each tile takes the latest estimate and the last
// minute of history from the API, so it is live and its sparklines full from the first second.
// The sparklines run on estimate (programme) time; alarms show clock time (UTC) and programme time.
"use strict";
const STALE_AFTER = 1.0; // s, as the API's
const SPARK_SECONDS = 60;
const axles = new Map(); // "vehicle/axle" -> {tile, last, receivedAt, points}
let config = { rerun_url: null };

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

function fmt(x, digits) { return x === null || x === undefined ? "–" : Number(x).toFixed(digits); }

function tileFor(vehicle, axle) {
  const key = vehicle + "/" + axle;
  let a = axles.get(key);
  if (a) return a;
  let group = document.querySelector(`.vehicle[data-vehicle="${CSS.escape(vehicle)}"]`);
  if (!group) {
    group = el("div", "vehicle");
    group.dataset.vehicle = vehicle;
    group.append(el("h3", null, "Vehicle " + vehicle), el("div", "tiles"));
    document.getElementById("vehicles").append(group);
  }
  const tile = el("article", "tile stale");
  tile.dataset.axle = key;
  tile.dataset.condition = "unknown";
  const head = el("div");
  head.append(el("span", "name", axle), el("span", "condition", "unknown"));
  const meta = el("div", "meta");
  meta.append(el("span", "age", "no estimate yet"), el("span", "limit", ""), el("span", "faults", ""));
  const canvas = el("canvas");
  canvas.width = 520; canvas.height = 108;
  const links = el("div");
  if (config.rerun_url) {
    const r = el("a", null, "open in Rerun");
    r.href = config.rerun_url;
    r.title = "entity /" + vehicle + "/" + axle;
    links.append(r);
  }
  const legend = el("div", "legend");
  legend.innerHTML = '<span class="k mu">μ0 interval (band) and adhesion in use (line) <span class="mu-range"></span></span> ' +
    '<span class="k cr">creepage <span class="cr-range"></span></span> over the last minute';
  const facts = el("div", "facts");
  facts.append(el("span", "used", ""), el("span", "tested", ""));
  tile.append(head, el("div", "mu0", "μ0 –"), facts, meta, canvas, legend, links);
  group.querySelector(".tiles").append(tile);
  a = { tile, last: null, receivedAt: null, points: [] };
  axles.set(key, a);
  document.getElementById("empty").hidden = true;
  return a;
}

function onEstimate(msg, ageSeconds) {
  const a = tileFor(msg.vehicle, msg.axle);
  const now = performance.now() / 1000;
  if (a.last && msg.t !== null && a.last.t !== null && msg.t < a.last.t - SPARK_SECONDS) a.points = []; // a new run
  a.last = msg;
  a.receivedAt = now - (ageSeconds || 0);
  if (msg.t !== null) a.points.push(point(msg));
  while (a.points.length && a.points[0][0] < msg.t - SPARK_SECONDS) a.points.shift();
  a.dirty = true;
}

// the latest estimate (with its age) and the last minute of history, before the stream starts
async function backfill(vehicle, axle) {
  const q = "?vehicle=" + encodeURIComponent(vehicle);
  const base = "/axles/" + encodeURIComponent(axle);
  const f = await fetch(base + "/friction" + q);
  if (!f.ok) return;
  const now = await f.json();
  if (now.t === null) return;
  const h = await fetch(base + "/history" + q + "&start=" + (now.t - SPARK_SECONDS) + "&limit=10000");
  const a = tileFor(vehicle, axle);
  if (h.ok) for (const r of (await h.json()).estimates) if (r.t !== null) a.points.push(point(r));
  // the friction answer names its tested age from now: back to the estimate's sample time
  const tested_age = now.tested_age_s === null ? null : now.tested_age_s - now.age_s;
  onEstimate({ ...now, tested_age, creepage: a.points.length ? a.points[a.points.length - 1][4] : null,
               vehicle, axle }, now.age_s);
}

// a sparkline point: time, the interval's ends (high null: unbounded), the adhesion in use, creepage
function point(m) { return [m.t, m.mu0_low ?? null, m.mu0_high ?? null, m.mu_used ?? null, m.creepage ?? null]; }

// the condition as a person reads it, as adhesion.detect.shown: what the interval admits
const SHOWN = { very_low: "very low", at_least_wet: "wet or dry", at_least_low: "low, wet or dry",
  wet_or_low: "wet or low", low_or_very_low: "low or very low", at_most_wet: "wet, low or very low" };
function shown(cond) { return SHOWN[cond] || cond || "unknown"; }

// the interval as an engineer reads it: "0.21 – 0.35", "≥ 0.08" where nothing bounds it above
function interval(m) {
  if (m.mu0_low === null || m.mu0_low === undefined) return "μ0 –";
  if (m.mu0_high === null || m.mu0_high === undefined) return "μ0 ≥ " + fmt(m.mu0_low, 3);
  return "μ0 " + fmt(m.mu0_low, 3) + " – " + fmt(m.mu0_high, 3);
}

function render(a) {
  const m = a.last, t = a.tile;
  if (!m) return;
  const cond = m.condition || "unknown";
  if (t.dataset.condition !== cond) t.dataset.conditionSince = m.t; // estimate time of the change
  t.dataset.condition = cond;
  t.dataset.certainty = m.certainty || "definite";
  t.dataset.t = m.t;
  t.querySelector(".condition").textContent = shown(cond) + (m.certainty === "definite" ? "" : m.certainty === "uncertain" ? " (a range)" : "");
  t.querySelector(".mu0").textContent = interval(m);
  t.querySelector(".used").textContent = m.mu_used === null || m.mu_used === undefined ? ""
    : "in use " + fmt(m.mu_used, 3) + " ± " + fmt(2 * (m.mu_used_std || 0), 3);
  t.querySelector(".tested").textContent = m.tested_low === null || m.tested_low === undefined ? " · not tested yet"
    : " · tested " + fmt(m.tested_low, 3) + " – " + fmt(m.tested_high, 3) + ", " + fmt(m.tested_age, 0) + " s ago";
  t.querySelector(".limit").textContent = m.torque_limit === null || m.torque_limit === undefined ? ""
    : "torque limit " + fmt(m.torque_limit, 2) + " N m";
  t.querySelector(".faults").textContent = m.faults && m.faults.length ? "faults: " + m.faults.join(", ")
    : (m.degraded ? "degraded" : (m.inconsistent ? "model inconsistent with the data: only the force in use speaks"
      : (m.detuned ? "drive detuned: its torque trusted less, a wider interval" : "")));
  drawSpark(t.querySelector("canvas"), a.points, t);
  a.dirty = false;
}

// an axis that fits the data: mu0 around its range (at least 0.1 wide), creepage up to a robust
// bound (clipped above it, with a marker), so that one spike does not flatten the trace
function muRange(pts) {
  const v = pts.flatMap((p) => [p[1], p[2], p[3]]).filter((x) => x !== null);
  if (!v.length) return [0, 0.6];
  let lo = Math.min(...v), hi = Math.max(...v);
  const mid = (lo + hi) / 2, half = Math.max((hi - lo) / 2 * 1.15, 0.05);
  return [Math.max(0, mid - half), mid + half];
}
function creepRange(pts) {
  const v = pts.map((p) => Math.abs(p[4] || 0)).sort((a, b) => a - b);
  if (!v.length) return [0, 0.01];
  const q = v[Math.floor(0.95 * (v.length - 1))];
  return [0, Math.max(0.002, Math.min(v[v.length - 1], 2 * q))];
}

function drawSpark(canvas, pts, tile) {
  const g = canvas.getContext("2d"), w = canvas.width, h = canvas.height;
  g.clearRect(0, 0, w, h);
  if (pts.length < 2) return;
  const t1 = pts[pts.length - 1][0], t0 = t1 - SPARK_SECONDS;
  const x = (t) => (t - t0) / SPARK_SECONDS * w;
  const mu = muRange(pts), cr = creepRange(pts);
  tile.querySelector(".mu-range").textContent = "(" + fmt(mu[0], 2) + " – " + fmt(mu[1], 2) + ")";
  tile.querySelector(".cr-range").textContent = "(0 – " + fmt(100 * cr[1], 1) + " %)";
  // the interval as a band (to the axis's top where unbounded), then the lines
  const yMu = (v) => h - 4 - (Math.min(Math.max(v, mu[0]), mu[1]) - mu[0]) / (mu[1] - mu[0]) * (h - 8);
  g.fillStyle = "rgba(0, 114, 178, 0.25)";
  for (let i = 1; i < pts.length; i++) {
    const p = pts[i - 1], q = pts[i];
    if (p[1] === null) continue;
    const top = p[2] === null ? mu[1] : p[2];
    g.fillRect(x(p[0]), yMu(top), Math.max(1, x(q[0]) - x(p[0])), yMu(p[1]) - yMu(top));
  }
  for (const [col, [lo, hi], colour, abs] of [[3, mu, "#0072B2", false], [4, cr, "#CC79A7", true]]) {
    g.strokeStyle = colour; g.fillStyle = colour; g.lineWidth = 2; g.beginPath();
    let started = false;
    const clipped = [];
    for (const p of pts) {
      if (p[col] === null) { started = false; continue; }
      const v = abs ? Math.abs(p[col]) : p[col];
      if (v > hi) clipped.push(x(p[0]));
      const y = h - 4 - (Math.min(Math.max(v, lo), hi) - lo) / (hi - lo) * (h - 8);
      if (started) g.lineTo(x(p[0]), y); else { g.moveTo(x(p[0]), y); started = true; }
    }
    g.stroke();
    for (const cx of clipped) { g.beginPath(); g.moveTo(cx - 3, 7); g.lineTo(cx + 3, 7); g.lineTo(cx, 1); g.fill(); }
  }
}

function tick() {
  const now = performance.now() / 1000;
  for (const a of axles.values()) {
    const age = a.receivedAt === null ? null : now - a.receivedAt;
    const stale = age === null || age > STALE_AFTER;
    a.tile.classList.toggle("stale", stale);
    a.tile.querySelector(".age").textContent = age === null ? "no estimate yet"
      : (stale ? "STALE: " : "") + fmt(age, 1) + " s ago";
    if (stale) { a.tile.dataset.condition = "unknown"; a.tile.querySelector(".condition").textContent = "unknown"; }
  }
}

// alarms: one row per episode (onset, then its clearance), newest first; clock time in UTC
// (when the API received it), programme time beside it
function when(msg) {
  const clock = new Date(msg.received ? msg.received * 1000 : Date.now()).toISOString().slice(11, 19);
  return clock + " UTC (t " + fmt(msg.t, 2) + " s)";
}
const episodes = new Map();
function onAlarm(msg) {
  const key = msg.vehicle + "/" + msg.axle;
  const body = document.querySelector("#alarms tbody");
  document.getElementById("no-alarms").hidden = true;
  if (msg.event === "onset") {
    const row = el("tr");
    row.dataset.axle = key;
    row.append(el("td", null, key), el("td", null, when(msg)), el("td", null, "active"),
      el("td", null, ""), el("td", null, shown(msg.condition)));
    body.prepend(row);
    episodes.set(key, { row, onset: msg.t });
  } else {
    const ep = episodes.get(key);
    if (!ep) return;
    ep.row.children[2].textContent = when(msg);
    ep.row.children[3].textContent = fmt(msg.t - ep.onset, 2) + " s";
    episodes.delete(key);
  }
}

// the line's map (/line): stretches along the line as bars on a strip, and a table; redrawn
// when an alarm that carries a place arrives
const SVG = "http://www.w3.org/2000/svg";
function svgEl(tag, attrs, text) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}
async function drawLine() {
  let stretches;
  try { stretches = await (await fetch("/line")).json(); } catch (e) { return; }
  const section = document.getElementById("line-section");
  section.hidden = stretches.length === 0;
  if (!stretches.length) return;
  const svg = document.getElementById("line-strip");
  const width = svg.clientWidth || 800;
  svg.replaceChildren();
  const lo = Math.min(...stretches.map((s) => s.start_km)) - 0.2;
  const hi = Math.max(...stretches.map((s) => s.end_km)) + 0.2;
  const x = (km) => 10 + (width - 20) * (km - lo) / (hi - lo);
  svg.append(svgEl("line", { x1: 10, x2: width - 10, y1: 30, y2: 30, class: "rail" }));
  svg.append(svgEl("text", { x: 10, y: 58 }, "km " + lo.toFixed(2)), svgEl("text", { x: width - 60, y: 58 }, "km " + hi.toFixed(2)));
  const body = document.querySelector("#line tbody");
  body.replaceChildren();
  for (const s of stretches) {
    const cls = s.mu_high !== null && s.mu_high < 0.042 ? "stretch very_low" : "stretch";
    const bar = svgEl("rect", { x: x(s.start_km), y: 20, width: Math.max(3, x(s.end_km) - x(s.start_km)), height: 20, class: cls });
    bar.append(svgEl("title", {}, "km " + s.start_km.toFixed(3) + " - " + s.end_km.toFixed(3) + ": friction " + fmt(s.mu, 3)));
    svg.append(bar, svgEl("text", { x: x(s.start_km), y: 14 }, fmt(s.mu, 3)));
    const row = el("tr");
    row.append(el("td", null, s.start_km.toFixed(3) + " – " + s.end_km.toFixed(3) + (s.open ? " (open)" : "")),
      el("td", null, fmt(s.mu, 3) + " [" + fmt(s.mu_low, 3) + ", " + fmt(s.mu_high, 3) + "]"),
      el("td", null, s.axles.join(", ")),
      el("td", null, new Date(s.last_received * 1000).toISOString().slice(11, 19) + " UTC"));
    body.append(row);
  }
}

function connect() {
  const state = document.getElementById("link-state");
  const es = new EventSource("/stream");
  es.onopen = () => { state.textContent = "live"; state.className = "link-state live"; };
  es.onerror = () => { state.textContent = "reconnecting…"; state.className = "link-state lost"; };
  es.addEventListener("estimate", (e) => onEstimate(JSON.parse(e.data)));
  es.addEventListener("alarm", (e) => {
    const msg = JSON.parse(e.data);
    onAlarm(msg);
    if (msg.position !== undefined && msg.position !== null) drawLine();
  });
}

function frame() {
  for (const a of axles.values()) if (a.dirty) render(a);
  requestAnimationFrame(frame);
}

async function listSessions() {
  // the stored sessions, newest first, each with its report (one HTML page, plots inside)
  let sessions = [];
  try { sessions = await (await fetch("/sessions?limit=10")).json(); } catch (e) { return; }
  const list = document.getElementById("sessions");
  list.replaceChildren();
  for (const s of sessions) {
    const li = el("li", "session");
    const a = el("a", null, "report");
    a.href = "/sessions/" + s.id + "/report";
    li.append(el("span", null, s.vehicle + ": " + s.started_utc.replace("T", " ").slice(0, 19) + " – " +
      s.last_utc.replace("T", " ").slice(11, 19) + " UTC, " + s.estimates + " estimates, " + s.axles.length +
      " axle" + (s.axles.length === 1 ? "" : "s") + " · "), a);
    list.append(li);
  }
  document.getElementById("no-sessions").hidden = sessions.length > 0;
}

async function start() {
  try { config = await (await fetch("/overview/config")).json(); } catch (e) { /* defaults */ }
  const known = await (await fetch("/axles")).json();
  for (const a of known) tileFor(a.vehicle, a.axle);
  document.getElementById("empty").hidden = known.length > 0;
  await Promise.all(known.map((a) => backfill(a.vehicle, a.axle).catch(() => {})));
  const alarms = await (await fetch("/alarms?limit=100")).json();
  for (const a of alarms.slice().reverse()) onAlarm(a);
  drawLine();
  listSessions();
  connect();
  setInterval(tick, 1000);
  setInterval(listSessions, 30000);
  tick();
  requestAnimationFrame(frame);
}
start();
