// COMAN valve console: live state over Server-Sent Events, commands by POST, a small 3D view on a 2D canvas
// (no library, no network: it works offline, in any browser, with or without a GPU). All poses arrive in the
// robot's base frame (x forward, y left, z up) as 12 numbers: the 3x4 upper part of a matrix, row-major.
'use strict';

const stats = window.consoleStats = { frames: 0, fps: 0, states: 0, clouds: 0, answers: [], clicks: [] };
const view = { az: Math.PI * 0.62, el: 0.32, dist: 2.2, target: [0.3, 0.0, 0.1], fov: 0.9 };
const scene = { model: [], links: {}, cloud: null, valve: null, grasp: [], ground: null };
const series = [];          // [t, k_x_d, e_x] while rotating
let dirty = true;

// ---- small linear algebra ---------------------------------------------------------------------------------
function mul(a, b) {        // (3x4) * (3x4) as homogeneous matrices
  const o = new Array(12);
  for (let r = 0; r < 3; r++) {
    for (let c = 0; c < 4; c++) {
      o[4 * r + c] = a[4 * r] * b[c] + a[4 * r + 1] * b[4 + c] + a[4 * r + 2] * b[8 + c] + (c === 3 ? a[4 * r + 3] : 0);
    }
  }
  return o;
}
function apply(m, p) {
  return [m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3], m[4] * p[0] + m[5] * p[1] + m[6] * p[2] + m[7],
          m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11]];
}
function rot(m, v) { return [m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[4] * v[0] + m[5] * v[1] + m[6] * v[2],
                             m[8] * v[0] + m[9] * v[1] + m[10] * v[2]]; }
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => { const n = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / n, a[1] / n, a[2] / n]; };
const LIGHT = norm([0.4, 0.3, 0.85]);

// ---- the camera of the view -------------------------------------------------------------------------------
function camera(canvas) {
  const t = view.target, ce = Math.cos(view.el);
  const eye = [t[0] + view.dist * ce * Math.cos(view.az), t[1] + view.dist * ce * Math.sin(view.az),
               t[2] + view.dist * Math.sin(view.el)];
  const f = norm(sub(t, eye)), r = norm(cross(f, [0, 0, 1])), u = cross(r, f);
  const F = canvas.height / (2 * Math.tan(view.fov / 2));
  return {
    eye,
    project(p) {
      const d = sub(p, eye), z = dot(d, f);
      if (z < 0.05) return null;
      return [canvas.width / 2 + F * dot(d, r) / z, canvas.height / 2 - F * dot(d, u) / z, z];
    },
    scale(z) { return F / z; },
  };
}

// ---- shapes as shaded polygons ----------------------------------------------------------------------------
function boxFaces(m, s) {
  const [hx, hy, hz] = [s[0] / 2, s[1] / 2, s[2] / 2];
  const quads = [[[1, 0, 0], [[hx, -hy, -hz], [hx, hy, -hz], [hx, hy, hz], [hx, -hy, hz]]],
                 [[-1, 0, 0], [[-hx, hy, -hz], [-hx, -hy, -hz], [-hx, -hy, hz], [-hx, hy, hz]]],
                 [[0, 1, 0], [[hx, hy, -hz], [-hx, hy, -hz], [-hx, hy, hz], [hx, hy, hz]]],
                 [[0, -1, 0], [[-hx, -hy, -hz], [hx, -hy, -hz], [hx, -hy, hz], [-hx, -hy, hz]]],
                 [[0, 0, 1], [[hx, -hy, hz], [hx, hy, hz], [-hx, hy, hz], [-hx, -hy, hz]]],
                 [[0, 0, -1], [[hx, hy, -hz], [hx, -hy, -hz], [-hx, -hy, -hz], [-hx, hy, -hz]]]];
  return quads.map(([n, pts]) => [rot(m, n), pts.map((p) => apply(m, p))]);
}
function cylinderFaces(m, radius, length, n = 12) {
  const out = [], h = length / 2, ring = [];
  for (let k = 0; k < n; k++) { const a = 2 * Math.PI * k / n; ring.push([radius * Math.cos(a), radius * Math.sin(a)]); }
  for (let k = 0; k < n; k++) {
    const [a, b] = [ring[k], ring[(k + 1) % n]], mid = (2 * k + 1) * Math.PI / n;
    out.push([rot(m, [Math.cos(mid), Math.sin(mid), 0]),
              [[a[0], a[1], -h], [b[0], b[1], -h], [b[0], b[1], h], [a[0], a[1], h]].map((p) => apply(m, p))]);
  }
  out.push([rot(m, [0, 0, 1]), ring.map(([x, y]) => apply(m, [x, y, h]))]);
  out.push([rot(m, [0, 0, -1]), ring.slice().reverse().map(([x, y]) => apply(m, [x, y, -h]))]);
  return out;
}
function shade(rgba, n) {
  const k = 0.35 + 0.65 * Math.max(0, dot(n, LIGHT));
  return `rgba(${Math.round(255 * rgba[0] * k)},${Math.round(255 * rgba[1] * k)},${Math.round(255 * rgba[2] * k)},${rgba[3]})`;
}

