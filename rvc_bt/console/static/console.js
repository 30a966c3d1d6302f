// rvc-bt web console: draws the MJPEG feed on a canvas with overlays, maps clicks to original-frame
// pixels and POSTs them as goals, renders the tree and the detector plots from server-sent events.
// Plain script, no build step, nothing fetched from elsewhere. Pixel convention: integer (u, v) is the
// centre of pixel u, v (as in the rest of rvc-bt), so canvas coordinate X is u = X - 0.5.
"use strict";

const PLOT_WINDOW_S = 30;
const el = (id) => document.getElementById(id);
const feed = el("feed");
const ctx = feed.getContext("2d");
const mjpeg = el("mjpeg");

const state = {
  status: null,        // latest /events status
  history: [],         // {t, tip, ncc_drop, ncc_score, p_puncture}
  framesDrawn: 0,
  lastGoal: null,      // what the server published for our last click
  lastError: null,
};
window.rvcConsole = state;  // for tests and the curious

// ------------------------------------------------------------------------------------------ feed

function entries() {
  const snap = state.status && state.status.snapshot;
  return (snap && snap.entries) || {};
}

function drawFeed() {
  if (mjpeg.complete && mjpeg.naturalWidth > 0) {
    if (feed.width !== mjpeg.naturalWidth || feed.height !== mjpeg.naturalHeight) {
      feed.width = mjpeg.naturalWidth;
      feed.height = mjpeg.naturalHeight;
    }
    ctx.drawImage(mjpeg, 0, 0);
    state.framesDrawn += 1;
    el("no-feed").style.display = "none";
    drawOverlays();
  }
  requestAnimationFrame(drawFeed);
}

function px(u) { return u + 0.5; }  // pixel centre → canvas coordinate

function cross(u, v, size, color, width) {
  ctx.strokeStyle = color; ctx.lineWidth = width;
  ctx.beginPath();
  ctx.moveTo(px(u) - size, px(v)); ctx.lineTo(px(u) + size, px(v));
  ctx.moveTo(px(u), px(v) - size); ctx.lineTo(px(u), px(v) + size);
  ctx.stroke();
}

function drawOverlays() {
  const e = entries();
  // trajectory: the tip track of this trial
  const track = state.history.filter((p) => p.tip);
  if (track.length > 1) {
    ctx.strokeStyle = "#9dff6a"; ctx.lineWidth = 1.2; ctx.beginPath();
    track.forEach((p, i) => (i ? ctx.lineTo(px(p.tip[0]), px(p.tip[1])) : ctx.moveTo(px(p.tip[0]), px(p.tip[1]))));
    ctx.stroke();
  }
  // template ROI of the NCC contact detector, when the executive reports it
  const roi = e.ncc_roi_px;
  if (Array.isArray(roi) && roi.length === 4) {
    ctx.strokeStyle = "#ffd24d"; ctx.lineWidth = 1;
    ctx.strokeRect(roi[0], roi[1], roi[2] - roi[0], roi[3] - roi[1]);
  }
  // goal: the tree's goal, else the one we sent
  const sent = state.status && state.status.goal_sent;
  const goal = Array.isArray(e.goal_px) ? e.goal_px : sent ? [sent.u_px, sent.v_px] : null;
  if (goal) {
    ctx.strokeStyle = "#ff4d6a"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.arc(px(goal[0]), px(goal[1]), 7, 0, 2 * Math.PI); ctx.stroke();
    cross(goal[0], goal[1], 11, "#ff4d6a", 1);
  }
  // detected tip
  if (Array.isArray(e.tip_px)) {
    cross(e.tip_px[0], e.tip_px[1], 6, "#3ee0ff", 1.5);
  }
}

// A click anywhere on the (scaled) canvas → original-frame pixel.
function toFramePixel(clientX, clientY) {
  const r = feed.getBoundingClientRect();
  const x = ((clientX - r.left) * feed.width) / r.width;
  const y = ((clientY - r.top) * feed.height) / r.height;
  return [Math.round((x - 0.5) * 100) / 100, Math.round((y - 0.5) * 100) / 100];
}
state.toFramePixel = toFramePixel;

feed.addEventListener("mousemove", (ev) => {
  const [u, v] = toFramePixel(ev.clientX, ev.clientY);
  el("cursor-info").textContent = `cursor (${u.toFixed(1)}, ${v.toFixed(1)}) px`;
});

feed.addEventListener("click", async (ev) => {
  const [u, v] = toFramePixel(ev.clientX, ev.clientY);
  const reply = await post("/api/goal", { u_px: u, v_px: v });
  if (reply) {
    state.lastGoal = reply.goal;
    el("goal-info").textContent = `goal sent: (${reply.goal.u_px.toFixed(2)}, ${reply.goal.v_px.toFixed(2)}) px` +
      (reply.executive_listening ? "" : " — no executive is listening yet");
  }
});

// ------------------------------------------------------------------------------------------ actions

async function post(path, body) {
  try {
    const res = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" },
                                    body: JSON.stringify(body) });
    const data = await res.json();
    if (!res.ok) throw new Error(data.error || `${path}: HTTP ${res.status}`);
    el("message").textContent = "";
    return data;
  } catch (err) {
    state.lastError = String(err.message || err);
    el("message").textContent = state.lastError;
    return null;
  }
}

el("abort").addEventListener("click", () => post("/api/abort", {}));
el("estop").addEventListener("click", () => post("/api/estop", { engaged: true }));
el("estop-reset").addEventListener("click", () => {
  if (window.confirm("Reset the e-stop? The robot may move again when the executive commands it.")) {
    post("/api/estop", { engaged: false });
  }
});

