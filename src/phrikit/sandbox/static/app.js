// phrikit sandbox page: draws the streamed state, turns mouse drags into pointer messages.
// No build step and no external resources. Units: metres, newtons, N m, seconds.
"use strict";

const phrikit = (window.phrikit = { state: null, history: [], config: null, errors: [], messages: [] });

// Two orthographic views of the arm: top (x-y) and side (x-z), each a square of view.span metres around
// view.center, drawn to scale. A planar arm has the top view only.
const VIEWS = [
  { id: "arm", name: "xy", axes: [0, 1] },
  { id: "arm-side", name: "xz", axes: [0, 2] },
];
for (const v of VIEWS) {
  v.canvas = document.getElementById(v.id);
  v.ctx = v.canvas.getContext("2d");
}
const arm = VIEWS[0].canvas;
const GRAB_RADIUS_PX = 18;
const HISTORY_S = 10;
const MODE_COLORS = { manual: "#6a1b9a", assistive: "#2e7d32", autonomous: "#1565c0" };

function frameOf() {
  const a = (phrikit.config && phrikit.config.arm) || { center: [0.15, 0.2, 0], span: 1.0 };
  return a;
}
// A point of the task space (2 or 3 coordinates) as all three: a planar arm's z is 0.
function xyz(p) {
  return [p[0], p[1], p.length > 2 ? p[2] : 0];
}
function toPixelsIn(view, a, b) {
  const f = frameOf();
  const c = view.canvas;
  const s = c.width / f.span;
  return [c.width / 2 + (a - f.center[view.axes[0]]) * s, c.height / 2 - (b - f.center[view.axes[1]]) * s];
}
function toMetresIn(view, px, py) {
  const f = frameOf();
  const c = view.canvas;
  const s = c.width / f.span;
  return [f.center[view.axes[0]] + (px - c.width / 2) / s, f.center[view.axes[1]] - (py - c.height / 2) / s];
}
function project(view, p) {
  const q = xyz(p);
  return [q[view.axes[0]], q[view.axes[1]]];
}
const toPixels = (x, y) => toPixelsIn(VIEWS[0], x, y);
phrikit.toPixels = toPixels;
phrikit.toPixelsIn = (name, a, b) => toPixelsIn(VIEWS.find((v) => v.name === name), a, b);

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
// A drag in a view moves the cursor in that view's plane; the other coordinate is left out of the message,
// so the server holds it at the end-effector's.
let dragging = null;
let pointerDirty = false;
let cursor = null;
function eventMetres(view, e) {
  const r = view.canvas.getBoundingClientRect();
  const px = ((e.clientX - r.left) * view.canvas.width) / r.width;
  const py = ((e.clientY - r.top) * view.canvas.height) / r.height;
  return toMetresIn(view, px, py);
}
function pointer(view, p, down) {
  const names = ["x", "y", "z"];
  send({ type: "pointer", [names[view.axes[0]]]: p[0], [names[view.axes[1]]]: p[1], down });
}
for (const view of VIEWS) {
  const c = view.canvas;
  c.addEventListener("pointerdown", (e) => {
    const s = phrikit.state;
    if (!s) return;
    const p = eventMetres(view, e);
    const [ex, ey] = toPixelsIn(view, ...project(view, s.x));
    const [px, py] = toPixelsIn(view, p[0], p[1]);
    if (Math.hypot(ex - px, ey - py) <= GRAB_RADIUS_PX) {
      dragging = view;
      cursor = p;
      c.setPointerCapture(e.pointerId);
      pointer(view, p, true);
    }
  });
  c.addEventListener("pointermove", (e) => {
    if (dragging !== view) return;
    cursor = eventMetres(view, e);
    pointerDirty = true; // sent once per animation frame (<= 60 Hz), inside the rate limit
  });
  const release = () => {
    if (dragging !== view) return;
    dragging = null;
    pointerDirty = false;
    pointer(view, cursor, false);
  };
  c.addEventListener("pointerup", release);
  c.addEventListener("pointercancel", release);
}