// ---- drawing ----------------------------------------------------------------------------------------------
function drawGround(ctx, cam) {
  if (scene.ground === null) return;
  ctx.strokeStyle = '#2c333c';
  ctx.lineWidth = 1;
  for (let k = -10; k <= 10; k++) {
    for (const [a, b] of [[[k * 0.25, -2.5, scene.ground], [k * 0.25, 2.5, scene.ground]],
                          [[-2.5, k * 0.25, scene.ground], [2.5, k * 0.25, scene.ground]]]) {
      const p = cam.project(a), q = cam.project(b);
      if (p && q) { ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke(); }
    }
  }
}
function drawCloud(ctx, cam) {
  const c = scene.cloud;
  if (!c) return;
  for (let i = 0; i < c.mm.length / 3; i++) {
    const p = cam.project([c.mm[3 * i] / 1000, c.mm[3 * i + 1] / 1000, c.mm[3 * i + 2] / 1000]);
    if (!p) continue;
    ctx.fillStyle = `rgb(${c.rgb[3 * i]},${c.rgb[3 * i + 1]},${c.rgb[3 * i + 2]})`;
    ctx.fillRect(p[0] - 1, p[1] - 1, 2.5, 2.5);
  }
}
function robotPolygons(cam) {
  const polys = [];
  for (const v of scene.model) {
    const link = scene.links[v.link];
    if (!link) continue;
    const m = mul(link, v.origin);
    if (v.shape === 'sphere') {
      const p = cam.project([m[3], m[7], m[11]]);
      if (p) polys.push({ z: p[2], circle: [p[0], p[1], cam.scale(p[2]) * v.size[0]], fill: shade(v.rgba, LIGHT) });
      continue;
    }
    const faces = v.shape === 'box' ? boxFaces(m, v.size) : cylinderFaces(m, v.size[0], v.size[1]);
    for (const [n, pts] of faces) {
      if (dot(n, sub(pts[0], cam.eye)) >= 0) continue;           // facing away
      const proj = pts.map((p) => cam.project(p));
      if (proj.some((p) => p === null)) continue;
      polys.push({ z: proj.reduce((s, p) => s + p[2], 0) / proj.length, pts: proj, fill: shade(v.rgba, n) });
    }
  }
  return polys;
}
function drawValve(ctx, cam) {
  const v = scene.valve;
  if (!v) return;
  const m = v.pose, ring = [];
  for (let k = 0; k <= 48; k++) {
    const a = 2 * Math.PI * k / 48;
    ring.push(cam.project(apply(m, [v.radius * Math.cos(a), v.radius * Math.sin(a), 0])));
  }
  ctx.strokeStyle = v.carried ? '#4d8dff' : '#3ddc84';
  ctx.lineCap = 'round';
  for (let k = 0; k < 48; k++) {
    const [p, q] = [ring[k], ring[k + 1]];
    if (!p || !q) continue;
    ctx.lineWidth = Math.max(2, cam.scale(p[2]) * 0.024);
    ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
  }
  const c = cam.project(apply(m, [0, 0, 0])), a = cam.project(apply(m, [0, 0, 0.15]));
  if (c && a) { ctx.lineWidth = 2; ctx.beginPath(); ctx.moveTo(c[0], c[1]); ctx.lineTo(a[0], a[1]); ctx.stroke(); }
  ctx.fillStyle = '#ffd400';
  for (const g of scene.grasp) {
    const p = cam.project(g);
    if (p) { ctx.beginPath(); ctx.arc(p[0], p[1], Math.max(3, cam.scale(p[2]) * 0.03), 0, 2 * Math.PI); ctx.fill(); }
  }
}
function draw() {
  const canvas = document.getElementById('view3d'), ctx = canvas.getContext('2d');
  const cam = camera(canvas);
  ctx.fillStyle = '#101317';
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  drawGround(ctx, cam);
  drawCloud(ctx, cam);
  const polys = robotPolygons(cam).sort((a, b) => b.z - a.z);
  for (const p of polys) {
    ctx.fillStyle = p.fill;
    ctx.beginPath();
    if (p.circle) ctx.arc(p.circle[0], p.circle[1], Math.max(1, p.circle[2]), 0, 2 * Math.PI);
    else { ctx.moveTo(p.pts[0][0], p.pts[0][1]); for (const q of p.pts.slice(1)) ctx.lineTo(q[0], q[1]); }
    ctx.fill();
  }
  drawValve(ctx, cam);
  stats.frames += 1;
  stats.drawnPolygons = polys.length;
}
function drawPlot() {
  const canvas = document.getElementById('plot'), ctx = canvas.getContext('2d');
  ctx.fillStyle = '#101317';
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (series.length < 2) return;
  const t1 = series[series.length - 1][0], t0 = t1 - 60;
  const pts = series.filter((s) => s[0] >= t0);
  const kmax = Math.max(100, ...pts.map((s) => s[1])), emax = Math.max(5, ...pts.map((s) => s[2]));
  const X = (t) => 30 + (canvas.width - 40) * (t - t0) / 60;
  for (const [k, top, color] of [[1, kmax, '#4d8dff'], [2, emax, '#ff9f43']]) {
    ctx.strokeStyle = color; ctx.lineWidth = 1.5; ctx.beginPath();
    pts.forEach((s, i) => { const y = canvas.height - 15 - (canvas.height - 30) * s[k] / top;
                            if (i) ctx.lineTo(X(s[0]), y); else ctx.moveTo(X(s[0]), y); });
    ctx.stroke();
  }
  ctx.fillStyle = '#9aa';
  ctx.fillText(`k_x_d max ${kmax.toFixed(0)} N/m   e_x max ${emax.toFixed(1)} mm`, 35, 14);
}
function frame() {
  if (dirty) { dirty = false; draw(); }
  requestAnimationFrame(frame);
}
setInterval(() => { stats.fps = stats.frames - (stats._last || 0); stats._last = stats.frames; }, 1000);

