// coneslam studio: one page, plain canvas. The server (harness/studio/server.py) reads and writes tracks,
// validates them, runs the car and sensors, replays runs through the node and evaluates them.
"use strict";

const COLORS = { blue: "#1f5fd6", yellow: "#e6c200", orange: "#ff7f0e", big_orange: "#d94a00", unknown: "#888" };
const CONE_RADIUS_M = { blue: 0.15, yellow: 0.15, orange: 0.15, big_orange: 0.25, unknown: 0.15 };
const PICK_PX = 10;

const S = {
  mode: "draw",
  tool: "blue",
  track: { name: "my_track", cones: [], car_start: [0, 0, 0] },
  view: { scale: 12, ox: 0, oy: 0 },  // screen = (x * scale + ox, -y * scale + oy)
  validation: null,
  drag: null,
  hover: null,
  drive: { ws: null, state: null, trail: [], detections: [], keys: new Set(), running: false, runDir: null, fov: 0, range: 0 },
  viewData: null,
  layers: { truth: true, map: true, truthPath: true, posePath: true },
  snapshot: -1,
  live: { ws: null, msg: null, map: [], pose: null, path: [], status: null, overlay: null, retry: null, fitted: false,
          layers: { map: true, path: true, overlay: true } },
  lastFrameMs: 0,
  drawn: {},
};
window.studio = S;

const $ = (id) => document.getElementById(id);
const canvas = $("canvas");
const ctx = canvas.getContext("2d");

function setStatus(text, isError) {
  const el = $("status");
  el.textContent = text;
  el.className = "status" + (isError ? " error" : "");
}

async function api(path, body) {
  const opts = body === undefined ? {} : { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) };
  const r = await fetch(path, opts);
  let data;
  try { data = await r.json(); } catch (e) { throw new Error(`${path}: HTTP ${r.status}, not JSON`); }
  if (!r.ok) throw new Error(data.error || `${path}: HTTP ${r.status}`);
  return data;
}

// --- view transform -------------------------------------------------------------------------------------
function resize() {
  const r = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  canvas.width = Math.max(1, Math.round(r.width * dpr));
  canvas.height = Math.max(1, Math.round(r.height * dpr));
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  requestRender();
}
function cssSize() { const r = canvas.getBoundingClientRect(); return [r.width, r.height]; }
function w2s(x, y) { return [x * S.view.scale + S.view.ox, -y * S.view.scale + S.view.oy]; }
function s2w(px, py) { return [(px - S.view.ox) / S.view.scale, -(py - S.view.oy) / S.view.scale]; }
S.worldToScreen = w2s;
S.screenToWorld = s2w;

function fitTo(points) {
  const [w, h] = cssSize();
  if (!points.length) { S.view.scale = 12; S.view.ox = w / 2; S.view.oy = h / 2; requestRender(); return; }
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  for (const p of points) { x0 = Math.min(x0, p[0]); x1 = Math.max(x1, p[0]); y0 = Math.min(y0, p[1]); y1 = Math.max(y1, p[1]); }
  const span = Math.max(x1 - x0, y1 - y0, 10);
  S.view.scale = Math.min(w, h) * 0.85 / span;
  S.view.ox = w / 2 - (x0 + x1) / 2 * S.view.scale;
  S.view.oy = h / 2 + (y0 + y1) / 2 * S.view.scale;
  requestRender();
}
S.fitTo = fitTo;

// --- drawing --------------------------------------------------------------------------------------------
let renderQueued = false;
function requestRender() {
  if (renderQueued) return;
  renderQueued = true;
  requestAnimationFrame(() => { renderQueued = false; render(); });
}

function drawGrid(w, h) {
  const [wx0, wy1] = s2w(0, 0), [wx1, wy0] = s2w(w, h);
  const steps = [1, 2, 5, 10, 20, 50, 100, 200, 500];
  let step = steps.find((s) => s * S.view.scale >= 25) || 1000;
  ctx.lineWidth = 1;
  for (const [st, col] of [[step, "#e3e3e3"], [step * 5, "#c8c8c8"]]) {
    ctx.strokeStyle = col;
    ctx.beginPath();
    for (let x = Math.ceil(wx0 / st) * st; x <= wx1; x += st) { const [px] = w2s(x, 0); ctx.moveTo(px, 0); ctx.lineTo(px, h); }
    for (let y = Math.ceil(wy0 / st) * st; y <= wy1; y += st) { const [, py] = w2s(0, y); ctx.moveTo(0, py); ctx.lineTo(w, py); }
    ctx.stroke();
  }
  ctx.strokeStyle = "#999";
  ctx.beginPath();
  const [ax, ay] = w2s(0, 0);
  ctx.moveTo(ax, 0); ctx.lineTo(ax, h); ctx.moveTo(0, ay); ctx.lineTo(w, ay);
  ctx.stroke();
  ctx.fillStyle = "#777";
  ctx.font = "11px sans-serif";
  ctx.fillText(`grid ${step} m`, w - 70, 14);
}

