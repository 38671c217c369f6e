// skinframe's dashboard: one WebSocket to the daemon (see skinframe/service/web/server.py for
// its messages), charts drawn on canvases, no library and no build step.
"use strict";

const MAX_EVENTS = 1000;         // events kept (and filtered) by the page
const MAX_ROWS = 100;            // of them, the latest matching the filters are in the list
const LIST_PERIOD_MS = 150;      // the event list changes at most this often
const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2",
                 "#7f7f7f", "#bcbd22"];

// What the page knows; window.skinframe is read by the tests and by anyone at the console.
const state = {
  layout: null, run: null, columns: {}, rows: {}, lastRow: -1, lastSeq: null, authed: false, controls: false,
  stepS: 1, windowS: 1200, flags: {}, reconnects: 0, connected: false, stopped: null, seen: {},
  events: [], unshown: [], showQueued: false, pending: {}, nextId: 1, ws: null, backoffMs: 250,
  drawQueued: false,
};
window.skinframe = state;

const token = (() => {
  const fromHash = new URLSearchParams(location.hash.slice(1)).get("token");
  return fromHash || new URLSearchParams(location.search).get("token");
})();

const $ = (id) => document.getElementById(id);
function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k.startsWith("data-")) node.setAttribute(k, v);
    else node[k] = v;
  }
  for (const c of children) node.append(c);
  return node;
}

// --- the connection -------------------------------------------------------------------------

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  setConnection("connecting");
  ws.onopen = () => {
    ws.send(JSON.stringify({op: "hello", since: state.lastSeq, run: state.run, row: state.lastRow, token}));
  };
  ws.onmessage = (msg) => handle(JSON.parse(msg.data));
  ws.onclose = () => {
    state.connected = false;
    state.ws = null;
    for (const id of Object.keys(state.pending)) settle(id, {ok: false, error: "the connection to the daemon was lost"});
    setConnection(state.stopped ? "stopped" : "reconnecting");
    state.reconnects += 1;
    // back off up to 5 s: a daemon that is restarting gets asked a few times a second, not flooded
    setTimeout(connect, state.backoffMs);
    state.backoffMs = Math.min(state.backoffMs * 2, 5000);
  };
}

function setConnection(what) {
  const node = $("connection");
  node.dataset.state = what;
  node.textContent = what === "stopped" ? `daemon stopped (${state.stopped}); waiting for it` : what;
}

function send(request) {
  return new Promise((resolve) => {
    if (!state.ws || state.ws.readyState !== WebSocket.OPEN) {
      resolve({ok: false, error: "not connected to the daemon"});
      return;
    }
    const id = state.nextId++;
    state.pending[id] = resolve;
    state.ws.send(JSON.stringify({...request, id}));
  });
}

function settle(id, reply) {
  const resolve = state.pending[id];
  if (resolve) {
    delete state.pending[id];
    resolve(reply);
  }
}

function handle(m) {
  switch (m.type) {
    case "hello": return onHello(m);
    case "rows": return onRows(m);
    case "events": return onEvents(m.events);
    case "state": return onState(m.loops);
    case "reply": return settle(m.id, m);
    case "stopped": state.stopped = m.reason; return setConnection("stopped");
    case "error": console.error("skinframe:", m.error); return undefined;
  }
  return undefined;
}

function onHello(m) {
  state.connected = true;
  state.stopped = null;
  state.backoffMs = 250;
  if (state.run !== m.run) {  // a new daemon run: its history starts afresh (events go on being numbered)
    state.rows = {};
    state.lastRow = -1;
    state.run = m.run;
  }
  state.authed = m.authed;
  state.controls = m.controls;
  state.stepS = m.step_s;
  state.windowS = m.window_s;
  state.columns = {};
  for (const [loop, names] of Object.entries(m.columns)) {
    state.columns[loop] = Object.fromEntries(names.map((n, i) => [n, i]));
  }
  if (!state.layout || JSON.stringify(state.layout) !== JSON.stringify(m.layout)) {
    state.layout = m.layout;
    build();
  }
  setConnection("live");
  $("access").textContent = m.authed ? "controls enabled"
    : m.controls ? (m.refused || "read-only: open with #token=... to use the controls")
      : "read-only: the daemon has no --token-file";
  for (const node of document.querySelectorAll("[data-control]")) node.disabled = !m.authed;
}

