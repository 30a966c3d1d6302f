// Drive the rvc-bt web console in Debian's headless Chromium (playwright-core; no browser download).
//
//   node console_check.mjs --url URL --shots DIR [--until NODE] goal U,V
//       click original-frame pixel (U, V), then wait until tree node NODE (default navigate) has finished
//   node console_check.mjs --url URL --shots DIR estop
//       engage the e-stop, reset it, abort, reset again
//   node console_check.mjs --url URL --shots DIR page CASES.json
//       load (and reload) the page while no new frame comes, then render each case's snapshot (the live
//       event stream closed first) and read back what the page shows: banners, badges, goal line, entries,
//       trees. CASES.json: [{"name": N, "status": {...fields over the live status...}}, ...]
//
// Prints one JSON object on stdout (what tests/test_console.py asserts on); screenshots go to DIR.
import { chromium } from "playwright-core";
import fs from "node:fs";
import path from "node:path";

const CHROMIUM = process.env.RVC_CHROMIUM || "/usr/bin/chromium";
const ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
              "--disable-sync", "--no-first-run"];

function parse(argv) {
  const out = { url: null, shots: ".", mode: null, goal: null, timeoutS: 120, until: "navigate" };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    if (a === "--url") out.url = argv[++i];
    else if (a === "--shots") out.shots = argv[++i];
    else if (a === "--timeout") out.timeoutS = Number(argv[++i]);
    else if (a === "--until") out.until = argv[++i];
    else if (a === "goal") { out.mode = "goal"; out.goal = argv[++i].split(",").map(Number); }
    else if (a === "estop") out.mode = "estop";
    else if (a === "page") { out.mode = "page"; out.cases = JSON.parse(fs.readFileSync(argv[++i], "utf-8")); }
    else throw new Error(`unknown argument ${a}`);
  }
  if (!out.url || !out.mode) throw new Error("usage: --url URL [--shots DIR] goal U,V | estop | page CASES.json");
  return out;
}

// Grey-level statistics of what the feed canvas shows (a blank canvas has spread 0).
async function canvasStats(page) {
  return page.evaluate(() => {
    const c = document.getElementById("feed");
    const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
    let n = 0, sum = 0, sum2 = 0;
    const levels = new Set();
    for (let i = 0; i < d.length; i += 4 * 7) {
      const g = 0.299 * d[i] + 0.587 * d[i + 1] + 0.114 * d[i + 2];
      n++; sum += g; sum2 += g * g; levels.add(Math.round(g));
    }
    const mean = sum / n;
    return { width: c.width, height: c.height, mean, std: Math.sqrt(Math.max(sum2 / n - mean * mean, 0)),
             levels: levels.size, framesDrawn: window.rvcConsole.framesDrawn };
  });
}

async function nodeStatus(page, name) {
  return page.evaluate((n) => {
    const s = window.rvcConsole.status;
    const node = s && s.snapshot && s.snapshot.nodes.find((x) => x.name === n);
    return node ? { status: node.status, message: node.message } : null;
  }, name);
}

// What the page shows, as text: what tests assert on (the page's own words, not its internals).
async function readPage(page) {
  return page.evaluate(() => {
    const text = (id) => (document.getElementById(id) ? document.getElementById(id).textContent : null);
    const cls = (id) => (document.getElementById(id) ? document.getElementById(id).className : null);
    const entries = {};
    for (const row of document.getElementById("entries").rows) entries[row.cells[0].textContent] = row.cells[1].textContent;
    const sections = [...document.querySelectorAll("#tree .tree-section")].map((sec) => ({
      title: sec.querySelector("h3") ? sec.querySelector("h3").textContent : null,
      rows: [...sec.querySelectorAll("li")].map((li) => ({ status: li.className, text: li.querySelector(".row").textContent })),
      note: sec.querySelector(".malformed") ? sec.querySelector(".malformed").textContent : null,
    }));
    const banners = [...document.querySelectorAll("#banners .banner")].map((b) => ({ text: b.textContent, cls: b.className }));
    const img = document.getElementById("mjpeg");
    return { readyState: document.readyState, naturalWidth: img.naturalWidth, framesDrawn: window.rvcConsole.framesDrawn,
             goalInfo: text("goal-info"), trialState: { text: text("trial-state"), cls: cls("trial-state") },
             trial: text("trial"), entries, sections, banners };
  });
}

async function pageCases(page, opt, shot, result) {
  await waitFor(page, () => window.rvcConsole.framesDrawn > 0 && window.rvcConsole.status
                 && window.rvcConsole.status.snapshot, null, 15, "the newest frame and snapshot after loading");
  result.loaded = await readPage(page);
  const loadStarted = Date.now();
  await page.reload({ timeout: 15000 });  // a reload while no frame comes must finish too
  result.reloadMs = Date.now() - loadStarted;
  await waitFor(page, () => window.rvcConsole.framesDrawn > 0 && window.rvcConsole.status
                 && window.rvcConsole.status.snapshot, null, 15, "the newest frame and snapshot after a reload");
  result.live = await readPage(page);
  await shot("page-live");
  result.cases = {};
  // From here on only the cases render (the page keeps its EventSource in rvcConsole.events).
  await page.evaluate(() => window.rvcConsole.events.close());
  const live = await page.evaluate(() => window.rvcConsole.status);
  for (const c of opt.cases) {  // one case that throws in the page is recorded and does not hide the others
    let renderError = null;
    try {
      // A fresh snapshot unless the case says otherwise: the live status's age grows while a slow machine
      // runs the cases, and past 3 s the page rightly shows "no snapshot for N s" instead of the state.
      await page.evaluate((s) => window.rvcConsole.renderStatus(s), { ...live, snapshot_age_s: 0, ...c.status });
    } catch (err) {
      renderError = String(err.message || err).split("\n")[0];
    }
    await page.waitForTimeout(100);  // a frame or two of drawFeed with this status
    result.cases[c.name] = { ...(await readPage(page)), renderError };
    await shot(`page-${c.name}`);
  }
}

