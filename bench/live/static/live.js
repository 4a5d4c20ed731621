// The bench's live view of one run: a snapshot, then pushed updates (server-sent events).
// Every text from the run (scene, events, reasons) goes into the page as text, never as HTML.
"use strict";

const params = new URLSearchParams(location.search);
const token = params.get("token");
let runId = document.body.dataset.run || "0";
let S = null;          // the run's view (the server's LiveState snapshot, updated)
let es = null;
let drawTimer = null;
let viewerDropped = 0;
let maxLag = 0;        // the longest a pushed frame took from its commit to this page (s)
const lags = [];       // how long each pushed frame took (s)

const $ = (id) => document.getElementById(id);
const txt = (id, v) => { $(id).textContent = v; };

function hms(s) {
  if (!isFinite(s) || s < 0) return "--:--:--";
  s = Math.round(s);
  const p = (n) => String(n).padStart(2, "0");
  return `${p(Math.floor(s / 3600))}:${p(Math.floor(s / 60) % 60)}:${p(s % 60)}`;
}

function apply(u) {
  switch (u.type) {
    case "run": S.run = u.run; S.plan = u.plan || S.plan; break;
    case "plan": S.plan = u.plan; break;
    case "state": S.state = u.state; break;
    case "frames":
      for (const f of u.frames) {
        S.frames.push(f);
        if (f.w !== null) {
          const lag = Date.now() / 1000 - f.w;
          maxLag = Math.max(maxLag, lag);
          lags.push(lag);
        }
      }
      if (u.frames.length) S.latest = u.frames[u.frames.length - 1];
      break;
    case "events":
      for (const e of u.events) S.events.push(e);
      S.events_total += u.events.length;
      if (S.events.length > 500) S.events.splice(0, S.events.length - 500);
      break;
    case "finished": S.finished = u.finished; S.state = "finished"; break;
    case "dropped": S.dropped = u.dropped; break;
    case "reset":
      S.frames = u.frames.slice(); S.events = u.events.slice(-500);
      S.events_total = u.events.length;
      S.latest = S.frames.length ? S.frames[S.frames.length - 1] : null;
      break;
  }
  S.seq = u.seq;
}

function connect() {
  es = new EventSource(`/api/run/${runId}/stream`);
  es.addEventListener("snapshot", (e) => {
    const snap = JSON.parse(e.data);
    if (snap.viewer_dropped !== undefined) viewerDropped = snap.viewer_dropped;
    // frames keyed (repeat, idx) on the server: a list here, in log order
    S = snap;
    txt("conn", "live");
    schedule(true);
  });
  es.onmessage = (e) => {
    const u = JSON.parse(e.data);
    if (!S || u.seq <= S.seq) return;  // already in the snapshot
    apply(u);
    schedule(u.type === "run" || u.type === "plan" || u.type === "finished" || u.type === "reset");
  };
  es.addEventListener("end", () => { es.close(); txt("conn", "the server has no more updates"); });
  es.onerror = () => {
    if (S && S.finished) { es.close(); txt("conn", "run ended"); return; }
    txt("conn", "reconnecting...");
  };
}

function schedule(now) {
  if (now) { if (drawTimer) { clearTimeout(drawTimer); drawTimer = null; } draw(); return; }
  if (!drawTimer) drawTimer = setTimeout(() => { drawTimer = null; draw(); }, 250);
}

function draw() {
  if (!S) return;
  if (S.run && String(S.run.id) !== runId && runId === "0") runId = String(S.run.id);
  drawHeader();
  drawMap();
  drawErrors();
  drawLatest();
  drawEvents();
  drawVerdict();
  if (S.finished && es) { es.close(); txt("conn", "run ended"); }
  else if (maxLag > 0) txt("conn", `live: frames arrive within ${maxLag.toFixed(2)} s`);
  $("conn").dataset.maxLag = maxLag.toFixed(3);
  if (lags.length) {
    const sorted = lags.slice().sort((a, b) => a - b);
    $("conn").dataset.p90Lag = sorted[Math.floor(0.9 * (sorted.length - 1))].toFixed(3);
  }
}

function drawHeader() {
  const run = S.run || {};
  txt("title", run.id ? `run ${run.id}` : "waiting for the run to start");
  const st = $("state");
  st.textContent = S.state;
  st.className = `state ${S.state.split(":")[0]}`;
  const plan = S.plan || {};
  txt("scene", run.id ? `${plan.scene_name || ""} — scene ${run.scene_path || ""}, rig ${run.rig || ""}${run.label ? ", " + run.label : ""}` : "");
  txt("done", String(S.frames.length));
  txt("planned", run.planned ? String(run.planned) : "?");
  let left = NaN;
  const fr = S.frames.filter((f) => f.w !== null);
  const startWall = run.start || null;
  if (S.finished) left = 0;
  else if (fr.length > 1 && run.planned) {
    const recent = fr.slice(-Math.min(fr.length, 200));
    const rate = (recent[recent.length - 1].w - recent[0].w) / (recent.length - 1);
    left = (run.planned - S.frames.length) * rate;
  }
  txt("left", S.state === "paused" ? "paused" : hms(left));
  txt("leftout", plan.left_out ? `left out by the planner: ${plan.left_out}` : "");
  const d = (S.dropped || 0) + viewerDropped;
  txt("dropped", d ? `updates dropped: ${S.dropped || 0} by the run's display, ${viewerDropped} on this page's connection (resent whole)` : "");
  const live = !S.finished;
  $("pause").disabled = !live || S.state === "paused";
  $("resume").disabled = !live || S.state !== "paused";
  $("stop").disabled = !live;
  void startWall;
}