function onRows(m) {
  for (const [loop, rows] of Object.entries(m.loops)) {
    const kept = (state.rows[loop] || []).concat(rows);
    const excess = kept.length - Math.round(state.windowS / state.stepS);
    state.rows[loop] = excess > 0 ? kept.slice(excess) : kept;
  }
  state.lastRow = m.last;
  queueDraw();
}

function onState(loops) {
  Object.assign(state.flags, loops);
  for (const [loop, f] of Object.entries(loops)) {
    const badge = $(`badge-${loop}`);
    if (!badge) continue;
    badge.className = "badge" + (f.tripped ? " tripped" : f.paused ? " paused" : "");
    badge.textContent = f.tripped ? `tripped: ${f.tripped}` : f.paused ? "paused" : "";
  }
  const tripped = Object.entries(state.flags).filter(([, f]) => f.tripped);
  const banner = $("banner");
  banner.hidden = tripped.length === 0;
  banner.textContent = tripped.map(([loop, f]) => `loop ${loop} is tripped (held safe): ${f.tripped}`).join(" · ");
}

// --- building the page from the layout ---------------------------------------------------

function patchColour(loop, name) {
  const patches = loop.patches.map((p) => p.name);
  return COLOURS[patches.indexOf(name) % COLOURS.length];
}

function build() {
  const { layout } = state;
  $("skin-name").textContent = layout.skin;
  document.title = `skinframe: ${layout.skin}`;
  const loops = $("loops");
  loops.replaceChildren();
  for (const loop of layout.loops) loops.append(loopCard(loop));
  const view = $("skin-view");
  view.replaceChildren();
  for (const loop of layout.loops) {
    view.append(el("div", {class: "loop-name"}, loop.name));
    for (const branch of loop.branches) {
      const row = el("div", {class: "branch"}, el("span", {class: "branch-name", title: branch.name}, branch.name));
      for (const name of branch.patches) {
        const patch = el("div", {class: "patch", id: `patch-${name}`, title: name, "data-patch": name},
                         el("div", {}, name.split(".").slice(-2).join(".")), el("div", {class: "value"}, "–"));
        patch.onclick = () => {
          const input = $(`glob-${loop.name}`);
          if (input) input.value = name;
        };
        row.append(patch);
      }
      view.append(row);
    }
  }
  drawScale();
}

