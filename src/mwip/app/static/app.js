// mwip app: the page. It draws what the server's loop sends and sends what the user does.
// No library, no network beyond its own server: it works offline.
"use strict";

const COLORS = ["#1565c0", "#c62828"];
const TRACE_SECONDS = 10;   // the traces' window (s)
const KEEP_SECONDS = 60;    // the page's own trace data (s), read back by the tests
const DEG = 180 / Math.PI;

const $ = (id) => document.getElementById(id);
const state = {
  hello: null, ws: null, robots: [], time: 0, limit: 1.5, events: [], paused: false,
  speed: 1, keys: new Set(), command: [0, 0], seq: 0, sent: new Map(), frames: 0,
  lastFrame: null,
};
// What the tests and the benchmark read back: the page's own traces and measurements.
window.mwip = { trace: [], fps: 0, drawn: 0, latency: [], errors: [], frames: 0, ready: false,
                exported: [], hello: null };

function emptyTrace() {
  return { t: [], theta: [], theta_deg: [], psi: [], alpha: [], x: [], y: [], u_r: [], u_l: [], v: [], v_d: [],
           omega_d: [], tau_hat: [[], [], []], tau_true: [[], [], []] };
}

function send(msg) {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) state.ws.send(JSON.stringify(msg));
}

function showError(text) {
  $("error").textContent = text;
  window.mwip.errors.push(text);
  clearTimeout(showError.timer);
  showError.timer = setTimeout(() => { $("error").textContent = ""; }, 8000);
}

// --- connection ------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  state.ws = ws;
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") onHello(msg);
    else if (msg.type === "frame") onFrame(msg);
    else if (msg.type === "error") { showError(msg.message); if (msg.settings) showSettings(msg.settings); }
    else if (msg.type === "ack") onAck(msg.seq);
    else if (msg.type === "exported") onExported(msg);
  };
  ws.onclose = () => { $("status").textContent = "disconnected: reload the page"; };
}

function onHello(msg) {
  state.hello = msg;
  window.mwip.hello = msg;
  state.robots = msg.robots.map(() => emptyTrace());
  window.mwip.trace = state.robots;
  state.events = [];
  state.limit = msg.settings.torque_limit_Nm;
  $("timeline").innerHTML = "";
  buildControllers(msg);
  buildSettings(msg);
  buildGains(msg);
  buildSides(msg.robots.length);
  window.mwip.ready = true;
}

function onAck(seq) {
  const t0 = state.sent.get(seq);
  if (t0 !== undefined) {
    window.mwip.latency.push(performance.now() - t0);
    state.sent.delete(seq);
  }
}

function onFrame(msg) {
  state.time = msg.time;
  state.limit = msg.torque_limit;
  state.paused = msg.paused;
  state.speed = msg.speed;
  window.mwip.frames += 1;
  if (msg.ack) {
    for (const seq of [...state.sent.keys()]) if (seq <= msg.ack) onAck(seq);
  }
  msg.robots.forEach((r, i) => {
    const tr = state.robots[i];
    if (!tr) return;
    for (const k of ["t", "theta", "psi", "alpha", "x", "y", "u_r", "u_l", "v", "v_d", "omega_d"]) {
      for (const v of r[k]) tr[k].push(v);
    }
    for (const v of r.theta) tr.theta_deg.push(v === null ? null : v * DEG);
    for (let j = 0; j < 3; j++) {
      for (const v of r.tau_hat[j]) tr.tau_hat[j].push(v);
      for (const v of r.tau_true[j]) tr.tau_true[j].push(v);
    }
    tr.label = r.label; tr.name = r.name; tr.running = r.running; tr.message = r.message;
    tr.blocked = r.blocked; tr.state = r.state;
    trim(tr);
  });
  for (const e of msg.events) {
    state.events.push(e);
    const li = document.createElement("li");
    li.textContent = `${e.t.toFixed(2)} s: ${e.text}`;
    $("timeline").appendChild(li);
    $("timeline").scrollTop = 1e9;
  }
  const st = msg.stats;
  if (st.input_ms !== null && st.input_ms !== undefined && st.input_ms !== state.lastInput) {
    state.lastInput = st.input_ms;
    (window.mwip.inputMs = window.mwip.inputMs || []).push(st.input_ms);
  }
  const msgs = msg.robots.filter((r) => !r.running).map((r) => `${r.label}: ${r.message}`);
  $("status").textContent = msgs.length ? msgs.join("; ") : (msg.paused ? "paused" : "");
  $("clock").textContent = `t = ${msg.time.toFixed(2)} s`;
  $("perf").textContent = `drawn ${window.mwip.fps.toFixed(0)} frames/s; the loop computes ${st.rtf ?
    st.rtf.toFixed(0) + " s of run per s" : "-"}; samples every ` +
    `${(1e3 * state.hello.sampling_period).toFixed(1)} ms` +
    (window.mwip.latency.length ? `; key to loop and back ${median(window.mwip.latency).toFixed(0)} ms` : "");
  markSpeeds();
}

