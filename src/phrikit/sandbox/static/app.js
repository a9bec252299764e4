// phrikit sandbox page: draws the streamed state, turns mouse drags into pointer messages.
// No build step and no external resources. Units: metres, newtons, N m, seconds.
"use strict";

const phrikit = (window.phrikit = { state: null, history: [], config: null, errors: [], messages: [] });

const arm = document.getElementById("arm");
const ctx = arm.getContext("2d");
// The view: a square of SPAN metres around CENTER, drawn to scale.
const CENTER = [0.15, 0.2];
const SPAN = 1.0;
const GRAB_RADIUS_PX = 18;
const HISTORY_S = 10;

function toPixels(x, y) {
  const s = arm.width / SPAN;
  return [arm.width / 2 + (x - CENTER[0]) * s, arm.height / 2 - (y - CENTER[1]) * s];
}
function toMetres(px, py) {
  const s = arm.width / SPAN;
  return [CENTER[0] + (px - arm.width / 2) / s, CENTER[1] - (py - arm.height / 2) / s];
}
phrikit.toPixels = toPixels;

// --- connection --------------------------------------------------------------------
const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
function send(obj) {
  if (ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj));
}
phrikit.send = send;

ws.onmessage = (event) => {
  const m = JSON.parse(event.data);
  if (m.type === "state") {
    phrikit.state = m;
    phrikit.history.push(m);
    const cut = m.t - HISTORY_S;
    while (phrikit.history.length && (phrikit.history[0].t < cut || phrikit.history[0].t > m.t)) phrikit.history.shift();
    showTiming(m);
  } else {
    phrikit.messages.push(m);
    if (m.type === "hello") { phrikit.config = m.config; phrikit.limits = m.limits; buildControls(m.config); }
    else if (m.type === "config") { phrikit.config = m.config; buildControls(m.config); }
    else if (m.type === "error") {
      showError(m.message);
      // A refused recording (a cap reached, nothing recorded) is said beside the button too.
      if (m.message.startsWith("record:")) document.getElementById("record-status").textContent = m.message;
    } else if (m.type === "recorded") {
      document.getElementById("record-status").innerHTML =
        `saved ${m.samples} samples (${m.saved} of at most ${m.max_recordings} this session): ` +
        `<a href="${m.url}" download>${m.file}</a>`;
    } else if (m.type === "recording") document.getElementById("record-status").textContent = "recording...";
  }
};
ws.onopen = () => (document.getElementById("status").textContent = "connected");
ws.onclose = (e) => (document.getElementById("status").textContent = `disconnected (code ${e.code})`);

function showError(text) {
  phrikit.errors.push(text);
  const box = document.getElementById("errors");
  box.textContent = (text + "\n" + box.textContent).split("\n").slice(0, 6).join("\n");
}

function showTiming(m) {
  document.getElementById("status").textContent =
    `t = ${m.t.toFixed(2)} s  ${m.paused ? "(paused)" : ""}  speed ${m.speed}x  ${m.recording !== null ? "REC " + m.recording.toFixed(1) + " s" : ""}`;
  document.getElementById("timing").textContent =
    `tick ${m.tick_us.toFixed(1)} us   frame lateness ${m.late_ms.toFixed(1)} ms   ` +
    `late frames (1 s) ${m.late_frames}   dropped (1 s) ${m.dropped_ms.toFixed(0)} ms   ticks ${m.ticks}`;
  const behind = document.getElementById("behind");
  behind.hidden = !m.behind;
  if (m.behind) {
    behind.textContent = `This machine cannot keep up: ${m.dropped_ms.toFixed(0)} ms of simulated time dropped and ` +
      `${m.late_frames} frames late in the last second. The simulation is not running in real time.`;
  }
  const fault = document.getElementById("fault");
  fault.hidden = !m.fault;
  if (m.fault) {
    const tau = m.tau.map((v) => (v === null ? "?" : v.toFixed(2))).join(", ");
    fault.textContent = `faulted: ${m.fault_reason}. The arm's brakes hold it (tau sent: [${tau}] N m). ` +
      (m.fault_hint ? m.fault_hint + ". " : "") + "Press Reset to start again.";
  }
  // The button says what a click does; a refused start leaves it at "Record".
  document.getElementById("record").textContent = m.recording !== null ? "Stop and save" : "Record";
}

// --- mouse / touch -----------------------------------------------------------------
let dragging = false;
let pointerDirty = false;
let cursor = null;
function eventMetres(e) {
  const r = arm.getBoundingClientRect();
  const px = ((e.clientX - r.left) * arm.width) / r.width;
  const py = ((e.clientY - r.top) * arm.height) / r.height;
  return toMetres(px, py);
}
arm.addEventListener("pointerdown", (e) => {
  const s = phrikit.state;
  if (!s) return;
  const p = eventMetres(e);
  const [ex, ey] = toPixels(s.x[0], s.x[1]);
  const [px, py] = toPixels(p[0], p[1]);
  if (Math.hypot(ex - px, ey - py) <= GRAB_RADIUS_PX) {
    dragging = true;
    cursor = p;
    arm.setPointerCapture(e.pointerId);
    send({ type: "pointer", x: p[0], y: p[1], down: true });
  }
});
arm.addEventListener("pointermove", (e) => {
  if (!dragging) return;
  cursor = eventMetres(e);
  pointerDirty = true; // sent once per animation frame (<= 60 Hz), inside the rate limit
});
function release() {
  if (!dragging) return;
  dragging = false;
  pointerDirty = false;
  send({ type: "pointer", x: cursor[0], y: cursor[1], down: false });
}
arm.addEventListener("pointerup", release);
arm.addEventListener("pointercancel", release);