function loopCard(loop) {
  const legend = el("div", {class: "legend"});
  for (const p of loop.patches) {
    legend.append(el("span", {}, el("i", {style: `background:${patchColour(loop, p.name)}`}), p.name));
  }
  legend.append(el("span", {}, el("i", {style: "background:#555"}), "Peltier (dotted), pump duty"),
                el("span", {}, el("i", {style: "background:#aaa"}), "tank"));
  loop.branches.forEach((b, i) => {
    legend.append(el("span", {}, el("i", {style: `background:${COLOURS[(i + 3) % COLOURS.length]}`}),
                     `valve ${b.name} (dotted)`));
  });
  const reply = el("span", {class: "reply", id: `reply-${loop.name}`});
  const glob = el("input", {id: `glob-${loop.name}`, value: `${loop.patches[0].name.split(".")[0]}.*`,
                            "data-control": "1", title: "a patch or a glob", disabled: true});
  const target = el("input", {type: "number", step: "0.5", id: `target-${loop.name}`, disabled: true,
                              placeholder: "°C", "data-control": "1"});
  const button = (label, op, extra = () => ({})) => {
    const b = el("button", {disabled: true, id: `${op}-${loop.name}`, "data-control": "1"}, label);
    b.onclick = async () => {
      reply.className = "reply";
      reply.textContent = "…";
      const r = await send({op, ...extra()});
      reply.className = "reply " + (r.ok ? "done" : "refused");
      reply.textContent = r.ok ? `${label}: done` : `${label} refused: ${r.error}`;
    };
    return b;
  };
  const limits = state.layout.limits;
  return el("div", {class: "loop", id: `loop-${loop.name}`},
    el("div", {class: "loop-head"}, el("h3", {}, `loop ${loop.name}`),
       el("span", {class: "loop-figures", id: `figures-${loop.name}`}),
       el("span", {class: "badge", id: `badge-${loop.name}`})),
    el("canvas", {id: `temps-${loop.name}`, height: 220}),
    el("canvas", {id: `heat-${loop.name}`, height: 110}),
    el("canvas", {id: `duty-${loop.name}`, height: 70}),
    legend,
    el("div", {class: "controls"},
       el("label", {}, "target of "), glob, target,
       button("Set", "set", () => ({patch: glob.value, target_c: parseFloat(target.value)})),
       el("span", {class: "limits"}, `limits ${limits.target_min_c}–${limits.target_max_c} °C`),
       button("Pause", "pause", () => ({loop: loop.name})),
       button("Resume", "resume", () => ({loop: loop.name})),
       button("Clear trip", "clear", () => ({loop: loop.name})),
       reply));
}

// --- events --------------------------------------------------------------------------------

function globRegex(glob) {
  const escaped = glob.replace(/[.+^${}()|\\]/g, "\\$&").replace(/\*/g, ".*").replace(/\?/g, ".");
  return new RegExp(`^${escaped}$`);
}

function eventMatches(e) {
  const kind = $("event-kind").value;
  if (kind && e.kind !== kind) return false;
  const glob = $("event-patch").value.trim();
  if (!glob) return true;
  const re = globRegex(glob);
  const names = e.patch ? [e.patch] : (e.patches || []);
  return names.some((n) => re.test(n));
}

function describe(e) {
  if (e.kind === "contact") {
    const f = (v, digits, unit) => (v == null ? null : `${v.toFixed(digits)} ${unit}`);
    if (e.phase === "end") {
      const figures = [f(e.peak_w, 2, "W peak"), f(e.energy_j, 0, "J"),
                       e.end_s != null ? f(e.end_s - e.onset_s, 1, "s") : null].filter(Boolean).join(", ");
      return [e.patch, `${e.label} ended (${figures})`];
    }
    return [e.patch, `contact ${e.phase}${e.phase === "start" ? ` (${f(e.mean_w, 2, "W") || "?"})` : ""}`];
  }
  if (e.kind === "fault") return [e.loop || e.source, `${e.latched ? "TRIP: " : ""}${e.reason}`];
  if (e.kind === "control") return [e.loop, `${e.source}: ${e.detail}`];
  if (e.kind === "lost") return ["", `${e.count} events lost (${e.first_seq}..${e.last_seq})`];
  return ["", JSON.stringify(e)];
}

function eventRow(e) {
  const [where, what] = describe(e);
  const row = el("div", {class: `event ${e.kind}`, role: "listitem", "data-seq": e.seq ?? ""},
                 el("span", {}, e.seq != null ? `#${e.seq}` : ""), el("span", {}, e.t != null ? fmtTime(e.t) : ""),
                 el("span", {}, where || ""), el("span", {}, what));
  return row;
}

function onEvents(events) {
  // shown at the next frame, all together: a burst of messages is one change of the DOM
  const now = Date.now();
  for (const e of events) {
    if (e.seq != null) {
      if (state.lastSeq != null && e.seq <= state.lastSeq) continue;  // already shown
      state.lastSeq = e.seq;
    }
    state.events.push(e);
    state.unshown.push([e, now]);
    if (e.kind === "contact" && e.phase === "start") flash(e.patch);
  }
  if (state.events.length > MAX_EVENTS) state.events.splice(0, state.events.length - MAX_EVENTS);
  if (!state.showQueued && state.unshown.length) {
    // at most every LIST_PERIOD_MS: each change of the list is a repaint of the rows in view
    state.showQueued = true;
    const wait = Math.max(0, (state.listShownAt || 0) + LIST_PERIOD_MS - Date.now());
    setTimeout(() => requestAnimationFrame(showEvents), wait);
  }
}