function median(a) { const s = [...a].sort((x, y) => x - y); return s[Math.floor(s.length / 2)]; }

function trim(tr) {
  const n = tr.t.length;
  if (n === 0 || tr.t[n - 1] - tr.t[0] < KEEP_SECONDS * 1.2) return;
  let cut = 0;
  const t0 = tr.t[n - 1] - KEEP_SECONDS;
  while (cut < n && tr.t[cut] < t0) cut++;
  for (const k of Object.keys(tr)) {
    if (Array.isArray(tr[k]) && tr[k].length === n) tr[k].splice(0, cut);
  }
  for (let j = 0; j < 3; j++) { tr.tau_hat[j].splice(0, cut); tr.tau_true[j].splice(0, cut); }
}

// --- controls ----------------------------------------------------------------------------
function buildControllers(msg) {
  for (const [i, id] of [[0, "ctrl0"], [1, "ctrl1"]]) {
    const sel = $(id);
    sel.innerHTML = "";
    for (const name of msg.controllers) {
      const o = document.createElement("option");
      o.value = name; o.textContent = name; sel.appendChild(o);
    }
    sel.value = msg.robots[i] || (i === 1 ? (msg.controllers.includes("lqr") ? "lqr" : msg.controllers[0]) : msg.robots[0]);
  }
  $("compare").checked = msg.robots.length > 1;
}

function chooseControllers() {
  const names = [$("ctrl0").value];
  if ($("compare").checked) names.push($("ctrl1").value);
  send({ type: "controllers", names });
}

function buildSettings(msg) {
  const box = $("settings");
  box.querySelectorAll("label").forEach((e) => e.remove());
  const steps = { slope_deg: 0.5, payload_kg: 0.1, tilt_noise_rad: 0.001,
                  gyro_noise_rad_per_s: 0.005, delay_s: msg.substep, torque_limit_Nm: 0.05 };
  for (const [name, r] of Object.entries(msg.ranges)) {
    const lab = document.createElement("label");
    lab.innerHTML = `<span>${r.label}</span><br><input type="range" id="set-${name}" min="${r.lo}" max="${r.hi}" step="${steps[name]}"> <input type="number" id="num-${name}" step="${steps[name]}"> ${r.unit}`;
    box.appendChild(lab);
    const range = lab.querySelector("input[type=range]");
    const num = lab.querySelector("input[type=number]");
    range.value = num.value = +msg.settings[name].toPrecision(6);
    range.oninput = () => { num.value = range.value; };
    range.onchange = () => send({ type: "set", name, value: +range.value });
    num.onchange = () => {
      const value = Number(num.value);
      if (num.value.trim() === "" || !Number.isFinite(value)) {
        showError(`app.${name} = '${num.value}': must be a number (${r.unit})`);
        return;
      }
      send({ type: "set", name, value });
    };
  }
}

// After a refused value the inputs show the settings in force again.
function showSettings(settings) {
  for (const [name, value] of Object.entries(settings)) {
    const range = $(`set-${name}`), num = $(`num-${name}`);
    if (range) range.value = value;
    if (num) num.value = +value.toPrecision(6);
  }
}

