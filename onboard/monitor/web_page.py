"""The HTML, CSS and script of the vehicle's web page (served by onboard/monitor/web.py).

One self-contained document (no external scripts or fonts: the vehicle has no internet). It
opens ``events`` (server-sent events) and redraws from each JSON update: health table, output
state, the map (SVG, north up, east right, world NED metres) and the camera frame with the boxes
of the discovered objects (a canvas over ``camera.jpg``). URLs are relative, so the page works
behind BlueOS' ``/extensionv2/<name>/`` proxy. ``{{VEHICLE}}`` and ``{{FOXGLOVE}}`` are filled
in by the server.
"""

PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>OASIS</title>
<style>
 body { font-family: system-ui, sans-serif; margin: 0; background: #10161c; color: #dde3e8; }
 header { display: flex; align-items: center; gap: 1em; padding: .5em 1em; background: #18222b; }
 header h1 { font-size: 1.2em; margin: 0; }
 main { display: grid; grid-template-columns: minmax(320px, 1fr) minmax(320px, 1fr); gap: .8em; padding: .8em; }
 section { background: #18222b; border-radius: 6px; padding: .6em .8em; }
 h2 { font-size: 1em; margin: .2em 0 .5em; color: #9fb3c3; }
 table { border-collapse: collapse; width: 100%; font-size: .85em; }
 td, th { text-align: left; padding: 2px 6px; border-bottom: 1px solid #24313c; }
 .OK { color: #5fd38d; } .DEGRADED, .STARTING, .holding { color: #f2c14e; }
 .ERROR, .STALE, .STOPPED, .disconnected { color: #ff6b6b; } .sending { color: #5fd38d; }
 .badge { padding: 2px 8px; border-radius: 4px; background: #24313c; font-weight: bold; }
 a { color: #7cc4ff; }
 #map { width: 100%; height: 380px; background: #0c1116; border-radius: 4px; }
 #camwrap { position: relative; width: 100%; }
 #cam { width: 100%; display: block; border-radius: 4px; background: #0c1116; min-height: 120px; }
 #overlay { position: absolute; left: 0; top: 0; width: 100%; height: 100%; pointer-events: none; }
 #events { font-size: .8em; max-height: 10em; overflow-y: auto; margin: 0; padding-left: 1.2em; }
 .warn { color: #f2c14e; } .error { color: #ff6b6b; } .info { color: #9fb3c3; }
 .muted { color: #7d8d99; font-size: .85em; }
</style>
</head>
<body>
<header>
 <h1>OASIS &middot; <span id="vehicle">{{VEHICLE}}</span></h1>
 <span id="overall" class="badge">connecting</span>
 <span id="updated" class="muted"></span>
 <span style="flex:1"></span>
 <a id="foxglove" href="{{FOXGLOVE}}" target="_blank" rel="noopener">Open in Foxglove</a>
</header>
<main>
 <section>
  <h2>Output to ArduSub</h2>
  <div><span id="output-state" class="badge">no status</span> <span id="output-type"></span></div>
  <p id="output-why"></p>
  <table id="output-table"></table>
 </section>
 <section>
  <h2>Units</h2>
  <table><thead><tr><th>unit</th><th>state</th><th>status</th></tr></thead><tbody id="health"></tbody></table>
 </section>
 <section>
  <h2>Map and trajectory <span class="muted">(north up; grey odometry, blue corrected, dots landmarks)</span></h2>
  <svg id="map" viewBox="0 0 400 380" preserveAspectRatio="xMidYMid meet">
   <g id="grid"></g>
   <path id="traj-odometry" fill="none" stroke="#6b7780" stroke-width="1.5" vector-effect="non-scaling-stroke"></path>
   <path id="traj-corrected" fill="none" stroke="#4aa8ff" stroke-width="2" vector-effect="non-scaling-stroke"></path>
   <g id="landmarks"></g>
   <g id="vehicle-marker"></g>
  </svg>
  <div id="map-summary" class="muted"></div>
 </section>
 <section>
  <h2>Camera and discovered objects</h2>
  <div id="camwrap"><img id="cam" alt="no camera frame yet"><canvas id="overlay"></canvas></div>
  <div id="objects-summary" class="muted"></div>
 </section>
 <section style="grid-column: 1 / span 2">
  <h2>Events</h2>
  <ul id="events"></ul>
 </section>
</main>
<script>
"use strict";
const trajectories = { odometry: [], corrected: [] };
const JUMP_M = 3.0;  // metres between consecutive poses drawn as a break
const COLORS = ["#ff9f43", "#54a0ff", "#5f27cd", "#1dd1a1", "#feca57", "#ff6b6b", "#48dbfb", "#c8d6e5"];
let lastCameraSeq = -1, latestObjects = null;
const $ = (id) => document.getElementById(id);
const fmt = (v, d = 2) => (v === null || v === undefined) ? "-" : Number(v).toFixed(d);
function text(el, s) { el.textContent = s; }

function drawHealth(rows) {
  const body = $("health");
  body.replaceChildren(...rows.map((h) => {
    const tr = document.createElement("tr");
    tr.dataset.unit = h.name;
    for (const [cls, s] of [["", h.name], [h.state, h.state], ["", h.status + (h.last_error ? " (" + h.last_error + ")" : "")]]) {
      const td = document.createElement("td");
      if (cls) td.className = cls;
      td.textContent = s;
      tr.appendChild(td);
    }
    return tr;
  }));
}

function drawOutput(o, why) {
  const st = $("output-state");
  st.className = "badge " + (o ? o.state : "");
  text(st, o ? o.state : "no status");
  text($("output-type"), o ? o.message_type : "");
  text($("output-why"), why);
  const rows = o ? [["sent", o.sent], ["held back", o.suppressed], ["rate", fmt(o.rate_hz, 1) + " Hz"],
                    ["last sent", fmt(o.last_sent_age_s, 2) + " s ago"], ["reset counter", o.reset_counter],
                    ["ArduSub", o.autopilot_version || "-"]] : [];
  $("output-table").replaceChildren(...rows.map(([k, v]) => {
    const tr = document.createElement("tr");
    const a = document.createElement("td"); a.textContent = k;
    const b = document.createElement("td"); b.textContent = String(v);
    tr.append(a, b); return tr;
  }));
}

function drawMap(s) {
  for (const key of ["odometry", "corrected"]) {
    const t = s.trajectories[key];
    if (t.reset) trajectories[key] = [];
    trajectories[key].push(...t.points);
  }
  const pts = [...trajectories.odometry, ...trajectories.corrected, ...s.landmarks.map((l) => l.ned)];
  if (!pts.length) return;
  let minE = Infinity, maxE = -Infinity, minN = Infinity, maxN = -Infinity;
  for (const p of pts) { minN = Math.min(minN, p[0]); maxN = Math.max(maxN, p[0]); minE = Math.min(minE, p[1]); maxE = Math.max(maxE, p[1]); }
  const W = 400, H = 380, pad = 20;
  const span = Math.max(maxE - minE, maxN - minN, 2.0);
  const k = Math.min((W - 2 * pad), (H - 2 * pad)) / span;
  const cx = (minE + maxE) / 2, cy = (minN + maxN) / 2;
  const X = (e) => W / 2 + (e - cx) * k, Y = (n) => H / 2 - (n - cy) * k;
  for (const key of ["odometry", "corrected"]) {
    // a jump (a declared reset, a replay starting over) breaks the line instead of drawing across the map
    let d = "", prev = null;
    for (const p of trajectories[key]) {
      const jump = prev === null || Math.hypot(p[0] - prev[0], p[1] - prev[1]) > JUMP_M;
      d += (jump ? "M" : "L") + X(p[1]).toFixed(1) + "," + Y(p[0]).toFixed(1);
      prev = p;
    }
    $("traj-" + key).setAttribute("d", d);
  }
  const ns = "http://www.w3.org/2000/svg";
  $("landmarks").replaceChildren(...s.landmarks.map((l) => {
    const c = document.createElementNS(ns, "circle");
    c.setAttribute("cx", X(l.ned[1])); c.setAttribute("cy", Y(l.ned[0])); c.setAttribute("r", l.tentative ? 3 : 5);
    c.setAttribute("fill", l.tentative ? "none" : COLORS[((l.group % COLORS.length) + COLORS.length) % COLORS.length]);
    c.setAttribute("stroke", COLORS[((l.group % COLORS.length) + COLORS.length) % COLORS.length]);
    c.setAttribute("class", "landmark");
    const title = document.createElementNS(ns, "title");
    title.textContent = "landmark " + l.id + " (group " + l.group + ", " + l.observations + " observations)";
    c.appendChild(title); return c;
  }));
  const grid = [];
  const raw = span / 5, mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map((f) => f * mag).find((v) => v >= raw) || 10 * mag;  // a 1-2-5 scale bar near 1/5 of the map
  const bar = document.createElementNS(ns, "g");
  const line = document.createElementNS(ns, "line");
  line.setAttribute("x1", 10); line.setAttribute("x2", 10 + step * k); line.setAttribute("y1", H - 10); line.setAttribute("y2", H - 10);
  line.setAttribute("stroke", "#9fb3c3"); line.setAttribute("stroke-width", 2);
  const lab = document.createElementNS(ns, "text");
  lab.setAttribute("x", 12); lab.setAttribute("y", H - 14); lab.setAttribute("fill", "#9fb3c3"); lab.setAttribute("font-size", 11);
  lab.textContent = step + " m";
  bar.append(line, lab); grid.push(bar);
  $("grid").replaceChildren(...grid);
  const pose = s.corrected || s.odometry;
  if (pose && pose.ned[0] !== null) {
    const yaw = (pose.rpy_deg[2] || 0) * Math.PI / 180;
    const x = X(pose.ned[1]), y = Y(pose.ned[0]);
    const tri = document.createElementNS(ns, "polygon");
    const pt = (a, r) => (x + r * Math.sin(yaw + a)).toFixed(1) + "," + (y - r * Math.cos(yaw + a)).toFixed(1);
    tri.setAttribute("points", [pt(0, 10), pt(2.5, 7), pt(-2.5, 7)].join(" "));
    tri.setAttribute("fill", "#ffffff");
    $("vehicle-marker").replaceChildren(tri);
  }
  const m = s.map;
  text($("map-summary"), (m ? m.confirmed + " landmarks (" + m.tentative + " tentative), " + m.groups + " groups, " + m.keyframes + " keyframes; " : "no map yet; ")
       + (pose ? "position N " + fmt(pose.ned[0]) + " E " + fmt(pose.ned[1]) + " D " + fmt(pose.ned[2]) + " m" : "")
       + (s.dvl_altitude_m !== null ? ", altitude " + fmt(s.dvl_altitude_m) + " m" : ""));
}

function drawOverlay() {
  const img = $("cam"), cv = $("overlay");
  cv.width = img.clientWidth; cv.height = img.clientHeight;
  const g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  const o = latestObjects;
  if (!o || !o.width || !img.naturalWidth) return;
  const sx = cv.width / o.width, sy = cv.height / o.height;
  g.lineWidth = 2; g.font = "12px sans-serif";
  o.boxes.forEach((b, i) => {
    g.strokeStyle = g.fillStyle = COLORS[i % COLORS.length];
    g.strokeRect(b.x * sx, b.y * sy, b.w * sx, b.h * sy);
    g.fillText(b.label + " " + b.score.toFixed(2), b.x * sx + 2, Math.max(12, b.y * sy - 3));
  });
}

function drawCamera(s) {
  latestObjects = s.objects;
  if (s.camera && s.camera.seq !== lastCameraSeq) {
    lastCameraSeq = s.camera.seq;
    $("cam").src = "camera.jpg?seq=" + s.camera.seq;
  }
  text($("objects-summary"), s.objects ? s.objects.boxes.length + " objects in the latest processed frame; "
       + s.association.objects + " discovered since the page's server started" : "no objects yet");
  drawOverlay();
}

function drawEvents(ev) {
  $("events").replaceChildren(...ev.slice().reverse().map((e) => {
    const li = document.createElement("li"); li.className = e.level;
    li.textContent = new Date(e.wall_s * 1000).toISOString().substring(11, 19) + " " + e.text; return li;
  }));
}

function apply(s) {
  const ov = $("overall");
  ov.className = "badge " + s.overall; text(ov, s.overall);
  text($("updated"), "updated " + new Date(s.wall_time_s * 1000).toISOString().substring(11, 19) + " UTC");
  drawHealth(s.health); drawOutput(s.output, s.output_explanation); drawMap(s); drawCamera(s); drawEvents(s.events);
  document.body.dataset.updates = String(Number(document.body.dataset.updates || 0) + 1);
}

$("cam").addEventListener("load", drawOverlay);
window.addEventListener("resize", drawOverlay);
const source = new EventSource("events");
source.onmessage = (ev) => { try { apply(JSON.parse(ev.data)); } catch (e) { console.error(e); } };
source.onerror = () => { const ov = $("overall"); ov.className = "badge ERROR"; text(ov, "no connection to the vehicle"); };
</script>
</body>
</html>
"""
