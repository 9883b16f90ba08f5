// The operator page: reads the API and /metrics of the server that serves it, every 5 s.
// No build step; uPlot (web/vendor) draws the charts.
"use strict";

const PERIOD_MS = 5000;
const KEPT_SAMPLES = 120; // 10 minutes of 5 s samples
const STAGES = ["decode", "project", "ldr", "lpr", "describe", "search"];
const COLOURS = ["#4c78a8", "#f58518", "#54a24b", "#e45756", "#72b7b2", "#b279a2"];

const state = {
  key: localStorage.getItem("itdnet-key") || "",
  map: null,
  trajectory: { map: null, scans: -1, points: [], last: null },
  previous: null, // the last /metrics reading
  samples: { t: [], stages: STAGES.map(() => []), rate: [], ratio: [] },
};

function $(id) { return document.getElementById(id); }

function showError(message) {
  const box = $("error");
  box.textContent = message;
  box.hidden = !message;
}

// Refreshes run one at a time, so a request that never settled would stop them all: each
// gives up after three periods.
const TIMEOUT_MS = 3 * PERIOD_MS;
async function request(path, options = {}) {
  try {
    return await fetch(path, { ...options, signal: AbortSignal.timeout(TIMEOUT_MS) });
  } catch (e) {
    if (e.name === "TimeoutError") throw new Error(`${path}: no answer in ${TIMEOUT_MS / 1000} s`);
    throw e;
  }
}

async function api(path) {
  const headers = state.key ? { Authorization: `Bearer ${state.key}` } : {};
  const response = await request(path, { headers });
  if (response.status === 401 || response.status === 403) {
    throw new Error(`${path}: ${response.status}: this server needs a read key (the field above)`);
  }
  return response;
}

async function json(path) {
  const response = await api(path);
  const body = await response.json();
  if (!response.ok) throw new Error(`${path}: ${body.message || response.status}`);
  return body;
}

function badge(element, label, ok) {
  element.textContent = label;
  element.className = `badge ${ok ? "ok" : "bad"}`;
}

// Whether the API may be asked: with a key, or on a server whose reads need none (asking
// without one would only log a 401 in the console).
let mayRead = false;

async function health() {
  const healthz = await request("/healthz");
  badge($("health"), healthz.ok ? "alive" : `health ${healthz.status}`, healthz.ok);
  const readyz = await request("/readyz");
  const ready = await readyz.json();
  badge($("ready"), readyz.ok ? ready.status : `not ready: ${ready.message || readyz.status}`, readyz.ok);
  mayRead = readyz.ok && (Boolean(state.key) || ready.open_reads === true);
  if (ready.graphs) {
    const g = ready.graphs;
    $("graphs").textContent = `graphs ${g.preset} for ${g.sensor}, LPR ${g.lpr_sha256.slice(0, 12)}`;
  } else if (readyz.ok) {
    $("graphs").textContent = "no graphs: Scan Context maps only";
  }
}

function cell(row, text, className) {
  const td = row.insertCell();
  td.textContent = text;
  if (className) td.className = className;
}

async function maps() {
  const { maps: list } = await json("/v1/maps");
  const body = $("maps").tBodies[0];
  body.replaceChildren();
  for (const m of list) {
    const row = body.insertRow();
    // A map calibrated on its own revisits decides by its threshold, else the descriptor's.
    const threshold = m.calibration
      ? `map's ${m.calibration.threshold.toFixed(3)} at ${m.calibration.precision}`
      : "the descriptor's";
    [m.id, m.scans, m.descriptor, m.dim, m.index === "auto" ? `auto (${m.index_in_use})` : m.index, threshold].forEach((v) =>
      cell(row, String(v)),
    );
  }
  const choice = $("map-choice");
  const ids = list.map((m) => m.id);
  if (choice.options.length !== ids.length || [...choice.options].some((o, i) => o.value !== ids[i])) {
    choice.replaceChildren(...ids.map((id) => new Option(id, id)));
    if (ids.includes(state.map)) choice.value = state.map;
  }
  state.map = choice.value || null;
  return list;
}

