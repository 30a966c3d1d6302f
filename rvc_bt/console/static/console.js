// rvc-bt web console: draws the MJPEG feed on a canvas with overlays, maps clicks to original-frame
// pixels and POSTs them as goals, renders the tree and the detector plots from server-sent events.
// Plain script, no build step, nothing fetched from elsewhere. Pixel convention: integer (u, v) is the
// centre of pixel u, v (as in the rest of rvc-bt), so canvas coordinate X is u = X - 0.5.
// Snapshots come off the network: every field is checked before use, and one of the wrong type is ignored.
"use strict";

const PLOT_WINDOW_S = 30;
const SNAPSHOT_STALE_S = 3.0;  // snapshots come on every change and at least every second while a tree runs
const el = (id) => document.getElementById(id);
const feed = el("feed");
const ctx = feed.getContext("2d");
const mjpeg = el("mjpeg");

const state = {
  status: null,        // latest /events status
  history: [],         // {t, tip, ncc_drop, ncc_score, p_puncture}
  framesDrawn: 0,
  lastGoal: null,      // what the server published for our last click
  lastListening: null, // whether an executive listened for that goal
  lastError: null,
  events: null,        // the EventSource of /events
};
window.rvcConsole = state;  // for tests and the curious

// ------------------------------------------------------------------------------------------ feed

const isObject = (v) => v !== null && typeof v === "object" && !Array.isArray(v);
const finite = (v) => (typeof v === "number" && Number.isFinite(v) ? v : null);
const text = (v) => (typeof v === "string" ? v : null);

// A pixel [u, v] of two finite numbers, else null.
function pixel(v) {
  return Array.isArray(v) && v.length === 2 && finite(v[0]) !== null && finite(v[1]) !== null ? v : null;
}

function snapshot() {
  const snap = state.status && state.status.snapshot;
  return isObject(snap) ? snap : null;
}

function entries() {
  const snap = snapshot();
  return snap && isObject(snap.entries) ? snap.entries : {};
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
  if (Array.isArray(roi) && roi.length === 4 && roi.every((x) => finite(x) !== null)) {
    ctx.strokeStyle = "#ffd24d"; ctx.lineWidth = 1;
    ctx.strokeRect(roi[0], roi[1], roi[2] - roi[0], roi[3] - roi[1]);
  }
  // goal: the tree's goal, else the one we sent
  const goal = pixel(e.goal_px) || sentGoal();
  if (goal) {
    ctx.strokeStyle = "#ff4d6a"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.arc(px(goal[0]), px(goal[1]), 7, 0, 2 * Math.PI); ctx.stroke();
    cross(goal[0], goal[1], 11, "#ff4d6a", 1);
  }
  // detected tip
  const tip = pixel(e.tip_px);
  if (tip) {
    cross(tip[0], tip[1], 6, "#3ee0ff", 1.5);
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
    state.lastListening = reply.executive_listening === true;
    renderGoal();
  }
});

// The goal sent last by this console (any page of it), as [u, v], or null.
function sentGoal() {
  const sent = state.status && state.status.goal_sent;
  return isObject(sent) ? pixel([sent.u_px, sent.v_px]) : null;
}

const pixelText = (p) => `(${p[0].toFixed(2)}, ${p[1].toFixed(2)}) px`;

// The goal line follows the tree's goal (from --goal, a click here or in another browser); before the tree
// has one, the goal this console sent.
function renderGoal() {
  const tree = pixel(entries().goal_px);
  const sent = sentGoal() || (state.lastGoal ? pixel([state.lastGoal.u_px, state.lastGoal.v_px]) : null);
  let line;
  if (tree) {
    line = `goal: ${pixelText(tree)}`;
    if (sent && Math.hypot(sent[0] - tree[0], sent[1] - tree[1]) > 0.01) line += ` — last click ${pixelText(sent)}`;
  } else if (sent) {
    line = `goal sent: ${pixelText(sent)}` + (state.lastListening === false ? " — no executive is listening yet" : "");
  } else {
    line = "goal: none — click a vein on the image";
  }
  el("goal-info").textContent = line;
}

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
const ENDED_OK = "success";

// Usable node records by id: an object with a string (or finite number) id and a name; others are skipped.
function usableNodes(raw) {
  const byId = new Map();
  if (!Array.isArray(raw)) return byId;
  raw.forEach((n) => {
    if (!isObject(n) || n.name === undefined || n.name === null) return;
    if (typeof n.id === "string" || finite(n.id) !== null) byId.set(n.id, n);
  });
  return byId;
}