// cones: one path per colour, so 1000 cones are a handful of draw calls
function drawCones(cones, opts = {}) {
  const byTag = {};
  for (const c of cones) (byTag[c[2]] = byTag[c[2]] || []).push(c);
  let n = 0;
  for (const tag of Object.keys(byTag)) {
    const rpx = Math.max(opts.minPx || 2.5, (CONE_RADIUS_M[tag] || 0.15) * S.view.scale);
    ctx.beginPath();
    for (const c of byTag[tag]) {
      const [px, py] = w2s(c[0], c[1]);
      ctx.moveTo(px + rpx, py);
      ctx.arc(px, py, rpx, 0, 2 * Math.PI);
      n++;
    }
    if (opts.ring) { ctx.strokeStyle = COLORS[tag] || "#888"; ctx.lineWidth = 2; ctx.stroke(); }
    else { ctx.fillStyle = COLORS[tag] || "#888"; ctx.globalAlpha = opts.alpha || 1; ctx.fill(); ctx.globalAlpha = 1; }
  }
  return n;
}

function drawCircles(cones, radiusM, color) {
  ctx.beginPath();
  const r = radiusM * S.view.scale;
  for (const c of cones) { const [px, py] = w2s(c[0], c[1]); ctx.moveTo(px + r, py); ctx.arc(px, py, r, 0, 2 * Math.PI); }
  ctx.strokeStyle = color; ctx.lineWidth = 1; ctx.stroke();
}

