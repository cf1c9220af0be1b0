// feedbackopt online dashboard: polls /api/log and redraws (no libraries, nothing from outside).
"use strict";
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2"];
const MAX_LINES = 8;
const state = { rows: {}, n: 0, meta: null, polls: 0, status: null };
const params = new URLSearchParams(window.location.search);
const interval = Math.max(100, Number(params.get("interval") || 1000));

function fmt(v) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  return String(parseFloat(Number(v).toPrecision(6)));
}

function append(payload) {
  for (const c of payload.columns) {
    if (!state.rows[c]) state.rows[c] = [];
    const add = payload.rows[c] || [];
    for (const v of add) state.rows[c].push(v);
  }
  state.n = payload.n_rows;
}

function ticks() {  // indices of tick rows (not the end rows of segments)
  const ev = state.rows.event || [];
  const out = [];
  for (let i = 0; i < ev.length; i++) if (ev[i] !== "end") out.push(i);
  return out;
}

function series(col, idx) { const c = state.rows[col] || []; return idx.map((i) => c[i]); }

function draw(svg, lines, opts) {
  const W = 640, H = 220, L = 56, R = 10, T = 10, B = 24;
  const ns = "http://www.w3.org/2000/svg";
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  const xs = opts.x;
  const tr = (v) => (opts.log ? (v > 0 ? Math.log10(v) : null) : v);
  let lo = Infinity, hi = -Infinity;
  for (const ln of lines) for (const v of (ln.y || [ln.limit])) { const t = tr(v); if (t !== null && v !== null) { lo = Math.min(lo, t); hi = Math.max(hi, t); } }
  if (!Number.isFinite(lo)) { lo = 0; hi = 1; }
  if (hi - lo < 1e-12) { lo -= 0.5; hi += 0.5; }
  const pad = 0.05 * (hi - lo); lo -= pad; hi += pad;
  const x0 = xs.length ? xs[0] : 0, x1 = xs.length > 1 ? xs[xs.length - 1] : x0 + 1;
  const px = (x) => L + (W - L - R) * (x - x0) / Math.max(x1 - x0, 1e-12);
  const py = (v) => T + (H - T - B) * (1 - (v - lo) / (hi - lo));
  const el = (name, attrs, text) => {
    const e = document.createElementNS(ns, name);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (text !== undefined) e.textContent = text;
    svg.appendChild(e); return e;
  };
  el("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, stroke: "#999" });
  el("line", { x1: L, y1: T, x2: L, y2: H - B, stroke: "#999" });
  const lab = (v) => (opts.log ? "1e" + v.toFixed(1) : fmt(v));
  el("text", { x: 4, y: T + 10 }, lab(hi));
  el("text", { x: 4, y: H - B }, lab(lo));
  el("text", { x: L, y: H - 6 }, "tick " + fmt(x0));
  el("text", { x: W - R - 80, y: H - 6 }, "tick " + fmt(x1));
  lines.forEach((ln, k) => {
    const color = ln.color || COLORS[k % COLORS.length];
    if (ln.limit !== undefined) {
      const t = tr(ln.limit);
      if (t !== null && t >= lo && t <= hi) el("line", { x1: L, x2: W - R, y1: py(t), y2: py(t), stroke: color, class: "limit" });
      return;
    }
    let d = "", pen = false;
    ln.y.forEach((v, i) => {
      const t = v === null ? null : tr(v);
      if (t === null) { pen = false; return; }
      d += (pen ? " L" : " M") + px(xs[i]).toFixed(1) + " " + py(t).toFixed(1); pen = true;
    });
    if (d) el("path", { d: d, stroke: color, class: "line" });
    el("text", { x: L + 8 + 110 * k, y: T + 12, style: "fill:" + color, class: "legend" }, ln.name);
  });
}

function render(payload) {
  const meta = state.meta;
  const idx = ticks();
  const x = series("tick", idx);
  document.getElementById("status").textContent = payload.status;
  document.getElementById("ticks").textContent = String(idx.length);
  document.getElementById("steps").textContent = String(series("event", idx).filter((e) => e === "step").length);
  document.body.dataset.rows = String(state.n);
  document.body.dataset.polls = String(state.polls);
  if (!meta) return;
  document.getElementById("controller").textContent = meta.controller;
  document.getElementById("period").textContent = fmt(meta.period);
  document.getElementById("step-size").textContent = fmt(meta.step_size);
  const last = idx.length ? idx[idx.length - 1] : null;
  document.getElementById("last-time").textContent = last === null ? "–" : fmt(state.rows.time[last]);
  // outputs with a finite limit (box output sets), else the output rows C y - d against 0
  const lines = [];
  const lower = meta.output_lower, upper = meta.output_upper;
  if (lower && upper) {
    meta.output_labels.forEach((name, i) => {
      if (lines.length >= 3 * MAX_LINES || (lower[i] === null && upper[i] === null)) return;
      const color = COLORS[(lines.length / 3 | 0) % COLORS.length];
      lines.push({ name: name, y: series("y:" + name, idx), color: color });
      if (lower[i] !== null) lines.push({ limit: lower[i], color: color });
      if (upper[i] !== null) lines.push({ limit: upper[i], color: color });
    });
  } else {
    for (let i = 0; i < Math.min(meta.n_rows, MAX_LINES); i++) lines.push({ name: "g:" + i, y: series("g:" + i, idx) });
    lines.push({ limit: 0, color: "#b00020" });
  }
  draw(document.getElementById("chart-outputs"), lines, { x: x });
  const ulines = meta.input_labels.slice(0, MAX_LINES).map((name) => {
    const applied = series("u_applied:" + name, idx), held = series("u:" + name, idx);
    return { name: name, y: applied.map((v, i) => (v === null ? held[i] : v)) };
  });
  draw(document.getElementById("chart-inputs"), ulines, { x: x });
  const alpha = series("step_size", idx);
  draw(document.getElementById("chart-residual"), [{ name: "residual", y: series("residual", idx) },
    { name: "alpha", y: alpha }], { x: x, log: true });
  document.getElementById("alpha-now").textContent = fmt(alpha.length ? alpha[alpha.length - 1] : null);
  const ft = document.querySelector("#faults tbody");
  ft.innerHTML = "";
  for (const name in payload.faults) {
    const tr = document.createElement("tr");
    if (payload.faults[name] > 0) tr.className = "active";
    tr.innerHTML = "<td></td><td class='num'></td>";
    tr.children[0].textContent = name;
    tr.children[1].textContent = String(payload.faults[name]);
    tr.children[1].id = "fault-" + name;
    ft.appendChild(tr);
  }
  const lt = document.querySelector("#latest tbody");
  lt.innerHTML = "";
  const put = (id, name, value) => {
    const tr = document.createElement("tr");
    tr.innerHTML = "<td></td><td class='num'></td>";
    tr.children[0].textContent = name;
    tr.children[1].textContent = fmt(value);
    tr.children[1].id = id;
    lt.appendChild(tr);
  };
  if (last !== null) {
    meta.output_labels.slice(0, 4 * MAX_LINES).forEach((name, i) => put("latest-y-" + i, "y " + name, state.rows["y:" + name][last]));
    meta.input_labels.slice(0, 4 * MAX_LINES).forEach((name, i) => {
      const a = state.rows["u_applied:" + name][last];
      put("latest-u-" + i, "u " + name, a === null ? state.rows["u:" + name][last] : a);
    });
    put("latest-residual", "residual", state.rows.residual[last]);
  }
}

async function poll() {
  try {
    const resp = await fetch("/api/log?since=" + state.n, { cache: "no-store" });
    const payload = await resp.json();
    state.polls += 1;
    const err = document.getElementById("error");
    if (payload.error) { err.hidden = false; err.textContent = payload.error; }
    else {
      err.hidden = true;
      if (payload.n_rows < state.n) { state.rows = {}; state.n = 0; }  // a new log: start again
      else {
        if (payload.meta) state.meta = payload.meta;
        const fresh = (payload.rows.tick || []).length > 0 || payload.status !== state.status;
        append(payload);
        state.status = payload.status;
        if (fresh) render(payload);  // redraw only when something changed
      }
    }
  } catch (e) {
    const err = document.getElementById("error");
    err.hidden = false;
    err.textContent = (e instanceof TypeError && String(e).includes("fetch") ? "no answer from the dashboard: "
      : "the page failed: ") + e;
  }
  setTimeout(poll, interval);
}

poll();