// One node's line: status mark, name, type, feedback.
function nodeRow(node) {
  const status = Object.hasOwn(MARKS, node.status) ? node.status : "UNKNOWN";
  const li = document.createElement("li");
  li.className = status;
  li.dataset.name = String(node.name);
  const row = document.createElement("div");
  row.className = "row";
  const st = document.createElement("span"); st.className = "st"; st.textContent = MARKS[status] || "?";
  const name = document.createElement("span"); name.className = "name"; name.textContent = ` ${node.name} `;
  const type = document.createElement("span"); type.className = "type"; type.textContent = `[${text(node.type) ?? ""}]`;
  row.append(st, name, type);
  const message = text(node.message);
  if (message) {
    const msg = document.createElement("span"); msg.className = "msg"; msg.textContent = ` — ${message}`;
    row.append(msg);
  }
  li.append(row);
  return li;
}

// The nodes as nested lists from their roots (parent null); a child cycle is cut, depth-first without recursion.
function treeList(nodes) {
  const top = document.createElement("ul");
  const seen = new Set();
  const stack = [...nodes.values()].filter((n) => n.parent === null).reverse().map((n) => [n, top]);
  while (stack.length) {
    const [node, into] = stack.pop();
    if (seen.has(node.id)) continue;
    seen.add(node.id);
    const li = nodeRow(node);
    into.append(li);
    const kids = (Array.isArray(node.children) ? node.children : [])
      .filter((id) => nodes.has(id) && !seen.has(id)).map((id) => nodes.get(id));
    if (kids.length) {
      const ul = document.createElement("ul");
      li.append(ul);
      kids.reverse().forEach((k) => stack.push([k, ul]));
    }
  }
  return top;
}

// A titled (or untitled: null) tree of node records; a note instead when none can be drawn.
function treeSection(title, raw) {
  const section = document.createElement("div");
  section.className = "tree-section";
  if (title) {
    const h = document.createElement("h3"); h.textContent = title; section.append(h);
  }
  const nodes = usableNodes(raw);
  if ([...nodes.values()].some((n) => n.parent === null)) {
    section.append(treeList(nodes));
  } else {
    const note = document.createElement("div");
    note.className = "malformed";
    note.textContent = whyNoTree(raw, nodes);
    section.append(note);
  }
  return section;
}

function whyNoTree(raw, nodes) {
  if (!Array.isArray(raw)) return "(malformed snapshot: 'nodes' is not a list)";
  if (!raw.length) return "(no nodes)";
  return nodes.size ? "(malformed snapshot: no node has parent null)"
    : "(malformed snapshot: no node has an id and a name)";
}

// `after` of an abort-phase snapshot: {status, reason, nodes} with a string status, else null.
function afterOf(snap) {
  const a = snap.after;
  if (!isObject(a) || text(a.status) === null) return null;
  const nodes = usableNodes(a.nodes);
  return { status: a.status, reason: text(a.reason) || "", nodes: nodes.size ? a.nodes : null };
}

// `ended` of the trial's last snapshot: {status, reason} with a string status, else null.
function endedOf(snap) {
  const e = snap.ended;
  return isObject(e) && text(e.status) !== null ? { status: e.status, reason: text(e.reason) || "" } : null;
}

// In the abort phase: the abort policy's tree, then the main tree as it stood when halted (from `after`).
function renderTree(snap) {
  const box = el("tree");
  box.textContent = "";
  const abort = snap.phase === "abort";
  box.append(treeSection(abort ? "abort policy" : null, snap.nodes));
  const after = abort ? afterOf(snap) : null;
  if (after && after.nodes) box.append(treeSection("main tree when halted", after.nodes));
}

function banner(words, cls) {
  const b = document.createElement("div");
  b.className = `banner ${cls}`;
  b.textContent = words;
  return b;
}

// What happened to the trial, in words: the abort policy and why it runs, the trial's end.
function renderBanners(snap) {
  const box = el("banners");
  box.textContent = "";
  if (!snap) return;
  const ended = endedOf(snap);
  if (snap.phase === "abort") {
    const after = afterOf(snap);
    let words = ended ? "Abort policy ran" : "Abort policy running";
    if (after) words += ` — after ${after.status}` + (after.reason ? `: ${after.reason}` : "");
    box.append(banner(words, "warn"));
  }
  if (ended) {
    box.append(banner(`Trial ended: ${ended.status}` + (ended.reason ? ` — ${ended.reason}` : ""),
                      ended.status === ENDED_OK ? "ok" : "bad"));
  }
}

