// The operator's view of gcs: local East-North frame [m], SVG, no dependencies, nothing from the network
// but this page's own server (and, when switched on, map tiles). Live: messages over /ws. Replay: the
// whole run from /api/replay, played here. Memory is bounded: every history is a fixed-size ring and
// the DOM has a fixed number of nodes per aircraft (events: at most MAX_EVENTS rows).
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const K95 = Math.sqrt(5.991464547107979); // 95 % confidence ellipse of a 2-D Gaussian: chi2(2, 0.95)
const TRAIL_POINTS = 600;   // per aircraft (2 min at 5 Hz)
const TARGET_POINTS = 300;  // MHE estimate history (5 min at 1 Hz)
const CHART_POINTS = 120;   // solve times shown
const MAX_EVENTS = 100;
const COLORS = ["#d9480f", "#1971c2", "#2f9e44", "#ae3ec9", "#f08c00", "#0c8599", "#e64980", "#5c940d"];

const $ = (id) => document.getElementById(id);

class Ring {
  constructor(capacity) { this.cap = capacity; this.buf = new Array(capacity); this.start = 0; this.size = 0; }
  push(v) {
    if (this.size < this.cap) { this.buf[(this.start + this.size) % this.cap] = v; this.size += 1; }
    else { this.buf[this.start] = v; this.start = (this.start + 1) % this.cap; }
  }
  clear() { this.start = 0; this.size = 0; this.buf = new Array(this.cap); }
  last() { return this.size ? this.buf[(this.start + this.size - 1) % this.cap] : undefined; }
  toArray() { const out = []; for (let i = 0; i < this.size; i++) out.push(this.buf[(this.start + i) % this.cap]); return out; }
}

const finite = (v) => typeof v === "number" && Number.isFinite(v);
const pt = (e, n) => (finite(e) && finite(n) ? [e, n] : null);
const fmt = (v, digits = 1, unit = "") => (finite(v) ? v.toFixed(digits) + unit : "—");
const deg = (rad) => (rad * 180) / Math.PI;

// -- the model: what the page knows, independent of how it is drawn ----------------------------------
const S = {
  hello: null,
  session: null,
  live: true,
  aircraft: new Map(),      // sysid -> {row, trail: Ring, color}
  tick: null,
  truth: null,
  truthTrail: new Ring(TARGET_POINTS),
  targetTrail: new Ring(TARGET_POINTS),
  solveTimes: new Ring(CHART_POINTS),
  phase: null,
  origin: null,
  tVehicle: null,
  messages: 0,
};

function resetModel() {
  S.aircraft.clear();
  S.tick = null; S.truth = null; S.phase = null; S.tVehicle = null;
  S.truthTrail.clear(); S.targetTrail.clear(); S.solveTimes.clear();
  clearEvents();
  for (const id of ["trails", "plans", "detections", "aircraft-layer", "labels"]) $(id).replaceChildren();
  dom.aircraft.clear(); dom.detections.clear(); dom.plans.clear();
  $("aircraft-table").tBodies[0].replaceChildren(); dom.rows.clear();
}

function aircraftEntry(sysid) {
  let a = S.aircraft.get(sysid);
  if (!a) {
    const ids = S.hello && S.hello.sysids ? S.hello.sysids : [];
    const idx = ids.indexOf(sysid) >= 0 ? ids.indexOf(sysid) : S.aircraft.size;
    a = { row: { sysid }, trail: new Ring(TRAIL_POINTS), color: COLORS[idx % COLORS.length] };
    S.aircraft.set(sysid, a);
  }
  return a;
}

function onAircraft(msg) {
  S.phase = msg.phase ?? S.phase;
  if (msg.origin) S.origin = msg.origin;
  if (finite(msg.t_s)) S.tVehicle = msg.t_s;
  for (const row of msg.aircraft || []) {
    const a = aircraftEntry(row.sysid);
    a.row = { ...a.row, ...row };
    const p = pt(row.east_m, row.north_m);
    const last = a.trail.last();
    if (p && (!last || last[0] !== p[0] || last[1] !== p[1])) a.trail.push(p);
  }
}

function onTick(msg, fromReplay) {
  S.tick = msg;
  if (finite(msg.t_s) && (!finite(S.tVehicle) || fromReplay || msg.t_s > S.tVehicle)) S.tVehicle = msg.t_s;
  const st = msg.state || {};
  if (st.phase) S.phase = st.phase;
  if (fromReplay) {  // a recorded run has the aircraft only at the ticks
    onAircraft({
      phase: st.phase,
      aircraft: (st.aircraft || []).map((x) => ({
        sysid: x.sysid, east_m: x.east_m, north_m: x.north_m, psi_rad: x.psi_rad, phi_rad: x.phi_rad,
        commanded: x.commanded, link: "recorded", authority: x.commanded ? "controlled" : "—",
      })),
    });
  } else {
    for (const x of st.aircraft || []) aircraftEntry(x.sysid);
  }
  const est = st.target_estimate_en_m;
  if (est && pt(est[0], est[1])) S.targetTrail.push([est[0], est[1]]);
  const m = msg.metrics || {};
  S.solveTimes.push({ t: m.solve_time_s, status: (msg.plan || {}).status });
}