// ------------------------------------------------------------------------------------------ status

const MARKS = { SUCCESS: "✔", FAILURE: "✕", RUNNING: "*", INVALID: "-" };

function renderTree(snap) {
  const nodes = new Map(snap.nodes.map((n) => [n.id, n]));
  const box = el("tree");
  box.textContent = "";
  const build = (node) => {
    const li = document.createElement("li");
    li.className = node.status;
    li.dataset.name = node.name;
    const row = document.createElement("div");
    row.className = "row";
    const st = document.createElement("span"); st.className = "st"; st.textContent = MARKS[node.status] || "?";
    const name = document.createElement("span"); name.className = "name"; name.textContent = ` ${node.name} `;
    const type = document.createElement("span"); type.className = "type"; type.textContent = `[${node.type}]`;
    row.append(st, name, type);
    if (node.message) {
      const msg = document.createElement("span"); msg.className = "msg"; msg.textContent = ` — ${node.message}`;
      row.append(msg);
    }
    li.append(row);
    const kids = node.children.map((id) => nodes.get(id)).filter(Boolean);
    if (kids.length) {
      const ul = document.createElement("ul");
      kids.forEach((k) => ul.append(build(k)));
      li.append(ul);
    }
    return li;
  };
  const ul = document.createElement("ul");
  snap.nodes.filter((n) => n.parent === null).forEach((r) => ul.append(build(r)));
  box.append(ul);
}

function fmt(v) {
  if (v === null || v === undefined) return "—";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(3);
  if (Array.isArray(v)) return `[${v.map(fmt).join(", ")}]`;
  return typeof v === "object" ? JSON.stringify(v) : String(v);
}

function badge(id, text, cls) { const b = el(id); b.textContent = text; b.className = `badge ${cls}`; }

function renderStatus(s) {
  state.status = s;
  const snap = s.snapshot;
  if (snap) {
    el("trial").textContent = `${snap.tree}  trial ${snap.trial_id}  tick ${snap.tick}  t=${snap.stamp_s.toFixed(2)} s`;
    renderTree(snap);
    const table = el("entries");
    table.textContent = "";
    Object.keys(snap.entries || {}).sort().forEach((k) => {
      const tr = table.insertRow();
      tr.insertCell().textContent = k;
      tr.insertCell().textContent = fmt(snap.entries[k]);
    });
  }
  const f = s.frame;
  el("frame-info").textContent = f ? `frame ${f.seq}  ${f.width}×${f.height}  t=${f.stamp_s.toFixed(2)} s` : "no frame";
  const stale = !f || f.age_s === null || f.age_s > 1.0;
  badge("link", stale ? "feed stale" : "live", stale ? "warn" : "ok");
  const mode = s.robot && s.robot.mode;
  badge("robot", `robot: ${mode || "?"}`, mode === "ok" ? "ok" : mode === "estopped" ? "bad" : mode ? "warn" : "off");
  const es = s.estop;
  badge("estop-state", es ? (es.engaged ? `E-STOP ENGAGED (${es.source})` : "e-stop released") : "e-stop: none seen",
        es && es.engaged ? "bad" : es ? "ok" : "off");
}

function addHistory(h) {
  if (h.reset) state.history = [];
  state.history.push(...h.points);
  if (state.history.length > 6000) state.history.splice(0, state.history.length - 6000);
  plot("plot-ncc", "ncc_drop", "#ffd24d");
  plot("plot-p", "p_puncture", "#ff6a7a", [0, 1]);
}

function plot(id, key, color, fixed) {
  const c = el(id), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const pts = state.history.filter((p) => p[key] !== null && p[key] !== undefined);
  g.fillStyle = "#7c838c"; g.font = "10px sans-serif";
  if (!pts.length) { g.fillText("no readings yet", 8, 14); return; }
  const t1 = pts[pts.length - 1].t, t0 = Math.max(t1 - PLOT_WINDOW_S, pts[0].t);
  const span = Math.max(t1 - t0, 1.0);
  const shown = pts.filter((p) => p.t >= t0);
  let lo = fixed ? fixed[0] : Math.min(0, ...shown.map((p) => p[key]));
  let hi = fixed ? fixed[1] : Math.max(0.1, ...shown.map((p) => p[key]));
  if (hi - lo < 1e-6) { hi = lo + 1; }
  const X = (t) => ((t - t0) / span) * (c.width - 30) + 28;
  const Y = (v) => c.height - 12 - ((v - lo) / (hi - lo)) * (c.height - 22);
  g.fillText(hi.toFixed(2), 0, 12); g.fillText(lo.toFixed(2), 0, c.height - 12);
  g.fillText(`${t0.toFixed(1)} s`, 28, c.height - 1);
  g.fillText(`${shown[shown.length - 1][key].toFixed(3)} @ ${t1.toFixed(1)} s`, c.width - 110, 12);
  g.strokeStyle = color; g.lineWidth = 1.5; g.beginPath();
  shown.forEach((p, i) => (i ? g.lineTo(X(p.t), Y(p[key])) : g.moveTo(X(p.t), Y(p[key]))));
  g.stroke();
}

function connectEvents() {
  const es = new EventSource("/events");
  es.addEventListener("status", (ev) => renderStatus(JSON.parse(ev.data)));
  es.addEventListener("history", (ev) => addHistory(JSON.parse(ev.data)));
  es.onerror = () => badge("link", "console server lost — retrying", "bad");
}

// The MJPEG stream ends when the console restarts: reconnect.
mjpeg.addEventListener("error", () => setTimeout(() => { mjpeg.src = `/stream.mjpg?t=${Date.now()}`; }, 1000));

connectEvents();
requestAnimationFrame(drawFeed);