function buildGains(msg) {
  const box = $("gains");
  box.querySelectorAll("div").forEach((e) => e.remove());
  msg.robots.forEach((name, i) => {
    const keys = msg.gain_keys[name] || [];
    const div = document.createElement("div");
    div.innerHTML = `<b style="color:${COLORS[i]}">robot ${i + 1}: ${name}</b>` +
      (keys.length ? "" : " <i>no settable gains</i>");
    const defaults = defaultGains(name);
    for (const key of keys) {
      const row = document.createElement("div");
      row.className = "gain-row";
      const value = msg.gains[i][key] !== undefined ? msg.gains[i][key] : defaults[key];
      const shown = Array.isArray(value) ? (Array.isArray(value[0]) ? value.map((r, j) => r[j]) : value).join(", ") : value;
      row.innerHTML = `<span>${key}</span><input type="text" size="14" id="gain-${i}-${key}" value="${shown}">`;
      const input = row.querySelector("input");
      input.onchange = () => {
        let value;
        if (key === "Q" || key === "R") value = input.value.split(",").map((s) => Number(s));
        else value = Number(input.value);
        if ((Array.isArray(value) ? value : [value]).some((v) => !Number.isFinite(v)) || input.value.trim() === "") {
          showError(`app.${key} = '${input.value}': must be a number`);
          return;
        }
        send({ type: "gain", robot: i, key, value });
      };
      div.appendChild(row);
    }
    box.appendChild(div);
  });
}

function defaultGains(name) {
  if (name === "dsc" || name === "dscndo") {
    return { k11_per_s: 35, k12_per_s: 35, k21_per_s: 35, k22_per_s: 35, T11_s: 0.015,
             T12_s: 0.015, x_inv: 0.0345 };
  }
  if (name === "lqr") return { Q: [5, 5, 5, 5], R: [25, 25] };
  return {};
}

function buildSides(n) {
  const box = $("sides");
  box.innerHTML = "";
  for (let i = 0; i < n; i++) {
    const c = document.createElement("canvas");
    c.width = n > 1 ? 300 : 420; c.height = 300; c.id = `side${i}`;
    c.setAttribute("aria-label", `side view of robot ${i + 1}`);
    box.appendChild(c);
  }
}

function markSpeeds() {
  for (const b of $("speeds").querySelectorAll("button")) {
    b.classList.toggle("on", Number(b.dataset.speed) === state.speed);
  }
  $("pause").textContent = state.paused ? "Resume" : "Pause";
}

function setupControls() {
  for (const s of [0.1, 0.25, 0.5, 1, 2]) {
    const b = document.createElement("button");
    b.textContent = `${s}x`; b.dataset.speed = s;
    b.title = s === 1 ? "real time" : (s < 1 ? "slow motion" : "faster than real time");
    b.onclick = () => send({ type: "clock", speed: s });
    $("speeds").appendChild(b);
  }
  $("pause").onclick = () => send({ type: "clock", paused: !state.paused });
  $("restart").onclick = () => send({ type: "restart" });
  $("ctrl0").onchange = chooseControllers;
  $("ctrl1").onchange = () => { if ($("compare").checked) chooseControllers(); };
  $("compare").onchange = chooseControllers;
  const size = () => Number($("push-size").value);
  $("push-size").oninput = () => { $("push-size-out").textContent = `${size()} N m`; };
  $("push-pitch-plus").onclick = () => send({ type: "push", axis: "pitch", size_Nm: size() });
  $("push-pitch-minus").onclick = () => send({ type: "push", axis: "pitch", size_Nm: -size() });
  $("push-yaw-plus").onclick = () => send({ type: "push", axis: "yaw", size_Nm: size() / 5 });
  $("push-yaw-minus").onclick = () => send({ type: "push", axis: "yaw", size_Nm: -size() / 5 });
  for (const what of ["toml", "csv", "npz", "gif"]) {
    $(`export-${what}`).onclick = () => send({ type: "export", what, seconds: Number($("gif-seconds").value) });
  }
  $("hold").onchange = () => { if ($("hold").checked) updateCommand(); };
  document.addEventListener("keydown", onKey);
  document.addEventListener("keyup", onKey);
}

const KEYS = ["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"];