function showEvents() {
  state.showQueued = false;
  state.listShownAt = Date.now();
  const list = $("event-rows");
  const fragment = document.createDocumentFragment();
  const shownAt = Date.now();
  for (const [e] of state.unshown) {
    if (eventMatches(e)) fragment.prepend(eventRow(e));
    if (e.seq != null) state.seen[e.seq] = shownAt;
  }
  state.unshown = [];
  while (fragment.childElementCount > MAX_ROWS) fragment.lastElementChild.remove();
  list.prepend(fragment);
  while (list.childElementCount > MAX_ROWS) list.lastElementChild.remove();
  state.seenCount = (state.seenCount || 0) + 1;
  if (state.seenCount % 100 === 0) {  // keep the latest numbers' times only
    const keys = Object.keys(state.seen);
    if (keys.length > 2 * MAX_EVENTS) for (const k of keys.slice(0, keys.length - MAX_EVENTS)) delete state.seen[k];
  }
}

function refilter() {  // the latest events that match, newest first
  const rows = [];
  for (let i = state.events.length - 1; i >= 0 && rows.length < MAX_ROWS; i--) {
    if (eventMatches(state.events[i])) rows.push(eventRow(state.events[i]));
  }
  $("event-rows").replaceChildren(...rows);
}

function flash(name) {
  const node = $(`patch-${name}`);
  if (!node) return;
  node.classList.remove("flash");
  void node.offsetWidth;  // restart the animation
  node.classList.add("flash");
}

// --- drawing ---------------------------------------------------------------------------------

function fmtTime(t) {
  const s = Math.floor(t);
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  return (h ? `${h}:${String(m).padStart(2, "0")}` : `${m}`) + `:${String(sec).padStart(2, "0")}`;
}

function queueDraw() {
  if (state.drawQueued) return;
  state.drawQueued = true;
  requestAnimationFrame(() => {
    state.drawQueued = false;
    draw();
  });
}

function draw() {
  if (!state.layout) return;
  const span = parseFloat($("window").value);
  for (const loop of state.layout.loops) {
    const rows = state.rows[loop.name] || [];
    const cols = state.columns[loop.name];
    if (!cols || !rows.length) continue;
    const last = rows[rows.length - 1];
    const tEnd = last[cols.t_s];
    const tStart = Math.max(tEnd - span, rows[0][cols.t_s]);  // a young run fills the width
    const shown = rows.filter((r) => r[cols.t_s] >= tStart);
    $("run-time").textContent = `run time ${fmtTime(tEnd)}`;
    const fig = (v, unit) => (v == null ? "–" : `${v.toFixed(1)} ${unit}`);
    $(`figures-${loop.name}`).textContent = `Peltier ${fig(last[cols.peltier_c], "°C")} · tank ` +
      `${fig(last[cols.tank_c], "°C")} · pump ${fig(last[cols.pump_duty_pct], "%")}`;
    const t1 = Math.max(tEnd, tStart + 1);
    drawTemperatures(loop, cols, shown, tStart, t1);
    drawHeat(loop, cols, shown, tStart, t1);
    drawDuty(loop, cols, shown, tStart, t1);
    paintPatches(loop, cols, last);
  }
}

function chart(id) {
  const canvas = $(id);
  const ratio = window.devicePixelRatio || 1;
  const width = canvas.clientWidth || 600;
  const height = parseInt(canvas.getAttribute("height"), 10);
  if (canvas.width !== Math.round(width * ratio)) {
    canvas.width = Math.round(width * ratio);
    canvas.style.height = `${height}px`;
  }
  canvas.height = Math.round(height * ratio);
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  ctx.clearRect(0, 0, width, height);
  return {ctx, width, height, left: 44, right: width - 8, top: 6, bottom: height - 16};
}