function criteria() { return (S.plan && S.plan.criteria) || {}; }

function drawMap() {
  const plan = S.plan || { frames: [], outlines: [] };
  const lim = criteria().max_urad;
  const done = new Set(S.frames.map((f) => `${f.r}/${f.i}`));
  const traces = [];
  for (const o of plan.outlines || []) {
    traces.push({ x: o.xy.map((p) => p[0]), y: o.xy.map((p) => p[1]), mode: "lines", name: o.name,
                  line: { color: "#29a3c4", dash: "dash", width: 1 }, hoverinfo: "skip" });
  }
  const out = plan.left_out_at || [];
  if (out.length) {  // candidates the planner left out (off the region, or unreachable)
    traces.push({ x: out.map((p) => p[0]), y: out.map((p) => p[1]), mode: "markers",
                  name: "left out by the planner", marker: { symbol: "square-open", size: 6, color: "#bbb" },
                  hovertemplate: "left out %{x:.3f}°, %{y:.3f}°<extra></extra>" });
  }
  const todo = plan.frames.filter((p) => !done.has(`${p[0]}/${p[1]}`));
  const ended = !!S.finished;
  traces.push({ x: todo.map((p) => p[3]), y: todo.map((p) => p[4]), mode: "markers",
                name: ended ? "planned, not logged (left out of the run)" : "planned",
                marker: ended ? { symbol: "x-thin-open", size: 7, color: "#c33", line: { width: 1.5 } }
                              : { symbol: "circle-open", size: 6, color: "#aaa" },
                hovertemplate: "planned %{x:.3f}°, %{y:.3f}°<extra></extra>" });
  const ok = S.frames.filter((f) => f.ew !== null && (lim == null || f.e == null || f.e <= lim));
  const bad = S.frames.filter((f) => f.ew !== null && lim != null && f.e != null && f.e > lim);
  traces.push({ x: ok.map((f) => f.ew), y: ok.map((f) => f.ns), mode: "markers",
                name: lim != null ? `done, error ≤ ${lim} µrad` : "done",
                marker: { size: 7, color: ok.map((f) => f.e), cmin: 0, cmax: lim || undefined,
                          colorscale: "Viridis", showscale: true,
                          colorbar: { title: { text: "µrad" }, len: 0.8 } },
                text: ok.map((f) => `frame ${f.r}/${f.i}: ${f.e == null ? "n/a" : f.e.toFixed(1)} µrad`),
                hovertemplate: "%{text}<extra></extra>" });
  traces.push({ x: bad.map((f) => f.ew), y: bad.map((f) => f.ns), mode: "markers",
                name: `done, error > ${lim} µrad`, marker: { size: 9, color: "#d00", symbol: "x" },
                text: bad.map((f) => `frame ${f.r}/${f.i}: ${f.e.toFixed(1)} µrad`),
                hovertemplate: "%{text}<extra></extra>" });
  if (S.latest && S.latest.ew !== null) {
    traces.push({ x: [S.latest.ew], y: [S.latest.ns], mode: "markers", name: "latest",
                  marker: { size: 14, symbol: "circle-open", color: "#000", line: { width: 2 } },
                  hoverinfo: "skip" });
  }
  Plotly.react("map", traces, {
    title: { text: "the field (optical angles)" }, margin: { l: 50, r: 10, t: 40, b: 40 },
    xaxis: { title: { text: "E/W (deg)" }, zeroline: false },
    yaxis: { title: { text: "N/S (deg)" }, scaleanchor: "x", zeroline: false },
    legend: { orientation: "h", y: -0.15 }, uirevision: "map",
  }, { displaylogo: false, responsive: true });
}