function onKey(ev) {
  if (ev.target && ["INPUT", "SELECT", "TEXTAREA"].includes(ev.target.tagName) && ev.target.type !== "checkbox" && ev.target.type !== "range") return;
  if (ev.type === "keydown" && ev.key === " ") { state.keys.clear(); state.command = [0, 0]; sendCommand(0, 0); ev.preventDefault(); return; }
  if (ev.type === "keydown" && (ev.key === "p" || ev.key === "P")) { send({ type: "clock", paused: !state.paused }); return; }
  if (!KEYS.includes(ev.key)) return;
  ev.preventDefault();
  if (ev.type === "keydown") { if (ev.repeat) return; state.keys.add(ev.key); }
  else state.keys.delete(ev.key);
  updateCommand(ev.type === "keydown" ? ev.key : null);
}

function updateCommand(pressed) {
  const v0 = Number($("drive-speed").value), w0 = Number($("drive-yaw").value);
  const k = state.keys;
  let v = v0 * ((k.has("ArrowUp") ? 1 : 0) - (k.has("ArrowDown") ? 1 : 0));
  let w = w0 * ((k.has("ArrowLeft") ? 1 : 0) - (k.has("ArrowRight") ? 1 : 0));
  if (!$("hold").checked) {
    // Cruise: a released key leaves its command; a pressed one sets it.
    if (pressed === undefined || pressed === null) { v = state.command[0]; w = state.command[1]; }
    if (pressed === "ArrowUp" || pressed === "ArrowDown") w = state.command[1];
    if (pressed === "ArrowLeft" || pressed === "ArrowRight") v = state.command[0];
  }
  if (v === state.command[0] && w === state.command[1]) return;
  state.command = [v, w];
  sendCommand(v, w);
}

function sendCommand(v, w) {
  state.seq += 1;
  state.sent.set(state.seq, performance.now());
  send({ type: "drive", speed_m_per_s: v, yaw_rate_rad_per_s: w, seq: state.seq });
  $("command").textContent = `command: ${v.toFixed(2)} m/s, ${w.toFixed(2)} rad/s`;
}

// --- drawing -----------------------------------------------------------------------------
function last(a) { return a.length ? a[a.length - 1] : 0; }

function drawSide(i) {
  const c = $(`side${i}`);
  const tr = state.robots[i];
  if (!c || !tr) return;
  const g = c.getContext("2d");
  const W = c.width, H = c.height;
  g.clearRect(0, 0, W, H);
  const p = state.hello.params;
  const scale = 0.55 * H / (2 * p.r + 2 * p.l * 1.6); // px per m
  const theta = last(tr.theta), psi = last(tr.psi), alpha = last(tr.alpha);
  // The slope seen in the pitch plane: delta = atan(tan(slope) cos(alpha)) (docs/slope.md).
  const delta = Math.atan(Math.tan(p.slope) * Math.cos(alpha));
  const cx = W / 2, cy = H * 0.68;
  // Ground through the contact point, rising ahead (right) by delta, scrolling with the wheel.
  g.save();
  g.translate(cx, cy + p.r * scale);
  g.rotate(-delta);
  g.fillStyle = "#eceff1";
  g.fillRect(-W, 0, 2 * W, H);
  g.strokeStyle = "#546e7a"; g.lineWidth = 2;
  g.beginPath(); g.moveTo(-W, 0); g.lineTo(W, 0); g.stroke();
  const rolled = psi * p.r, tick = 0.05;
  g.lineWidth = 1;
  for (let k = Math.floor((rolled - W / scale) / tick); k * tick < rolled + W / scale; k++) {
    const x = (k * tick - rolled) * scale;
    g.beginPath(); g.moveTo(x, 0); g.lineTo(x - 6, 8); g.stroke();
  }
  g.restore();
  // Body: from the axle along theta from the gravity vertical, the centre of mass at l.
  const len = 2 * p.l * scale, wid = 0.45 * p.l * scale;
  g.save();
  g.translate(cx, cy);
  g.rotate(theta);
  g.fillStyle = COLORS[i] + "cc";
  g.fillRect(-wid / 2, -len, wid, len);
  g.fillStyle = "#fff";
  g.beginPath(); g.arc(0, -p.l * scale, 4, 0, 2 * Math.PI); g.fill();
  g.restore();
  // Wheel with a spoke at psi.
  g.save();
  g.translate(cx, cy);
  g.fillStyle = "#37474f";
  g.beginPath(); g.arc(0, 0, p.r * scale, 0, 2 * Math.PI); g.fill();
  g.strokeStyle = "#fff"; g.lineWidth = 3;
  g.beginPath(); g.moveTo(0, 0); g.lineTo(Math.sin(psi) * p.r * scale * 0.9, -Math.cos(psi) * p.r * scale * 0.9); g.stroke();
  g.restore();
  // Vertical reference and labels.
  g.strokeStyle = "#90a4ae"; g.setLineDash([4, 4]); g.lineWidth = 1;
  g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx, cy - len * 1.15); g.stroke();
  g.setLineDash([]);
  g.fillStyle = "#263238"; g.font = "13px sans-serif";
  g.fillText(`${i + 1}: ${tr.label || ""}`, 8, 18);
  g.fillText(`tilt ${(theta * DEG).toFixed(2)} deg`, 8, 36);
  g.fillText(`speed ${last(tr.v).toFixed(2)} m/s`, 8, 54);
  g.fillText(`slope in view ${(delta * DEG).toFixed(1)} deg`, 8, 72);
  if (tr.running === false) {
    g.fillStyle = "#c62828"; g.font = "bold 15px sans-serif";
    g.fillText("fell: press Restart", 8, H - 12);
  }
}