async function trajectory(list) {
  const map = list.find((m) => m.id === state.map);
  if (!map) return;
  const t = state.trajectory;
  if (t.map !== map.id || t.scans !== map.scans) {
    // A map that grew is read from past its last known scan; any other change (another map,
    // scans deleted) or a count that still disagrees reads the whole trajectory again.
    const grew = t.map === map.id && map.scans > t.scans && t.last !== null;
    const read = async (from, points) => {
      let after = from, last = from;
      do {
        const page = await json(`/v1/maps/${encodeURIComponent(map.id)}/scans?limit=10000${after === null ? "" : `&after=${after}`}`);
        for (const s of page.scans) points.push([s.pose[3], s.pose[7]]);
        last = page.last ?? last;
        after = page.next ?? null;
      } while (after !== null);
      return { points, last };
    };
    let fetched = grew ? await read(t.last, t.points.slice()) : await read(null, []);
    if (fetched.points.length !== map.scans) fetched = await read(null, []);
    Object.assign(t, { map: map.id, scans: map.scans, ...fetched });
  }
  const recent = await json(`/v1/queries/recent?map=${encodeURIComponent(map.id)}&limit=50`);
  draw(t.points, recent);
}

function draw(points, recent) {
  const canvas = $("trajectory");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  document.body.dataset.trajectoryPoints = String(points.length);
  if (!points.length) return;
  // A loop, not Math.min(...xs): spreading a map of 100k+ places overflows the call stack.
  let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
  for (const [x, y] of points) [x0, x1, y0, y1] = [Math.min(x0, x), Math.max(x1, x), Math.min(y0, y), Math.max(y1, y)];
  const pad = 20;
  const scale = Math.min((canvas.width - 2 * pad) / (x1 - x0 || 1), (canvas.height - 2 * pad) / (y1 - y0 || 1));
  const at = (x, y) => [pad + (x - x0) * scale, canvas.height - pad - (y - y0) * scale];
  ctx.strokeStyle = "#9aa4ae";
  ctx.lineWidth = 2;
  ctx.beginPath();
  points.forEach(([x, y], i) => (i ? ctx.lineTo(...at(x, y)) : ctx.moveTo(...at(x, y))));
  ctx.stroke();
  recent.filter((q) => q.position).reverse().forEach((q, i, all) => {
    const [px, py] = at(q.position[0], q.position[1]);
    ctx.fillStyle = q.match ? "#1f8f4e" : "#c0392b";
    ctx.beginPath();
    ctx.arc(px, py, 5, 0, 2 * Math.PI);
    ctx.fill();
    if (i === all.length - 1) {
      ctx.strokeStyle = "#1d2329";
      ctx.beginPath();
      ctx.arc(px, py, 9, 0, 2 * Math.PI);
      ctx.stroke();
    }
  });
  ctx.fillStyle = "#6b7580";
  ctx.fillText(`${points.length} scans, ${((x1 - x0) || 0).toFixed(0)} m x ${((y1 - y0) || 0).toFixed(0)} m`, pad, 14);
}

async function recentTable() {
  const recent = await json("/v1/queries/recent?limit=20");
  const body = $("recent").tBodies[0];
  body.replaceChildren();
  for (const q of recent) {
    const row = body.insertRow();
    cell(row, new Date(q.time * 1000).toLocaleTimeString());
    cell(row, q.map);
    cell(row, q.match ? "match" : "no match", q.match ? "match" : "miss");
    cell(row, q.frame_id ?? "-");
    cell(row, q.distance === undefined ? "-" : q.distance.toFixed(3));
    cell(row, q.ms.toFixed(1));
  }
  document.body.dataset.recent = String(recent.length);
}

// Prometheus text: {name: [{labels, value}]}.
function parseMetrics(text) {
  const families = {};
  for (const line of text.split("\n")) {
    if (!line || line.startsWith("#")) continue;
    const match = line.match(/^([a-zA-Z_:][\w:]*)(?:\{(.*)\})? (\S+)$/);
    if (!match) continue;
    const labels = {};
    for (const [, k, v] of (match[2] || "").matchAll(/(\w+)="((?:[^"\\]|\\.)*)"/g)) labels[k] = v;
    (families[match[1]] ||= []).push({ labels, value: Number(match[3]) });
  }
  return families;
}

