// sweepmap viewer: the maps, the trajectory and the targets of one results directory.
// Vanilla JavaScript and SVG; everything comes from this server's /api/ (docs/viewer.md).
// Text from the results (labels, ids, stage messages) is always set as textContent.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const CATEGORY_COLOURS = {
  "dig": "#d62728",
  "cannot-decide": "#ff7f0e",
  "likely-clutter": "#2ca02c",
  "cannot-analyse": "#7f7f7f",
};

const state = {
  summary: null,
  targets: [],
  extent: null,  // [east_min, east_max, north_min, north_max], m
  view: null,    // the SVG viewBox [x, y, w, h] in mm
  layer: null,
  selected: null,
};

function el(tag, attrs = {}, text = null) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text !== null) node.textContent = text;
  return node;
}

function svg(tag, attrs = {}) {
  const node = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  return node;
}

async function getJSON(url) {
  const response = await fetch(url);
  const body = await response.json();
  if (!response.ok) throw new Error(body.error || response.statusText);
  return body;
}

// --- number formatting ---------------------------------------------------------------------
function fmt(value, digits = 3) {
  if (value === null || value === undefined || Number.isNaN(value)) return "n/a";
  if (typeof value !== "number") return String(value);
  if (value !== 0 && (Math.abs(value) < 1e-3 || Math.abs(value) >= 1e5)) {
    return value.toExponential(digits - 1);
  }
  return Number(value.toPrecision(digits)).toString();
}
const mm = (v) => (v === null || v === undefined ? "n/a" : fmt(v * 1000, 3));

// --- site frame <-> SVG (mm, y down) -------------------------------------------------------
function toX(e) { return (e - state.extent[0]) * 1000; }
function toY(n) { return (state.extent[3] - n) * 1000; }
function fromSvg(x, y) { return [state.extent[0] + x / 1000, state.extent[3] - y / 1000]; }

function fullView() {
  const [e0, e1, n0, n1] = state.extent;
  return [0, 0, (e1 - e0) * 1000, (n1 - n0) * 1000];
}

// the map as tall as its extent makes it at the page's width, within 12em and 60 % of the
// window (a pinpoint strip is long and narrow, a survey square)
function fitHeight() {
  const map = document.getElementById("map");
  const [e0, e1, n0, n1] = state.extent;
  const wanted = map.clientWidth * (n1 - n0) / Math.max(e1 - e0, 1e-9) + 40;
  map.style.height = `${Math.round(Math.min(Math.max(wanted, 200), 0.6 * window.innerHeight))}px`;
}

function setView(view) {
  state.view = view;
  document.getElementById("map").setAttribute("viewBox", view.join(" "));
}

// size of a marker in mm of the current view, so that it stays about `px` pixels wide
function px(pixels) {
  const map = document.getElementById("map");
  const width = map.clientWidth || 800;
  const height = map.clientHeight || 400;
  const scale = Math.max(state.view[2] / width, state.view[3] / height);
  return pixels * scale;
}

// the view: the maps' extent grown to hold every located target (a fit can put a target
// beyond the swept strip, and it must not be drawn off the map, under the page's header)
function extentOf(summary, trajectory, targets) {
  const es = [], ns = [];
  for (const t of targets) {
    if (t.easting !== null && t.northing !== null) { es.push(t.easting); ns.push(t.northing); }
  }
  const pad = 0.05;
  let box = null;
  if (summary.extent) {
    box = summary.extent.slice();
  } else if (trajectory.easting && trajectory.easting.length) {
    box = [Math.min(...trajectory.easting) - pad, Math.max(...trajectory.easting) + pad,
      Math.min(...trajectory.northing) - pad, Math.max(...trajectory.northing) + pad];
  }
  if (!box && !es.length) return [-1, 1, -1, 1];
  // without maps or a trajectory the targets alone set it, with the same padding
  const margin = box ? 0.02 : pad;  // a target's mark is ~7 px wide: keep it off the edge
  if (!box) box = [es[0], es[0], ns[0], ns[0]];
  for (let k = 0; k < es.length; k++) {
    box[0] = Math.min(box[0], es[k] - margin); box[1] = Math.max(box[1], es[k] + margin);
    box[2] = Math.min(box[2], ns[k] - margin); box[3] = Math.max(box[3], ns[k] + margin);
  }
  return box;
}

