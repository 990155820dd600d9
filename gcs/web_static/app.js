// heliform gcs web: the live fleet view. Plain JS, no libraries; frames from /ws (see gcs/webview.py).
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const COLORS = ["#1971c2", "#e8590c", "#2f9e44", "#9c36b5", "#c2255c", "#0c8599", "#f08c00", "#5c940d"];
const W = 480, H = 360, PAD = 28, MIN_SPAN_M = 20;
const LATE_SHOWN_PCT = 5;  // gcs.status.LATE_SHOWN_PCT (tests/test_gcs_webview.py keeps them equal)
const token = new URLSearchParams(location.hash.slice(1)).get("token");
const state = { frame: null, frames: 0, connected: false, formations: "", lastEvent: 0 };
window.heliform = state; // for tests and the curious: the newest frame and a frame count

function color(sysid) { return COLORS[(sysid - 1) % COLORS.length]; }
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}
function fmt(v, d) { return v === null || v === undefined ? "–" : Number(v).toFixed(d); }

// --- views -------------------------------------------------------------------------------------------
// A view maps a NED point to (horizontal, vertical) metres: top (east, north), side (north, -down).
const VIEWS = {
  top: { h: p => p[1], v: p => p[0], hName: "east", vName: "north" },
  side: { h: p => p[0], v: p => -p[2], hName: "north", vName: "alt" },
};

function bounds(view, vehicles) {
  const hs = [], vs = [];
  for (const r of vehicles) {
    for (const p of [r.position_ned_m, r.ghost_ned_m, ...(r.trail_ned_m || [])]) {
      if (p) { hs.push(view.h(p)); vs.push(view.v(p)); }
    }
  }
  if (!hs.length) { hs.push(0); vs.push(0); }
  let h0 = Math.min(...hs), h1 = Math.max(...hs), v0 = Math.min(...vs), v1 = Math.max(...vs);
  const span = Math.max(MIN_SPAN_M, (h1 - h0) * 1.15, (v1 - v0) * 1.15 * (W - 2 * PAD) / (H - 2 * PAD));
  const hc = (h0 + h1) / 2, vc = (v0 + v1) / 2;
  const scale = (W - 2 * PAD) / span; // px per metre, the same on both axes
  return {
    scale,
    x: h => W / 2 + (h - hc) * scale,
    y: v => H / 2 - (v - vc) * scale,
    h0: hc - (W / 2) / scale, h1: hc + (W / 2) / scale, v0: vc - (H / 2) / scale, v1: vc + (H / 2) / scale,
  };
}

function niceStep(span) {
  const raw = span / 6, mag = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (raw <= m * mag) return m * mag;
  return 10 * mag;
}

function drawView(svg, name, frame) {
  const view = VIEWS[name];
  const vehicles = frame.vehicles;
  const b = bounds(view, vehicles);
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  const grid = el("g", {}, svg);
  const step = niceStep(b.h1 - b.h0);
  for (let h = Math.ceil(b.h0 / step) * step; h <= b.h1; h += step) {
    el("line", { x1: b.x(h), x2: b.x(h), y1: 0, y2: H, class: "grid" }, grid);
    el("text", { x: b.x(h) + 2, y: H - 4, class: "axis-label" }, grid).textContent = `${view.hName} ${h.toFixed(0)}`;
  }
  for (let v = Math.ceil(b.v0 / step) * step; v <= b.v1; v += step) {
    el("line", { x1: 0, x2: W, y1: b.y(v), y2: b.y(v), class: "grid" }, grid);
    el("text", { x: 2, y: b.y(v) - 2, class: "axis-label" }, grid).textContent = `${view.vName} ${v.toFixed(0)}`;
  }
  const pos = {};
  for (const r of vehicles) if (r.position_ned_m) pos[r.sysid] = r.position_ned_m;
  // trails
  for (const r of vehicles) {
    const pts = (r.trail_ned_m || []).map(p => `${b.x(view.h(p)).toFixed(1)},${b.y(view.v(p)).toFixed(1)}`);
    if (pts.length > 1) el("polyline", { points: pts.join(" "), class: "trail", stroke: color(r.sysid) }, svg);
  }
  // leader -> follower links
  for (const r of vehicles) {
    const p = pos[r.sysid];
    for (const j of r.leaders || []) {
      const q = pos[j];
      if (!p || !q) continue;
      const lost = (r.lost_leaders || []).includes(j);
      el("line", {
        x1: b.x(view.h(q)), y1: b.y(view.v(q)), x2: b.x(view.h(p)), y2: b.y(view.v(p)),
        class: "link-line", stroke: lost ? "#c92a2a" : "#556", "data-link": `${j}-${r.sysid}`,
      }, svg);
    }
  }
  // ghosts: the desired slots
  for (const r of vehicles) {
    const g = r.ghost_ned_m;
    if (!g) continue;
    el("circle", {
      cx: b.x(view.h(g)), cy: b.y(view.v(g)), r: 7, class: "ghost", stroke: color(r.sysid),
      "data-ghost": r.sysid,
    }, svg);
  }
  // markers with heading
  for (const r of vehicles) {
    const p = r.position_ned_m;
    if (!p) continue;
    const yaw = r.yaw_rad || 0;
    const x = b.x(view.h(p)), y = b.y(view.v(p));
    const m = el("g", {
      class: "marker", id: `${name}-marker-${r.sysid}`, "data-sysid": r.sysid,
      "data-north-m": p[0], "data-east-m": p[1], "data-down-m": p[2], "data-yaw-rad": yaw,
      transform: `translate(${x.toFixed(1)},${y.toFixed(1)})`,
    }, svg);
    if (name === "top") {
      el("polygon", {
        points: "0,-11 7,8 0,4 -7,8", fill: color(r.sysid), stroke: "#1d2330", "stroke-width": 1,
        transform: `rotate(${(yaw * 180 / Math.PI).toFixed(1)})`,
      }, m);
    } else {
      el("circle", { r: 5, fill: color(r.sysid), stroke: "#1d2330", "stroke-width": 1 }, m);
      el("line", { x1: 0, y1: 0, x2: (12 * Math.cos(yaw)).toFixed(1), y2: 0, stroke: "#1d2330", "stroke-width": 2 }, m);
    }
    el("text", { x: 9, y: -9, class: "marker-label" }, m).textContent = String(r.sysid);
  }
}