// The trial's state badge: ended, stalled (snapshots stopped without an end), abort policy, or running.
function renderTrialState(snap, status) {
  if (!snap) { badge("trial-state", "no trial", "off"); return; }
  const ended = endedOf(snap);
  const age = finite(status.snapshot_age_s);
  if (ended) badge("trial-state", `ENDED: ${ended.status}`, ended.status === ENDED_OK ? "ok" : "bad");
  else if (age !== null && age > SNAPSHOT_STALE_S) badge("trial-state", `no snapshot for ${age.toFixed(0)} s`, "warn");
  else if (snap.phase === "abort") badge("trial-state", "ABORT POLICY", "warn");
  else badge("trial-state", "RUNNING", "run");
}

// ------------------------------------------------------------------------------------------ entries

// Numbers of an entry: as many significant digits as matter, and the unit its key names (_m shown in mm or
// µm: positions of a µm procedure must not round to the millimetre).
const UNITS = { _um: "µm", _mm: "mm", _px: "px", _deg: "°", _rad: "rad", _hz: "Hz" };

function trimZeros(s) { return s.includes(".") && !s.includes("e") ? s.replace(/\.?0+$/, "") : s; }

// A number with 4 significant digits (exponent when very small or large), integers as they are.
function num(v) {
  if (Number.isInteger(v)) return String(v);
  const a = Math.abs(v);
  if (a < 1e-3 || a >= 1e6) return v.toExponential(3);
  const decimals = Math.min(Math.max(3 - Math.floor(Math.log10(a)), 0), 6);
  return trimZeros(v.toFixed(decimals));
}

const numbers = (v) => (finite(v) !== null ? [v] : Array.isArray(v) && v.length && v.every((x) => finite(x) !== null) ? v : null);
const shaped = (v, parts) => (Array.isArray(v) ? `[${parts.join(", ")}]` : parts[0]);

// Metres in mm with 3 decimals (1 µm) from 1 mm up, else in µm with 1 decimal.
function metres(v, xs) {
  const big = Math.max(...xs.map(Math.abs)) >= 1e-3;
  return `${shaped(v, xs.map((x) => (big ? x * 1e3 : x * 1e6).toFixed(big ? 3 : 1)))} ${big ? "mm" : "µm"}`;
}

function fmtEntry(key, v) {
  const xs = numbers(v);
  if (xs === null) return fmt(v);
  if (key.endsWith("_m")) return metres(v, xs);
  if (key.endsWith("_s")) return `${shaped(v, xs.map((x) => x.toFixed(3)))} s`;
  const suffix = Object.keys(UNITS).find((u) => key.endsWith(u));
  return `${shaped(v, xs.map(num))}` + (suffix ? ` ${UNITS[suffix]}` : "");
}

function fmt(v) {
  if (v === null || v === undefined) return "—";
  if (typeof v === "number") return num(v);
  if (Array.isArray(v)) return `[${v.map(fmt).join(", ")}]`;
  return typeof v === "object" ? JSON.stringify(v) : String(v);
}

function renderEntries(snap) {
  const table = el("entries");
  table.textContent = "";
  const e = isObject(snap.entries) ? snap.entries : {};
  Object.keys(e).sort().forEach((k) => {
    const tr = table.insertRow();
    tr.insertCell().textContent = k;
    tr.insertCell().textContent = fmtEntry(k, e[k]);
  });
}

function badge(id, text, cls) { const b = el(id); b.textContent = text; b.className = `badge ${cls}`; }

function trialLine(snap) {
  const stamp = finite(snap.stamp_s);
  return `${fmt(snap.tree)}  trial ${fmt(snap.trial_id)}  tick ${fmt(snap.tick)}  t=${stamp === null ? "?" : stamp.toFixed(2)} s`;
}

function renderStatus(s) {
  if (!isObject(s)) return;
  state.status = s;
  const snap = snapshot();
  if (snap) {
    el("trial").textContent = trialLine(snap);
    renderTree(snap);
    renderEntries(snap);
  }
  renderBanners(snap);
  renderTrialState(snap, s);
  renderGoal();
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
state.renderStatus = renderStatus;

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
  state.events = es;
  es.addEventListener("status", (ev) => renderStatus(JSON.parse(ev.data)));
  es.addEventListener("history", (ev) => addHistory(JSON.parse(ev.data)));
  es.onerror = () => {
    badge("link", "console server lost — retrying", "bad");
    if (!(snapshot() && endedOf(snapshot()))) badge("trial-state", "trial: unknown", "off");
  };
}

// The MJPEG stream is started once the page has loaded, so the page's load never waits on the feed (no frame
// yet); it ends when the console restarts: reconnect.
function startFeed() { mjpeg.src = `/stream.mjpg?t=${Date.now()}`; }
mjpeg.addEventListener("error", () => setTimeout(startFeed, 1000));
if (document.readyState === "complete") startFeed(); else window.addEventListener("load", startFeed);

connectEvents();
requestAnimationFrame(drawFeed);