function drawErrors() {
  const fr = S.frames.filter((f) => f.t !== null && f.e !== null);
  const t0 = fr.length ? Math.min(...fr.map((f) => f.t)) : 0;
  const x = fr.map((f) => f.t - t0);
  const traces = [{ x, y: fr.map((f) => f.e), mode: "markers", name: "pointing error",
                    marker: { size: 4, color: "#1f77b4" } }];
  const c = criteria();
  const xmax = x.length ? Math.max(1, ...x) : 1;
  const lines = [["max_urad", "max", "#d00", "solid"], ["p9973_urad", "99.73 %", "#8a2be2", "dash"],
                 ["rms_urad", "rms limit", "#e68a00", "dot"]];
  for (const [k, name, color, dash] of lines) {
    if (c[k] == null) continue;
    traces.push({ x: [0, xmax], y: [c[k], c[k]], mode: "lines", name: `${name} ${c[k]} µrad`,
                  line: { color, dash, width: 1.5 }, hoverinfo: "skip" });
  }
  Plotly.react("errplot", traces, {
    title: { text: "pointing error against time" }, margin: { l: 55, r: 10, t: 40, b: 40 },
    xaxis: { title: { text: "scan time (s, rig clock)" } },
    yaxis: { title: { text: "error (µrad)" }, rangemode: "tozero" },
    legend: { orientation: "h", y: -0.2 }, uirevision: "err",
  }, { displaylogo: false, responsive: true });
}

function drawLatest() {
  const body = $("latest").tBodies[0];
  body.replaceChildren();
  const f = S.latest;
  if (!f) return;
  const fmt = (v, d) => (v == null ? "n/a" : Number(v).toFixed(d));
  const rows = [["frame", `${f.r}/${f.i} (${f.k})`],
                ["target E/W, N/S", `${fmt(f.ew, 5)}°, ${fmt(f.ns, 5)}°`],
                ["encoder counts N/S, E/W", `${f.cn ?? "n/a"}, ${f.ce ?? "n/a"}`],
                ["encoder angles β, α", `${fmt(f.eb, 5)}°, ${fmt(f.ea, 5)}°`],
                ["truth E/W, N/S", `${fmt(f.tx, 5)}°, ${fmt(f.ty, 5)}°`],
                ["error: encoders, truth", `${fmt(f.ee, 1)}, ${fmt(f.te, 1)} µrad`]];
  for (const [k, v] of rows) {
    const tr = body.insertRow();
    tr.insertCell().textContent = k;
    tr.insertCell().textContent = v;
  }
}

let shownEvents = -1;
function drawEvents() {
  if (shownEvents === S.events_total) return;
  shownEvents = S.events_total;
  const ol = $("events");
  ol.replaceChildren();
  for (const e of S.events.slice(-200).reverse()) {
    const li = document.createElement("li");
    li.className = `ev-${e.kind}`;
    const when = e.w ? new Date(e.w * 1000).toISOString().slice(11, 19) : "";
    li.textContent = `${when} ${e.kind}: ${e.text}`;
    ol.appendChild(li);
  }
  txt("events-total", S.events_total ? `(${S.events_total})` : "");
}

function drawVerdict() {
  const box = $("verdict");
  const f = S.finished;
  if (!f) { box.hidden = true; return; }
  box.hidden = false;
  const v = f.verdict || { passed: false, reasons: [] };
  box.className = v.passed ? "pass" : "fail";
  txt("verdict-line", `run ${f.status}: ${v.passed ? "PASS" : "FAIL"} — ${f.frames_logged}/${f.frames_planned} frames` + (f.reason ? ` (${f.reason})` : ""));
  const ul = $("reasons");
  ul.replaceChildren();
  // why it failed; or, for a pass, the criteria it met
  const lines = (v.reasons && v.reasons.length) ? v.reasons : (v.checks || []).map((c) => c.text);
  for (const r of lines) {
    const li = document.createElement("li");
    li.textContent = r;
    ul.appendChild(li);
  }
  const rep = $("reports");
  if (!rep.childElementCount && S.run) {
    rep.appendChild(document.createTextNode("report: "));
    for (const name of f.reports || []) {
      const a = document.createElement("a");
      a.href = `/reports/${S.run.id}/${name}`;
      a.textContent = name;
      rep.appendChild(a);
    }
  }
}

async function control(action) {
  if (action === "stop" && !window.confirm("Stop the run? The axes stop after the frame in flight and the run ends aborted.")) return;
  txt("control-msg", `${action}...`);
  try {
    const r = await fetch(`/api/run/${S && S.run ? S.run.id : runId}/control`, {
      method: "POST", headers: { "Content-Type": "application/json", "X-Bench-Token": token },
      body: JSON.stringify({ action }),
    });
    const body = await r.json();
    txt("control-msg", body.message || (r.ok ? "ok" : `refused (${r.status})`));
  } catch (err) {
    txt("control-msg", `${action} failed: ${err}`);
  }
}

function init() {
  if (document.body.dataset.mode !== "log") $("runs-link").hidden = true;
  if (token) {
    for (const a of ["pause", "resume", "stop"]) $(a).addEventListener("click", () => control(a));
    const runs = $("runs-link");
    runs.href = `/runs?token=${encodeURIComponent(token)}`;
  } else {
    $("controls").hidden = true;
    $("readonly").hidden = false;
  }
  connect();
}

init();
