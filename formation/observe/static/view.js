// formation view: draws a run from /api/meta, /api/ticks and /api/poses
// (formation/observe/page.py). No libraries.
"use strict";

const PALETTE = ["#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
                 "#7f7f7f", "#ff7f0e", "#393b79", "#637939", "#8c6d31"];
const LINK_STYLE = [  // ok, delayed, losing messages, cut (formation/observe/layout.py's LINK_*)
  { color: "#999", dash: [], width: 1.5 },
  { color: "#e69500", dash: [8, 5], width: 2 },
  { color: "#d62728", dash: [2, 4], width: 2.5 },
  { color: "#d62728", dash: [1, 9], width: 1 },
];
const TRAIL_TICKS = 400, TRAIL_STEP = 4;  // a trail: every 4th of the last 400 ticks
// the robots' poses are fetched for the ticks drawn (the shown one and its trail); of those
// drawn before, the page keeps this many bytes' worth (a run's length does not matter):
// 64 MB, or the page's ?poses_mb=
const POSE_BUDGET = (Number(new URLSearchParams(location.search).get("poses_mb")) || 64) * 2 ** 20;

const $ = (id) => document.getElementById(id);
const world = $("world"), errorCanvas = $("error");
// of every tick: its number, time, reference (or null) and formation error (or null); of the
// ticks drawn: the robots' poses (x, y, theta each, NaN: none) and the links' statuses
const state = { meta: null, k: [], t: [], r: [], e: [], poses: new Map(), fetching: false,
                shown: 0, done: false, status: null, reason: null,
                rate: 0, playing: false, follow: true, replay: false, lastFrame: null };
window.formationView = { ready: false };

function colorOf(i) { return PALETTE[i % PALETTE.length]; }

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) throw new Error(url + ": " + r.status);
  return r.json();
}

async function loadMeta() {
  while (true) {
    try {
      const m = await getJSON("/api/meta");
      if (m.ready) return m;
      $("status").textContent = m.error ? m.error : "waiting for the run to write " + m.run_dir;
    } catch (e) { /* the server or the trace is not up yet */ }
    await new Promise((ok) => setTimeout(ok, 100));
  }
}

async function poll() {
  while (true) {
    try {
      const r = await getJSON("/api/ticks?poses=0&from=" + state.k.length);
      for (const t of r.ticks) { state.k.push(t.k); state.t.push(t.t); state.r.push(t.r); state.e.push(t.e); }
      const all = r.from + r.ticks.length >= r.count;  // (the page has every tick written)
      state.rate = r.rate; state.done = r.done && all; state.status = state.done ? r.status : null;
      state.reason = r.reason;
      state.events = r.events;
      if (state.k.length > 0 && !state.started) { start(); show(); }  // (the first at once)
      if (r.ticks.length > 0 && r.from + r.ticks.length < r.count) continue;  // more waiting
      if (state.done) return;
    } catch (e) { /* retry */ }
    await new Promise((ok) => setTimeout(ok, 250));
  }
}

function start() {
  state.started = true;
  if (state.meta.done) {  // a run that had finished when the page opened: at its start, paused
    state.replay = true; state.follow = false; state.playing = false; state.shown = 0;
    $("follow").checked = false;
  }
  if (state.follow) state.shown = state.k.length - 1;
  $("play").textContent = state.playing ? "pause" : "play";
}

// the ticks drawn with tick i: its trail's (every TRAIL_STEP-th tick, so that the next tick
// draws the same ones) and itself
function drawnWith(i) {
  const out = [];
  for (let k = Math.ceil(Math.max(0, i - TRAIL_TICKS) / TRAIL_STEP) * TRAIL_STEP; k < i; k += TRAIL_STEP) out.push(k);
  out.push(i);
  return out;
}