// --- table, chart, events ----------------------------------------------------------------------------
function drawTable(frame) {
  const body = document.querySelector("#status tbody");
  body.textContent = "";
  for (const r of frame.vehicles) {
    const tr = document.createElement("tr");
    tr.dataset.sysid = r.sysid;
    const errs = r.errors ? Object.entries(r.errors).map(([k, v]) => `${k}=${fmt(v, 2)}`).join(" ") : "–";
    // An agent late on LATE_SHOWN_PCT of its ticks or more (gcs.status): starved, its formation at risk.
    const late = r.late_pct !== null && r.late_pct !== undefined && r.late_pct >= LATE_SHOWN_PCT;
    let mode = r.crashes ? `${r.mode_name} · crashed${r.crashes > 1 ? ` ×${r.crashes}` : ""}` : r.mode_name;
    if (late) mode += ` · late ${fmt(r.late_pct, 0)} %`;
    const cells = [
      r.sysid, mode, r.link, r.heartbeat_age_s === null ? "–" : `${fmt(r.heartbeat_age_s, 1)} s`,
      `${fmt(r.loss_percent, 1)} %`, r.role || "–", (r.leaders || []).join(", ") || "–", r.formation || "–", errs,
    ];
    cells.forEach((c, i) => {
      const td = document.createElement("td");
      td.textContent = String(c);
      if (i === 1 && (r.crashes || late)) td.className = r.crashes ? "crashed" : "late";
      if (i === 2) td.className = `link-${r.link}`;
      if (i === 8) td.className = "errors";
      tr.appendChild(td);
    });
    body.appendChild(tr);
  }
}

function drawChart(frame) {
  const cv = document.getElementById("chart"), ctx = cv.getContext("2d");
  const w = cv.width, h = cv.height, pad = 34;
  ctx.clearRect(0, 0, w, h);
  const series = [];
  let tMax = -Infinity, yMax = 0.05;
  for (const r of frame.vehicles) {
    if (r.role === "leader") continue; // a leader's errors are path tracking, not formation keeping
    const names = new Set();
    for (const [, e] of r.error_history) Object.keys(e).forEach(k => names.add(k));
    let dash = 0;
    for (const n of names) {
      const pts = r.error_history.filter(([, e]) => n in e).map(([t, e]) => [t, e[n]]);
      series.push({ name: `${r.sysid}: ${n}`, color: color(r.sysid), dash: dash++, pts });
      for (const [t, v] of pts) { tMax = Math.max(tMax, t); yMax = Math.max(yMax, Math.abs(v)); }
    }
  }
  const t0 = tMax - 60;
  ctx.strokeStyle = "#e1e4ea"; ctx.fillStyle = "#889"; ctx.font = "10px sans-serif"; ctx.lineWidth = 1;
  for (const f of [-1, -0.5, 0, 0.5, 1]) {
    const y = h / 2 - f * (h / 2 - 10);
    ctx.beginPath(); ctx.moveTo(pad, y); ctx.lineTo(w, y); ctx.stroke();
    ctx.fillText((f * yMax).toFixed(2), 2, y + 3);
  }
  ctx.fillText("last 60 s (m / rad)", pad + 4, 12);
  const legend = document.getElementById("legend");
  legend.textContent = "";
  for (const s of series) {
    ctx.strokeStyle = s.color; ctx.lineWidth = 1.5;
    ctx.setLineDash([[], [6, 3], [2, 2], [8, 2, 2, 2]][s.dash % 4]);
    ctx.beginPath();
    s.pts.filter(([t]) => t >= t0).forEach(([t, v], i) => {
      const x = pad + (t - t0) / 60 * (w - pad), y = h / 2 - v / yMax * (h / 2 - 10);
      if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y);
    });
    ctx.stroke();
    const span = document.createElement("span");
    span.style.color = s.color;
    span.textContent = s.name;
    legend.appendChild(span);
  }
  ctx.setLineDash([]);
}