function range(values, pad, floor = null) {
  let lo = Infinity, hi = -Infinity;
  for (const v of values) {
    if (v != null && Number.isFinite(v)) { if (v < lo) lo = v; if (v > hi) hi = v; }
  }
  if (lo > hi) { lo = 0; hi = 1; }
  if (floor != null) { lo = Math.min(lo, -floor); hi = Math.max(hi, floor); }
  if (hi - lo < 1e-6) { lo -= 1; hi += 1; }
  return [lo - pad * (hi - lo), hi + pad * (hi - lo)];
}

function axes(c, t0, t1, lo, hi, unit) {
  const { ctx } = c;
  ctx.strokeStyle = "#dde1e8";
  ctx.fillStyle = "#6b7385";
  ctx.font = "10px system-ui, sans-serif";
  ctx.lineWidth = 1;
  for (let k = 0; k <= 4; k++) {
    const v = lo + (k / 4) * (hi - lo), y = yOf(c, v, lo, hi);
    ctx.beginPath(); ctx.moveTo(c.left, y); ctx.lineTo(c.right, y); ctx.stroke();
    ctx.fillText(`${v.toFixed(Math.abs(hi - lo) < 20 ? 1 : 0)}${unit}`, 2, y + 3);
  }
  ctx.fillText(fmtTime(t0), c.left, c.height - 3);
  const end = fmtTime(t1);
  ctx.fillText(end, c.right - ctx.measureText(end).width, c.height - 3);
}

const xOf = (c, t, t0, t1) => c.left + ((t - t0) / (t1 - t0)) * (c.right - c.left);
const yOf = (c, v, lo, hi) => c.bottom - ((v - lo) / (hi - lo)) * (c.bottom - c.top);

function line(c, rows, cols, column, t0, t1, lo, hi, colour, dash = []) {
  const { ctx } = c;
  const k = cols[column];
  if (k === undefined) return;
  ctx.strokeStyle = colour;
  ctx.setLineDash(dash);
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  let pen = false;
  for (const r of rows) {
    const v = r[k];
    if (v == null) { pen = false; continue; }
    const x = xOf(c, r[cols.t_s], t0, t1), y = yOf(c, v, lo, hi);
    if (pen) ctx.lineTo(x, y); else ctx.moveTo(x, y);
    pen = true;
  }
  ctx.stroke();
  ctx.setLineDash([]);
}

function drawTemperatures(loop, cols, rows, t0, t1) {
  const c = chart(`temps-${loop.name}`);
  const names = loop.patches.map((p) => p.name);
  const keys = [...names.flatMap((n) => [`${n}.controlled_c`, `${n}.target_c`]), "tank_c"];
  const [lo, hi] = range(rows.flatMap((r) => keys.map((k) => r[cols[k]])), 0.08);
  axes(c, t0, t1, lo, hi, "°");
  line(c, rows, cols, "tank_c", t0, t1, lo, hi, "#aaa");
  const peltier = range(rows.map((r) => r[cols.peltier_c]), 0.05);
  // the Peltier swings wider than the covers: drawn on the same axis, clipped to it
  c.ctx.save(); c.ctx.beginPath(); c.ctx.rect(c.left, c.top, c.right - c.left, c.bottom - c.top); c.ctx.clip();
  if (peltier[0] >= lo - 20 && peltier[1] <= hi + 20) line(c, rows, cols, "peltier_c", t0, t1, lo, hi, "#555", [2, 2]);
  for (const n of names) {
    const colour = patchColour(loop, n);
    line(c, rows, cols, `${n}.target_c`, t0, t1, lo, hi, colour, [6, 4]);
    line(c, rows, cols, `${n}.controlled_c`, t0, t1, lo, hi, colour);
  }
  c.ctx.restore();
}