function onTruth(sample) {
  S.truth = sample;
  const p = sample && sample.target_en_m;
  if (p && pt(p[0], p[1])) S.truthTrail.push([p[0], p[1]]);
}

// -- events ---------------------------------------------------------------------------------------
function clearEvents() { $("events").replaceChildren(); }

function addEvent(ev) {
  const li = document.createElement("li");
  li.className = ev.level || "info";
  const t = document.createElement("span");
  t.className = "t";
  t.textContent = finite(ev.t_s) ? ev.t_s.toFixed(1) + " s" : "—";
  li.append(t);
  const extra = ["sysid", "reason", "error"].filter((k) => ev[k] !== undefined).map((k) => `${k} ${ev[k]}`);
  li.append(document.createTextNode(ev.what + (extra.length ? ` (${extra.join(", ")})` : "")));
  const list = $("events");
  list.prepend(li);
  while (list.childElementCount > MAX_EVENTS) list.lastElementChild.remove();
}

// -- the view transform: world (east, north) [m] -> screen [px], north up ----------------------------
const view = { cx: 0, cy: 0, scale: 1, follow: true, w: 800, h: 600, key: "" };

function toScreen(e, n) { return [view.w / 2 + (e - view.cx) * view.scale, view.h / 2 - (n - view.cy) * view.scale]; }
function toWorld(x, y) { return [view.cx + (x - view.w / 2) / view.scale, view.cy - (y - view.h / 2) / view.scale]; }

function interestPoints() {
  const pts = [];
  for (const a of S.aircraft.values()) { const p = pt(a.row.east_m, a.row.north_m); if (p) pts.push(p); }
  const st = S.tick && S.tick.state;
  if (st) {
    for (const v of [st.target_estimate_en_m, st.fused_target_en_m]) if (v && pt(v[0], v[1])) pts.push(v);
  }
  if (S.truth && S.truth.target_en_m && pt(...S.truth.target_en_m)) pts.push(S.truth.target_en_m);
  return pts;
}

function followView() {
  const pts = interestPoints();
  if (!pts.length) return;
  let [e0, n0, e1, n1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [e, n] of pts) { e0 = Math.min(e0, e); e1 = Math.max(e1, e); n0 = Math.min(n0, n); n1 = Math.max(n1, n); }
  const span = Math.max(e1 - e0, n1 - n0, 150);
  const want = Math.min(view.w, view.h) / (span * 1.4);
  // hysteresis: zoom out at once when something leaves the view, zoom in only when much too far out
  if (want < view.scale || want > view.scale * 1.8) view.scale = want;
  view.cx = (e0 + e1) / 2; view.cy = (n0 + n1) / 2;
}

function niceStep(metres) {
  const p = Math.pow(10, Math.floor(Math.log10(metres)));
  for (const m of [1, 2, 5, 10]) if (m * p >= metres) return m * p;
  return 10 * p;
}

function drawGrid() {
  const step = niceStep(80 / view.scale);
  const [e0, n1] = toWorld(0, 0);
  const [e1, n0] = toWorld(view.w, view.h);
  const parts = [];
  for (let e = Math.ceil(e0 / step) * step; e <= e1 && parts.length < 400; e += step) {
    const [x] = toScreen(e, 0);
    parts.push(`<line x1="${x.toFixed(1)}" y1="0" x2="${x.toFixed(1)}" y2="${view.h}"${Math.abs(e) < step / 2 ? ' class="axis"' : ""}/>`);
    parts.push(`<text x="${(x + 3).toFixed(1)}" y="${view.h - 4}">${Math.round(e)}</text>`);
  }
  for (let n = Math.ceil(n0 / step) * step; n <= n1 && parts.length < 800; n += step) {
    const [, y] = toScreen(0, n);
    parts.push(`<line x1="0" y1="${y.toFixed(1)}" x2="${view.w}" y2="${y.toFixed(1)}"${Math.abs(n) < step / 2 ? ' class="axis"' : ""}/>`);
    parts.push(`<text x="4" y="${(y - 3).toFixed(1)}">${Math.round(n)}</text>`);
  }
  $("grid").innerHTML = parts.join("");
  const px = step * view.scale;
  const y = view.h - 40;
  setAttrs($("scale-line"), { x1: 20, y1: y, x2: 20 + px, y2: y });
  setAttrs($("scale-text"), { x: 20, y: y - 6 });
  $("scale-text").textContent = step >= 1000 ? `${step / 1000} km` : `${step} m`;
  $("scale-bar").dataset.metres = String(step);
  $("scale-bar").dataset.pixels = px.toFixed(2);
}