function drawPath(points, color, width, ix = 1, iy = 2) {
  if (!points || points.length < 2) return;
  ctx.beginPath();
  for (let i = 0; i < points.length; i++) {
    const [px, py] = w2s(points[i][ix], points[i][iy]);
    if (i === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
  }
  ctx.strokeStyle = color; ctx.lineWidth = width; ctx.stroke();
}

function drawCar(x, y, yaw, color) {
  const [px, py] = w2s(x, y);
  const L = Math.max(2.0 * S.view.scale, 12), W = Math.max(1.2 * S.view.scale, 7);
  ctx.save();
  ctx.translate(px, py);
  ctx.rotate(-yaw);
  ctx.fillStyle = color;
  ctx.beginPath();
  ctx.moveTo(L, 0); ctx.lineTo(-0.3 * L, W / 2); ctx.lineTo(-0.3 * L, -W / 2); ctx.closePath();
  ctx.fill();
  ctx.restore();
}

function drawFindings() {
  const v = S.validation;
  if (!v) return;
  ctx.font = "11px sans-serif";
  for (const f of v.findings) {
    if (f.x_m === null || f.x_m === undefined) continue;
    const [px, py] = w2s(f.x_m, f.y_m);
    ctx.strokeStyle = f.level === "error" ? "#c00" : "#e07000";
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(px, py, 9, 0, 2 * Math.PI); ctx.stroke();
    if (S.view.scale > 6) { ctx.fillStyle = ctx.strokeStyle; ctx.fillText(f.message, px + 11, py - 6); }
  }
}

function render() {
  const t0 = performance.now();
  const [w, h] = cssSize();
  ctx.fillStyle = "#fafafa";
  ctx.fillRect(0, 0, w, h);
  drawGrid(w, h);
  const drawn = {};
  if (S.mode === "draw") {
    drawn.track = drawCones(S.track.cones);
    const [sx, sy, syaw] = S.track.car_start;
    drawCar(sx, sy, syaw, "#2a9d4b");
    drawFindings();
    if (S.drag && S.drag.kind === "line") {
      const pts = linePoints(S.drag.from, S.drag.to);
      drawCones(pts.map((p) => [p[0], p[1], $("line-tag").value]), { alpha: 0.5 });
    }
  } else if (S.mode === "drive") {
    drawn.track = drawCones(S.track.cones, { alpha: 0.35 });
    const st = S.drive.state;
    drawPath(S.drive.trail, "#2a9d4b", 2, 0, 1);
    if (st) {
      // field of view
      const [px, py] = w2s(st.x, st.y);
      ctx.fillStyle = "rgba(90,141,238,0.08)";
      ctx.beginPath(); ctx.moveTo(px, py);
      ctx.arc(px, py, S.drive.range * S.view.scale, -st.yaw - S.drive.fov / 2, -st.yaw + S.drive.fov / 2);
      ctx.closePath(); ctx.fill();
      drawn.detections = drawCones(S.drive.detections, { ring: true, minPx: 4 });
      drawCar(st.x, st.y, st.yaw, "#2a9d4b");
    }
  } else if (S.mode === "view" && S.viewData) {
    const d = S.viewData;
    if (S.layers.truth) { drawCircles(d.track.cones, 0.5, "#bbb"); drawn.truth = drawCones(d.track.cones, { alpha: 0.45 }); }
    if (S.layers.truthPath) drawPath(d.truth, "#2a9d4b", 1.5);
    let snapT = null;
    if (S.layers.posePath && d.poses) {
      const poses = S.snapshot >= 0 ? d.poses.filter((p) => p[0] <= d.timeline[S.snapshot].t_s) : d.poses;
      drawPath(poses, "#c0392b", 1.5);
    }
    if (S.layers.map && d.map) {
      let cones = d.map;
      if (S.snapshot >= 0 && d.timeline.length) { cones = d.timeline[S.snapshot].cones; snapT = d.timeline[S.snapshot].t_s; }
      drawn.map = drawCones(cones, { ring: true, minPx: 3.5 });
    }
    if (snapT !== null && d.poses && d.poses.length) {
      let k = 0; while (k + 1 < d.poses.length && d.poses[k + 1][0] <= snapT) k++;
      const p = d.poses[k]; const q = d.poses[Math.min(k + 1, d.poses.length - 1)];
      drawCar(p[1], p[2], Math.atan2(q[2] - p[2], q[1] - p[1]), "#c0392b");
    }
  } else if (S.mode === "live") {
    const L = S.live;
    if (L.layers.overlay && L.overlay) { drawCircles(L.overlay.cones, 0.5, "#bbb"); drawn.overlay = drawCones(L.overlay.cones, { ring: true, minPx: 3 }); }
    if (L.layers.path) drawPath(L.path, "#c0392b", 1.5, 0, 1);
    if (L.layers.map) drawn.liveMap = drawCones(L.map, { minPx: 3.5 });
    if (L.pose) { drawCar(L.pose.x, L.pose.y, L.pose.yaw, "#c0392b"); drawn.livePose = 1; }
  }
  S.drawn = drawn;
  S.lastFrameMs = performance.now() - t0;
  const [mx, my] = S.hover || [0, 0];
  const [wx, wy] = s2w(mx, my);
  $("hud").textContent = `x ${wx.toFixed(2)} m  y ${wy.toFixed(2)} m   render ${S.lastFrameMs.toFixed(2)} ms`;
}
S.render = render;

// frame timing over n animation frames (render time and the interval between frames)
S.benchFrames = function (n) {
  return new Promise((resolve) => {
    const renderMs = [], intervalMs = [];
    let last = null, k = 0;
    function frame(ts) {
      if (last !== null) intervalMs.push(ts - last);
      last = ts;
      S.view.ox += 0.5;  // pan a little so every frame redraws everything
      render();
      renderMs.push(S.lastFrameMs);
      if (++k < n) requestAnimationFrame(frame);
      else {
        const sorted = (a) => [...a].sort((p, q) => p - q);
        const mean = (a) => a.reduce((s, v) => s + v, 0) / a.length;
        const r = sorted(renderMs), iv = sorted(intervalMs);
        resolve({ frames: n, render_mean_ms: mean(r), render_p95_ms: r[Math.floor(0.95 * (r.length - 1))],
                  interval_mean_ms: mean(iv), interval_p95_ms: iv[Math.floor(0.95 * (iv.length - 1))],
                  cones: S.drawn.track || S.drawn.truth || 0 });
      }
    }
    requestAnimationFrame(frame);
  });
};

// --- draw tools -----------------------------------------------------------------------------------------
function snap(p) {
  if (!$("snap").checked) return p;
  return [Math.round(p[0] * 2) / 2, Math.round(p[1] * 2) / 2];
}
function linePoints(a, b) {
  const spacing = Math.max(0.5, parseFloat($("line-spacing").value) || 4);
  const d = Math.hypot(b[0] - a[0], b[1] - a[1]);
  const n = Math.max(1, Math.round(d / spacing));
  const pts = [];
  for (let i = 0; i <= n; i++) pts.push([a[0] + (b[0] - a[0]) * i / n, a[1] + (b[1] - a[1]) * i / n]);
  return d < 1e-6 ? [a] : pts;
}
function pickCone(px, py) {
  let best = -1, bestD = PICK_PX;
  S.track.cones.forEach((c, i) => {
    const [cx, cy] = w2s(c[0], c[1]);
    const d = Math.hypot(cx - px, cy - py);
    if (d <= bestD) { best = i; bestD = d; }
  });
  return best;
}
function round4(v) { return Math.round(v * 1e4) / 1e4; }
function trackChanged() {
  $("cone-count").textContent = `${S.track.cones.length} cones`;
  scheduleValidation();
  requestRender();
}
S.trackChanged = trackChanged;

function eventPos(e) { const r = canvas.getBoundingClientRect(); return [e.clientX - r.left, e.clientY - r.top]; }

canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("mousedown", (e) => {
  canvas.focus();
  const [px, py] = eventPos(e);
  const wp = snap(s2w(px, py));
  if (e.button === 1 || (S.mode !== "draw" && e.button === 0)) { S.drag = { kind: "pan", last: [px, py] }; return; }
  if (S.mode !== "draw") return;
  if (e.button === 2) { const i = pickCone(px, py); if (i >= 0) { S.track.cones.splice(i, 1); trackChanged(); } return; }
  if (e.button !== 0) return;
  const tool = S.tool;
  if (tool in COLORS) {
    S.track.cones.push([round4(wp[0]), round4(wp[1]), tool]);
    trackChanged();
  } else if (tool === "delete") {
    const i = pickCone(px, py); if (i >= 0) { S.track.cones.splice(i, 1); trackChanged(); }
  } else if (tool === "move") {
    const i = pickCone(px, py);
    S.drag = i >= 0 ? { kind: "cone", index: i } : { kind: "pan", last: [px, py] };
  } else if (tool === "line") {
    S.drag = { kind: "line", from: wp, to: wp };
  } else if (tool === "start") {
    S.track.car_start = [round4(wp[0]), round4(wp[1]), S.track.car_start[2]];
    S.drag = { kind: "start", from: wp };
    trackChanged();
  }
});
window.addEventListener("mousemove", (e) => {
  const [px, py] = eventPos(e);
  S.hover = [px, py];
  const d = S.drag;
  if (!d) { requestRender(); return; }
  const wp = snap(s2w(px, py));
  if (d.kind === "pan") { S.view.ox += px - d.last[0]; S.view.oy += py - d.last[1]; d.last = [px, py]; }
  else if (d.kind === "cone") { const c = S.track.cones[d.index]; c[0] = round4(wp[0]); c[1] = round4(wp[1]); d.moved = true; }
  else if (d.kind === "line") d.to = wp;
  else if (d.kind === "start") {
    const dx = wp[0] - d.from[0], dy = wp[1] - d.from[1];
    if (Math.hypot(dx, dy) > 0.3) S.track.car_start[2] = Math.round(Math.atan2(dy, dx) * 1e6) / 1e6;
  }
  requestRender();
});
window.addEventListener("mouseup", () => {
  const d = S.drag;
  S.drag = null;
  if (!d) return;
  if (d.kind === "line") {
    const tag = $("line-tag").value;
    // a line that starts or ends on a cone of its colour (a corner) does not put a second cone there
    const near = (p) => S.track.cones.some((c) => c[2] === tag && Math.hypot(c[0] - p[0], c[1] - p[1]) < 0.3);
    for (const p of linePoints(d.from, d.to)) if (!near(p)) S.track.cones.push([round4(p[0]), round4(p[1]), tag]);
    trackChanged();
  } else if (d.kind === "cone" || d.kind === "start") trackChanged();
  requestRender();
});
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const [px, py] = eventPos(e);
  const [wx, wy] = s2w(px, py);
  const f = Math.exp(-e.deltaY * 0.0015);
  S.view.scale = Math.min(400, Math.max(0.2, S.view.scale * f));
  S.view.ox = px - wx * S.view.scale;
  S.view.oy = py + wy * S.view.scale;
  requestRender();
}, { passive: false });