async function fetchPoses(wanted) {
  state.fetching = true;
  try {
    const r = await fetch("/api/poses?ticks=" + wanted.join(","), { cache: "no-store" });
    if (!r.ok) throw new Error("/api/poses: " + r.status);
    const got = (r.headers.get("X-Ticks") || "").split(",").filter((x) => x !== "").map(Number);
    if (got.length === 0) throw new Error("/api/poses: none of the ticks asked");
    const buf = await r.arrayBuffer();
    const poses = 24 * state.meta.robots.length, links = state.meta.edges.length;
    const size = poses + links + (8 - links % 8) % 8;  // (page.py: a tick's part of the answer)
    got.forEach((k, j) => {
      const at = j * size;
      state.poses.set(k, { p: new Float64Array(buf.slice(at, at + poses)),
                           l: new Uint8Array(buf.slice(at + poses, at + poses + links)) });
    });
    const keep = new Set(wanted), room = Math.max(2 * wanted.length, Math.floor(POSE_BUDGET / size));
    for (const k of state.poses.keys()) {  // (the least recently drawn first)
      if (state.poses.size <= room) break;
      if (!keep.has(k)) state.poses.delete(k);
    }
  } catch (e) {  // (asked again at the next frame)
    state.fetching = false;
    return;
  }
  state.fetching = false;
  show();
}

function camera(row, meta) {
  // the view fits the shown tick's robots, the reference and its slots, with a margin
  const xs = [], ys = [], p = row.p;
  for (let j = 0; j < p.length; j += 3) {
    if (Number.isFinite(p[j]) && Number.isFinite(p[j + 1])) { xs.push(p[j]); ys.push(p[j + 1]); }
  }
  if (row.r) {
    xs.push(row.r[0]); ys.push(row.r[1]);
    if (meta.offsets) for (const o of meta.offsets) { xs.push(row.r[0] + o[0]); ys.push(row.r[1] + o[1]); }
  }
  let x0 = least(xs), x1 = most(xs), y0 = least(ys), y1 = most(ys);
  const span = Math.max(x1 - x0, y1 - y0, 4.0) * 1.25;
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const scale = Math.min(world.width, world.height) / span;
  return {
    scale,
    px: (x) => world.width / 2 + (x - cx) * scale,
    py: (y) => world.height / 2 - (y - cy) * scale,
  };
}

function least(v) { let m = Infinity; for (const x of v) if (x < m) m = x; return m; }
function most(v) { let m = -Infinity; for (const x of v) if (x > m) m = x; return m; }