function setAttrs(el, attrs) { for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, String(v)); return el; }
function svg(tag, attrs, parent) { const el = setAttrs(document.createElementNS(SVGNS, tag), attrs || {}); if (parent) parent.append(el); return el; }
const points = (list) => list.filter(Boolean).map(([e, n]) => `${e.toFixed(2)},${n.toFixed(2)}`).join(" ");

// covariance [[a, b], [b, c]] -> 95 % ellipse: radii along the principal axes and the major axis' angle
// from East, counter-clockwise [deg]
function ellipseOf(cov) {
  if (!cov || !cov[0] || !cov[1]) return null;
  const a = cov[0][0], b = cov[0][1], c = cov[1][1];
  if (![a, b, c].every(finite)) return null;
  const mid = (a + c) / 2, r = Math.hypot((a - c) / 2, b);
  const l1 = mid + r, l2 = Math.max(mid - r, 0);
  return { rx: K95 * Math.sqrt(Math.max(l1, 0)), ry: K95 * Math.sqrt(l2), angle: deg(0.5 * Math.atan2(2 * b, a - c)) };
}

function placeEllipse(el, centre, cov) {
  const ell = centre && ellipseOf(cov);
  if (!ell) { el.setAttribute("visibility", "hidden"); return; }
  setAttrs(el, {
    cx: centre[0], cy: centre[1], rx: ell.rx, ry: ell.ry,
    transform: `rotate(${ell.angle} ${centre[0]} ${centre[1]})`, visibility: "visible",
  });
}

const dom = { aircraft: new Map(), rows: new Map(), detections: new Map(), plans: new Map() };

function aircraftNodes(sysid, color) {
  let d = dom.aircraft.get(sysid);
  if (!d) {
    const trail = svg("polyline", { class: "trail", id: `trail-${sysid}`, stroke: color }, $("trails"));
    const g = svg("g", { class: "aircraft", id: `ac-${sysid}` }, $("aircraft-layer"));
    svg("path", { d: "M 13 0 L -8 -8 L -4 0 L -8 8 Z", fill: color, stroke: color }, g);
    const label = svg("text", { fill: color, id: `label-${sysid}` }, $("labels"));
    d = { trail, g, label };
    dom.aircraft.set(sysid, d);
  }
  return d;
}

function drawAircraft() {
  for (const [sysid, a] of S.aircraft) {
    const d = aircraftNodes(sysid, a.color);
    const r = a.row;
    const p = pt(r.east_m, r.north_m);
    d.trail.setAttribute("points", points(a.trail.toArray()));
    if (!p) { d.g.setAttribute("visibility", "hidden"); d.label.setAttribute("visibility", "hidden"); continue; }
    const psi = finite(r.psi_rad) ? deg(r.psi_rad) : 0;
    setAttrs(d.g, {
      transform: `translate(${p[0]} ${p[1]}) rotate(${psi.toFixed(2)}) scale(${(1 / view.scale).toFixed(5)})`,
      visibility: "visible", "data-east": p[0], "data-north": p[1], "data-psi-deg": psi.toFixed(3),
      "data-commanded": String(!!r.commanded),
    });
    d.g.classList.toggle("uncommanded", !r.commanded);
    d.g.classList.toggle("lost", r.link === "lost");
    const [x, y] = toScreen(p[0], p[1]);
    setAttrs(d.label, { x: x + 12, y: y - 10, visibility: "visible" });
    d.label.textContent = `${sysid}${r.mode ? " " + r.mode : ""}`;
  }
}

function drawTable() {
  const body = $("aircraft-table").tBodies[0];
  for (const [sysid, a] of S.aircraft) {
    let tr = dom.rows.get(sysid);
    if (!tr) {
      tr = document.createElement("tr");
      tr.id = `row-${sysid}`;
      for (let i = 0; i < 7; i++) tr.append(document.createElement("td"));
      body.append(tr);
      dom.rows.set(sysid, tr);
    }
    const r = a.row, c = tr.cells;
    if (!c[0].firstChild) {  // CSP: no inline style attributes, so the swatch is coloured through the CSSOM
      const sw = document.createElement("span");
      sw.className = "swatch"; sw.style.background = a.color;
      c[0].append(sw, document.createTextNode(String(sysid)));
    }
    c[1].textContent = r.mode ?? "—";
    c[2].textContent = r.link ?? "—"; c[2].className = `link-${r.link}`;
    c[3].textContent = r.authority ?? "—";
    c[4].textContent = r.commanded ? "yes" : "no"; c[4].className = r.commanded ? "cmd-yes" : "";
    c[5].textContent = fmt(r.up_m, 0, " m");
    c[6].textContent = fmt(r.ground_speed_mps, 1);
  }
}