function drawTop() {
  const c = $("top");
  const g = c.getContext("2d");
  const W = c.width, H = c.height;
  g.clearRect(0, 0, W, H);
  let x0 = -0.5, x1 = 0.5, y0 = -0.5, y1 = 0.5;
  for (const tr of state.robots) {
    for (let k = 0; k < tr.x.length; k += 20) {
      x0 = Math.min(x0, tr.x[k]); x1 = Math.max(x1, tr.x[k]);
      y0 = Math.min(y0, tr.y[k]); y1 = Math.max(y1, tr.y[k]);
    }
    if (tr.x.length) {
      x0 = Math.min(x0, last(tr.x)); x1 = Math.max(x1, last(tr.x));
      y0 = Math.min(y0, last(tr.y)); y1 = Math.max(y1, last(tr.y));
    }
  }
  const span = Math.max(x1 - x0, y1 - y0) * 1.2 + 0.2;
  const s = Math.min(W, H) / span;
  const mx = (x0 + x1) / 2, my = (y0 + y1) / 2;
  // x (uphill on a slope) to the right, y (left of it) up.
  const px = (x) => W / 2 + (x - mx) * s, py = (y) => H / 2 - (y - my) * s;
  g.strokeStyle = "#eceff1"; g.lineWidth = 1;
  const step = Math.pow(10, Math.floor(Math.log10(span / 2)));
  for (let v = Math.ceil((mx - span) / step) * step; v < mx + span; v += step) {
    g.beginPath(); g.moveTo(px(v), 0); g.lineTo(px(v), H); g.stroke();
  }
  for (let v = Math.ceil((my - span) / step) * step; v < my + span; v += step) {
    g.beginPath(); g.moveTo(0, py(v)); g.lineTo(W, py(v)); g.stroke();
  }
  state.robots.forEach((tr, i) => {
    g.strokeStyle = COLORS[i]; g.lineWidth = 1.5;
    g.beginPath();
    const stride = Math.max(1, Math.ceil(tr.x.length / 600));
    for (let k = 0; k < tr.x.length; k += stride) {
      if (k === 0) g.moveTo(px(tr.x[k]), py(tr.y[k])); else g.lineTo(px(tr.x[k]), py(tr.y[k]));
    }
    g.stroke();
    if (!tr.x.length) return;
    const a = last(tr.alpha), x = last(tr.x), y = last(tr.y), b = state.hello.params.b;
    const L = Math.max(0.06, 0.06 * span);
    g.save();
    g.translate(px(x), py(y)); g.rotate(-a);
    g.fillStyle = COLORS[i];
    g.fillRect(-4, -b * s - 3, 8, 2 * b * s + 6);
    g.beginPath(); g.moveTo(0, 0); g.lineTo(L * s, 0); g.strokeStyle = COLORS[i]; g.lineWidth = 2; g.stroke();
    g.beginPath(); g.moveTo(L * s + 6, 0); g.lineTo(L * s - 2, -4); g.lineTo(L * s - 2, 4); g.fill();
    g.restore();
  });
  g.fillStyle = "#263238"; g.font = "13px sans-serif";
  g.fillText("top view: path and heading", 8, 18);
  g.fillText(`grid ${step >= 1 ? step.toFixed(0) : step.toFixed(step >= 0.1 ? 1 : 2)} m` +
    (state.hello.params.slope ? "; x uphill" : ""), 8, 36);
}

