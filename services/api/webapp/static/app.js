// The mocaplabel web app: sign in with an API key, the clinic's trials, session upload, review and
// correction of one trial. Every request carries the key; every asset comes from this server.
import { View3D, markerColour } from "/app/static/view3d.js";

const KEY = "mocaplabel.apiKey";
const $ = (id) => document.getElementById(id);
const state = { view: null, review: null, trialId: null, playing: false, pollTimer: null, files: [] };

// -- API ----------------------------------------------------------------------------------------------
function key() { return sessionStorage.getItem(KEY) || ""; }

class ApiError extends Error {
  constructor(status, problem) {
    super(problem.detail || problem.title || `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
  }
}

async function api(path, options = {}) {
  const headers = { Authorization: `Bearer ${key()}`, ...(options.headers || {}) };
  let body = options.body;
  if (options.json !== undefined) {
    headers["Content-Type"] = "application/json";
    body = JSON.stringify(options.json);
  }
  const r = await fetch(path, { method: options.method || "GET", headers, body });
  if (r.status === 401 && path !== "/v1/trials?limit=1") { signOut("Your key was refused; sign in again."); }
  if (!r.ok) {
    let problem = {};
    try { problem = await r.json(); } catch { /* not JSON */ }
    throw new ApiError(r.status, problem);
  }
  return options.raw ? r : r.json();
}

function toast(text, kind = "info") {
  const t = $("toast");
  t.textContent = text;
  t.className = `toast ${kind}`;
  t.hidden = false;
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => { t.hidden = true; }, 4000);
}

// -- routing ------------------------------------------------------------------------------------------
function show(page) {
  for (const p of document.querySelectorAll(".page")) p.hidden = p.id !== `page-${page}`;
  $("nav").hidden = page === "signin";
}

function route() {
  stopPlaying();
  clearInterval(state.pollTimer);
  if (!key()) { show("signin"); $("api-key").focus(); return; }
  const m = location.hash.match(/^#\/trial\/([0-9a-f-]{36})$/);
  if (m) { openReview(m[1]); return; }
  show("trials");
  if (!$("motion").options.length) loadMotions();
  loadTrials();
  state.pollTimer = setInterval(loadTrials, 2000);
}

function signOut(message) {
  sessionStorage.removeItem(KEY);
  location.hash = "#/signin";
  route();
  if (message) { const e = $("signin-error"); e.textContent = message; e.hidden = false; }
}

$("signin-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const k = $("api-key").value.trim();
  sessionStorage.setItem(KEY, k);
  try {
    await api("/v1/trials?limit=1");
    $("signin-error").hidden = true;
    $("api-key").value = "";
    location.hash = "#/trials";
    route();
  } catch (err) {
    sessionStorage.removeItem(KEY);
    const e = $("signin-error");
    e.textContent = err.status === 401 ? "This API key is unknown or revoked." : `Cannot sign in: ${err.message}`;
    e.hidden = false;
  }
});
$("sign-out").addEventListener("click", () => signOut());
window.addEventListener("hashchange", route);

// -- trial list ---------------------------------------------------------------------------------------
const STATUS_TEXT = { uploaded: "queued", labelling: "labelling", labelled: "to review", failed: "failed" };

function badge(t) {
  if (t.verified) return `<span class="badge ok">verified${t.corrected ? " · corrected" : ""}</span>`;
  if (t.status === "labelled" && t.corrected) return `<span class="badge warn">corrected</span>`;
  const cls = { failed: "bad", labelled: "todo", labelling: "busy", uploaded: "busy" }[t.status] || "";
  return `<span class="badge ${cls}">${STATUS_TEXT[t.status] || t.status}</span>`;
}

function esc(s) {
  return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}

function coverageCell(c) {
  if (c === null || c === undefined) return '<span class="muted">–</span>';
  const pct = (100 * c).toFixed(1);
  const cls = c < 0.8 ? "bad" : c < 0.95 ? "warn" : "ok";
  return `<div class="meter ${cls}" title="${pct}% of marker samples labelled"><i style="width:${pct}%"></i></div><span class="mono">${pct}%</span>`;
}

async function loadTrials() {
  const params = new URLSearchParams();
  for (const [id, name] of [["filter-q", "q"], ["filter-subject", "subject"], ["filter-session", "session"], ["filter-status", "status"]]) {
    const v = $(id).value.trim();
    if (v) params.set(name, v);
  }
  let data;
  try { data = await api(`/v1/trials?${params}`); } catch (err) { if (err.status !== 401) toast(err.message, "bad"); return; }
  const rows = data.trials.map((t) => `<tr data-id="${t.id}" class="${t.status === "labelled" ? "open" : ""}">
      <td class="file">${esc(t.file)}</td><td>${esc(t.subject || "–")}</td><td>${esc(t.session || "–")}</td>
      <td class="mono">${t.uploaded_at ? new Date(t.uploaded_at).toLocaleString() : ""}</td>
      <td class="mono">${t.n_frames ?? ""}</td><td class="cov">${coverageCell(t.coverage)}</td><td>${badge(t)}</td></tr>`);
  $("trials").querySelector("tbody").innerHTML = rows.join("");
  $("trials-empty").hidden = data.trials.length > 0;
  updateUploadRows(data.trials);
}

$("trials").addEventListener("click", (ev) => {
  const tr = ev.target.closest("tr[data-id]");
  if (tr && tr.classList.contains("open")) location.hash = `#/trial/${tr.dataset.id}`;
});
for (const id of ["filter-q", "filter-subject", "filter-session", "filter-status"]) {
  $(id).addEventListener("input", () => { clearTimeout(loadTrials.t); loadTrials.t = setTimeout(loadTrials, 200); });
}

// -- upload -------------------------------------------------------------------------------------------
async function loadMotions() {
  try {
    const motions = await api("/v1/models");
    const list = Array.isArray(motions) ? motions : motions.motions || [];
    $("motion").innerHTML = list.map((m) => `<option value="${esc(m.motion)}">${esc(m.motion)}</option>`).join("")
      || '<option value="gait">gait</option>';
  } catch { $("motion").innerHTML = '<option value="gait">gait</option>'; }
}

function addFiles(files, folder) {
  for (const f of files) {
    if (!/\.(c3d|trc)$/i.test(f.name)) { toast(`${f.name} is not a C3D or TRC file; skipped`, "warn"); continue; }
    state.files.push({ file: f, status: "ready", progress: 0 });
  }
  if (folder && !$("session-name").value) $("session-name").value = folder;
  if (!$("session-name").value) $("session-name").value = new Date().toISOString().slice(0, 10);
  renderUploads();
}

function renderUploads() {
  $("upload-list").innerHTML = state.files.map((u, i) => `<li data-i="${i}" data-job="${u.job || ""}" class="${u.status}">
      <span class="file">${esc(u.file.name)}</span>
      <progress max="1" value="${u.progress}"></progress>
      <span class="state">${esc(u.text || u.status)}</span></li>`).join("");
  $("upload-button").disabled = !state.files.some((u) => u.status === "ready");
}

function updateUploadRows(trials) {
  let changed = false;
  for (const u of state.files) {
    if (!u.trial) continue;
    const t = trials.find((x) => x.id === u.trial);
    if (!t) continue;
    const text = t.status === "labelled" ? `labelled · ${(100 * t.coverage).toFixed(1)}% coverage`
      : t.status === "failed" ? "labelling failed" : `labelling ${(100 * t.progress).toFixed(0)}%`;
    if (text !== u.text) { u.text = text; u.status = t.status === "labelled" ? "done" : t.status; changed = true; }
  }
  if (changed) renderUploads();
}

function uploadOne(u, session, motion) {
  // XMLHttpRequest, not fetch: only it reports upload progress
  return new Promise((resolve) => {
    const form = new FormData();
    form.append("motion", motion);
    form.append("session", session);
    form.append("file", u.file, u.file.name);
    const xhr = new XMLHttpRequest();
    xhr.open("POST", "/v1/trials");
    xhr.setRequestHeader("Authorization", `Bearer ${key()}`);
    xhr.upload.onprogress = (e) => { if (e.lengthComputable) { u.progress = e.loaded / e.total; u.text = `uploading ${(100 * u.progress).toFixed(0)}%`; renderUploads(); } };
    xhr.onload = () => {
      let body = {};
      try { body = JSON.parse(xhr.responseText); } catch { /* empty */ }
      if (xhr.status === 202) {
        u.progress = 1; u.status = "queued"; u.text = "queued for labelling"; u.job = body.id;
        u.trial = (body.links && body.links.trial || "").split("/").pop();
      } else { u.status = "failed"; u.text = body.detail || `refused (HTTP ${xhr.status})`; }
      renderUploads();
      resolve();
    };
    xhr.onerror = () => { u.status = "failed"; u.text = "network error"; renderUploads(); resolve(); };
    u.status = "uploading"; u.text = "uploading 0%"; renderUploads();
    xhr.send(form);
  });
}

$("upload-button").addEventListener("click", async () => {
  const session = $("session-name").value.trim();
  const motion = $("motion").value || "gait";
  const todo = state.files.filter((u) => u.status === "ready");
  await Promise.all(todo.map((u) => uploadOne(u, session, motion)));
  loadTrials();
});
$("file-input").addEventListener("change", (ev) => { addFiles([...ev.target.files]); ev.target.value = ""; });

const drop = $("drop-zone");
drop.addEventListener("dragover", (ev) => { ev.preventDefault(); drop.classList.add("over"); });
drop.addEventListener("dragleave", () => drop.classList.remove("over"));
drop.addEventListener("drop", async (ev) => {
  ev.preventDefault();
  drop.classList.remove("over");
  const files = [];
  let folder = "";
  const items = [...(ev.dataTransfer.items || [])].map((i) => i.webkitGetAsEntry && i.webkitGetAsEntry()).filter(Boolean);
  if (items.length && items.some((e) => e.isDirectory)) {
    for (const entry of items) {
      if (entry.isDirectory) { folder = folder || entry.name; files.push(...(await readFolder(entry))); }
      else files.push(await new Promise((res) => entry.file(res)));
    }
  } else files.push(...ev.dataTransfer.files);
  addFiles(files, folder);
});
drop.addEventListener("keydown", (ev) => { if (ev.key === "Enter" || ev.key === " ") $("file-input").click(); });

async function readFolder(dir) {
  const reader = dir.createReader();
  const out = [];
  for (;;) {
    const batch = await new Promise((res, rej) => reader.readEntries(res, rej));
    if (!batch.length) return out;
    for (const e of batch) if (e.isFile) out.push(await new Promise((res) => e.file(res)));
  }
}

// -- review -------------------------------------------------------------------------------------------
function decode(b64, Type) {
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Type(bytes.buffer);
}

// where the time to the first picture goes (read by benchmarks/bench_webapp.py)
const timings = (window.mocaplabelTimings = { appStart: performance.now() });

async function fetchReview(id) {
  timings.fetchStart = performance.now();
  const pre = window.mocaplabelPrefetch;
  window.mocaplabelPrefetch = null;
  let r;
  const early = pre && pre.id === id ? await pre.response.catch(() => null) : null;
  if (early && early.ok) {
    timings.prefetched = true;
    r = await early.json();
  } else {
    r = await api(`/v1/trials/${id}/review`);
  }
  timings.fetched = performance.now();
  r.points = decode(r.points, Float32Array);
  r.confidence = decode(r.confidence, Float32Array);
  r.manual = decode(r.manual, Uint8Array);
  timings.decoded = performance.now();
  return r;
}

async function openReview(id) {
  show("review");
  state.trialId = id;
  $("review-title").textContent = "Loading trial…";
  let r;
  try { r = await fetchReview(id); } catch (err) { $("review-title").textContent = "Trial unavailable"; $("review-facts").textContent = err.message; return; }
  state.review = r;
  const frame = state.view ? Math.min(state.view.frame, r.n_frames - 1) : 0;
  if (state.view && state.view.trialId === id) state.view.setData(r);
  else {
    state.view = new View3D($("view3d"), r);
    state.view.trialId = id;
    state.view.follow = $("follow").checked;
    $("names").checked = state.view.names;
    window.mocaplabelView = state.view;
  }
  renderReviewText(r);
  $("scrub").max = String(r.n_frames - 1);
  setFrame(frame);
  document.body.dataset.reviewReady = id;
  document.body.dataset.reviewReadyMs = performance.now().toFixed(1);  // since navigation start
  requestAnimationFrame(() => renderTimeline(r));
}

function renderReviewText(r) {
  $("review-title").textContent = r.file || r.trial.id;
  const dur = r.rate ? `${(r.n_frames / r.rate).toFixed(2)} s at ${r.rate} Hz` : "";
  const facts = [r.subject && `subject ${r.subject}`, `${r.n_frames} frames`, dur, `${r.markers.length} markers`,
    `coverage ${(100 * r.overall.coverage).toFixed(1)}%`, r.trial.model_version && `model ${r.trial.motion} v${r.trial.model_version}`].filter(Boolean);
  $("review-facts").textContent = facts.join(" · ");
  const st = $("review-status");
  st.textContent = r.trial.verified ? "verified" : r.corrections.length ? "corrected, not verified" : "to review";
  st.className = `badge ${r.trial.verified ? "ok" : r.corrections.length ? "warn" : "todo"}`;
  $("verify").textContent = r.trial.verified ? "Verified ✓" : "Mark verified";
  $("dl-c3d").textContent = r.links.corrected_c3d ? "Download corrected C3D" : "Download labelled C3D";
  $("dl-trc").textContent = r.links.corrected_trc ? "Download corrected TRC" : "Download labelled TRC";
  // the labeller's reasons, plain sentences (a list since the coverage explanation; a string before)
  const ex = typeof r.explanation === "string" ? [r.explanation] : Array.isArray(r.explanation) ? r.explanation : [];
  $("explanation").hidden = !ex.length;
  $("explanation").innerHTML = ex.length
    ? `<strong>Why coverage is low</strong><ul>${ex.map((s) => `<li>${esc(String(s))}</li>`).join("")}</ul>` : "";
  const channelOptions = (withExtras) => {
    const o = r.markers.map((m) => `<option value="${esc(m)}">${esc(m)}</option>`);
    if (withExtras) for (let k = 0; k < r.n_channels - r.markers.length; k++) o.push(`<option value="*${k}">*${k} (unlabelled)</option>`);
    return o.join("");
  };
  const keep = [$("c-marker").value, $("c-other").value];
  $("c-marker").innerHTML = channelOptions(false);
  $("c-other").innerHTML = channelOptions(true);
  if (keep[0]) $("c-marker").value = keep[0];
  if (keep[1]) $("c-other").value = keep[1];
  else if (r.markers.length > 1) $("c-other").value = r.markers[1];
  $("c-first").max = $("c-last").max = String(r.n_frames - 1);
  $("corrections").innerHTML = r.corrections.map((c) => `<li>${describe(c)}</li>`).join("");
  $("c-count").textContent = r.corrections.length ? `(${r.corrections.length})` : "(none)";
  // a corrected C3D the clinic verified with is the trial now: listed after the corrections made before it
  const files = r.corrected_files || [];
  const byFile = files.length > 0;
  const last = files[files.length - 1];
  $("corrected-file").hidden = !byFile;
  if (byFile) {
    $("corrected-file").textContent = `Verified with the corrected file ${last.file} (${last.at.slice(0, 16).replace("T", " ")} UTC`
      + `, after ${last.after} correction${last.after === 1 ? "" : "s"} here): its labels are the trial's. `
      + "Correct that file and verify again with it to change them.";
  }
  $("c-undo").disabled = !r.corrections.length || byFile;
  for (const el of $("correct-form").elements) el.disabled = byFile;
  $("markers").querySelector("tbody").innerHTML = r.per_marker.map((m, i) => `<tr data-i="${i}">
      <td><i class="swatch" style="background:${markerColour(i, r.markers.length)}"></i></td><td class="mono">${esc(m.marker)}</td>
      <td class="${m.coverage < 0.9 ? "warn" : ""}">${(100 * m.coverage).toFixed(1)}%</td>
      <td class="${(m.mean_confidence ?? 0) < r.low_confidence ? "warn" : ""}">${m.mean_confidence === null ? "–" : m.mean_confidence.toFixed(2)}</td>
      <td class="here mono"></td></tr>`).join("");
  onOpChange();
}

$("markers").addEventListener("click", (ev) => {
  const tr = ev.target.closest("tr[data-i]");
  if (!tr || !state.review) return;
  $("c-marker").value = state.review.markers[Number(tr.dataset.i)];
  state.view.selected = new Set([$("c-marker").value, $("c-other").value].map((v) => channelIndex(v)));
  state.view.render();
});

function describe(c) {
  const range = `frames ${c.frames[0]}–${c.frames[1]}`;
  if (c.op === "swap") return `swap <b>${esc(c.marker)}</b> ⇄ <b>${esc(c.other)}</b>, ${range}`;
  if (c.op === "assign") return `<b>${esc(c.marker)}</b> ← point of <b>${esc(c.other)}</b>, ${range}`;
  return `clear <b>${esc(c.marker)}</b>, ${range}`;
}

let controlsAt = 0;
function setFrame(t) {
  const r = state.review;
  if (!r) return;
  state.view.setFrame(t);
  const f = state.view.frame;
  moveCursor(f);
  // while playing, the slider and the frame number (a layout and a repaint each) follow at 10 Hz
  const now = performance.now();
  if (state.playing && now - controlsAt < 100) return;
  controlsAt = now;
  $("scrub").value = String(f);
  const time = r.rate ? ` · ${(f / r.rate).toFixed(2)} s` : "";
  $("frame-label").textContent = `frame ${f} / ${r.n_frames - 1}${time}`;
  if (!state.playing) updateHere(f);
}

function updateHere(f) {
  const r = state.review;
  const n = r.markers.length;
  const cells = $("markers").querySelectorAll("td.here");
  cells.forEach((td, i) => {
    const c = r.confidence[f * n + i];
    td.textContent = Number.isNaN(c) ? "–" : c.toFixed(2);
    td.className = `here mono ${Number.isNaN(c) ? "gap" : r.manual[f * n + i] ? "manual" : c < r.low_confidence ? "warn" : ""}`;
  });
}

// Playback: one requestAnimationFrame loop, the frame from the elapsed time (so a slow machine drops
// frames instead of slowing the motion down), the 3D view redrawn in place.
function play() {
  const r = state.review;
  if (!r) return;
  state.playing = true;
  $("play").textContent = "❚❚ Pause";
  const speed = Number($("speed").value) || 1;
  const rate = r.rate || 100;
  const start = performance.now();
  const from = state.view.frame >= r.n_frames - 1 ? 0 : state.view.frame;
  const stats = (window.mocaplabelPlayback = { frames: 0, start, from });
  const tick = (now) => {
    if (!state.playing) return;
    const t = from + Math.floor(((now - start) / 1000) * rate * speed);
    setFrame(t % r.n_frames);
    stats.frames++;
    stats.elapsed = now - start;
    state.raf = requestAnimationFrame(tick);
  };
  state.raf = requestAnimationFrame(tick);
}

function stopPlaying() {
  if (!state.playing) return;
  state.playing = false;
  cancelAnimationFrame(state.raf);
  $("play").textContent = "▶ Play";
  if (state.review) setFrame(state.view.frame);
}

$("names").addEventListener("change", (ev) => { if (state.view) { state.view.names = ev.target.checked; state.view.render(); } });
$("follow").addEventListener("change", (ev) => { if (state.view) { state.view.follow = ev.target.checked; state.view.setFrame(state.view.frame); } });
$("play").addEventListener("click", () => (state.playing ? stopPlaying() : play()));
$("scrub").addEventListener("input", (ev) => { stopPlaying(); setFrame(Number(ev.target.value)); });
$("step-back").addEventListener("click", () => { stopPlaying(); setFrame(state.view.frame - 1); });
$("step-fwd").addEventListener("click", () => { stopPlaying(); setFrame(state.view.frame + 1); });
document.addEventListener("keydown", (ev) => {
  if ($("page-review").hidden || ev.target.closest("input, select, textarea")) return;
  if (ev.key === " ") { ev.preventDefault(); state.playing ? stopPlaying() : play(); }
  if (ev.key === "ArrowLeft") { stopPlaying(); setFrame(state.view.frame - 1); }
  if (ev.key === "ArrowRight") { stopPlaying(); setFrame(state.view.frame + 1); }
});
window.addEventListener("resize", () => state.view && !$("page-review").hidden && state.view.resize());

// picking: click a point to take it as the marker to correct, shift-click for the other one
let downAt = null;
$("view3d").addEventListener("pointerdown", (ev) => { downAt = [ev.offsetX, ev.offsetY]; });
$("view3d").addEventListener("pointerup", (ev) => {
  if (!downAt || Math.hypot(ev.offsetX - downAt[0], ev.offsetY - downAt[1]) > 4) return;
  const c = state.view.pick(ev.offsetX, ev.offsetY);
  if (c < 0) return;
  const r = state.review;
  const name = c < r.markers.length ? r.markers[c] : `*${c - r.markers.length}`;
  if (ev.shiftKey || c >= r.markers.length) $("c-other").value = name;
  else $("c-marker").value = name;
  state.view.selected = new Set([$("c-marker").value, $("c-other").value].map((v) => channelIndex(v)));
  state.view.render();
});

function channelIndex(name) {
  const r = state.review;
  return name.startsWith("*") ? r.markers.length + Number(name.slice(1)) : r.markers.indexOf(name);
}

// -- timeline (plotly.js): confidence per marker and frame, grey where unlabelled -----------------------
const TL_MARGIN = { l: 64, r: 16, t: 8, b: 34 };

// plotly.js is large (4.6 MB): fetched once the 3D view is up, so it never delays the first picture
let plotlyLoading = null;
function loadPlotly() {
  if (window.Plotly) return Promise.resolve();
  plotlyLoading = plotlyLoading || new Promise((resolve, reject) => {
    const s = document.createElement("script");
    s.src = "/app/vendor/plotly.min.js";
    s.onload = resolve;
    s.onerror = () => { plotlyLoading = null; reject(new Error("plotly.js did not load")); };
    document.head.appendChild(s);
  });
  return plotlyLoading;
}

async function renderTimeline(r) {
  try { await loadPlotly(); } catch (e) { toast(e.message, "bad"); return; }
  const n = r.markers.length;
  const T = r.n_frames;
  const z = r.markers.map((_, i) => {
    const row = new Array(T);
    for (let t = 0; t < T; t++) { const c = r.confidence[t * n + i]; row[t] = Number.isNaN(c) ? null : c; }
    return row;
  });
  const el = $("timeline");
  const h = Math.max(180, Math.min(14 * n, 560) + TL_MARGIN.t + TL_MARGIN.b);
  el.style.height = `${h}px`;
  Plotly.react(el, [{
    type: "heatmap", z, y: r.markers, zmin: 0, zmax: 1, colorscale: "Viridis", hoverongaps: false,
    colorbar: { title: { text: "confidence", side: "right" }, thickness: 10, len: 0.9 },
    hovertemplate: "%{y} · frame %{x}<br>confidence %{z:.2f}<extra></extra>",
  }], {
    margin: TL_MARGIN, height: h, plot_bgcolor: "#f4d6d6", paper_bgcolor: "rgba(0,0,0,0)",
    xaxis: { title: { text: "frame (pink: not labelled)", standoff: 4 }, range: [-0.5, T - 0.5], fixedrange: true },
    yaxis: { autorange: "reversed", tickfont: { size: 10, family: "ui-monospace, monospace" }, fixedrange: true, dtick: n <= 40 ? 1 : undefined },
    font: { family: "system-ui, sans-serif", size: 11 },
  }, { displayModeBar: false, responsive: true }).then(() => {
    document.body.dataset.timelineReady = state.trialId;
    if (!el.dataset.bound) {
      el.on("plotly_click", (d) => { if (d.points.length) { stopPlaying(); setFrame(d.points[0].x); } });
      el.dataset.bound = "1";
    }
    el.appendChild($("timeline-cursor"));
    moveCursor(state.view.frame);
  });
}

function moveCursor(f) {
  const el = $("timeline");
  const r = state.review;
  if (!r || !el._fullLayout) return;
  const xa = el._fullLayout.xaxis;
  const cur = $("timeline-cursor");
  cur.style.transform = `translateX(${(xa._offset + xa.l2p(f)).toFixed(1)}px)`;  // compositor only
  cur.style.top = `${TL_MARGIN.t}px`;
  cur.style.height = `${el._fullLayout.height - TL_MARGIN.t - TL_MARGIN.b}px`;
}

// -- corrections --------------------------------------------------------------------------------------
function onOpChange() {
  const op = document.querySelector('input[name="op"]:checked').value;
  $("c-other-label").hidden = op === "clear";
  $("c-other-label").firstChild.textContent = op === "swap" ? "with " : "takes the point of ";
}
for (const el of document.querySelectorAll('input[name="op"]')) el.addEventListener("change", onOpChange);
$("c-from-here").addEventListener("click", () => { $("c-first").value = String(state.view.frame); });
$("c-to-here").addEventListener("click", () => { $("c-last").value = String(state.view.frame); });
$("c-all").addEventListener("click", () => { $("c-first").value = "0"; $("c-last").value = String(state.review.n_frames - 1); });

$("correct-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const op = document.querySelector('input[name="op"]:checked').value;
  const c = { op, marker: $("c-marker").value, frames: [Number($("c-first").value), Number($("c-last").value)] };
  if (op !== "clear") c.other = $("c-other").value;
  const err = $("correct-error");
  err.hidden = true;
  try {
    await api(`/v1/trials/${state.trialId}/corrections`, { method: "POST", json: { corrections: [c], base: state.review.corrections.length } });
    toast("Correction applied", "ok");
    await openReview(state.trialId);
  } catch (e) { err.textContent = e.message; err.hidden = false; }
});