function drawTick() {
  const t = S.tick;
  const st = (t && t.state) || {}, plan = (t && t.plan) || {}, wind = (t && t.wind) || {}, m = (t && t.metrics) || {};
  // each camera's latest geolocation with its eq. (6) covariance
  const seen = new Set();
  for (const det of st.detections || []) {
    seen.add(det.sysid);
    let d = dom.detections.get(det.sysid);
    if (!d) {
      const color = aircraftEntry(det.sysid).color;
      d = {
        ellipse: svg("ellipse", { class: "det-ellipse", id: `det-ellipse-${det.sysid}`, fill: color, stroke: color }, $("detections")),
        point: svg("circle", { class: "det-point", id: `det-point-${det.sysid}`, fill: color }, $("detections")),
      };
      dom.detections.set(det.sysid, d);
    }
    const c = pt(det.east_m, det.north_m);
    placeEllipse(d.ellipse, c, det.cov_en_m2);
    if (c) setAttrs(d.point, { cx: c[0], cy: c[1], r: 3 / view.scale, visibility: "visible" });
  }
  for (const [sysid, d] of dom.detections) {
    if (!seen.has(sysid)) { d.ellipse.setAttribute("visibility", "hidden"); d.point.setAttribute("visibility", "hidden"); }
  }
  // the fused measurement with its eq. (7) covariance
  const fused = st.fused_target_en_m && pt(st.fused_target_en_m[0], st.fused_target_en_m[1]);
  placeEllipse($("fused-ellipse"), fused, st.fused_cov_en_m2);
  if (fused) setAttrs($("fused-point"), { cx: fused[0], cy: fused[1], r: 3.5 / view.scale, visibility: "visible" });
  else $("fused-point").setAttribute("visibility", "hidden");
  // MHE estimate and its velocity (drawn over one horizon, K T_s, to compare with d*)
  const est = st.target_estimate_en_m && pt(st.target_estimate_en_m[0], st.target_estimate_en_m[1]);
  const vel = st.target_velocity_en_mps && pt(st.target_velocity_en_mps[0], st.target_velocity_en_mps[1]);
  if (est) {
    setAttrs($("target-estimate"), { cx: est[0], cy: est[1], r: 6 / view.scale, visibility: "visible" });
    const horizon = ((S.hello && S.hello.future_horizon) || 10) * ((S.hello && S.hello.sample_period_s) || 1);
    if (vel) {
      setAttrs($("target-velocity"), {
        x1: est[0], y1: est[1], x2: est[0] + vel[0] * horizon, y2: est[1] + vel[1] * horizon, visibility: "visible",
      });
    } else $("target-velocity").setAttribute("visibility", "hidden");
  } else {
    $("target-estimate").setAttribute("visibility", "hidden");
    $("target-velocity").setAttribute("visibility", "hidden");
  }
  $("target-trail").setAttribute("points", points(S.targetTrail.toArray()));
  // the plan over the horizon K and the worst-case target path
  const paths = plan.planned_paths_en_m || [];
  const sysids = plan.sysids || [];
  const shown = new Set();
  sysids.forEach((sysid, j) => {
    const path = paths[j];
    if (!path) return;
    let el = dom.plans.get(sysid);
    if (!el) {
      el = svg("polyline", { class: "plan", id: `plan-${sysid}`, stroke: aircraftEntry(sysid).color }, $("plans"));
      dom.plans.set(sysid, el);
    }
    setAttrs(el, { points: points(path.map((q) => pt(q[0], q[1]))), visibility: "visible" });
    shown.add(sysid);
  });
  for (const [sysid, el] of dom.plans) if (!shown.has(sysid)) el.setAttribute("visibility", "hidden");
  const worst = plan.worst_case_target_path_en_m;
  if (worst && worst.length) setAttrs($("worst-case-target"), { points: points(worst.map((q) => pt(q[0], q[1]))), visibility: "visible" });
  else $("worst-case-target").setAttribute("visibility", "hidden");
  // panels
  const status = plan.status ?? "—";
  $("solver-status").textContent = status;
  $("solver-status").className = status === "converged" ? "status-converged" : (status === "failed" || status === "fallback" ? "status-bad" : "");
  $("solver-time").textContent = finite(m.solve_time_s) ? `${(m.solve_time_s * 1000).toFixed(1)} ms` : "—";
  $("solver-iterations").textContent = finite(m.iterations) ? `${m.iterations} (${m.attempts ?? "—"} attempt${m.attempts === 1 ? "" : "s"})` : "—";
  $("solver-latency").textContent = finite(m.latency_s) ? `${(m.latency_s * 1000).toFixed(1)} ms` : "—";
  $("tick-k").textContent = t ? String(t.k) : "—";
  $("map").dataset.tick = t ? String(t.k) : "";  // the tick the drawing shows (tests and tools)
  $("target-text").textContent = est ? `E ${est[0].toFixed(1)}  N ${est[1].toFixed(1)} m` : "—";
  $("target-speed").textContent = vel ? `${Math.hypot(vel[0], vel[1]).toFixed(1)} m/s` : "—";
  const fe = ellipseOf(st.fused_cov_en_m2);
  $("fused-sigma").textContent = fe ? `${(fe.rx / K95).toFixed(1)} × ${(fe.ry / K95).toFixed(1)} m` : "—";
  drawWind(wind.wind_estimate_en_mps, S.truth && S.truth.wind_en_mps);
  drawChart();
}