function drawTrace(id, title, unit, series, limits) {
  const c = $(id);
  const rect = c.getBoundingClientRect();
  if (rect.width > 0 && Math.abs(c.width - Math.round(rect.width)) > 2) c.width = Math.round(rect.width);
  const g = c.getContext("2d");
  const W = c.width, H = c.height;
  const L = 58, R = 8, T = 18, B = 18;
  g.clearRect(0, 0, W, H);
  const t1 = Math.max(state.time, TRACE_SECONDS), t0 = t1 - TRACE_SECONDS;
  let lo = Infinity, hi = -Infinity;
  for (const s of series) {
    for (let k = s.t.length - 1; k >= 0 && s.t[k] >= t0; k--) {
      const v = s.y[k];
      if (v === null || !Number.isFinite(v)) continue;
      if (v < lo) lo = v; if (v > hi) hi = v;
    }
  }
  for (const v of limits || []) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!Number.isFinite(lo)) { lo = -1; hi = 1; }
  if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
  const pad = 0.08 * (hi - lo); lo -= pad; hi += pad;
  const X = (t) => L + (t - t0) / (t1 - t0) * (W - L - R);
  const Y = (v) => T + (hi - v) / (hi - lo) * (H - T - B);
  g.strokeStyle = "#cfd8dc"; g.lineWidth = 1; g.strokeRect(L, T, W - L - R, H - T - B);
  g.fillStyle = "#455a64"; g.font = "11px sans-serif";
  for (const v of niceTicks(lo, hi, 4)) {
    g.fillText(fmt(v), 4, Y(v) + 4);
    g.strokeStyle = "#eceff1"; g.beginPath(); g.moveTo(L, Y(v)); g.lineTo(W - R, Y(v)); g.stroke();
  }
  for (let t = Math.ceil(t0); t <= t1 - 0.3; t += 1) {
    g.fillText(`${t}`, X(t) - 4, H - 4);
  }
  g.fillText("s", W - R - 8, H - 4);
  // The timeline's events as marks.
  for (const e of state.events) {
    if (e.t < t0) continue;
    g.strokeStyle = e.kind === "push" ? "#ff8f00" : "#8e24aa"; g.setLineDash([3, 3]);
    g.beginPath(); g.moveTo(X(e.t), T); g.lineTo(X(e.t), H - B); g.stroke(); g.setLineDash([]);
  }
  for (const v of limits || []) {
    g.strokeStyle = "#e53935"; g.setLineDash([6, 3]);
    g.beginPath(); g.moveTo(L, Y(v)); g.lineTo(W - R, Y(v)); g.stroke(); g.setLineDash([]);
  }
  const pxPerSample = (W - L - R) / (TRACE_SECONDS / state.hello.sampling_period);
  // About one point per 2 px: what the eye resolves, half the path the raster must draw.
  const stride = Math.max(1, Math.ceil(2 / Math.max(pxPerSample, 1e-6)));
  for (const s of series) {
    g.strokeStyle = s.color; g.lineWidth = s.width || 1.4;
    g.beginPath();
    let started = false;
    let k = s.t.length - 1;
    while (k > 0 && s.t[k] >= t0) k--;
    for (; k < s.t.length; k += stride) {
      const v = s.y[k];
      if (v === null || !Number.isFinite(v)) { started = false; continue; }
      if (!started) { g.moveTo(X(s.t[k]), Y(v)); started = true; } else g.lineTo(X(s.t[k]), Y(v));
    }
    g.stroke();
  }
  g.fillStyle = "#263238"; g.font = "12px sans-serif";
  g.fillText(`${title} (${unit})`, L + 4, 13);
  let x = L + 12 + g.measureText(`${title} (${unit})`).width + 10;
  for (const s of series) {
    if (!s.key) continue;
    g.strokeStyle = s.color; g.lineWidth = s.width ? Math.max(2, s.width) : 2;
    g.beginPath(); g.moveTo(x, 9); g.lineTo(x + 16, 9); g.stroke();
    g.fillText(s.key, x + 20, 13);
    x += 28 + g.measureText(s.key).width;
  }
}

