// aril serve: the page. Plain JavaScript, no build step.
// The server pushes JPEG frames (binary) and JSON events (text) over one websocket; the page
// sends key, takeover and done messages. The protocol is described in aril/serve/app.py.
"use strict";

// What the page knows, exposed for the browser tests (read only).
const S = {
  hello: null, connected: false, status: null,
  frames: 0, frameTimes: [], fps: 0,
  episode: 0, trace: new Map(), alarm: null,
  saved: [], model: null, errors: [], log: [],
};
window.aril = S;

const $ = (id) => document.getElementById(id);
let ws = null;
// A server listening beyond loopback wants its token (in the URL it printed) on the
// websocket too.
const token = new URLSearchParams(location.search).get("token");
const held = new Set();  // teleop keys held down on this page
const holds = new Map();  // key -> the timer that says it is held (REPEAT_DELAY_S)

// --- connection ---------------------------------------------------------------------------

function connect() {
  const query = token === null ? "" : `?token=${encodeURIComponent(token)}`;
  ws = new WebSocket(`ws://${location.host}/ws${query}`);
  ws.binaryType = "blob";
  ws.onopen = () => { S.connected = true; badge("conn", "connected", "on"); };
  ws.onclose = () => {
    S.connected = false;
    badge("conn", "disconnected", "off");
    setTimeout(connect, 1000);  // the server may be restarting on the same session
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data !== "string") { showFrame(ev.data); return; }
    const msg = JSON.parse(ev.data);
    const h = HANDLERS[msg.type];
    if (h) h(msg);
  };
}

function send(obj) {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj));
}

// --- camera -------------------------------------------------------------------------------

let frameUrl = null;
function showFrame(blob) {
  const url = URL.createObjectURL(blob);
  const img = $("frame");
  const old = frameUrl;
  img.onload = () => { if (old) URL.revokeObjectURL(old); };
  img.src = url;
  frameUrl = url;
  S.frames += 1;
  S.frameTimes.push(performance.now());
  updateFps();
}

// New frames received per second over the last 2 s (the server sends a frame only when the
// picture changed, so this falls to 0 while the robot waits).
function updateFps() {
  const now = performance.now();
  while (S.frameTimes.length && now - S.frameTimes[0] > 2000) S.frameTimes.shift();
  const n = S.frameTimes.length;
  S.fps = n > 1 ? (n - 1) / ((now - S.frameTimes[0]) / 1000) : 0;
}

setInterval(() => { updateFps(); $("fps").textContent = S.fps.toFixed(1); }, 500);

// --- events -------------------------------------------------------------------------------

const HANDLERS = {
  hello(m) {
    S.hello = m;
    $("task").textContent = m.task;
    $("gate").textContent = m.gate;
    $("teleop").textContent = m.takes_keys ? "keys (you)" : m.teleop;
    drawKeys(m);
    S.trace = new Map(m.trace.map(([s, u, who]) => [s, { u, who }]));
    S.alarm = m.alarm;
    S.episode = m.status.episode;
    HANDLERS.model(m.model);
    showDemos(m.demos);
    HANDLERS.status(m.status);
    drawRollout();
    addLog(`connected to session ${m.session}`);
  },
  status(m) {
    S.status = m;
    $("episode").textContent = m.episode;
    $("step").textContent = `${m.step} / ${S.hello ? S.hello.max_steps : "?"}`;
    $("human-steps").textContent = m.human_steps;
    $("gripper").textContent = m.gripper;
    $("rate").textContent = m.rate_hz == null ? "–" : m.rate_hz.toFixed(1);
    $("mode").textContent = m.mode;
    $("mode").className = `badge ${m.mode}`;
    $("takeover").disabled = m.mode !== "autonomous" && m.mode !== "alarm";
    $("done").disabled = m.mode !== "human" && m.mode !== "alarm";
    $("takeover").className = m.mode === "alarm" ? "primary" : "";
    $("done").className = m.mode === "human" ? "primary" : "";
    showBanner(m);
  },
  point(m) {
    if (m.episode !== S.episode) return;
    S.trace.set(m.step, { u: m.u, who: m.who });
    drawTrace();
  },
  episode(m) {
    S.episode = m.episode;
    S.trace = new Map();
    S.alarm = null;
    drawTrace();
    drawRollout();
  },
  ended(m) { addLog(`episode ${m.episode}: ${m.outcome}`); },
  alarm(m) {
    S.alarm = m;
    drawRollout();
    drawTrace();
    addLog(`episode ${m.episode} step ${m.step}: alarm, ${m.reason}`, "error");
  },
  takeover(m) {
    addLog(`step ${m.step}: ${m.origin} took over (${m.trigger}, u = ${fmt(m.u)})`);
  },
  saved(m) {
    S.saved.push(m);
    showDemos(m.demos);
    addLog(`demonstration #${m.index} saved to disk (${m.source}, ${m.steps} steps, ` +
           `${m.ended.replace("_", " ")})`, "good");
  },
  model(m) {
    if (m.status === "live") S.model = m;
    const live = S.model;
    let text = live ? `v${live.version} (${live.demos} demos)` : "–";
    if (m.status === "training") text += `, training v${m.version}…`;
    if (m.status === "ready") text += `, v${m.version} ready`;
    $("model").textContent = text;
    if (m.status === "live" && S.hello && m !== S.hello.model)
      addLog(`model v${m.version} is live (trained on ${m.demos} demonstrations)`, "good");
    if (m.status === "training") addLog(`retraining: model v${m.version} on ${m.demos} demonstrations`);
    if (m.status === "ready") addLog(`model v${m.version} trained; live from the next episode`);
    if (m.status === "failed") addLog(`retraining v${m.version} failed: ${m.message}`, "error");
  },
  note(m) { addLog(m.message); },
  error(m) { S.errors.push(m.message); addLog(m.message, "error"); },
};