function windText(w) {
  if (!w || !pt(w[0], w[1])) return "—";
  const speed = Math.hypot(w[0], w[1]);
  const from = (deg(Math.atan2(-w[0], -w[1])) + 360) % 360;  // meteorological: the bearing it blows from
  return `${speed.toFixed(1)} m/s from ${from.toFixed(0).padStart(3, "0")}°`;
}

function placeArrow(el, w, cx, cy, scalePx) {
  if (!w || !pt(w[0], w[1])) { el.setAttribute("visibility", "hidden"); return; }
  const speed = Math.hypot(w[0], w[1]);
  const len = speed > 1e-6 ? Math.min(30, scalePx * speed) : 0;
  const ux = speed > 1e-6 ? w[0] / speed : 0, uy = speed > 1e-6 ? w[1] / speed : 0;
  setAttrs(el, {
    x1: cx - ux * len, y1: cy + uy * len, x2: cx + ux * len, y2: cy - uy * len, visibility: "visible",
    "data-east": w[0], "data-north": w[1],
  });
}

function drawWind(w, truth) {
  const cx = view.w - 60, cy = 60;
  setAttrs($("wind-base"), { cx, cy });
  placeArrow($("wind-arrow"), w, cx, cy, 5);
  placeArrow($("wind-truth-arrow"), truth, cx, cy, 5);
  setAttrs($("wind-text"), { x: cx - 56, y: cy + 50 });
  $("wind-text").textContent = windText(w);
  setAttrs($("north-mark"), { x: cx - 10, y: cy - 40 });
  $("wind-value").textContent = windText(w);
  $("wind-truth-value").textContent = windText(truth);
}

function drawChart() {
  const canvas = $("solve-chart");
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height;
  ctx.clearRect(0, 0, W, H);
  const vals = S.solveTimes.toArray();
  const max = Math.max(0.01, ...vals.map((v) => (finite(v.t) ? v.t : 0)));
  const bw = W / CHART_POINTS;
  vals.forEach((v, i) => {
    if (!finite(v.t)) return;
    const h = Math.max(1, (v.t / max) * (H - 12));
    ctx.fillStyle = v.status === "converged" ? "#2f9e44" : v.status === "warming_up" ? "#adb5bd" : "#e03131";
    ctx.fillRect(i * bw, H - h, Math.max(1, bw - 1), h);
  });
  ctx.fillStyle = "#6b7480"; ctx.font = "10px system-ui";
  ctx.fillText(`max ${(max * 1000).toFixed(0)} ms`, 4, 10);
}

const truthAircraft = new Map();

function drawTruth() {
  const t = S.truth;
  const seen = new Set();
  for (const a of (t && t.aircraft) || []) {
    let el = truthAircraft.get(a.sysid);
    if (!el) {
      el = svg("circle", { class: "truth-aircraft", id: `truth-ac-${a.sysid}` }, $("truth-layer"));
      truthAircraft.set(a.sysid, el);
    }
    setAttrs(el, { cx: a.east_m, cy: a.north_m, r: 5 / view.scale, visibility: "visible" });
    seen.add(a.sysid);
  }
  for (const [sysid, el] of truthAircraft) if (!seen.has(sysid)) el.setAttribute("visibility", "hidden");
  const p = t && t.target_en_m && pt(t.target_en_m[0], t.target_en_m[1]);
  $("truth-trail").setAttribute("points", points(S.truthTrail.toArray()));
  if (!p) { $("truth-target").setAttribute("visibility", "hidden"); return; }
  const r = 7 / view.scale;
  setAttrs($("truth-target"), {
    d: `M ${p[0] - r} ${p[1]} L ${p[0]} ${p[1] + r} L ${p[0] + r} ${p[1]} L ${p[0]} ${p[1] - r} Z`,
    visibility: "visible", "data-east": p[0], "data-north": p[1],
  });
}