function drawEvents(frame) {
  const last = frame.events.length ? frame.events[frame.events.length - 1].id : 0;
  if (last === state.lastEvent) return;
  state.lastEvent = last;
  const ol = document.getElementById("events");
  ol.textContent = "";
  for (const e of [...frame.events].reverse()) {
    const li = document.createElement("li");
    li.className = e.kind;
    const at = new Date(Date.now() - (frame.t_s - e.t_s) * 1000); // event times are the server's monotonic s
    li.textContent = `${at.toLocaleTimeString()} ${e.kind}: ${e.text}`;
    ol.appendChild(li);
  }
}

// --- commands --------------------------------------------------------------------------------------
async function send(body, question) {
  if (!token) return;
  if (!window.confirm(question)) return;
  const out = document.getElementById("cmd-result");
  out.textContent = "sending…";
  try {
    const r = await fetch("/api/command", {
      method: "POST", headers: { "Content-Type": "application/json", "X-Heliform-Token": token },
      body: JSON.stringify(body),
    });
    const doc = await r.json();
    const failed = Object.entries(doc.failed || {}).map(([s, why]) => `vehicle ${s}: ${why}`);
    out.textContent = r.ok ? (doc.ok ? `ok for vehicle(s) ${doc.sysids.join(", ")}` : failed.join("; "))
      : `refused (${r.status}): ${doc.error}`;
  } catch (err) {
    out.textContent = `failed: ${err}`;
  }
}

function drawControls(frame) {
  const key = frame.formations.join("\n");
  if (key === state.formations) return;
  state.formations = key;
  const box = document.getElementById("formation-buttons");
  box.textContent = "";
  for (const name of frame.formations) {
    const btn = document.createElement("button");
    btn.textContent = `Formation: ${name}`;
    btn.dataset.formation = name;
    btn.disabled = !token;
    btn.addEventListener("click", () =>
      send({ action: "formation", formation: name }, `Change every helicopter to formation "${name}"?`));
    box.appendChild(btn);
  }
}

function setupControls() {
  for (const id of ["hold", "land"]) {
    const btn = document.getElementById(id);
    btn.disabled = !token;
    btn.addEventListener("click", () =>
      send({ action: id }, id === "land" ? "Land every helicopter now?" : "Put every helicopter in hold?"));
  }
  document.getElementById("cmd-note").textContent = token ? "" :
    "Read-only: open the URL that heliform gcs web printed (it carries the command token) to command.";
}

// --- live feed ---------------------------------------------------------------------------------------
function render(frame) {
  state.frame = frame;
  state.frames += 1;
  drawView(document.getElementById("top"), "top", frame);
  drawView(document.getElementById("side"), "side", frame);
  drawTable(frame);
  drawChart(frame);
  drawEvents(frame);
  drawControls(frame);
  document.getElementById("info").textContent =
    `fleet ${frame.fleet} · GCS udp ${frame.gcs_port} · ${frame.vehicles.length} vehicle(s)` +
    (frame.zenoh ? "" : " · no agent status (no --zenoh-connect)");
}

function connect() {
  const conn = document.getElementById("conn");
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.onopen = () => { state.connected = true; conn.textContent = "live"; conn.className = "conn on"; };
  ws.onmessage = ev => render(JSON.parse(ev.data));
  ws.onclose = () => {
    state.connected = false; conn.textContent = "disconnected, retrying…"; conn.className = "conn off";
    setTimeout(connect, 1000);
  };
}

setupControls();
connect();