function niceTicks(lo, hi, n) {
  const raw = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return out;
}

function fmt(v) { if (v === 0) return "0"; return Math.abs(v) >= 100 ? v.toFixed(0) : Math.abs(v) >= 1 ? v.toFixed(1) : v.toFixed(Math.abs(v) >= 0.1 ? 2 : 3); }

function drawTraces() {
  const rs = state.robots;
  const many = rs.length > 1;
  const tag = (i, s) => (many ? `${i + 1} ${s}` : s);
  drawTrace("trace-tilt", "tilt theta", "deg", rs.map((tr, i) => ({
    t: tr.t, y: tr.theta_deg, color: COLORS[i], key: many ? `${i + 1} ${tr.label || ""}` : null })));
  const torque = [];
  rs.forEach((tr, i) => {
    torque.push({ t: tr.t, y: tr.u_r, color: COLORS[i], key: tag(i, "u_r") });
    torque.push({ t: tr.t, y: tr.u_l, color: COLORS[i] + "88", width: 1, key: tag(i, "u_l") });
  });
  drawTrace("trace-torque", "wheel torques, limit dashed red", "N m", torque, [state.limit, -state.limit]);
  const speed = [];
  rs.forEach((tr, i) => speed.push({ t: tr.t, y: tr.v, color: COLORS[i], key: tag(i, "speed") }));
  if (rs.length) speed.push({ t: rs[0].t, y: rs[0].v_d, color: "#757575", width: 2.5, key: "command v_d" });
  drawTrace("trace-speed", "forward speed", "m/s", speed);
  const ndo = [];
  const rowColors = ["#6a1b9a", "#2e7d32", "#ef6c00"];
  const idx = rs.findIndex((tr) => tr.tau_hat[1].some((v) => v !== null));
  if (idx >= 0) {
    const tr = rs[idx];
    for (let j = 0; j < 3; j++) {
      ndo.push({ t: tr.t, y: tr.tau_true[j], color: rowColors[j] + "66", width: 3, key: `true tau_d${j + 1}` });
      ndo.push({ t: tr.t, y: tr.tau_hat[j], color: rowColors[j], key: `NDO ${j + 1}` });
    }
  }
  drawTrace("trace-ndo", idx >= 0 ? `disturbance, robot ${idx + 1} (${rs[idx].label}): NDO estimate (thin) vs true (wide, pale)` :
    "disturbance estimates (no NDO in these controllers)", "N m", ndo);
}

let fpsCount = 0, fpsStart = performance.now();
function draw(now) {
  if (state.hello) {
    const t0 = performance.now();
    state.robots.forEach((_, i) => drawSide(i));
    drawTop();
    drawTraces();
    // What one frame costs to draw (ms, moving average): <= 16.7 ms draws 60 frames/s.
    window.mwip.drawMs = 0.9 * (window.mwip.drawMs || 0) + 0.1 * (performance.now() - t0);
    window.mwip.drawn += 1;
    fpsCount += 1;
    if (now - fpsStart >= 1000) { window.mwip.fps = fpsCount * 1000 / (now - fpsStart); fpsCount = 0; fpsStart = now; }
  }
  requestAnimationFrame(draw);
}

function onExported(msg) {
  for (const f of msg.files) {
    const li = document.createElement("li");
    const a = document.createElement("a");
    a.href = f.url; a.textContent = f.name; a.download = f.name;
    li.appendChild(a);
    $("files").appendChild(li);
    window.mwip.exported.push(f.name);
  }
}

setupControls();
connect();
requestAnimationFrame(draw);