function badge(id, text, cls) { $(id).textContent = text; $(id).className = `badge ${cls}`; }

function fmt(x) { return x == null ? "–" : Number(x).toPrecision(3); }

function showDemos(d) {
  const parts = Object.entries(d.by_source).map(([k, v]) => `${v} ${k}`);
  $("demos").textContent = `${d.total}` + (parts.length ? ` (${parts.join(", ")})` : "");
}

function showBanner(m) {
  const b = $("banner");
  const keys = S.hello && S.hello.takes_keys;
  let text;
  if (m.mode === "autonomous") {
    text = "The robot is acting: its policy, watched by the gate." +
           (keys ? " Press T (or Take over) to take control at any moment." : "");
  } else if (m.mode === "alarm") {
    const a = S.alarm;
    const why = a ? ` (uncertainty ${fmt(a.u)} > threshold ${fmt(a.threshold)} at step ${a.step})` : "";
    text = `ALARM: the robot is unsure and has stopped${why}. ` +
           (keys ? "Press T (or Take over) to take over, Enter to skip this episode."
                 : "The scripted expert takes over.");
  } else if (m.mode === "human") {
    text = keys
      ? "You are in control: arrows/WASD move across the table, R/F up/down, Space/G open/close, " +
        "Shift for fine moves. Each step is recorded. Press Enter (Done) to hand back."
      : "The scripted expert is in control; its steps are recorded.";
  } else {
    text = `Episode ${m.episode} ended: ${m.outcome || "–"}. The next one starts shortly.`;
  }
  b.textContent = text;
  b.className = `banner ${m.mode}`;
}

function addLog(text, cls) {
  const li = document.createElement("li");
  li.textContent = `${new Date().toLocaleTimeString()}  ${text}`;
  if (cls) li.className = cls;
  const ul = $("log");
  ul.prepend(li);
  while (ul.children.length > 60) ul.lastChild.remove();
  S.log.push(text);
}

// --- keys ---------------------------------------------------------------------------------

function drawKeys(m) {
  const rows = [];
  const groups = new Map();
  for (const k of m.keys) {
    if (!groups.has(k.label)) groups.set(k.label, []);
    groups.get(k.label).push(k.key);
  }
  for (const [label, keys] of groups) rows.push([keys, label]);
  for (const c of m.commands) rows.push([[c.key], c.label]);
  $("keys").innerHTML = "";
  for (const [keys, label] of rows) {
    const cell = document.createElement("span");
    for (const k of keys) {
      const kbd = document.createElement("kbd");
      kbd.textContent = KEY_NAMES[k] || k.toUpperCase();
      cell.append(kbd, " ");
    }
    const text = document.createElement("span");
    text.textContent = label;
    $("keys").append(cell, text);
  }
}

const KEY_NAMES = { ArrowUp: "↑", ArrowDown: "↓", ArrowLeft: "←", ArrowRight: "→", " ": "Space",
                    Shift: "Shift", Enter: "Enter" };