function drawWorld(i, ticks) {
  const ctx = world.getContext("2d"), meta = state.meta, at = state.poses.get(i);
  const row = { k: state.k[i], t: state.t[i], r: state.r[i], p: at.p, l: at.l };
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, world.width, world.height);
  const cam = camera(row, meta), idx = new Map(meta.robots.map((r, j) => [r, j]));
  // a large formation: small glyphs and points, thin trails, names of the pinned robots only
  const many = meta.many, named = new Set(meta.named);  // (scenarios/checker.py's MANY_ROBOTS)
  // trails
  const trail = ticks.map((k) => state.poses.get(k));
  meta.robots.forEach((_, j) => {
    ctx.beginPath(); ctx.strokeStyle = colorOf(j) + "66"; ctx.lineWidth = many ? 0.7 : 1.5;
    ctx.setLineDash([]);
    let gap = true;  // (a tick with no finite pose breaks the trail, as one not fetched yet)
    for (const q of trail) {
      const x = q ? q.p[3 * j] : NaN, y = q ? q.p[3 * j + 1] : NaN;
      if (!Number.isFinite(x) || !Number.isFinite(y)) { gap = true; continue; }
      if (gap) ctx.moveTo(cam.px(x), cam.py(y)); else ctx.lineTo(cam.px(x), cam.py(y));
      gap = false;
    }
    ctx.stroke();
  });
  if (row.r) {  // the reference's trail, its slots, itself
    ctx.beginPath(); ctx.strokeStyle = "#0004"; ctx.setLineDash([4, 4]);
    for (let k = Math.max(0, i - TRAIL_TICKS); k <= i; k += 2) {
      const r = state.r[k]; if (!r) continue;
      ctx.lineTo(cam.px(r[0]), cam.py(r[1]));
    }
    ctx.stroke(); ctx.setLineDash([]);
    if (meta.offsets) meta.offsets.forEach((o, j) => {
      ctx.beginPath(); ctx.strokeStyle = colorOf(j); ctx.lineWidth = 1;
      ctx.arc(cam.px(row.r[0] + o[0]), cam.py(row.r[1] + o[1]), many ? 2 : 6, 0, 2 * Math.PI);
      ctx.stroke();
    });
    star(ctx, cam.px(row.r[0]), cam.py(row.r[1]), 9);
  }
  // links, drawn as the network treated them at this tick
  const p = row.p;
  meta.edges.forEach(([a, b], e) => {
    const ja = 3 * idx.get(a), jb = 3 * idx.get(b), st = LINK_STYLE[row.l[e]] || LINK_STYLE[0];
    const xa = p[ja], ya = p[ja + 1], xb = p[jb], yb = p[jb + 1];
    if (![xa, ya, xb, yb].every(Number.isFinite)) return;
    ctx.beginPath(); ctx.strokeStyle = st.color; ctx.lineWidth = st.width; ctx.setLineDash(st.dash);
    ctx.moveTo(cam.px(xa), cam.py(ya)); ctx.lineTo(cam.px(xb), cam.py(yb)); ctx.stroke();
  });
  ctx.setLineDash([]);
  // robots; of a large formation, a name that would cover one already written is left out
  // (the pointer names any robot)
  const drawn = [], labels = [], texts = [], pinnedIds = new Set(meta.pinned);
  const size = many ? Math.max(2, Math.min(9, 0.18 * cam.scale)) : Math.max(9, 0.18 * cam.scale);
  ctx.font = "13px system-ui, sans-serif";
  meta.robots.forEach((id, j) => {
    const x = p[3 * j], y = p[3 * j + 1], th = p[3 * j + 2];
    if (![x, y, th].every(Number.isFinite)) return;  // (no finite pose at this tick)
    const X = cam.px(x), Y = cam.py(y);
    ctx.save(); ctx.translate(X, Y); ctx.rotate(-th);
    ctx.beginPath(); ctx.moveTo(size, 0); ctx.lineTo(-0.7 * size, 0.6 * size);
    ctx.lineTo(-0.7 * size, -0.6 * size); ctx.closePath();
    ctx.fillStyle = colorOf(j); ctx.fill(); ctx.restore();
    const pinned = pinnedIds.has(id);
    let labelled = false;
    if (named.has(id)) {
      const text = id + (pinned ? " (pinned)" : ""), bx = X + size + 3, by = Y - size;
      const box = [bx, by - 13, bx + ctx.measureText(text).width, by + 3];
      if (!many || !labels.some((b) => b[0] < box[2] && box[0] < b[2] && b[1] < box[3] && box[1] < b[3])) {
        labels.push(box); texts.push([text, bx, by]); labelled = true;
      }
    }
    drawn.push({ id, x, y, theta: th, px: X, py: Y, color: colorOf(j), pinned,
                 named: named.has(id), labelled });
  });
  const dot = many ? 2 : 3;
  ctx.strokeStyle = "#222"; ctx.lineWidth = 1;
  drawn.forEach((r) => {  // a pinned robot of a large formation ringed (of a few: named so)
    if (many && r.pinned) { ctx.beginPath(); ctx.arc(r.px, r.py, dot + 2.5, 0, 2 * Math.PI); ctx.stroke(); }
  });
  ctx.fillStyle = "#222"; ctx.strokeStyle = "#fffc"; ctx.lineWidth = 3; ctx.lineJoin = "round";
  for (const [text, x, y] of texts) { ctx.strokeText(text, x, y); ctx.fillText(text, x, y); }
  drawn.forEach((r) => {  // each robot's exact point, on top of every triangle, ring and name
    ctx.beginPath(); ctx.arc(r.px, r.py, dot, 0, 2 * Math.PI);
    ctx.fillStyle = r.color; ctx.fill();
  });
  // the scale: a bar of a round length (1 m, or the power of ten that draws 40 to 400 pixels)
  let bar = 1;
  while (bar * cam.scale < 40) bar *= 10;
  while (bar * cam.scale > 400) bar /= 10;
  ctx.fillStyle = "#555"; ctx.font = "13px system-ui, sans-serif";
  ctx.fillText(bar >= 1 ? `${bar} m` : `${Math.round(bar * 100)} cm`, 14, world.height - 22);
  ctx.fillRect(14, world.height - 14, bar * cam.scale, 3);
  window.formationView = { ready: true, index: i, tick: row.k, t: row.t, robots: drawn,
                           labels, count: state.k.length, kept: state.poses.size,
                           done: state.done };
  showTip();
}