// -- optional map tiles (Web Mercator, placed through a local tangent-plane approximation) ------------
function drawTiles() {
  const layer = $("tiles");
  if (!$("tiles-on").checked || !S.origin || !finite(S.origin.lat_deg)) { layer.replaceChildren(); return; }
  const R = 6378137, lat0 = S.origin.lat_deg, lon0 = S.origin.lon_deg;
  const k = Math.cos((lat0 * Math.PI) / 180);
  const toLatLon = (e, n) => [lat0 + deg(n / R), lon0 + deg(e / (R * k))];
  const toEN = (lat, lon) => [((lon - lon0) * Math.PI / 180) * R * k, ((lat - lat0) * Math.PI / 180) * R];
  const z = Math.max(0, Math.min(19, Math.ceil(Math.log2(156543.03392 * k * view.scale))));
  const nTiles = 2 ** z;
  const tileX = (lon) => Math.floor(((lon + 180) / 360) * nTiles);
  const tileY = (lat) => { const r = (lat * Math.PI) / 180; return Math.floor(((1 - Math.log(Math.tan(r) + 1 / Math.cos(r)) / Math.PI) / 2) * nTiles); };
  const lonOf = (x) => (x / nTiles) * 360 - 180;
  const latOf = (y) => deg(Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / nTiles))));
  const [latTop, lonLeft] = toLatLon(...toWorld(0, 0));
  const [latBottom, lonRight] = toLatLon(...toWorld(view.w, view.h));
  const x0 = tileX(lonLeft), x1 = tileX(lonRight), y0 = tileY(latTop), y1 = tileY(latBottom);
  const template = $("tiles-url").value;
  const parts = [];
  for (let x = x0; x <= x1; x++) for (let y = y0; y <= y1; y++) {
    if (parts.length >= 64) break;
    const [e0, n0] = toEN(latOf(y), lonOf(x));
    const [e1, n1] = toEN(latOf(y + 1), lonOf(x + 1));
    const [sx0, sy0] = toScreen(e0, n0), [sx1, sy1] = toScreen(e1, n1);
    const href = template.replace("{z}", z).replace("{x}", x).replace("{y}", ((y % nTiles) + nTiles) % nTiles);
    parts.push(`<image href="${href.replace(/"/g, "")}" x="${sx0.toFixed(1)}" y="${sy0.toFixed(1)}" width="${(sx1 - sx0).toFixed(1)}" height="${(sy1 - sy0).toFixed(1)}" preserveAspectRatio="none" opacity="0.75"/>`);
  }
  layer.innerHTML = parts.join("");
}

// -- render loop ---------------------------------------------------------------------------------
let renderPending = false;
function scheduleRender() { if (!renderPending) { renderPending = true; requestAnimationFrame(render); } }

function render() {
  renderPending = false;
  const box = $("map").getBoundingClientRect();
  view.w = Math.max(100, box.width); view.h = Math.max(100, box.height);
  if (view.follow) followView();
  $("world").setAttribute("transform", `matrix(${view.scale} 0 0 ${-view.scale} ${view.w / 2 - view.scale * view.cx} ${view.h / 2 + view.scale * view.cy})`);
  const key = `${view.w}|${view.h}|${view.cx.toFixed(1)}|${view.cy.toFixed(1)}|${view.scale.toFixed(5)}|${$("tiles-on").checked}`;
  if (key !== view.key) { view.key = key; drawGrid(); drawTiles(); }
  drawTruth();
  drawTick();
  drawAircraft();
  drawTable();
  const phase = S.phase || "—";
  $("phase").textContent = `phase ${phase}`;
  $("phase").className = `badge phase-${phase}`;
  $("clock").textContent = finite(S.tVehicle) ? `t = ${S.tVehicle.toFixed(1)} s` : "t = —";
  $("map-tools").classList.toggle("following", view.follow);
}

// -- pan and zoom (turn following off; "follow" turns it back on) --------------------------------
function setupMapInput() {
  const map = $("map");
  let drag = null;
  map.addEventListener("pointerdown", (e) => { drag = { x: e.clientX, y: e.clientY }; map.classList.add("dragging"); map.setPointerCapture(e.pointerId); });
  map.addEventListener("pointermove", (e) => {
    if (!drag) return;
    view.follow = false;
    view.cx -= (e.clientX - drag.x) / view.scale; view.cy += (e.clientY - drag.y) / view.scale;
    drag = { x: e.clientX, y: e.clientY };
    scheduleRender();
  });
  const end = () => { drag = null; map.classList.remove("dragging"); };
  map.addEventListener("pointerup", end); map.addEventListener("pointercancel", end);
  map.addEventListener("wheel", (e) => {
    e.preventDefault();
    view.follow = false;
    const box = map.getBoundingClientRect();
    const [we, wn] = toWorld(e.clientX - box.left, e.clientY - box.top);
    view.scale *= Math.exp(-e.deltaY * 0.0015);
    view.scale = Math.min(200, Math.max(0.005, view.scale));
    const [ae, an] = toWorld(e.clientX - box.left, e.clientY - box.top);
    view.cx += we - ae; view.cy += wn - an;
    scheduleRender();
  }, { passive: false });
  $("fit").addEventListener("click", () => { view.follow = true; view.scale = 1e9; scheduleRender(); });
  $("tiles-on").addEventListener("change", () => { view.key = ""; scheduleRender(); });
  $("tiles-url").addEventListener("change", () => { view.key = ""; scheduleRender(); });
  window.addEventListener("resize", scheduleRender);
}