function keyName(e) { return e.key.length === 1 ? e.key.toLowerCase() : e.key; }

document.addEventListener("keydown", (e) => {
  if (!S.hello || e.ctrlKey || e.altKey || e.metaKey) return;
  const k = keyName(e);
  const cmd = S.hello.commands.find((c) => c.key === k);
  if (cmd) {
    e.preventDefault();
    if (!e.repeat) send({ type: cmd.type });
    return;
  }
  if (!S.hello.takes_keys || !S.hello.keys.some((b) => b.key === k)) return;
  e.preventDefault();  // arrows and space would scroll the page
  if (e.repeat || held.has(k)) return;  // the browser's own auto-repeat: not a new press
  held.add(k);
  send({ type: "key", key: k, down: true });
  // Still down after the server's repeat delay, by this page's clock: say so, and the server
  // steps it until it goes up. A tap whose keyup reaches a busy server late stays one step.
  holds.set(k, setTimeout(() => {
    holds.delete(k);
    if (held.has(k)) send({ type: "key", key: k, down: true, held: true });
  }, S.hello.repeat_delay_ms));
});

document.addEventListener("keyup", (e) => {
  const k = keyName(e);
  if (!held.delete(k)) return;
  clearTimeout(holds.get(k));
  holds.delete(k);
  send({ type: "key", key: k, down: false });
});

// A key released while the page had no focus never sends its keyup: let go of all of them.
window.addEventListener("blur", () => {
  for (const k of held) send({ type: "key", key: k, down: false });
  held.clear();
  for (const t of holds.values()) clearTimeout(t);
  holds.clear();
});

for (const [id, type] of [["takeover", "takeover"], ["done", "done"]]) {
  $(id).addEventListener("mousedown", (e) => e.preventDefault());  // keep focus off buttons
  $(id).addEventListener("click", () => send({ type }));
}

// --- plots --------------------------------------------------------------------------------

const COLORS = { robot: "#2f6db5", human: "#d27b0c", alarm: "#c0392b", cube: "#8a5a2b",
                 goal: "#1f9d55", grid: "#e6e8ee", axis: "#8a92a3", text: "#3b4458" };

function drawTrace() {
  const c = $("trace");
  const g = c.getContext("2d");
  const W = c.width, H = c.height, L = 58, R = 20, T = 10, B = 24;
  g.clearRect(0, 0, W, H);
  const thr = S.status ? S.status.threshold : null;
  const maxSteps = S.hello ? S.hello.max_steps : 50;
  const pts = [...S.trace.entries()].filter(([, p]) => p.u != null && p.u > 0)
    .sort((a, b) => a[0] - b[0]);
  const vals = pts.map(([, p]) => p.u);
  if (thr) vals.push(thr);
  if (!vals.length) { label(g, "waiting for the first step…", L + 10, H / 2); return; }
  // A log scale: scores of unfamiliar states run orders of magnitude above the threshold.
  let lo = Math.log10(Math.min(...vals)) - 0.3, hi = Math.log10(Math.max(...vals)) + 0.3;
  if (hi - lo < 1) { const m = (hi + lo) / 2; lo = m - 0.5; hi = m + 0.5; }
  const x = (s) => L + (W - L - R) * s / maxSteps;
  const y = (u) => T + (H - T - B) * (1 - (Math.log10(u) - lo) / (hi - lo));
  g.strokeStyle = COLORS.grid; g.fillStyle = COLORS.text; g.font = "11px DejaVu Sans, sans-serif";
  // Grid lines at 1, 2 and 5 times each power of ten in range.
  const mults = hi - lo > 2.5 ? [1] : [1, 2, 5];  // fewer lines over many decades
  for (let d = Math.floor(lo); d <= Math.ceil(hi); d++) {
    for (const m of mults) {
      const v = m * 10 ** d, lv = Math.log10(v);
      if (lv < lo || lv > hi) continue;
      g.beginPath(); g.moveTo(L, y(v)); g.lineTo(W - R, y(v)); g.stroke();
      g.fillText(Math.abs(d) > 3 ? v.toExponential(0) : String(+v.toPrecision(1)), 8, y(v) + 4);
    }
  }
  for (let s = 0; s <= maxSteps; s += 10) {
    g.fillText(String(s), x(s) - 5, H - 8);
  }
  g.fillText("step", 8, H - 8);
  if (thr) {
    g.strokeStyle = COLORS.alarm; g.setLineDash([6, 4]); g.lineWidth = 1.5;
    g.beginPath(); g.moveTo(L, y(thr)); g.lineTo(W - R, y(thr)); g.stroke();
    g.setLineDash([]);
    g.fillStyle = COLORS.alarm; g.fillText(`threshold ${fmt(thr)}`, L + 4, y(thr) - 4);
  }
  g.lineWidth = 1.5;
  for (let i = 1; i < pts.length; i++) {
    const [s0, p0] = pts[i - 1], [s1, p1] = pts[i];
    g.strokeStyle = COLORS[p1.who] || COLORS.robot;
    g.beginPath(); g.moveTo(x(s0), y(p0.u)); g.lineTo(x(s1), y(p1.u)); g.stroke();
  }
  for (const [s, p] of pts) {
    g.fillStyle = COLORS[p.who] || COLORS.robot;
    g.beginPath(); g.arc(x(s), y(p.u), 2.5, 0, 2 * Math.PI); g.fill();
  }
  if (S.alarm && S.alarm.episode === S.episode && S.alarm.u) {
    g.strokeStyle = COLORS.alarm; g.lineWidth = 2;
    g.beginPath(); g.arc(x(S.alarm.step), y(S.alarm.u), 7, 0, 2 * Math.PI); g.stroke();
  }
  $("trace-legend").innerHTML =
    `<span style="color:${COLORS.robot}">● robot</span> &nbsp;` +
    `<span style="color:${COLORS.human}">● human</span> &nbsp;` +
    `<span style="color:${COLORS.alarm}">◯ alarm, - - threshold</span> (log scale)`;
}