// --- drawing -----------------------------------------------------------------------
function line(points, color, width, dash) {
  ctx.beginPath();
  ctx.strokeStyle = color;
  ctx.lineWidth = width;
  ctx.setLineDash(dash || []);
  points.forEach((p, i) => (i ? ctx.lineTo(...toPixels(p[0], p[1])) : ctx.moveTo(...toPixels(p[0], p[1]))));
  ctx.stroke();
  ctx.setLineDash([]);
}
function dot(p, color, r) {
  const [x, y] = toPixels(p[0], p[1]);
  ctx.beginPath();
  ctx.fillStyle = color;
  ctx.arc(x, y, r, 0, 2 * Math.PI);
  ctx.fill();
}
function drawArm() {
  ctx.clearRect(0, 0, arm.width, arm.height);
  ctx.strokeStyle = "#eee";
  ctx.lineWidth = 1;
  for (let g = -1; g <= 1.0001; g += 0.1) {
    line([[g, -1], [g, 1.5]], "#eee", 1);
    line([[-1, g], [1.5, g]], "#eee", 1);
  }
  line([[0, -1], [0, 1.5]], "#ccc", 1);
  line([[-1, 0], [1.5, 0]], "#ccc", 1);
  const c = phrikit.config;
  if (c && c.path) line(c.path, "#90caf9", 1.5, [4, 4]);
  const s = phrikit.state;
  if (!s || !c) return;
  const h = phrikit.history;
  line(h.map((m) => m.x_d), "#1565c0", 2);
  line(h.map((m) => m.x_r), "#2e7d32", 2);
  const l1 = c.arm.l1;
  const elbow = [l1 * Math.cos(s.q[0]), l1 * Math.sin(s.q[0])];
  line([[0, 0], elbow, s.x], "#455a64", 7);
  dot([0, 0], "#263238", 7);
  dot(elbow, "#263238", 5);
  dot(s.x_d, "#1565c0", 5);
  dot(s.x_r, "#2e7d32", 5);
  dot(s.x, "#ef6c00", 8);
  if (s.grab) line([s.x, s.cursor], "#9e9e9e", 1, [3, 3]);
  const f = s.F_h;
  const size = Math.hypot(f[0], f[1]);
  if (size > 1e-6) {
    const scale = 0.1; // m per N: 1 N is drawn 10 cm long
    const tip = [s.x[0] + scale * f[0], s.x[1] + scale * f[1]];
    line([s.x, tip], "#d32f2f", 3);
    const [tx, ty] = toPixels(tip[0], tip[1]);
    const ang = Math.atan2(-(f[1]), f[0]);
    ctx.beginPath();
    ctx.fillStyle = "#d32f2f";
    ctx.moveTo(tx, ty);
    ctx.lineTo(tx - 10 * Math.cos(ang - 0.4), ty - 10 * Math.sin(ang - 0.4));
    ctx.lineTo(tx - 10 * Math.cos(ang + 0.4), ty - 10 * Math.sin(ang + 0.4));
    ctx.fill();
    ctx.font = "14px sans-serif";
    ctx.fillText(`F_h = ${size.toFixed(2)} N`, tx + 8, ty - 8);
  }
  ctx.fillStyle = "#333";
  ctx.font = "12px sans-serif";
  const [bx, by] = [20, arm.height - 20];
  const bar = arm.width / SPAN / 10;
  ctx.fillRect(bx, by, bar, 3);
  ctx.fillText("0.1 m", bx, by - 5);
}