document.querySelectorAll(".tool").forEach((b) => b.addEventListener("click", () => {
  S.tool = b.dataset.tool;
  document.querySelectorAll(".tool").forEach((o) => o.classList.toggle("active", o === b));
  if (S.tool in COLORS) $("line-tag").value = S.tool;
}));

// --- validation -----------------------------------------------------------------------------------------
let validateTimer = null;
let validateSeq = 0;
function scheduleValidation() {
  clearTimeout(validateTimer);
  validateTimer = setTimeout(runValidation, 200);
}
async function runValidation() {
  const seq = ++validateSeq;
  const el = $("validation");
  try {
    const v = await api("/api/validate", { track: currentTrack() });
    if (seq !== validateSeq) return;
    S.validation = v;
    const fmt = (x) => (x === null || x === undefined ? "–" : x.toFixed(2));
    let html = `<div>closed loop: <b data-testid="val-closed">${v.closed === null ? "–" : v.closed ? "yes" : "no"}</b>,
      width ${fmt(v.width_min_m)}–${fmt(v.width_max_m)} m, max spacing ${fmt(v.spacing_max_m)} m,
      start gate: <b data-testid="val-gate">${v.start_gate ? "yes" : "no"}</b></div>`;
    if (!v.findings.length) html += `<div class="ok">no findings</div>`;
    const shown = v.findings.slice(0, 8);
    for (const f of shown) html += `<div class="${f.level}">${f.level}: ${escapeHtml(f.message)}</div>`;
    if (v.findings.length > shown.length) html += `<div>… ${v.findings.length - shown.length} more (circled on the canvas)</div>`;
    el.innerHTML = html;
    el.dataset.state = "done";
  } catch (e) {
    el.textContent = `validation failed: ${e.message}`;
  }
  requestRender();
}
function escapeHtml(s) { return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c])); }