function total(families, name, keep = () => true) {
  return (families[name] || []).filter((s) => keep(s.labels)).reduce((sum, s) => sum + s.value, 0);
}

function reading(families) {
  return {
    time: Date.now() / 1000,
    stages: STAGES.map((stage) => [
      total(families, "itdnet_stage_duration_seconds_sum", (l) => l.stage === stage),
      total(families, "itdnet_stage_duration_seconds_count", (l) => l.stage === stage),
    ]),
    answers: total(families, "itdnet_query_answers_total"),
    matched: total(families, "itdnet_query_answers_total", (l) => l.match === "true"),
  };
}

function sample(now) {
  const before = state.previous;
  state.previous = now;
  if (!before) return;
  const s = state.samples;
  const seconds = now.time - before.time;
  s.t.push(now.time);
  now.stages.forEach(([sum, count], i) => {
    const [sum0, count0] = before.stages[i];
    s.stages[i].push(count > count0 ? (1000 * (sum - sum0)) / (count - count0) : null);
  });
  const answered = now.answers - before.answers;
  s.rate.push(answered / seconds);
  s.ratio.push(answered > 0 ? (now.matched - before.matched) / answered : null);
  if (s.t.length > KEPT_SAMPLES) [s.t, s.rate, s.ratio, ...s.stages].forEach((a) => a.shift());
}

let charts = null;

function makeCharts() {
  const width = Math.min(640, $("latency-chart").clientWidth || 640);
  const latency = new uPlot({
    width, height: 240,
    series: [{}, ...STAGES.map((label, i) => ({ label, stroke: COLOURS[i], spanGaps: false, value: (u, v) => (v == null ? "-" : `${v.toFixed(2)} ms`) }))],
    axes: [{}, { label: "ms" }],
  }, [[], ...STAGES.map(() => [])], $("latency-chart"));
  const answers = new uPlot({
    width, height: 240,
    series: [{},
      { label: "queries/s", stroke: "#4c78a8", scale: "rate" },
      { label: "match ratio", stroke: "#1f8f4e", scale: "ratio", value: (u, v) => (v == null ? "-" : `${(100 * v).toFixed(0)} %`) }],
    scales: { ratio: { range: [0, 1] } },
    axes: [{}, { scale: "rate", label: "queries/s" }, { scale: "ratio", side: 1, label: "match ratio", grid: { show: false } }],
  }, [[], [], []], $("answers-chart"));
  return { latency, answers };
}

async function metrics() {
  const text = await (await request("/metrics")).text();
  sample(reading(parseMetrics(text)));
  charts ||= makeCharts();
  const s = state.samples;
  charts.latency.setData([s.t, ...s.stages]);
  charts.answers.setData([s.t, s.rate, s.ratio]);
}

// One refresh at a time: a key typed during one, or the timer, asks for one more after it.
let refreshing = false, again = false;
async function refresh() {
  if (refreshing) {
    again = true;
    return;
  }
  refreshing = true;
  do {
    again = false;
    await refreshOnce();
  } while (again);
  refreshing = false;
}

async function refreshOnce() {
  try {
    await health();
    await metrics();
    if (mayRead) {
      const list = await maps();
      await trajectory(list);
      await recentTable();
      showError("");
    } else {
      showError("Type a read key above to see the maps and the last queries.");
    }
  } catch (e) {
    showError(e.message);
  }
  document.body.dataset.refreshed = String(Number(document.body.dataset.refreshed || 0) + 1);
}

$("key-form").addEventListener("submit", (event) => {
  event.preventDefault();
  state.key = $("key").value.trim();
  localStorage.setItem("itdnet-key", state.key);
  refresh();
});
$("map-choice").addEventListener("change", () => {
  state.map = $("map-choice").value;
  refresh();
});
$("key").value = state.key;
refresh();
setInterval(refresh, PERIOD_MS);