async function waitFor(page, fn, arg, timeoutS, what) {
  try {
    await page.waitForFunction(fn, arg, { timeout: timeoutS * 1000, polling: 100 });
  } catch (err) {
    throw new Error(`timed out after ${timeoutS} s waiting for ${what}`);
  }
}

async function main() {
  const opt = parse(process.argv.slice(2));
  fs.mkdirSync(opt.shots, { recursive: true });
  const shot = (name) => page.screenshot({ path: path.join(opt.shots, `${name}.png`), fullPage: true });
  const browser = await chromium.launch({ executablePath: CHROMIUM, headless: true, args: ARGS });
  const page = await browser.newPage({ viewport: { width: 1500, height: 900 } });
  const consoleErrors = [];
  page.on("pageerror", (err) => consoleErrors.push(String(err)));
  page.on("console", (m) => { if (m.type() === "error") consoleErrors.push(m.text()); });
  page.on("dialog", (d) => d.accept());  // the e-stop reset asks for confirmation
  const result = { mode: opt.mode, consoleErrors };
  try {
    if (opt.mode === "page") {
      const loadStarted = Date.now();
      await page.goto(opt.url, { timeout: 15000 });  // "load": the feed must not hold the page loading
      result.loadMs = Date.now() - loadStarted;
      await pageCases(page, opt, shot, result);
    } else {
      await page.goto(opt.url);
      await waitFor(page, () => window.rvcConsole.framesDrawn > 10 && window.rvcConsole.status
                     && window.rvcConsole.status.snapshot, null, 60, "frames and a tree snapshot");
      result.canvas = await canvasStats(page);
    }
    if (opt.mode === "goal") {
      await waitFor(page, () => {
        const s = window.rvcConsole.status;
        return s.snapshot.nodes.some((n) => n.status === "RUNNING" && /waiting for a goal/.test(n.message));
      }, null, 60, "WaitForGoal to wait for a click");
      await shot("1-waiting");
      const [u, v] = opt.goal;
      // Where original-frame pixel (u, v) is on screen: the canvas is shown scaled.
      const at = await page.evaluate(([u, v]) => {
        const c = document.getElementById("feed");
        const r = c.getBoundingClientRect();
        return { x: r.left + ((u + 0.5) * r.width) / c.width, y: r.top + ((v + 0.5) * r.height) / c.height,
                 scale: r.width / c.width };
      }, [u, v]);
      result.displayScale = at.scale;
      await page.mouse.click(at.x, at.y);
      await waitFor(page, () => window.rvcConsole.lastGoal !== null, null, 10, "the goal to be published");
      result.goalSent = await page.evaluate(() => window.rvcConsole.lastGoal);
      await page.waitForTimeout(1500);
      await shot("2-navigating");
      await waitFor(page, (name) => {
        const s = window.rvcConsole.status;
        const n = s && s.snapshot && s.snapshot.nodes.find((x) => x.name === name);
        return n && (n.status === "SUCCESS" || n.status === "FAILURE");
      }, opt.until, opt.timeoutS, `the ${opt.until} node to finish`);
      result.navigate = await nodeStatus(page, "navigate");
      result.until = await nodeStatus(page, opt.until);
      result.trajectoryPoints = await page.evaluate(() => window.rvcConsole.history.filter((p) => p.tip).length);
      await shot("3-arrived");
    } else if (opt.mode === "estop") {
      await shot("1-before-estop");
      await page.click("#estop");
      await waitFor(page, () => {
        const s = window.rvcConsole.status;
        return s.robot && s.robot.mode === "estopped";
      }, null, 20, "the robot to report estopped");
      result.estopBadge = await page.textContent("#estop-state");
      result.robotBadge = await page.textContent("#robot");
      await page.waitForTimeout(500);
      await shot("2-estopped");
      await page.click("#estop-reset");
      await waitFor(page, () => {
        const s = window.rvcConsole.status;
        return s.estop && !s.estop.engaged && s.robot && s.robot.mode !== "estopped";
      }, null, 20, "the e-stop reset to reach the robot");
      result.robotAfterReset = await page.evaluate(() => window.rvcConsole.status.robot.mode);
      await shot("3-reset");
      await page.click("#abort");
      await waitFor(page, () => {
        const s = window.rvcConsole.status;
        return s.robot && s.robot.mode === "estopped" && s.estop && s.estop.source === "console:abort";
      }, null, 20, "the abort (an e-stop from console:abort) to reach the robot");
      result.abortBadge = await page.textContent("#estop-state");
      await shot("4-aborted");
      await page.click("#estop-reset");
      await waitFor(page, () => window.rvcConsole.status.robot.mode !== "estopped", null, 20, "the second reset");
    }
    result.ok = true;
  } catch (err) {
    result.ok = false;
    result.error = String(err.message || err);
    await shot("failure").catch(() => {});
  } finally {
    await browser.close();
  }
  process.stdout.write(JSON.stringify(result) + "\n");
  process.exit(result.ok ? 0 : 1);
}

main().catch((err) => { process.stderr.write(String(err.stack || err) + "\n"); process.exit(2); });