function currentTrack() {
  return { name: $("track-name").value.trim() || "studio", cones: S.track.cones, car_start: S.track.car_start };
}
function setTrack(t, fit = true) {
  S.track = { name: t.name, cones: t.cones.map((c) => [c[0], c[1], c[2]]), car_start: [...t.car_start] };
  $("track-name").value = t.name;
  if (fit) fitTo(S.track.cones.concat([S.track.car_start]));
  trackChanged();
}
S.setTrack = setTrack;
S.currentTrack = currentTrack;

// --- files ----------------------------------------------------------------------------------------------
$("save-track").addEventListener("click", async () => {
  try {
    const r = await api("/api/track/save", { path: $("track-path").value, track: currentTrack() });
    setStatus(`saved ${r.path}`);
  } catch (e) { setStatus(e.message, true); }
});
$("load-track").addEventListener("click", async () => {
  try {
    const r = await api("/api/track/load", { path: $("track-path").value });
    setTrack(r.track);
    setStatus(`loaded ${r.path} (${r.track.cones.length} cones)`);
  } catch (e) { setStatus(e.message, true); }
});
$("clear-track").addEventListener("click", () => { S.track.cones = []; S.track.car_start = [0, 0, 0]; trackChanged(); setStatus("cleared"); });
$("repo-tracks").addEventListener("change", async () => {
  const p = $("repo-tracks").value;
  if (!p) return;
  try {
    const r = await api("/api/track/load", { path: p });
    setTrack(r.track);
    setStatus(`loaded ${r.path} (${r.track.cones.length} cones)`);
  } catch (e) { setStatus(e.message, true); }
});
$("upload-track").addEventListener("change", async () => {
  const f = $("upload-track").files[0];
  if (!f) return;
  try {
    const r = await api("/api/track/parse", { name: f.name, text: await f.text() });
    setTrack(r.track);
    setStatus(`imported ${f.name} (${r.track.cones.length} cones${r.track.car_start_inferred ? ", start pose inferred: check it" : ""})`);
  } catch (e) { setStatus(e.message, true); }
  $("upload-track").value = "";
});

// --- tabs -----------------------------------------------------------------------------------------------
function setMode(mode) {
  S.mode = mode;
  document.querySelectorAll(".tab").forEach((b) => b.classList.toggle("active", b.dataset.tab === mode));
  for (const m of ["draw", "drive", "view", "live"]) $(`panel-${m}`).classList.toggle("hidden", m !== mode);
  if (mode === "view") refreshRuns();
  if (mode === "live") liveConnect(); else liveDisconnect();
  requestRender();
}
document.querySelectorAll(".tab").forEach((b) => b.addEventListener("click", () => setMode(b.dataset.tab)));
S.setMode = setMode;

// --- drive ----------------------------------------------------------------------------------------------
const KEYMAP = { ArrowUp: "up", KeyW: "up", ArrowDown: "down", KeyS: "down", ArrowLeft: "left", KeyA: "left", ArrowRight: "right", KeyD: "right" };
function controls() {
  const k = S.drive.keys;
  return { type: "controls", throttle: k.has("up") ? 1 : 0, brake: k.has("down") ? 1 : 0,
           steer: (k.has("left") ? 1 : 0) - (k.has("right") ? 1 : 0) };
}
function sendControls() {
  const ws = S.drive.ws;
  if (ws && ws.readyState === WebSocket.OPEN && S.drive.running) ws.send(JSON.stringify(controls()));
}
window.addEventListener("keydown", (e) => {
  if (S.mode !== "drive" || !(e.code in KEYMAP) || e.target.tagName === "INPUT") return;
  e.preventDefault();
  if (!S.drive.keys.has(KEYMAP[e.code])) { S.drive.keys.add(KEYMAP[e.code]); sendControls(); }
});
window.addEventListener("keyup", (e) => {
  if (!(e.code in KEYMAP)) return;
  S.drive.keys.delete(KEYMAP[e.code]);
  sendControls();
});