// --- drawing -------------------------------------------------------------------------------
function drawMap(trajectory, fixes) {
  const map = document.getElementById("map");
  map.replaceChildren();
  // the maps' image over their own extent, inside the view
  const [me0, me1, mn0, mn1] = state.summary.extent || state.extent;
  map.appendChild(svg("image", {
    id: "layer-image", x: toX(me0), y: toY(mn1), width: (me1 - me0) * 1000, height: (mn1 - mn0) * 1000,
    preserveAspectRatio: "none", style: "image-rendering: pixelated",
  }));
  const track = svg("g", { id: "trajectory-layer" });
  if (trajectory.easting && trajectory.easting.length) {
    const pts = trajectory.easting.map((e, k) => `${toX(e).toFixed(1)},${toY(trajectory.northing[k]).toFixed(1)}`);
    track.appendChild(svg("polyline", {
      class: "trajectory", points: pts.join(" "), "vector-effect": "non-scaling-stroke",
    }));
  }
  map.appendChild(track);
  const fixLayer = svg("g", { id: "fixes-layer" });
  for (const f of fixes) {
    const mark = svg("circle", { class: "fix", cx: toX(f.easting), cy: toY(f.northing), r: 3, "data-r": 3 });
    const tip = svg("title");
    tip.textContent = `marker fix ${f.marker_id} at t = ${fmt(f.time, 4)} s`;
    mark.appendChild(tip);
    fixLayer.appendChild(mark);
  }
  map.appendChild(fixLayer);
  const targetLayer = svg("g", { id: "targets-layer" });
  for (const t of state.targets) {
    if (t.easting === null || t.northing === null) continue;
    const g = svg("g", { class: "target-group", "data-target-id": t.target_id });
    if (t.sd_easting !== null && t.sd_northing !== null) {
      g.appendChild(svg("ellipse", {
        class: "sigma", cx: toX(t.easting), cy: toY(t.northing),
        rx: 2000 * t.sd_easting, ry: 2000 * t.sd_northing, "vector-effect": "non-scaling-stroke",
      }));
    }
    const dot = svg("circle", {
      class: "target", cx: toX(t.easting), cy: toY(t.northing), r: 7, "data-r": 7,
      fill: CATEGORY_COLOURS[t.category] || "#888", "data-target-id": t.target_id,
      "vector-effect": "non-scaling-stroke", tabindex: 0, role: "button",
      "aria-label": `target ${t.target_id}`,
    });
    const tip = svg("title");
    tip.textContent = `${t.target_id} (rank ${t.rank}): ${t.category}, p_threat ${fmt(t.p_threat)}`;
    dot.appendChild(tip);
    dot.addEventListener("click", (ev) => { ev.stopPropagation(); select(t.target_id); });
    dot.addEventListener("keydown", (ev) => { if (ev.key === "Enter") select(t.target_id); });
    g.appendChild(dot);
    const label = svg("text", { class: "rank", x: toX(t.easting), y: toY(t.northing), "data-dx": 9, "data-size": 13 });
    label.textContent = String(t.rank);
    g.appendChild(label);
    targetLayer.appendChild(g);
  }
  map.appendChild(targetLayer);
  resizeMarks();
}

// keep dots and labels a constant size on screen whatever the zoom
function resizeMarks() {
  const map = document.getElementById("map");
  for (const node of map.querySelectorAll("circle[data-r]")) {
    node.setAttribute("r", px(Number(node.dataset.r)));
  }
  for (const node of map.querySelectorAll("text[data-size]")) {
    node.setAttribute("font-size", px(Number(node.dataset.size)));
    node.setAttribute("dx", px(Number(node.dataset.dx)));
    node.setAttribute("dy", px(-Number(node.dataset.dx)));
  }
}

async function showLayer(layer) {
  state.layer = layer;
  for (const b of document.querySelectorAll("#layers button")) {
    b.setAttribute("aria-checked", String(b.dataset.layer === layer));
  }
  const image = document.getElementById("layer-image");
  if (image) image.setAttribute("href", `/api/maps/${encodeURIComponent(layer)}.png`);
  const scale = await getJSON(`/api/maps/${encodeURIComponent(layer)}.json`);
  const bar = document.getElementById("colourbar");
  bar.replaceChildren();
  const gradient = el("span", { class: "bar" });
  gradient.style.background = `linear-gradient(to right, ${scale.stops.join(", ")})`;
  bar.append(el("span", {}, `${layer}:`), el("span", {}, `${fmt(scale.vmin)} ${scale.unit}`),
    gradient, el("span", {}, `${fmt(scale.vmax)} ${scale.unit}`));
}