function drawHeat(loop, cols, rows, t0, t1) {
  const c = chart(`heat-${loop.name}`);
  const names = loop.patches.map((p) => p.name);
  const [lo, hi] = range(rows.flatMap((r) => names.map((n) => r[cols[`${n}.heat_flow_w`]])), 0.08, 0.5);
  // contacts shaded, in the colour of their patch
  const width = rows.length > 1 ? xOf(c, rows[1][cols.t_s], t0, t1) - xOf(c, rows[0][cols.t_s], t0, t1) : 2;
  for (const n of names) {
    const k = cols[`${n}.contact`];
    c.ctx.fillStyle = patchColour(loop, n) + "33";
    for (const r of rows) {
      if (r[k] === 1) c.ctx.fillRect(xOf(c, r[cols.t_s], t0, t1) - width, c.top, width + 0.5, c.bottom - c.top);
    }
  }
  axes(c, t0, t1, lo, hi, " W");
  for (const n of names) line(c, rows, cols, `${n}.heat_flow_w`, t0, t1, lo, hi, patchColour(loop, n));
}

function drawDuty(loop, cols, rows, t0, t1) {
  const c = chart(`duty-${loop.name}`);
  axes(c, t0, t1, 0, 100, "%");
  line(c, rows, cols, "pump_duty_pct", t0, t1, 0, 100, "#555");
  loop.branches.forEach((b, i) => {
    const k = cols[`${b.name}.valve_duty`];
    const scaled = rows.map((r) => { const copy = r.slice(); copy[k] = r[k] == null ? null : 100 * r[k]; return copy; });
    line(c, scaled, cols, `${b.name}.valve_duty`, t0, t1, 0, 100, COLOURS[(i + 3) % COLOURS.length], [3, 2]);
  });
}

// --- the skin view -----------------------------------------------------------------------------

function heatColour(fraction) {  // 0 blue .. 0.5 white .. 1 red
  const f = Math.max(0, Math.min(1, fraction));
  const [r, g, b] = f < 0.5 ? [Math.round(70 + 370 * f), Math.round(130 + 250 * f), 255]
    : [255, Math.round(255 - 330 * (f - 0.5)), Math.round(255 - 400 * (f - 0.5))];
  return `rgb(${Math.min(r, 255)},${Math.max(g, 60)},${Math.max(b, 40)})`;
}

function colourOf(value) {
  if (value == null) return "#e0e0e0";
  if ($("colour-by").value === "heat") return heatColour(0.5 + value / 4);  // ±2 W spans the scale
  const { target_min_c: lo, target_max_c: hi } = state.layout.limits;
  return heatColour((value - lo) / (hi - lo));
}

function paintPatches(loop, cols, last) {
  const byHeat = $("colour-by").value === "heat";
  for (const p of loop.patches) {
    const node = $(`patch-${p.name}`);
    if (!node) continue;
    const value = last[cols[`${p.name}.${byHeat ? "heat_flow_w" : "controlled_c"}`]];
    node.style.background = colourOf(value);
    node.querySelector(".value").textContent = value == null ? "–" : `${value.toFixed(byHeat ? 2 : 1)}${byHeat ? " W" : " °C"}`;
    node.classList.toggle("contact", last[cols[`${p.name}.contact`]] === 1);
  }
}

function drawScale() {
  const stops = Array.from({length: 11}, (_, i) => heatColour(i / 10)).join(",");
  $("scale").style.background = `linear-gradient(to right, ${stops})`;
  const limits = state.layout.limits;
  $("scale").title = $("colour-by").value === "heat" ? "-2 W .. +2 W"
    : `${limits.target_min_c} .. ${limits.target_max_c} °C`;
}

$("window").onchange = queueDraw;
$("colour-by").onchange = () => { drawScale(); queueDraw(); };
$("event-kind").onchange = refilter;
$("event-patch").oninput = refilter;
window.addEventListener("resize", queueDraw);
connect();