$("drive-start").addEventListener("click", () => {
  const d = S.drive;
  if (d.ws) d.ws.close();
  const ws = new WebSocket(`ws://${location.host}/ws/drive`);
  d.ws = ws; d.trail = []; d.detections = []; d.state = null; d.running = false; d.keys.clear();
  ws.onopen = () => {
    const closed = !!(S.validation && S.validation.closed);
    ws.send(JSON.stringify({ type: "start", track: currentTrack(), seed: parseInt($("seed").value, 10) || 0, closed }));
  };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "started") {
      d.running = true; d.fov = m.fov_rad; d.range = m.range_max_m;
      $("drive-stop").disabled = false; $("run-slam").disabled = true;
      setStatus("driving: arrows / WASD");
      const [sx, sy] = S.track.car_start;
      fitTo([[sx - 25, sy - 25], [sx + 25, sy + 25]]);
      canvas.focus();
    } else if (m.type === "state") {
      d.state = m;
      const last = d.trail[d.trail.length - 1];
      if (!last || Math.hypot(m.x - last[0], m.y - last[1]) > 0.2) d.trail.push([m.x, m.y]);
      if (m.detections) d.detections = m.detections;
      $("drive-status").textContent = `t ${m.t_s.toFixed(1)} s  v ${m.v_mps.toFixed(1)} m/s  ${m.distance_m.toFixed(1)} m\n` +
        `frames ${m.frames}  real-time factor ${m.rtf.toFixed(3)}  ` +
        `(sim alone ${m.compute_rtf ? m.compute_rtf.toFixed(0) + "× real time" : "–"})`;
      $("drive-status").dataset.distance = m.distance_m.toFixed(3);
      // keep the car in view
      const [px, py] = w2s(m.x, m.y), [w, h] = cssSize();
      if (px < w * 0.15 || px > w * 0.85 || py < h * 0.15 || py > h * 0.85) { S.view.ox += w / 2 - px; S.view.oy += h / 2 - py; }
      requestRender();
    } else if (m.type === "recorded") {
      d.running = false; d.runDir = m.run_dir;
      $("run-dir").value = m.run_dir;
      $("drive-stop").disabled = true; $("run-slam").disabled = false;
      setStatus(`recorded ${m.run_dir} (${m.frames} cone frames, ${m.distance_m.toFixed(1)} m)`);
      ws.close();
    } else if (m.type === "error") {
      setStatus(`drive: ${m.message}`, true);
      if (!d.running) ws.close();
    }
  };
  ws.onerror = () => setStatus("drive: the connection failed", true);
});
$("drive-stop").addEventListener("click", () => {
  const ws = S.drive.ws;
  S.drive.keys.clear();
  if (ws && ws.readyState === WebSocket.OPEN) { ws.send(JSON.stringify({ type: "stop", record: true })); setStatus("recording…"); }
});
$("run-slam").addEventListener("click", async () => {
  const run = $("run-dir").value;
  if (!run) return;
  $("run-slam").disabled = true;
  setStatus("replaying through coneslam-node…");
  try {
    const r = await api("/api/slam", { run_dir: run, algorithm: $("algorithm").value });
    $("slam-log").textContent = r.log;
    $("view-run-dir").value = run;
    $("view-out-dir").value = r.out_dir;
    setMode("view");
    await openView(run, r.out_dir);
  } catch (e) { setStatus(e.message, true); $("slam-log").textContent = e.message; }
  $("run-slam").disabled = false;
});

// --- view -----------------------------------------------------------------------------------------------
async function refreshRuns() {
  try {
    const r = await api("/api/runs");
    const sel = $("view-runs");
    sel.innerHTML = `<option value="">(${r.runs.length} runs)</option>`;
    for (const run of r.runs) for (const out of run.outputs.length ? run.outputs : [""]) {
      const o = document.createElement("option");
      o.value = JSON.stringify([run.run_dir, out]);
      o.textContent = out ? `${run.run_dir} → ${out.split("/").pop()}` : `${run.run_dir} (no node output)`;
      sel.appendChild(o);
    }
  } catch (e) { setStatus(e.message, true); }
}
$("view-runs").addEventListener("change", () => {
  if (!$("view-runs").value) return;
  const [run, out] = JSON.parse($("view-runs").value);
  $("view-run-dir").value = run; $("view-out-dir").value = out;
  openView(run, out);
});
$("view-load").addEventListener("click", () => openView($("view-run-dir").value, $("view-out-dir").value));
document.querySelectorAll("[data-layer]").forEach((c) => c.addEventListener("change", () => { S.layers[c.dataset.layer] = c.checked; requestRender(); }));
$("timeline-slider").addEventListener("input", () => {
  const d = S.viewData;
  const k = parseInt($("timeline-slider").value, 10);
  if (!d || !d.timeline.length || k >= d.timeline.length) { S.snapshot = -1; $("timeline-label").textContent = "final map"; }
  else { S.snapshot = k; $("timeline-label").textContent = `t = ${(d.timeline[k].t_s - d.timeline[0].t_s).toFixed(1)} s, ${d.timeline[k].cones.length} cones`; }
  requestRender();
});

async function openView(run, out) {
  setStatus("evaluating…");
  const el = $("eval-table");
  el.dataset.state = "loading";
  try {
    const d = await api("/api/view", { run_dir: run, out_dir: out || null });
    S.viewData = d; S.snapshot = -1;
    const sl = $("timeline-slider");
    sl.max = String(d.timeline ? d.timeline.length : 0); sl.value = sl.max;
    $("timeline-label").textContent = "final map";
    fitTo(d.track.cones.map((c) => [c[0], c[1]]));
    drawErrorChart(d.pose_error || []);
    drawLatencyChart(d.latency);
    el.innerHTML = d.tables ? ["summary", "classes", "oracle"].map((k) => tableHtml(d.tables[k], k)).join("") : "<p>no node outputs: the run alone</p>";
    el.dataset.state = "done";
    setStatus(d.map ? `${run}: ${d.map.length} cones in the node's map, ${d.track.cones.length} true` : `${run}: no node outputs`);
  } catch (e) { el.dataset.state = "error"; el.textContent = e.message; setStatus(e.message, true); }
  requestRender();
}
S.openView = openView;