// -- live: WebSocket with reconnection -----------------------------------------------------------
let ws = null;
let retryMs = 500;

function setConn(state, text) {
  const el = $("conn");
  el.dataset.state = state;
  el.textContent = text;
  el.className = `badge ${state === "live" ? "conn-ok" : state === "lost" || state === "stale" ? "conn-bad" : "conn-wait"}`;
}

function connect() {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
  ws = new WebSocket(url);
  ws.onopen = () => { retryMs = 500; };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch { return; }
    S.messages += 1;
    S.lastMessageAt = performance.now();
    if ($("conn").dataset.state === "stale") setConn("live", "connected");
    if (msg.type === "hello") {
      if (S.session !== null && S.session !== msg.session) resetModel();  // a restarted daemon
      S.session = msg.session; S.hello = msg;
      clearEvents();  // the hello is followed by the server's backlog of events
      document.body.dataset.session = msg.session;
      setConn("live", "connected");
    } else if (msg.type === "aircraft") onAircraft(msg);
    else if (msg.type === "tick") onTick(msg, false);
    else if (msg.type === "event") addEvent(msg);
    scheduleRender();
  };
  ws.onclose = () => {
    setConn("lost", `disconnected, retrying in ${(retryMs / 1000).toFixed(1)} s`);
    setTimeout(connect, retryMs);
    retryMs = Math.min(3000, retryMs * 2);
  };
}

// the daemon sends its aircraft at least once a second: a silent open socket means a stuck daemon
const STALE_MS = 3000;
function watchStaleness() {
  if (ws && ws.readyState === WebSocket.OPEN && S.lastMessageAt !== undefined) {
    const silent = performance.now() - S.lastMessageAt;
    if (silent > STALE_MS) setConn("stale", `no data for ${(silent / 1000).toFixed(0)} s`);
  }
}

async function sendCommand(command) {
  const token = $("token").value.trim();
  const out = $("command-result");
  out.textContent = `${command}…`;
  try {
    const res = await fetch("/api/command", {
      method: "POST",
      headers: { "Content-Type": "application/json", Authorization: `Bearer ${token}` },
      body: JSON.stringify({ command }),
    });
    const body = await res.json().catch(() => ({}));
    out.textContent = res.ok ? `${command}: accepted (phase ${body.phase ?? "?"})` : `${command} refused: ${body.error || res.status}`;
    out.dataset.status = String(res.status);
  } catch (err) {
    out.textContent = `${command} failed: ${err}`;
    out.dataset.status = "error";
  }
}