// --- target list and details ----------------------------------------------------------------
function drawList() {
  const body = document.querySelector("#target-list tbody");
  body.replaceChildren();
  for (const t of state.targets) {
    const row = el("tr", { "data-target-id": t.target_id, tabindex: 0 });
    const swatch = el("span", { class: "swatch" });
    swatch.style.background = CATEGORY_COLOURS[t.category] || "#888";
    const category = el("td", { class: "text" });
    category.append(swatch, document.createTextNode(t.category || ""));
    row.append(el("td", {}, String(t.rank)), el("td", { class: "text" }, t.target_id), category,
      el("td", {}, fmt(t.p_threat)), el("td", {}, mm(t.depth)), el("td", {}, fmt(t.snr)));
    row.addEventListener("click", () => select(t.target_id));
    row.addEventListener("keydown", (ev) => { if (ev.key === "Enter") select(t.target_id); });
    body.appendChild(row);
  }
  document.getElementById("list-note").textContent = state.targets.length
    ? "Click a target here or on the map for its details and fit."
    : "No targets (see the targets stage under Run).";
}

const DETAIL_FIELDS = [
  ["target_id", "id", (t) => t.target_id],
  ["rank", "rank", (t) => String(t.rank)],
  ["category", "category", (t) => t.category],
  ["p_threat", "p_threat", (t) => fmt(t.p_threat, 4)],
  ["label", "label (library)", (t) => t.label || "none"],
  ["material", "material", (t) => t.material],
  ["diameter", "diameter [mm]", (t) => mm(t.diameter)],
  ["depth", "depth [mm]", (t) => `${mm(t.depth)} ± ${mm(t.sd_depth)}`],
  ["easting", "easting [m]", (t) => `${fmt(t.easting, 4)} ± ${mm(t.sd_easting)} mm`],
  ["northing", "northing [m]", (t) => `${fmt(t.northing, 4)} ± ${mm(t.sd_northing)} mm`],
  ["snr", "SNR", (t) => fmt(t.snr)],
  ["polarizability", "M [m³]", (t) => `${fmt(t.polarizability_re)} ${t.polarizability_im < 0 ? "−" : "+"} ${fmt(Math.abs(t.polarizability_im))} i`],
  ["principal", "tensor principal re [m³]", (t) => (t.principal_1_re === null || t.principal_1_re === undefined
    ? "no tensor fit" : [t.principal_1_re, t.principal_2_re, t.principal_3_re].map((v) => fmt(v)).join(", "))],
  ["fit_rmse", "fit RMSE [V]", (t) => fmt(t.fit_rmse)],
];

async function select(id) {
  state.selected = id;
  for (const node of document.querySelectorAll("[data-target-id]")) {
    node.classList.toggle("selected", node.dataset.targetId === id);
  }
  const t = await getJSON(`/api/targets/${encodeURIComponent(id)}`);
  const details = document.getElementById("details");
  details.hidden = false;
  details.dataset.targetId = t.target_id;
  document.getElementById("details-title").textContent = `Target ${t.target_id}`;
  const list = document.getElementById("details-fields");
  list.replaceChildren();
  for (const [key, name, show] of DETAIL_FIELDS) {
    const value = el("dd", { "data-field": key }, show(t));
    if (key in t) value.dataset.value = t[key] === null ? "" : String(t[key]);
    list.append(el("dt", {}, name), value);
  }
  await showFit(id);
}

async function showFit(id) {
  const stats = document.getElementById("fit-stats");
  const image = document.getElementById("fit-image");
  const notes = document.getElementById("fit-notes");
  image.hidden = true;
  image.removeAttribute("src");
  notes.replaceChildren();
  stats.textContent = "computing the fit...";
  let fit;
  try {
    fit = await getJSON(`/api/targets/${encodeURIComponent(id)}/fit.json`);
  } catch (err) {
    stats.textContent = `fit not available: ${err.message}`;
    return;
  }
  if (state.selected !== id) return;  // another target was clicked meanwhile
  if (!fit.available) {
    stats.textContent = `fit not available: ${fit.reason}`;
  } else {
    const explains = fit.explained === null ? "no cells to compare"
      : fit.explained >= 0 ? `the model explains ${fmt(100 * fit.explained, 3)} % of its power`
        : "the residual is larger than the signal";
    stats.textContent = `map residual RMSE ${fmt(fit.rmse_v)} V over ${fit.patch.compared} cells `
      + `(measured RMS ${fmt(fit.rms_measured_v)} V: ${explains}); `
      + `inversion fit RMSE ${fmt(fit.fit_rmse_v)} V on the samples. Model: ${fit.moment_model}, `
      + `${fit.n_known_sources} known source(s); head: ${fit.head.source}.`;
    image.src = fit.image;
    image.hidden = false;
  }
  for (const note of fit.notes) notes.appendChild(el("li", {}, note));
}