// --- drawing -----------------------------------------------------------------------
function line(view, points, color, width, dash) {
  const g = view.ctx;
  g.beginPath();
  g.strokeStyle = color;
  g.lineWidth = width;
  g.setLineDash(dash || []);
  points.forEach((p, i) => {
    const [x, y] = toPixelsIn(view, ...project(view, p));
    if (i) g.lineTo(x, y);
    else g.moveTo(x, y);
  });
  g.stroke();
  g.setLineDash([]);
}
function dot(view, p, color, r) {
  const [x, y] = toPixelsIn(view, ...project(view, p));
  const g = view.ctx;
  g.beginPath();
  g.fillStyle = color;
  g.arc(x, y, r, 0, 2 * Math.PI);
  g.fill();
}
function drawBox(view, box) {
  // The safety layer's workspace box; an open side (null) reaches past the view's edge.
  const f = frameOf();
  const lo = box.lower ? xyz(box.lower) : [-1e3, -1e3, -1e3];
  const hi = box.upper ? xyz(box.upper) : [1e3, 1e3, 1e3];
  const [a, b] = view.axes;
  if (view.axes[1] === 2 && f.task_dim === 2) return;
  const [x0, y0] = toPixelsIn(view, lo[a], hi[b]);
  const [x1, y1] = toPixelsIn(view, hi[a], lo[b]);
  const g = view.ctx;
  g.strokeStyle = "#c62828";
  g.lineWidth = 1.5;
  g.setLineDash([6, 3]);
  g.strokeRect(x0, y0, x1 - x0, y1 - y0);
  g.setLineDash([]);
  g.fillStyle = "#c62828";
  g.font = "11px sans-serif";
  g.fillText("workspace box", Math.max(x0, 4) + 4, Math.max(y0, 12) + 12);
}
function drawView(view) {
  const c = phrikit.config;
  const g = view.ctx;
  const cv = view.canvas;
  g.clearRect(0, 0, cv.width, cv.height);
  const f = frameOf();
  const [a, b] = view.axes;
  const grid = Math.pow(10, Math.floor(Math.log10(f.span / 2)));
  const lo = [f.center[a] - f.span / 2, f.center[b] - f.span / 2];
  for (let k = Math.ceil(lo[0] / grid); k * grid <= lo[0] + f.span; k++) {
    const [x] = toPixelsIn(view, k * grid, 0);
    g.fillStyle = k === 0 ? "#ccc" : "#eee";
    g.fillRect(x, 0, 1, cv.height);
  }
  for (let k = Math.ceil(lo[1] / grid); k * grid <= lo[1] + f.span; k++) {
    const [, y] = toPixelsIn(view, 0, k * grid);
    g.fillStyle = k === 0 ? "#ccc" : "#eee";
    g.fillRect(0, y, cv.width, 1);
  }
  if (c && c.path) line(view, c.path, "#90caf9", 1.5, [4, 4]);
  if (c && c.box) drawBox(view, c.box);
  const s = phrikit.state;
  if (!s || !c) return;
  const h = phrikit.history;
  line(view, h.map((m) => m.x_d), "#1565c0", 2);
  line(view, h.map((m) => m.x_r), "#2e7d32", 2);
  if (s.points) {
    const pts = s.points.filter((p) => p.every((v) => v !== null));
    line(view, pts, "#455a64", 7);
    pts.forEach((p, i) => dot(view, p, "#263238", i ? 4 : 7));
  }
  dot(view, s.x_d, "#1565c0", 5);
  dot(view, s.x_r, "#2e7d32", 5);
  dot(view, s.x, "#ef6c00", 8);
  if (s.grab && dragging === view) line(view, [s.x, cursorIn(view, s)], "#9e9e9e", 1, [3, 3]);
  const F = xyz(s.F_h);
  const fa = F[a];
  const fb = F[b];
  const size = Math.hypot(...F);
  if (size > 1e-6) {
    const scale = 0.1 * f.span; // m per N: 1 N is drawn a tenth of the view long
    const [x0, y0] = project(view, s.x);
    const [tx, ty] = toPixelsIn(view, x0 + scale * fa, y0 + scale * fb);
    line(view, [s.x, unproject(view, s.x, [x0 + scale * fa, y0 + scale * fb])], "#d32f2f", 3);
    const ang = Math.atan2(-fb, fa);
    g.beginPath();
    g.fillStyle = "#d32f2f";
    g.moveTo(tx, ty);
    g.lineTo(tx - 10 * Math.cos(ang - 0.4), ty - 10 * Math.sin(ang - 0.4));
    g.lineTo(tx - 10 * Math.cos(ang + 0.4), ty - 10 * Math.sin(ang + 0.4));
    g.fill();
    g.font = "14px sans-serif";
    g.fillText(`F_h = ${size.toFixed(2)} N`, tx + 8, ty - 8);
  }
  g.fillStyle = "#333";
  g.font = "12px sans-serif";
  const [bx, by] = [20, cv.height - 20];
  g.fillRect(bx, by, (cv.width / f.span) * grid, 3);
  g.fillText(`${grid} m   (${view.name.split("").join("-")} view)`, bx, by - 5);
  if (s.mode) {
    g.fillStyle = MODE_COLORS[s.mode] || "#333";
    g.font = "bold 14px sans-serif";
    g.fillText(`mode: ${s.mode}`, cv.width - 160, 20);
  }
}
// The point whose projection on the view is (a, b) with the other coordinate of p.
function unproject(view, p, ab) {
  const q = xyz(p).slice();
  q[view.axes[0]] = ab[0];
  q[view.axes[1]] = ab[1];
  return q;
}
function cursorIn(view, s) {
  return cursor ? unproject(view, s.x, cursor) : s.x;
}
function drawArm() {
  for (const view of VIEWS) if (!view.canvas.hidden) drawView(view);
  const s = phrikit.state;
  const label = document.getElementById("mode");
  label.hidden = !(s && s.mode);
  if (s && s.mode) {
    label.textContent = `mode: ${s.mode}`;
    label.style.background = MODE_COLORS[s.mode] || "#333";
  }
}