function setupControls() {
  const m = /(?:^|[#&])token=([^&]+)/.exec(location.hash);
  if (m) {
    sessionStorage.setItem("gcs-token", decodeURIComponent(m[1]));
    history.replaceState(null, "", location.pathname + location.search);  // keep the token out of the address bar
  }
  $("token").value = sessionStorage.getItem("gcs-token") || "";
  $("token").addEventListener("change", () => sessionStorage.setItem("gcs-token", $("token").value.trim()));
  $("engage").addEventListener("click", () => sendCommand("engage"));
  $("disengage").addEventListener("click", () => sendCommand("disengage"));
}

// -- replay: the whole run in memory, played here -------------------------------------------------
const player = { ticks: [], events: [], truth: [], t: 0, t0: 0, t1: 0, playing: false, speed: 5, index: -1, evIndex: -1, trIndex: -1, last: null };

function lastAtOrBefore(list, t) {  // index of the last item with t_s <= t (items sorted by t_s), or -1
  let lo = 0, hi = list.length - 1, ans = -1;
  while (lo <= hi) { const mid = (lo + hi) >> 1; if (list[mid].t_s <= t) { ans = mid; lo = mid + 1; } else hi = mid - 1; }
  return ans;
}

function seek(t) {
  player.t = Math.min(Math.max(t, player.t0), player.t1);
  const i = lastAtOrBefore(player.ticks, player.t);
  const j = lastAtOrBefore(player.events, player.t);
  const k = lastAtOrBefore(player.truth, player.t);
  if (i < player.index || i - player.index > TRAIL_POINTS) {  // backwards or a long jump: rebuild
    const keepSession = S.session; resetModel(); S.session = keepSession;
    // replay the last TRAIL_POINTS ticks: enough to refill every ring as continuous play would
    player.index = Math.max(-1, i - TRAIL_POINTS); player.evIndex = Math.max(-1, j - MAX_EVENTS); player.trIndex = Math.max(-1, k - TARGET_POINTS);
  }
  if (j < player.evIndex) { clearEvents(); player.evIndex = Math.max(-1, j - MAX_EVENTS); }
  for (let x = player.index + 1; x <= i; x++) onTick(player.ticks[x], true);
  for (let x = player.evIndex + 1; x <= j; x++) addEvent(player.events[x]);
  for (let x = player.trIndex + 1; x <= k; x++) onTruth(player.truth[x]);
  player.index = i; player.evIndex = j; player.trIndex = k;
  S.tVehicle = player.t;
  $("slider").value = String(player.t);
  $("replay-time").textContent = `${player.t.toFixed(1)} / ${player.t1.toFixed(1)} s`;
  scheduleRender();
}

function playFrame(now) {
  if (!player.playing) return;
  const dt = player.last === null ? 0 : (now - player.last) / 1000;
  player.last = now;
  seek(player.t + dt * player.speed);
  if (player.t >= player.t1) { setPlaying(false); return; }
  requestAnimationFrame(playFrame);
}

function setPlaying(on) {
  player.playing = on;
  player.last = null;
  $("play").textContent = on ? "❚❚ pause" : "▶ play";
  if (on) { if (player.t >= player.t1) seek(player.t0); requestAnimationFrame(playFrame); }
}

function replayKeys(e) {  // space: play / pause; left / right: one tick back / on
  if (e.target instanceof HTMLInputElement && e.target.type === "text") return;
  if (e.key === " ") { e.preventDefault(); setPlaying(!player.playing); }
  else if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
    e.preventDefault();
    const i = Math.max(0, Math.min(player.ticks.length - 1, player.index + (e.key === "ArrowRight" ? 1 : -1)));
    if (player.ticks.length) seek(player.ticks[i].t_s);
  }
}

async function startReplay() {
  setConn("loading", "loading run");
  const doc = await (await fetch("/api/replay")).json();
  const byTime = (a, b) => a.t_s - b.t_s;
  player.ticks = doc.ticks.filter((t) => finite(t.t_s)).sort(byTime);
  player.events = doc.events.filter((e) => finite(e.t_s)).sort(byTime);
  player.truth = (doc.truth || []).filter((e) => finite(e.t_s)).sort(byTime);
  for (const e of doc.events) if (!finite(e.t_s)) addEvent(e);  // before the first tick
  player.t0 = player.ticks.length ? player.ticks[0].t_s : 0;
  player.t1 = player.ticks.length ? player.ticks[player.ticks.length - 1].t_s : 0;
  S.origin = doc.meta && doc.meta.origin;
  setAttrs($("slider"), { min: player.t0, max: player.t1, step: 0.1 });
  $("slider").addEventListener("input", () => { seek(Number($("slider").value)); });
  $("play").addEventListener("click", () => setPlaying(!player.playing));
  $("speed").addEventListener("change", () => { player.speed = Number($("speed").value); });
  player.speed = Number($("speed").value);
  document.addEventListener("keydown", replayKeys);
  setConn("live", `replay: ${player.ticks.length} ticks`);
  seek(player.t0);
}

// -- a hook for tests and tools: what the page shows, in metres ----------------------------------
window.gcsView = {
  model: S,
  player,
  view,
  ellipseOf,
  seek: (t) => seek(t),
  snapshot() {
    return {
      session: S.session,
      connection: $("conn").dataset.state,
      messages: S.messages,
      aircraft: [...S.aircraft.entries()].map(([sysid, a]) => ({ sysid, ...a.row, trail: a.trail.size })),
      targetTrail: S.targetTrail.size,
      tick: S.tick ? S.tick.k : null,
      events: $("events").childElementCount,
      nodes: document.getElementsByTagName("*").length,
    };
  },
};

async function main() {
  setupMapInput();
  setupControls();
  const hello = await (await fetch("/api/config")).json();
  S.hello = hello;
  S.live = hello.mode === "live";
  if (hello.origin) S.origin = hello.origin;
  document.body.classList.toggle("replay", !S.live);
  document.body.classList.toggle("has-truth", !!hello.truth);
  $("mode-badge").textContent = S.live ? "live" : "replay";
  $("title").textContent = hello.title || `${(hello.sysids || []).length} aircraft, ${hello.planner || ""}`;
  if (S.live) { connect(); setInterval(watchStaleness, 1000); }
  else { $("replay-bar").hidden = false; await startReplay(); }
  scheduleRender();
}

main();