// the robot under the pointer (the nearest within 8 pixels), named with its pose at the shown
// tick: how one robot of a thousand is found
const tip = $("tip");
world.addEventListener("mousemove", (ev) => {
  const rect = world.getBoundingClientRect(), k = world.width / rect.width;
  state.pointer = [(ev.clientX - rect.left) * k, (ev.clientY - rect.top) * k, k];
  showTip();
});
world.addEventListener("mouseleave", () => { state.pointer = null; showTip(); });

function showTip() {
  const v = window.formationView;
  let best = null;
  if (state.pointer && v.ready) {
    const [X, Y, k] = state.pointer;
    let near = (8 * k) ** 2;
    for (const r of v.robots) {
      const d = (r.px - X) ** 2 + (r.py - Y) ** 2;
      if (d <= near) { best = r; near = d; }
    }
  }
  v.pointed = best ? best.id : null;
  if (!best) { tip.hidden = true; return; }
  const k = state.pointer[2];
  tip.textContent = `${best.id}${best.pinned ? " (pinned)" : ""}: x = ${best.x.toFixed(2)} m, ` +
                    `y = ${best.y.toFixed(2)} m, heading ${best.theta.toFixed(2)} rad`;
  tip.style.left = (best.px / k + 12) + "px"; tip.style.top = (best.py / k + 12) + "px";
  tip.hidden = false;
}

function star(ctx, x, y, r) {
  ctx.beginPath();
  for (let n = 0; n < 10; n++) {
    const a = -Math.PI / 2 + n * Math.PI / 5, rr = n % 2 ? r * 0.45 : r;
    ctx.lineTo(x + rr * Math.cos(a), y + rr * Math.sin(a));
  }
  ctx.closePath(); ctx.fillStyle = "#000"; ctx.fill();
}

function drawError(i) {
  const ctx = errorCanvas.getContext("2d"), W = errorCanvas.width, H = errorCanvas.height;
  ctx.clearRect(0, 0, W, H);
  const L = 60, R = 10, T = 10, B = 28;
  const ts = state.t, es = state.e, tEnd = Math.max(ts[ts.length - 1], state.meta.dt);
  const vals = es.filter((e) => e !== null && e > 0);
  ctx.fillStyle = "#222"; ctx.font = "12px system-ui, sans-serif";
  ctx.fillText("formation error (m, log scale)", L, T + 10);
  ctx.fillText("time (s)", W - 60, H - 6);
  if (vals.length === 0) return;
  const lo = Math.log10(Math.max(least(vals), 1e-6)), hi = Math.log10(most(vals));
  const y = (e) => T + (H - T - B) * (1 - (Math.log10(Math.max(e, 1e-6)) - lo) / Math.max(hi - lo, 1e-9));
  const x = (t) => L + (W - L - R) * t / tEnd;
  ctx.strokeStyle = "#ccc"; ctx.beginPath(); ctx.moveTo(L, T); ctx.lineTo(L, H - B); ctx.lineTo(W - R, H - B); ctx.stroke();
  for (let d = Math.ceil(lo); d <= Math.floor(hi); d++) ctx.fillText("1e" + d, 8, y(10 ** d) + 4);
  ctx.fillText("0", L - 4, H - B + 14); ctx.fillText(tEnd.toFixed(1), W - R - 30, H - B + 14);
  ctx.strokeStyle = "#1f77b4"; ctx.lineWidth = 1.5; ctx.beginPath();
  const step = Math.max(1, Math.floor(i / 600));
  for (let k = 0; k <= i; k += step) { const e = es[k]; if (e !== null && e > 0) ctx.lineTo(x(ts[k]), y(e)); }
  ctx.stroke();
  ctx.strokeStyle = "#d62728"; ctx.beginPath(); ctx.moveTo(x(ts[i]), T); ctx.lineTo(x(ts[i]), H - B); ctx.stroke();
}