const CHARTS = [
  ["chart-e", "tracking error e = q - q_r (rad)", (m) => m.e],
  ["chart-U", "U, the law's output (N m)", (m) => m.U],
  ["chart-tau", "tau, the torque sent (N m)", (m) => m.tau],
  ["chart-F", "F_h (N)", (m) => m.F_h],
  ["chart-beta", "beta", (m) => [m.beta]],
  ["chart-W", "||W_hat||", (m) => [m.W_hat_norm]],
  // The passivity layers (docs/passivity.md): the energy tank's level T (T5) and the observer's E_obs (O2);
  // a layer that is off streams null, no line. Red dashes: the tank's lower bound T_min.
  ["chart-layers", "tank level T, observer E_obs (J)", (m) => [m.layers.tank_level, m.layers.observer_energy],
    (c) => (c.shapers.tank && c.shapers.tank.enabled ? [c.shapers.tank.values.lower] : [])],
];
const COLORS = ["#1565c0", "#ef6c00"];
function drawCharts() {
  const h = phrikit.history;
  if (!h.length) return;
  const t1 = h[h.length - 1].t;
  const t0 = t1 - HISTORY_S;
  for (const [id, title, get, guides] of CHARTS) {
    const cv = document.getElementById(id);
    const g = cv.getContext("2d");
    g.clearRect(0, 0, cv.width, cv.height);
    const series = h.map(get);
    let lo = Infinity;
    let hi = -Infinity;
    // null: a value that was NaN or inf (a faulted law's U): left out, a gap in the line.
    series.forEach((v) => v.forEach((a) => { if (a !== null) { lo = Math.min(lo, a); hi = Math.max(hi, a); } }));
    const off = !(hi >= lo); // every value null: nothing to draw (a layer that is off)
    const lines = guides && phrikit.config ? guides(phrikit.config).filter((v) => typeof v === "number") : [];
    if (!off) lines.forEach((v) => { lo = Math.min(lo, v); hi = Math.max(hi, v); });
    if (off) { lo = 0; hi = 1; }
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
    if (!off) {
      g.save();
      g.setLineDash([4, 3]);
      g.strokeStyle = "#c62828";
      for (const v of lines) { g.beginPath(); g.moveTo(0, Y(v)); g.lineTo(cv.width, Y(v)); g.stroke(); }
      g.restore();
    }
    g.fillStyle = "#333";
    g.font = "11px sans-serif";
    g.fillText(off ? `${title}   (off)` : `${title}   [${lo.toPrecision(3)}, ${hi.toPrecision(3)}]`, 4, cv.height - 2);
  }
}

function frame() {
  if (pointerDirty && dragging && cursor) {
    pointer(dragging, cursor, true);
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
// A shaper's parameters (config.shapers: each shaper's PARAMETERS, in the chain's order), one text field each
// holding a JSON value: a number, a list of numbers, true/false, a word ("measured"), or null (off / the arm's
// own). Its fieldset (heading, on/off, fields, Apply) is built here: the page lists no shaper by name.
function shaperFieldset(name, shaper) {
  let set = document.getElementById(`${name}-set`);
  if (!set) {
    set = document.createElement("fieldset");
    set.id = `${name}-set`;
    const legend = document.createElement("legend");
    legend.textContent = shaper.title;
    const on = document.createElement("label");
    const box = document.createElement("input");
    box.type = "checkbox";
    box.id = `${name}-enabled`;
    on.append(box, ` on (${shaper.component})`);
    const grid = document.createElement("div");
    grid.className = "grid shaper";
    grid.id = name;
    const apply = document.createElement("button");
    apply.id = `apply-${name}`;
    apply.textContent = "Apply";
    apply.onclick = () => send(readShaper(name));
    set.append(legend, on, grid, apply);
    document.getElementById("shapers").appendChild(set);
  }
  shaperFields(name, shaper);
}
function shaperFields(name, shaper) {
  const box = document.getElementById(name);
  box.innerHTML = "";
  document.getElementById(`${name}-enabled`).checked = shaper.enabled;
  for (const [key, value] of Object.entries(shaper.values)) {
    const label = document.createElement("label");
    label.textContent = key + (shaper.units[key] ? ` (${shaper.units[key]})` : "");
    label.title = shaper.allowed[key];
    box.appendChild(label);
    const input = document.createElement("input");
    input.type = "text";
    input.value = JSON.stringify(value);
    input.dataset.name = key;
    input.id = `${name}-${key}`;
    input.title = shaper.allowed[key];
    box.appendChild(input);
  }
}
function readShaper(name) {
  const out = { type: name, enabled: document.getElementById(`${name}-enabled`).checked };
  document.querySelectorAll(`#${name} input[type=text]`).forEach((input) => {
    try {
      out[input.dataset.name] = JSON.parse(input.value);
    } catch (err) {
      out[input.dataset.name] = input.value; // sent as it is: the server names the field it refuses
    }
  });
  return out;
}
function buildControls(c) {
  VIEWS[1].canvas.hidden = !c.arm.views.includes("xz");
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
  for (const [name, shaper] of Object.entries(c.shapers)) shaperFieldset(name, shaper);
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