function label(g, text, x, y) {
  g.fillStyle = COLORS.text; g.font = "13px DejaVu Sans, sans-serif"; g.fillText(text, x, y);
}

function drawRollout() {
  const c = $("rollout"), h = $("height");
  const g = c.getContext("2d"), gh = h.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  gh.clearRect(0, 0, h.width, h.height);
  const info = $("rollout-info");
  if (!S.hello) return;
  if (!S.hello.horizon) {
    info.textContent = "This gate scores the current state only: it imagines no rollout.";
    return;
  }
  const a = S.alarm;
  if (!a || !a.rollout) {
    info.textContent = "No alarm yet in this episode. At an alarm, the path the policy " +
      `imagined through the dynamics model (${S.hello.horizon} steps) is drawn here.`;
    return;
  }
  const lay = S.hello.layout;
  const st = a.rollout.states;
  const T = st.length - 1;
  const grip = st.map((s) => lay.grip.map((i) => s[i]));
  const cubes = lay.cubes.map((idx) => st.map((s) => idx.map((i) => s[i])));
  const goal = lay.goal.map((i) => st[0][i]);
  // Top-down, oriented like the camera: screen right and up are the world axes the server
  // names (hello.view: the camera's right and horizontal forward, rounded to world axes).
  const view = S.hello.view;
  const dot = (p, v) => p[0] * v[0] + p[1] * v[1] + p[2] * v[2];
  const all = [...grip, ...cubes.flat(), goal];
  const us = all.map((p) => dot(p, view.right)), vs = all.map((p) => dot(p, view.up));
  const span = Math.max(0.25, Math.max(...us) - Math.min(...us), Math.max(...vs) - Math.min(...vs)) * 1.25;
  const cu = (Math.max(...us) + Math.min(...us)) / 2, cv = (Math.max(...vs) + Math.min(...vs)) / 2;
  const W = c.width, H = c.height, scale = Math.min(W, H) / span;
  const screen = (u, v) => [W / 2 + (u - cu) * scale, H / 2 - (v - cv) * scale];
  const px = (p) => screen(dot(p, view.right), dot(p, view.up));
  g.strokeStyle = COLORS.grid; g.lineWidth = 1;
  const step = 0.05;
  for (let u = Math.floor((cu - span) / step) * step; u < cu + span; u += step) {
    const [X] = screen(u, cv); g.beginPath(); g.moveTo(X, 0); g.lineTo(X, H); g.stroke();
  }
  for (let v = Math.floor((cv - span) / step) * step; v < cv + span; v += step) {
    const [, Y] = screen(cu, v); g.beginPath(); g.moveTo(0, Y); g.lineTo(W, Y); g.stroke();
  }
  const [gx, gy] = px(goal);
  cross(g, gx, gy);
  cubes.forEach((cp, k) => path(g, cp.map(px), cubes.length > 1 ? CUBE_COLORS[k] : COLORS.cube));
  path(g, grip.map(px), GRIPPER_COLOR);
  // A legend rather than labels on the paths, which often lie on top of each other.
  const items = [["gripper", GRIPPER_COLOR], ...cubes.map((_, k) =>
    [cubes.length > 1 ? `object ${k}` : "object", cubes.length > 1 ? CUBE_COLORS[k] : COLORS.cube])];
  g.font = "12px DejaVu Sans, sans-serif";
  let lx = 8;
  for (const [name, color] of items) {
    g.fillStyle = color; g.beginPath(); g.arc(lx + 5, 14, 5, 0, 2 * Math.PI); g.fill();
    g.fillStyle = COLORS.text; g.fillText(name, lx + 14, 18); lx += 24 + g.measureText(name).width;
  }
  cross(g, lx + 5, 14, 5); g.fillStyle = COLORS.text; g.fillText("goal", lx + 14, 18);
  g.fillStyle = COLORS.axis;
  g.fillText(`big dot: now; small dots: ${T} imagined steps`, 8, 34);
  g.fillText(`5 cm grid · → ${axisName(view.right)} · ↑ ${axisName(view.up)} (away from the camera)`,
             6, H - 6);
  // Height against imagined step.
  const Wh = h.width, Hh = h.height, Lh = 44;
  const zs = [...grip.map((p) => p[2]), ...cubes.flat().map((p) => p[2]), goal[2]];
  let zlo = Math.min(...zs) - 0.02, zhi = Math.max(...zs) + 0.02;
  const hx = (t) => Lh + (Wh - Lh - 10) * t / Math.max(T, 1);
  const hy = (z) => 8 + (Hh - 26) * (1 - (z - zlo) / (zhi - zlo));
  gh.font = "11px DejaVu Sans, sans-serif"; gh.fillStyle = COLORS.text;
  gh.fillText(`${zhi.toFixed(2)} m`, 2, 14); gh.fillText(`${zlo.toFixed(2)} m`, 2, Hh - 18);
  for (let t = 0; t <= T; t++) gh.fillText(t ? `+${t}` : "now", hx(t) - 8, Hh - 4);
  gh.strokeStyle = COLORS.goal; gh.setLineDash([5, 4]);
  gh.beginPath(); gh.moveTo(Lh, hy(goal[2])); gh.lineTo(Wh - 10, hy(goal[2])); gh.stroke();
  gh.setLineDash([]);
  cubes.forEach((cp, k) => path(gh, cp.map((p, t) => [hx(t), hy(p[2])]),
    cubes.length > 1 ? CUBE_COLORS[k] : COLORS.cube));
  path(gh, grip.map((p, t) => [hx(t), hy(p[2])]), GRIPPER_COLOR);
  gh.fillStyle = COLORS.goal; gh.fillText("goal height", Lh + 4, hy(goal[2]) - 4);
  const errs = a.rollout.errors.map(fmt).join(", ");
  info.innerHTML = "";
  info.append(
    `Step ${a.step}: ${a.reason}. DAE error of the real state and the ${T} imagined ones: ${errs}.`);
}