const FRAME_MS = 250;  // at most four drawings a second, and none when nothing changed: the
                      // page may share the machine the run is on (docs/performance.md)
let drawnKey = "", worldKey = "";  // what was drawn last: the header and error; the world

function frame() {
  // a timer, not requestAnimationFrame: that would wake the page sixty times a second
  const now = performance.now();
  setTimeout(frame, FRAME_MS);
  if (state.meta && state.k.length > 0) {
    const last = state.k.length - 1;
    if (state.follow) state.shown = last;
    else if (state.playing && state.lastFrame !== null) {
      const speed = Number($("speed").value);
      const advance = (now - state.lastFrame) / 1000 * speed / state.meta.dt;
      state.shownF = Math.min(last, (state.shownF ?? state.shown) + advance);
      state.shown = Math.floor(state.shownF);
      if (state.shown >= last && state.done) { state.playing = false; $("play").textContent = "play"; }
    }
    state.lastFrame = now;
  }
  show();
}

function show() {  // the shown tick drawn, once its poses are here, unless drawn already
  if (!state.meta || state.k.length === 0) return;
  const last = state.k.length - 1, i = Math.min(state.shown, last), ticks = drawnWith(i);
  const missing = ticks.filter((k) => !state.poses.has(k));
  if (missing.length > 0 && !state.fetching) fetchPoses(missing);
  const key = [i, state.k.length, state.done, state.rate.toFixed(0), missing.length].join("/");
  if (key === drawnKey) return;  // (nothing changed: the page touches nothing)
  drawnKey = key;
  $("slider").max = last; $("slider").value = i;
  $("tick").textContent = state.k[i]; $("total").textContent = state.meta.ticks ?? "?";
  $("time").textContent = state.t[i].toFixed(2);
  $("rate").textContent = state.done ? "-" : state.rate.toFixed(0);
  const st = $("status");
  st.textContent = state.done ? (state.status === "ok" ? "finished" : "aborted: " + state.reason)
                              : (state.replay ? "replay" : "running");
  if (state.meta.note) st.textContent += " (" + state.meta.note + ")";  // what the trace lost
  st.className = state.status === "aborted" || state.meta.note ? "aborted" : "";
  if (state.poses.has(i) && worldKey !== i + "/" + missing.length) {
    // (the world is drawn again only for another tick or more of its trail: a thousand robots
    // take a while, and more ticks read change nothing in it)
    worldKey = i + "/" + missing.length;
    for (const k of ticks) {  // (drawn now: the last the page forgets)
      const q = state.poses.get(k);
      if (q) { state.poses.delete(k); state.poses.set(k, q); }
    }
    drawWorld(i, ticks);
  }
  drawError(i);
  const v = window.formationView;  // (what the page has, drawn again or not)
  if (v.ready) { v.count = state.k.length; v.kept = state.poses.size; v.done = state.done; }
}

$("slider").addEventListener("input", (ev) => {
  state.follow = false; $("follow").checked = false;
  state.shown = Number(ev.target.value); state.shownF = state.shown;
  show();  // (at once, not at the next frame)
});
$("play").addEventListener("click", () => {
  state.playing = !state.playing; state.follow = false; $("follow").checked = false;
  if (state.playing && state.shown >= state.k.length - 1) { state.shown = 0; state.shownF = 0; }
  state.shownF = state.shown; $("play").textContent = state.playing ? "pause" : "play";
});
$("follow").addEventListener("change", (ev) => { state.follow = ev.target.checked; });

(async () => {
  state.meta = await loadMeta();
  $("name").textContent = state.meta.name + " (" + state.meta.robots.length + " robots)";
  $("pinned-key").hidden = !state.meta.many;
  frame();
  poll();
})();