function tableHtml(t, key) {
  if (!t || !t.header) return "";
  return `<table data-testid="table-${key}"><tr>${t.header.map((h) => `<th>${escapeHtml(h)}</th>`).join("")}</tr>` +
    t.rows.map((r) => `<tr>${r.map((c) => `<td>${escapeHtml(c)}</td>`).join("")}</tr>`).join("") + "</table>";
}

function chartFrame(c) {
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  g.fillStyle = "#fff"; g.fillRect(0, 0, c.width, c.height);
  g.strokeStyle = "#999"; g.strokeRect(30.5, 5.5, c.width - 36, c.height - 25);
  g.fillStyle = "#444"; g.font = "10px sans-serif";
  return g;
}
function drawErrorChart(series) {
  const c = $("error-chart"), g = chartFrame(c);
  if (!series.length) { g.fillText("no poses", 40, 60); return; }
  const t0 = series[0][0], t1 = series[series.length - 1][0];
  const emax = Math.max(0.1, ...series.map((p) => p[1] || 0));
  const X = (t) => 31 + (t - t0) / Math.max(t1 - t0, 1e-6) * (c.width - 37), Y = (e) => c.height - 20 - e / emax * (c.height - 26);
  g.beginPath();
  series.forEach((p, i) => { if (p[1] === null) return; if (i === 0) g.moveTo(X(p[0]), Y(p[1])); else g.lineTo(X(p[0]), Y(p[1])); });
  g.strokeStyle = "#c0392b"; g.stroke();
  g.fillStyle = "#444";
  g.fillText(emax.toFixed(2), 2, 12); g.fillText("0", 20, c.height - 20);
  g.fillText("0", 31, c.height - 6); g.fillText((t1 - t0).toFixed(0), c.width - 20, c.height - 6);
}
function drawLatencyChart(lat) {
  const c = $("latency-chart"), g = chartFrame(c);
  if (!lat || !lat.available || !lat.counts) { g.fillText("no latency histogram in stats.json", 40, 60); return; }
  let last = lat.counts.length - 1; while (last > 0 && !lat.counts[last]) last--;
  const counts = lat.counts.slice(0, last + 1), edges = lat.edges_us.slice(0, last + 2);
  const cmax = Math.max(1, ...counts), bw = (c.width - 37) / counts.length;
  g.fillStyle = "#7f7f7f";
  counts.forEach((n, i) => { const hgt = n / cmax * (c.height - 26); g.fillRect(31 + i * bw, c.height - 20 - hgt, bw - 1, hgt); });
  g.fillStyle = "#444";
  edges.forEach((e, i) => { if (i % 3 === 0) g.fillText(String(e), 31 + i * bw - 4, c.height - 6); });
  g.fillText(`median ${lat.median_us} p99 ${lat.p99_us} max ${lat.max_us}`, 40, 16);
}