// ---- live state -------------------------------------------------------------------------------------------
function row(k, v, cls) { return `<tr><td>${k}</td><td class="${cls || ''}">${v}</td></tr>`; }
function esc(s) { return String(s).replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' }[c])); }
function showState(s) {
  scene.links = s.links || {};
  scene.valve = s.valve;
  scene.grasp = s.grasp || [];
  const soles = Object.keys(scene.links).filter((n) => n.includes('sole')).map((n) => scene.links[n][11]);
  scene.ground = soles.length ? Math.min(...soles) : scene.ground;
  document.getElementById('simtime').textContent = `sim ${s.t.toFixed(1)} s`;
  const m = s.manipulation || {}, w = s.walking || {}, i = s.impedance || {};
  let html = '';
  html += row('state', esc(m.state || '?'), m.state === 'fault' ? 'bad' : 'ok');
  html += row('switch', m.enabled ? 'started' : 'stopped');
  html += row('last command', esc(`${m.last_command || '-'} ${m.last_command ? (m.accepted ? 'accepted' : 'rejected') : ''}`),
              m.accepted === false ? 'bad' : '');
  if (m.reason) html += row('reason', esc(m.reason), 'bad');
  html += row('valve turned', `${(m.angle_turned_deg || 0).toFixed(1)} deg (hands ${(m.angle_measured_deg || 0).toFixed(1)})`);
  html += row('rotate', `${(m.progress_deg || 0).toFixed(1)} / ${(m.rotate_angle_deg || 0).toFixed(1)} deg, cycles ${m.cycles || 0}`);
  html += row('valve data', s.valve ? `r ${(s.valve.radius * 1000).toFixed(0)} mm${s.valve.carried ? ' (odometry)' : ''}` : 'none',
              s.valve ? 'ok' : 'bad');
  html += row('walking', esc(`${w.state || '?'}${w.reason ? ': ' + w.reason : ''}`));
  if (s.approach) html += row('approach', esc(s.approach));
  html += row('impedance', esc(`${i.phase || '-'}, k_x_d ${(i.k_x_d || 0).toFixed(0)} N/m, e_x ${((i.e_x || 0) * 1000).toFixed(1)} mm${i.adapting ? ' (adapting)' : ''}`));
  for (const [arm, k] of Object.entries(i.stiffness || {})) {
    const fmt = (v) => v.map((x) => x.toFixed(0)).join(' / ');
    html += row(`${arm} K x/y/z`, esc(`desired ${fmt(k.desired)}, realized ${fmt(k.realized)} N/m (${k.frame})`));
  }
  if (i.fault) html += row('fault', esc(i.fault), 'bad');
  document.getElementById('state').innerHTML = html;
  if (i.phase === 'rotate') series.push([s.t, i.k_x_d || 0, (i.e_x || 0) * 1000]);
  if (series.length > 5000) series.splice(0, series.length - 5000);
  drawPlot();
  stats.states += 1;
  stats.lastState = s;
  dirty = true;
}
function connect() {
  const link = document.getElementById('link');
  const es = new EventSource('/events?token=' + encodeURIComponent(CONSOLE_TOKEN));
  es.onopen = () => { link.textContent = 'connected'; link.className = 'ok'; };
  es.onerror = () => { link.textContent = 'disconnected (retrying)'; link.className = 'bad'; };
  es.addEventListener('model', (e) => { scene.model = JSON.parse(e.data); dirty = true; });
  es.addEventListener('state', (e) => showState(JSON.parse(e.data)));
  es.addEventListener('cloud', (e) => { scene.cloud = JSON.parse(e.data); stats.clouds += 1; dirty = true; });
  es.addEventListener('overlay', (e) => { document.getElementById('overlay').src = JSON.parse(e.data).jpeg; });
}

// ---- commands ---------------------------------------------------------------------------------------------
function request(button) {
  const kind = button.dataset.kind;
  const num = (id) => Number(document.getElementById(id).value);
  if (kind === 'rotate') return { kind: 'command', word: 'rotate', angle_deg: num('rotate-deg') };
  if (kind === 'approach') return { kind: 'approach', rotation_deg: num('approach-deg') };
  if (kind === 'walk') return { kind: 'walk', forward: num('walk-forward'), lateral: num('walk-lateral'), rotate_deg: num('walk-rotate') };
  return JSON.parse(button.dataset.req);
}
async function send(button) {
  const answer = document.getElementById('answer');
  let req;
  try { req = request(button); } catch (err) { answer.textContent = `not sent: ${err}`; return; }
  stats.clicks.push({ t: Date.now(), req });
  try {
    const r = await fetch('/command', { method: 'POST', body: JSON.stringify(req),
      headers: { 'Content-Type': 'application/json', 'X-Console-Token': CONSOLE_TOKEN } });
    const body = await r.json();
    stats.answers.push(body);
    answer.textContent = body.message;
    answer.className = 'answer ' + (body.ok ? 'ok' : 'bad');
  } catch (err) {
    answer.textContent = `no answer from the console: ${err}`;
    answer.className = 'answer bad';
  }
}
for (const b of document.querySelectorAll('button')) b.addEventListener('click', () => send(b));

// ---- orbit and zoom ---------------------------------------------------------------------------------------
(function interact() {
  const canvas = document.getElementById('view3d');
  let drag = null;
  canvas.addEventListener('mousedown', (e) => { drag = [e.clientX, e.clientY]; });
  window.addEventListener('mouseup', () => { drag = null; });
  window.addEventListener('mousemove', (e) => {
    if (!drag) return;
    view.az -= 0.01 * (e.clientX - drag[0]);
    view.el = Math.min(1.5, Math.max(-0.2, view.el + 0.01 * (e.clientY - drag[1])));
    drag = [e.clientX, e.clientY];
    dirty = true;
  });
  canvas.addEventListener('wheel', (e) => { e.preventDefault(); view.dist = Math.min(10, Math.max(0.5, view.dist * (e.deltaY > 0 ? 1.1 : 0.9))); dirty = true; },
                          { passive: false });
})();
connect();
requestAnimationFrame(frame);