// "+x", "−y", ... for a signed unit world axis.
function axisName(v) {
  const i = v.findIndex((c) => c !== 0);
  return `${v[i] > 0 ? "+" : "−"}${"xyz"[i]}`;
}

// The stacking cubes are red and blue in the scene; the one cube of pick-and-place is dark.
const CUBE_COLORS = ["#d0342c", "#2a56d6"];
const GRIPPER_COLOR = "#39424e";

function cross(g, x, y, r = 7) {
  g.strokeStyle = COLORS.goal; g.lineWidth = 3;
  g.beginPath(); g.moveTo(x - r, y - r); g.lineTo(x + r, y + r);
  g.moveTo(x + r, y - r); g.lineTo(x - r, y + r); g.stroke();
}

function path(g, pts, color) {
  g.strokeStyle = color; g.fillStyle = color; g.lineWidth = 2;
  g.beginPath();
  pts.forEach(([x, y], i) => (i ? g.lineTo(x, y) : g.moveTo(x, y)));
  g.stroke();
  pts.forEach(([x, y], i) => {
    g.beginPath(); g.arc(x, y, i ? 3 : 6, 0, 2 * Math.PI);
    if (i) g.fill(); else { g.fill(); g.strokeStyle = "#fff"; g.lineWidth = 1.5; g.stroke(); g.strokeStyle = color; }
  });
}

connect();