// --- live -----------------------------------------------------------------------------------------------
// The server reads the node's DDS topics (harness/studio/live.py) and sends a "live" message at a bounded
// rate: the pose, the path points added since the last message, the map and the status when they changed.
const MAX_LIVE_PATH = 20000;
function liveConnect() {
  const L = S.live;
  clearTimeout(L.retry);
  if (L.ws && L.ws.readyState <= WebSocket.OPEN) return;
  const ws = new WebSocket(`ws://${location.host}/ws/live`);
  L.ws = ws;
  $("live-state").textContent = "connecting to the studio server…";
  ws.onmessage = (ev) => { if (L.ws === ws) liveMessage(JSON.parse(ev.data)); };
  ws.onclose = () => {
    if (L.ws !== ws) return;
    L.ws = null;
    if (S.mode === "live") {
      setLiveState("none", "the studio server closed the live connection; retrying…");
      L.retry = setTimeout(liveConnect, 1000);
    }
  };
}
function liveDisconnect() {
  const L = S.live;
  clearTimeout(L.retry);
  if (L.ws) { const ws = L.ws; L.ws = null; ws.close(); }
}
function setLiveState(kind, text) {
  const el = $("live-state");
  el.textContent = text;
  el.className = `live-state ${kind}`;
  el.dataset.state = kind;
}
function liveMessage(m) {
  const L = S.live;
  L.msg = m;
  L.count = (L.count || 0) + 1;
  if (m.path_reset) L.path = [];
  if (m.path_append && m.path_append.length) {
    L.path.push(...m.path_append);
    if (L.path.length > MAX_LIVE_PATH) L.path.splice(0, L.path.length - MAX_LIVE_PATH);
  }
  if (m.map) { L.map = m.map.cones; if (!L.fitted && L.map.length) { L.fitted = true; fitTo(L.map); } }
  if (m.status) L.status = m.status;
  L.pose = m.pose;
  const where = `DDS domain ${m.domain}${m.loopback ? " (loopback)" : ""}`;
  if (m.error) setLiveState("none", m.error);
  else if (!m.seen) {
    const pubs = m.matched.map + m.matched.pose + m.matched.status;
    setLiveState("none", pubs ? `a publisher matched on ${where}, no sample yet` :
      `no node seen on ${where} (waiting ${m.waited_s.toFixed(0)} s)`);
  } else if (m.silent) setLiveState("warn", `node silent for ${m.age_s.toFixed(1)} s on ${where}`);
  else setLiveState("ok", `live: ${where}, ${L.map.length} cones in the map`);
  const st = L.status;
  $("live-mode").textContent = st ? st.backend_name : "–";
  $("live-node-mode").textContent = st ? st.mode_name : "–";
  $("live-algo").textContent = st ? `· ${st.algorithm}, lap ${st.fields.lap}` : "";
  if (st) {
    $("live-faults").innerHTML = st.fault_names.length
      ? st.fault_names.map((n) => `<span class="fault" data-fault="${escapeHtml(n)}">${escapeHtml(n)}</span>`).join("")
      : `<span class="nofault">no faults</span>`;
    $("live-faults").dataset.faults = String(st.faults);
    const f = st.fields, rows = [];
    for (const k of Object.keys(f)) {
      const v = f[k];
      rows.push(`${k} ${v === null ? "–" : typeof v === "number" && !Number.isInteger(v) ? v.toFixed(3) : v}`);
    }
    $("live-counters").textContent = rows.join("\n");
  }
  if (L.pose) {
    const p = L.pose;
    $("live-pose").textContent = `x ${p.x.toFixed(2)} m  y ${p.y.toFixed(2)} m  yaw ${(p.yaw * 180 / Math.PI).toFixed(1)}°` +
      (p.v_mps === null ? "" : `  v ${p.v_mps.toFixed(1)} m/s`);
    if ($("live-follow").checked) {
      const [px, py] = w2s(p.x, p.y), [w, h] = cssSize();
      if (px < w * 0.15 || px > w * 0.85 || py < h * 0.15 || py > h * 0.85) { S.view.ox += w / 2 - px; S.view.oy += h / 2 - py; }
    }
  }
  const rej = Object.entries(m.rejected).map(([k, v]) => `${k} ${v}`).join(", ") || "none";
  $("live-rx").textContent = `samples   map ${m.samples.map}  pose ${m.samples.pose}  status ${m.samples.status}\n` +
    `malformed map ${m.malformed.map}  pose ${m.malformed.pose}  status ${m.malformed.status}\n` +
    `rejected  ${rej}\npublishers map ${m.matched.map}  pose ${m.matched.pose}  status ${m.matched.status}` +
    (m.last_error ? `\nlast error: ${m.last_error}` : "");
  $("live-rx").dataset.malformed = String(m.malformed.map + m.malformed.pose + m.malformed.status);
  $("live-rx").dataset.rejected = String(Object.values(m.rejected).reduce((a, b) => a + b, 0));
  requestRender();
}
document.querySelectorAll("[data-live-layer]").forEach((c) => c.addEventListener("change", () => { S.live.layers[c.dataset.liveLayer] = c.checked; requestRender(); }));
$("live-fit").addEventListener("click", () => {
  const L = S.live;
  const pts = L.map.map((c) => [c[0], c[1]]).concat(L.overlay ? L.overlay.cones : []).concat(L.pose ? [[L.pose.x, L.pose.y]] : []);
  fitTo(pts);
});
$("live-overlay").addEventListener("change", async () => {
  const p = $("live-overlay").value;
  if (!p) { S.live.overlay = null; requestRender(); return; }
  try {
    const r = await api("/api/track/load", { path: p });
    S.live.overlay = r.track;
    if (!S.live.map.length) fitTo(r.track.cones);
    setStatus(`overlay ${r.path} (${r.track.cones.length} cones)`);
  } catch (e) { setStatus(e.message, true); }
  requestRender();
});

// --- start ----------------------------------------------------------------------------------------------
window.addEventListener("resize", resize);
(async function init() {
  resize();
  fitTo([]);
  try {
    const info = await api("/api/info");
    S.info = info;
    const sel = $("repo-tracks");
    sel.innerHTML = `<option value="">(choose)</option>` + info.tracks.map((t) => `<option>${escapeHtml(t)}</option>`).join("");
    $("live-overlay").innerHTML = `<option value="">(none)</option>` + info.tracks.map((t) => `<option>${escapeHtml(t)}</option>`).join("");
    $("live-state").textContent = `DDS domain ${info.live.domain}${info.live.loopback ? " (loopback)" : ""}: open this tab to listen`;
    if (info.node_error) setStatus(info.node_error, true); else setStatus(`workdir ${info.workdir}`);
  } catch (e) { setStatus(e.message, true); }
  trackChanged();
  document.body.dataset.ready = "1";
})();