// --- run summary, files, controls ------------------------------------------------------------
function drawRun(summary) {
  const acc = summary.accuracy_against_truth || {};
  const parts = [`${summary.directory}: sweepmap ${summary.sweepmap}, session ${summary.session}`];
  if (acc.horizontal_rmse_m !== undefined && acc.horizontal_rmse_m !== null) {
    parts.push(`trajectory RMSE against truth ${mm(acc.horizontal_rmse_m)} mm`);
  }
  parts.push(`${summary.n_targets} target(s), ${summary.n_fixes} marker fix(es)`);
  document.getElementById("run-info").textContent = parts.join("; ");
  const files = document.getElementById("files");
  files.replaceChildren(el("span", { class: "muted" }, "files: "));
  for (const name of summary.files) {
    if (!/\.(html|png|csv|json|txt|geojson|kml|gpkg|tif|nc)$/.test(name)) continue;
    if (name.startsWith("markers/")) continue;
    files.appendChild(el("a", { href: "/files/" + name.split("/").map(encodeURIComponent).join("/") }, name));
  }
  const body = document.querySelector("#stage-table tbody");
  body.replaceChildren();
  for (const [stage, status] of Object.entries(summary.stages)) {
    body.appendChild(el("tr")).append(el("th", {}, stage), el("td", {}, status));
  }
}

function setupControls(summary) {
  const layers = document.getElementById("layers");
  layers.replaceChildren();
  for (const layer of summary.layers) {
    const b = el("button", { type: "button", role: "radio", "data-layer": layer, "aria-checked": "false" }, layer);
    b.addEventListener("click", () => showLayer(layer));
    layers.appendChild(b);
  }
  const toggles = { "show-trajectory": "trajectory-layer", "show-fixes": "fixes-layer", "show-targets": "targets-layer" };
  for (const [box, layer] of Object.entries(toggles)) {
    document.getElementById(box).addEventListener("change", (ev) => {
      document.getElementById(layer).style.display = ev.target.checked ? "" : "none";
    });
  }
  const map = document.getElementById("map");
  const reset = () => { setView(fullView()); resizeMarks(); };
  document.getElementById("reset-view").addEventListener("click", reset);
  map.addEventListener("dblclick", reset);
  map.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const [x, y] = svgPoint(ev);
    const f = ev.deltaY > 0 ? 1.25 : 0.8;
    const [vx, vy, vw, vh] = state.view;
    setView([x - (x - vx) * f, y - (y - vy) * f, vw * f, vh * f]);
    resizeMarks();
  }, { passive: false });
  let drag = null;
  map.addEventListener("pointerdown", (ev) => {
    if (ev.target.classList.contains("target")) return;
    drag = { x: ev.clientX, y: ev.clientY, view: state.view.slice() };
  });
  window.addEventListener("pointerup", () => { drag = null; });
  map.addEventListener("pointermove", (ev) => {
    const [x, y] = svgPoint(ev);
    const [e, n] = fromSvg(x, y);
    document.getElementById("cursor").textContent = `E ${e.toFixed(3)} m, N ${n.toFixed(3)} m`;
    if (drag) {
      const v = drag.view;
      const scale = px(1);  // mm of the view per screen pixel
      setView([v[0] - (ev.clientX - drag.x) * scale, v[1] - (ev.clientY - drag.y) * scale, v[2], v[3]]);
    }
  });
  window.addEventListener("resize", () => { fitHeight(); resizeMarks(); });
}

function svgPoint(ev) {
  const map = document.getElementById("map");
  const p = new DOMPoint(ev.clientX, ev.clientY).matrixTransform(map.getScreenCTM().inverse());
  return [p.x, p.y];
}

async function main() {
  try {
    const [summary, targets, trajectory, fixes] = await Promise.all([
      getJSON("/api/summary"), getJSON("/api/targets"), getJSON("/api/trajectory"), getJSON("/api/fixes"),
    ]);
    state.summary = summary;
    state.targets = targets.targets;
    state.extent = extentOf(summary, trajectory, state.targets);
    drawRun(summary);
    fitHeight();
    setView(fullView());
    setupControls(summary);
    drawMap(trajectory, fixes.fixes);
    drawList();
    if (summary.layers.length) {
      await showLayer(summary.layers.includes("magnitude") ? "magnitude" : summary.layers[0]);
    } else {
      document.getElementById("map-note").textContent = "No maps (maps.nc): see the imaging stage under Run.";
    }
    document.body.dataset.ready = "true";
  } catch (err) {
    document.getElementById("run-info").textContent = `cannot load the results: ${err.message}`;
    document.body.dataset.ready = "error";
  }
}

main();