$("c-undo").addEventListener("click", async () => {
  try {
    await api(`/v1/trials/${state.trialId}/corrections/last?base=${state.review.corrections.length}`, { method: "DELETE" });
    toast("Last correction undone");
    await openReview(state.trialId);
  } catch (e) { toast(e.message, "bad"); }
});

$("verify").addEventListener("click", async () => {
  try {
    await api(`/v1/trials/${state.trialId}/verify`, { method: "POST", json: { corrections: [], base: state.review.corrections.length } });
    toast("Trial verified: it joins the retraining set", "ok");
    await openReview(state.trialId);
  } catch (e) { toast(e.message, "bad"); }
});

async function download(path, name) {
  try {
    const r = await api(path, { raw: true });
    const url = URL.createObjectURL(await r.blob());
    const a = document.createElement("a");
    a.href = url;
    a.download = name;
    document.body.appendChild(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  } catch (e) { toast(e.message, "bad"); }
}

$("dl-c3d").addEventListener("click", () => {
  const r = state.review;
  const stem = (r.file || r.trial.id).replace(/\.(c3d|trc)$/i, "");
  if (r.links.corrected_c3d) download(r.links.corrected_c3d, `${stem}.corrected.c3d`);
  else download(r.links.labelled_c3d, `${stem}.labelled.c3d`);
});
$("dl-trc").addEventListener("click", () => {
  const r = state.review;
  const stem = (r.file || r.trial.id).replace(/\.(c3d|trc)$/i, "");
  if (r.links.corrected_trc) download(r.links.corrected_trc, `${stem}.corrected.trc`);
  else download(r.links.labelled_trc, `${stem}.labelled.trc`);
});
$("dl-json").addEventListener("click", () => {
  const r = state.review;
  download(r.links.report, `${(r.file || r.trial.id).replace(/\.(c3d|trc)$/i, "")}.report.json`);
});

route();