const CHARTS = [
  ["chart-e", "tracking error e = q - q_r (rad)", (m) => m.e],
  ["chart-U", "U, the law's output (N m)", (m) => m.U],
  ["chart-tau", "tau, the torque sent (N m)", (m) => m.tau],
  ["chart-F", "F_h (N)", (m) => m.F_h],
  ["chart-beta", "beta", (m) => [m.beta]],
  ["chart-W", "||W_hat||", (m) => [m.W_hat_norm]],
];
const COLORS = ["#1565c0", "#ef6c00"];
function drawCharts() {
  const h = phrikit.history;
  if (!h.length) return;
  const t1 = h[h.length - 1].t;
  const t0 = t1 - HISTORY_S;
  for (const [id, title, get] of CHARTS) {
    const cv = document.getElementById(id);
    const g = cv.getContext("2d");
    g.clearRect(0, 0, cv.width, cv.height);
    const series = h.map(get);
    let lo = Infinity;
    let hi = -Infinity;
    // null: a value that was NaN or inf (a faulted law's U): left out, a gap in the line.
    series.forEach((v) => v.forEach((a) => { if (a !== null) { lo = Math.min(lo, a); hi = Math.max(hi, a); } }));
    if (!(hi > lo)) { hi = lo + 1e-9; lo -= 1e-9; }
    const pad = 0.1 * (hi - lo);
    lo -= pad; hi += pad;
    const X = (t) => ((t - t0) / HISTORY_S) * cv.width;
    const Y = (v) => cv.height - 14 - ((v - lo) / (hi - lo)) * (cv.height - 20);
    for (let k = 0; k < series[0].length; k++) {
      g.beginPath();
      g.strokeStyle = COLORS[k % 2];
      let pen = false;
      series.forEach((v, i) => {
        if (v[k] === null) { pen = false; return; }
        if (pen) g.lineTo(X(h[i].t), Y(v[k]));
        else g.moveTo(X(h[i].t), Y(v[k]));
        pen = true;
      });
      g.stroke();
    }
    g.fillStyle = "#333";
    g.font = "11px sans-serif";
    g.fillText(`${title}   [${lo.toPrecision(3)}, ${hi.toPrecision(3)}]`, 4, cv.height - 2);
  }
}

function frame() {
  if (pointerDirty && dragging && cursor) {
    send({ type: "pointer", x: cursor[0], y: cursor[1], down: true });
    pointerDirty = false;
  }
  drawArm();
  drawCharts();
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);

// --- controls ----------------------------------------------------------------------
function fields(containerId, values, units) {
  const box = document.getElementById(containerId);
  box.innerHTML = "";
  for (const [name, value] of Object.entries(values)) {
    const label = document.createElement("label");
    label.textContent = name + (units && units[name] ? ` (${units[name]})` : "");
    box.appendChild(label);
    const vals = Array.isArray(value) ? value : [value];
    vals.forEach((v, i) => {
      const input = document.createElement("input");
      input.type = "number";
      input.step = "any";
      input.value = v;
      input.dataset.name = name;
      input.dataset.vector = Array.isArray(value) ? "1" : "";
      input.id = `${containerId}-${name}-${i}`;
      box.appendChild(input);
    });
    if (vals.length === 1) box.appendChild(document.createElement("span"));
  }
}
function read(containerId) {
  const out = {};
  document.querySelectorAll(`#${containerId} input[type=number]`).forEach((input) => {
    const v = Number(input.value);
    if (input.dataset.vector) (out[input.dataset.name] = out[input.dataset.name] || []).push(v);
    else out[input.dataset.name] = v;
  });
  return out;
}
// The gains' units come with the settings (config.gain_units: the controllers' declarations).
const UNITS = {
  Md: "kg", Cd: "N s/m", Gd: "N/m", amplitude: "N m", omega: "rad/s",
  stiffness: "N/m", max_force: "N", velocity_cutoff: "Hz", torque_limit: "N m", rate_limit: "N m/s",
  actuator_cutoff: "Hz",
};
function buildControls(c) {
  const sel = document.getElementById("controller");
  sel.innerHTML = c.controllers.map((n) => `<option ${n === c.controller ? "selected" : ""}>${n}</option>`).join("");
  fields("gains", c.gains[c.controller], c.gain_units[c.controller]);
  fields("admittance", c.admittance, UNITS);
  fields("disturbance", c.disturbance, UNITS);
  fields("spring", c.spring, UNITS);
  document.getElementById("k-label").textContent = c.spring.stiffness;
  document.getElementById("fmax-label").textContent = c.spring.max_force;
  const d = Object.assign({}, c.digital || phrikit.digitalDefaults || {});
  document.getElementById("digital-enabled").checked = !!d.enabled;
  delete d.enabled;
  fields("digital", d, UNITS);
}
document.getElementById("controller").addEventListener("change", (e) => {
  fields("gains", phrikit.config.gains[e.target.value], phrikit.config.gain_units[e.target.value]);
});
document.getElementById("apply-controller").onclick = () =>
  send({ type: "controller", name: document.getElementById("controller").value, gains: read("gains") });
document.getElementById("apply-admittance").onclick = () => send({ type: "admittance", ...read("admittance") });
document.getElementById("apply-disturbance").onclick = () => send({ type: "disturbance", ...read("disturbance") });
document.getElementById("apply-spring").onclick = () => send({ type: "spring", ...read("spring") });
document.getElementById("apply-digital").onclick = () =>
  send({ type: "digital", enabled: document.getElementById("digital-enabled").checked, ...read("digital") });
document.getElementById("pause").onclick = (e) => {
  const paused = phrikit.state && phrikit.state.paused;
  send({ type: paused ? "resume" : "pause" });
  e.target.textContent = paused ? "Pause" : "Resume";
};
document.getElementById("reset").onclick = () => send({ type: "reset" });
document.getElementById("speed").onchange = (e) => send({ type: "speed", value: Number(e.target.value) });
document.getElementById("record").onclick = () => {
  const on = phrikit.state && phrikit.state.recording !== null;
  send({ type: "record", action: on ? "stop" : "start" }); // the next state sets the button's text
};
