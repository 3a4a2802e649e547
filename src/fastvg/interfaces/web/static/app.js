// fastvg teaching page: webcam (or an image file) -> live guesses, chat with the tutor dialogue, labels.
// Chat and live predictions go over one WebSocket (/api/ws); the rest uses the HTTP API (/docs).
"use strict";

const $ = (id) => document.getElementById(id);
const token = new URLSearchParams(location.search).get("token");
const PREDICTION_INTERVAL_MS = 100;   // at most 10 live predictions a second, at least 5 when the server keeps up
const LIVE_SIDE = 224;                // the encoder's input size: live frames are sent at this size
const CHAT_MAX_SIDE = 1024;           // frames sent with an utterance keep up to this resolution (what is stored)

// Everything the page knows; exposed as window.fastvg for debugging and the browser test.
const state = {
  source: "none", stream: null, image: null, cameraGeneration: 0, cameraError: null, deviceId: null,
  serverFrame: null,
  ws: null, wsReady: false, nextId: 1, pending: new Map(),
  predictions: [], predictedAt: 0, predictionCount: 0, predictionTimes: [],
  labels: [], learned: 0, threshold: 5, status: null, chatsInFlight: 0,
};
window.fastvg = state;

const video = $("video");
const view = $("view");
const ctx = view.getContext("2d");
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// ------------------------------------------------------------------ HTTP helpers
function authHeaders(extra = {}) {
  return token ? { ...extra, "X-Fastvg-Token": token } : extra;
}

async function api(method, url, body, json = false) {
  const init = { method, headers: authHeaders(json ? { "Content-Type": "application/json" } : {}) };
  if (body !== undefined) init.body = json ? JSON.stringify(body) : body;
  const r = await fetch(url, init);
  let data = null;
  try { data = await r.json(); } catch (e) { data = { message: `${r.status} ${r.statusText}` }; }
  if (!r.ok) throw new Error(data.message || `${r.status} ${r.statusText}`);
  return data;
}

// ------------------------------------------------------------------ WebSocket
function connect() {
  const url = new URL("/api/ws", location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (token) url.searchParams.set("token", token);
  const ws = new WebSocket(url);
  state.ws = ws;
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") {
      state.wsReady = true;
      state.status = msg;
      showStatus();
      listCameras();
      if (msg.camera && state.source === "none" && state.cameraError) startServerCamera();
      return;
    }
    const waiter = state.pending.get(msg.id);
    if (!waiter) return;
    state.pending.delete(msg.id);
    if (msg.type === "error") waiter.reject(new Error(msg.message));
    else waiter.resolve(msg);
  };
  ws.onclose = () => {
    state.wsReady = false;
    for (const w of state.pending.values()) w.reject(new Error("The connection to the server was lost; reconnecting."));
    state.pending.clear();
    $("status").textContent = "disconnected: reconnecting…";
    setTimeout(connect, 1000);
  };
}

function wsRequest(message, timeoutMs = 120000) {
  if (!state.wsReady) return Promise.reject(new Error("Not connected to the server yet; try again in a moment."));
  const id = state.nextId++;
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => { state.pending.delete(id); reject(new Error("The server did not answer in time.")); }, timeoutMs);
    state.pending.set(id, {
      resolve: (m) => { clearTimeout(timer); resolve(m); },
      reject: (e) => { clearTimeout(timer); reject(e); },
    });
    state.ws.send(JSON.stringify({ ...message, id }));
  });
}

function showStatus() {
  const s = state.status;
  const n = state.labels.length;
  $("status").textContent = s ? `${s.encoder} + ${s.head} · ${n} label${n === 1 ? "" : "s"}, ${state.learned} learned` : "";
}

// ------------------------------------------------------------------ the picture: camera or image file
function sourceElement() {
  if (state.source === "camera" && video.videoWidth > 0) return [video, video.videoWidth, video.videoHeight];
  if (state.source === "image" && state.image) return [state.image, state.image.naturalWidth, state.image.naturalHeight];
  if (state.source === "server" && state.serverFrame) return [state.serverFrame, state.serverFrame.width, state.serverFrame.height];
  return null;
}

function captureFrame(maxSide, type, square = false) {
  const src = sourceElement();
  if (!src) return null;
  const [el, w, h] = src;
  const scale = Math.min(1, maxSide / Math.max(w, h));
  const c = document.createElement("canvas");
  c.width = square ? maxSide : Math.max(1, Math.round(w * scale));
  c.height = square ? maxSide : Math.max(1, Math.round(h * scale));
  c.getContext("2d").drawImage(el, 0, 0, c.width, c.height);
  return c.toDataURL(type, 0.95);
}

function notice(text) {
  const el = $("camera-notice");
  el.textContent = text || "";
  el.hidden = !text;
}

function stopCamera() {
  if (state.stream) for (const t of state.stream.getTracks()) t.stop();
  state.stream = null;
  video.srcObject = null;
}

async function listCameras() {
  const select = $("camera-select");
  let cams = [];
  try { cams = (await navigator.mediaDevices.enumerateDevices()).filter((d) => d.kind === "videoinput"); } catch (e) { cams = []; }
  const options = cams.map((d, i) => [d.deviceId, d.label || `camera ${i + 1}`]);
  if (state.status && state.status.camera) options.push(["server", `server camera: ${state.status.camera}`]);
  select.replaceChildren(...options.map(([value, text]) => {
    const o = document.createElement("option");
    o.value = value;
    o.textContent = text;
    return o;
  }));
  if (state.source === "server") select.value = "server";
  else if (state.deviceId) select.value = state.deviceId;
  select.disabled = options.length === 0;
}

// The server's own camera (fastvg serve --camera): its frames are fetched for display; utterances and
// live guesses then use the server's frame instead of sending one.
async function startServerCamera() {
  stopCamera();
  state.source = "server";
  state.image = null;
  state.cameraGeneration += 1;
  notice(`Showing the server's camera (${state.status.camera}).`);
  const generation = state.cameraGeneration;
  while (state.source === "server" && state.cameraGeneration === generation) {
    try {
      const r = await fetch("/api/camera/frame", { headers: authHeaders() });
      if (r.ok) state.serverFrame = await createImageBitmap(await r.blob());
    } catch (e) { /* the next try shows the next frame */ }
    await sleep(PREDICTION_INTERVAL_MS);
  }
}

async function startCamera(deviceId) {
  if (deviceId === "server") return startServerCamera();
  stopCamera();
  if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
    state.cameraError = "unavailable";
    notice("This browser gives the page no camera here (open it at http://127.0.0.1:PORT/ or over https). " +
           "Use “Show an image…” to show image files instead.");
    return;
  }
  const video_c = deviceId ? { deviceId: { exact: deviceId }, width: { ideal: 640 }, height: { ideal: 480 } }
                           : { width: { ideal: 640 }, height: { ideal: 480 } };
  try {
    const stream = await navigator.mediaDevices.getUserMedia({ video: video_c, audio: false });
    video.srcObject = stream;
    await video.play();
    while (video.readyState < 2 || video.videoWidth === 0) await sleep(20);
    state.stream = stream;
    state.source = "camera";
    state.image = null;
    state.cameraError = null;
    state.deviceId = stream.getVideoTracks()[0].getSettings().deviceId || deviceId || null;
    state.cameraGeneration += 1;
    notice("");
    await listCameras();
  } catch (e) {
    state.cameraError = `${e.name}: ${e.message}`;
    if (state.source === "camera") state.source = "none";
    notice(`No camera (${e.name}). Allow the camera in the browser, plug one in and press “Restart camera”, ` +
           "or use “Show an image…” to show image files instead.");
    await listCameras();
    if (state.status && state.status.camera && state.source === "none") startServerCamera();
  }
}

function showImageFile(file) {
  const url = URL.createObjectURL(file);
  const img = new Image();
  img.onload = () => {
    stopCamera();
    if (state.image) URL.revokeObjectURL(state.image.src);
    state.image = img;
    state.source = "image";
    notice(`Showing ${file.name}. Press “Restart camera” to go back to the camera.`);
  };
  img.onerror = () => notice(`${file.name} is not an image the browser can show; pick a PNG or JPEG file.`);
  img.src = url;
}

// ------------------------------------------------------------------ drawing: the picture and the guesses
function draw() {
  const src = sourceElement();
  if (src) {
    const [el, w, h] = src;
    const width = 640;
    const height = Math.round(width * h / w);
    if (view.width !== width || view.height !== height) { view.width = width; view.height = height; }
    ctx.drawImage(el, 0, 0, width, height);
  } else {
    ctx.fillStyle = "#111";
    ctx.fillRect(0, 0, view.width, view.height);
  }
  drawGuesses();
  requestAnimationFrame(draw);
}

function drawGuesses() {
  ctx.font = "16px system-ui, sans-serif";
  const fresh = performance.now() - state.predictedAt < 2000;
  let lines;
  if (state.learned === 0) lines = [[`teach me: ${state.threshold} examples make a label learned`, null]];
  else if (!sourceElement()) lines = [["no picture: start the camera or show an image", null]];
  else if (!fresh || state.predictions.length === 0) lines = [["looking…", null]];
  else lines = state.predictions.slice(0, 3).map((p) => [p.label.replace(/_/g, " "), p.score]);
  const boxW = 260, lineH = 24, boxH = lines.length * lineH + 12;
  ctx.fillStyle = "rgba(0,0,0,0.55)";
  ctx.fillRect(8, 8, boxW, boxH);
  lines.forEach(([text, score], i) => {
    const y = 8 + 6 + i * lineH;
    if (score !== null) {
      ctx.fillStyle = i === 0 ? "rgba(23,105,224,0.9)" : "rgba(255,255,255,0.25)";
      ctx.fillRect(12, y + 2, (boxW - 8) * score, lineH - 4);
    }
    ctx.fillStyle = "#fff";
    ctx.font = `${i === 0 ? "bold " : ""}16px system-ui, sans-serif`;
    ctx.fillText(score === null ? text : `${text}  ${score.toFixed(2)}`, 16, y + 17);
  });
  const times = state.predictionTimes;
  if (fresh && times.length > 1) {
    const rate = (times.length - 1) / ((times[times.length - 1] - times[0]) / 1000);
    ctx.fillStyle = "rgba(255,255,255,0.8)";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(`${rate.toFixed(1)} guesses/s`, view.width - 100, view.height - 10);
  }
}

async function predictionLoop() {
  for (;;) {
    const t0 = performance.now();
    // live guesses give way to utterances: the reply the tutor waits for comes first
    if (state.learned > 0 && state.wsReady && state.chatsInFlight === 0 && sourceElement()) {
      const frame = state.source === "server" ? { camera: "server" }
                                              : { image: captureFrame(LIVE_SIDE, "image/jpeg", true) };
      try {
        const msg = await wsRequest({ type: "frame", ...frame }, 10000);
        state.predictions = msg.predictions;
        state.predictedAt = performance.now();
        state.predictionCount += 1;
        state.predictionTimes.push(state.predictedAt);
        if (state.predictionTimes.length > 20) state.predictionTimes.shift();
      } catch (e) {
        await sleep(500);
      }
    }
    await sleep(Math.max(0, PREDICTION_INTERVAL_MS - (performance.now() - t0)));
  }
}

// ------------------------------------------------------------------ chat
function addMessage(kind, text, data = {}, thumb = null) {
  const log = $("chat-log");
  const el = document.createElement("div");
  el.className = `msg ${kind}`;
  el.textContent = text;
  for (const [k, v] of Object.entries(data)) if (v !== null && v !== undefined) el.dataset[k] = String(v);
  if (thumb) attachThumb(el, thumb);
  log.appendChild(el);
  log.scrollTop = log.scrollHeight;
  return el;
}

function attachThumb(el, thumb) {
  const img = document.createElement("img");
  img.src = thumb;
  img.alt = "the frame this is about";
  el.appendChild(img);
}

function speak(text) {
  if (!$("speak").checked || !window.speechSynthesis) return;
  window.speechSynthesis.cancel();
  window.speechSynthesis.speak(new SpeechSynthesisUtterance(text));
}

// The frame a reply refers to is captured here, when the utterance is sent.
async function say(payload, shown) {
  const image = state.source === "server" ? null : captureFrame(CHAT_MAX_SIDE, "image/png");
  const thumb = captureFrame(96, "image/jpeg");
  const userEl = shown ? addMessage("user", shown) : null;
  state.chatsInFlight += 1;
  try {
    const where = state.source === "server" ? { camera: "server" } : { image };
    const msg = await wsRequest({ type: "chat", ...payload, ...where });
    const r = msg.reply;
    // the frame is shown with the utterance it was about (teaching or asking), not with "yes" or "help"
    const about = (r.intent === "teach" || r.intent === "ask") ? thumb : null;
    if (!userEl) addMessage("user", msg.utterance, {}, about);
    else if (about) attachThumb(userEl, about);
    addMessage("agent", r.text, { intent: r.intent, label: r.label, confidence: r.confidence, actions: r.actions.join(" ") });
    speak(r.text);
    if (r.actions.length) await refreshLabels();
  } catch (e) {
    addMessage("error", e.message);
  } finally {
    state.chatsInFlight -= 1;
  }
}

// ------------------------------------------------------------------ labels
function card(l) {
  const li = document.createElement("li");
  li.className = "card";
  li.dataset.label = l.label;
  const img = document.createElement("img");
  img.src = l.thumbnail;
  img.alt = l.name;
  const name = document.createElement("div");
  name.className = "name";
  name.textContent = l.name;
  const count = document.createElement("div");
  count.className = "count";
  count.textContent = `${l.count} example${l.count === 1 ? "" : "s"}`;
  const badge = document.createElement("div");
  badge.className = `badge ${l.learned ? "learned" : "learning"}`;
  badge.textContent = l.learned ? "learned" : `learning ${l.count}/${state.threshold}`;
  const actions = document.createElement("div");
  actions.className = "actions";
  const button = (text, fn) => {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = text;
    b.onclick = fn;
    actions.appendChild(b);
  };
  button("Examples", () => showExamples(l.label));
  button("Rename", () => renameLabel(l));
  button("Forget", () => forgetLabel(l));
  li.append(img, name, count, badge, actions);
  return li;
}

async function refreshLabels() {
  try {
    const data = await api("GET", "/api/labels");
    state.labels = data.labels;
    state.threshold = data.threshold;
    state.learned = data.labels.filter((l) => l.learned).length;
    $("labels").replaceChildren(...data.labels.map(card));
    $("labels-empty").hidden = data.labels.length > 0;
    showStatus();
  } catch (e) {
    addMessage("error", e.message);
  }
}

async function showExamples(label) {
  try {
    const data = await api("GET", `/api/labels/${encodeURIComponent(label)}/examples`);
    $("examples-title").textContent = `${label.replace(/_/g, " ")}: ${data.count} example${data.count === 1 ? "" : "s"}`;
    $("examples").replaceChildren(...data.examples.map((ex) => {
      const div = document.createElement("div");
      div.className = "example";
      const img = document.createElement("img");
      img.src = ex.image_url;
      img.alt = `example ${ex.id}`;
      const rm = document.createElement("button");
      rm.type = "button";
      rm.textContent = "×";
      rm.title = "remove this example";
      rm.onclick = async () => {
        try {
          const out = await api("DELETE", `/api/examples/${ex.id}`);
          await refreshLabels();
          if (out.count > 0) await showExamples(label); else $("examples-box").hidden = true;
        } catch (e) { addMessage("error", e.message); }
      };
      div.append(img, rm);
      return div;
    }));
    $("examples-box").hidden = false;
  } catch (e) {
    addMessage("error", e.message);
  }
}

async function renameLabel(l) {
  const name = window.prompt(`New name for ${l.name}:`, l.name);
  if (!name || name.trim() === l.name) return;
  try {
    await api("PATCH", `/api/labels/${encodeURIComponent(l.label)}`, { label: name }, true);
  } catch (e) { addMessage("error", e.message); }
  await refreshLabels();
}

async function forgetLabel(l) {
  if (!window.confirm(`Forget ${l.name} and its ${l.count} example${l.count === 1 ? "" : "s"}?`)) return;
  try {
    await api("DELETE", `/api/labels/${encodeURIComponent(l.label)}`);
  } catch (e) { addMessage("error", e.message); }
  $("examples-box").hidden = true;
  await refreshLabels();
}

async function importZip(file) {
  const form = new FormData();
  form.append("archive", file);
  addMessage("note", `Importing ${file.name}…`);
  try {
    const out = await api("POST", "/api/import", form);
    const refused = out.refused.length ? `, ${out.refused.length} refused` : "";
    addMessage("note", `Imported ${out.added} examples (${out.skipped_duplicates} already known${refused}).`);
  } catch (e) { addMessage("error", e.message); }
  await refreshLabels();
}

// ------------------------------------------------------------------ wiring
$("teach-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const label = $("teach-label").value.trim();
  if (label) say({ teach: label }, null);
});
$("ask-button").addEventListener("click", () => say({ text: "What is this?" }, "What is this?"));
$("undo-button").addEventListener("click", () => say({ text: "undo" }, "undo"));
$("chat-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const text = $("chat-input").value.trim();
  if (!text) return;
  $("chat-input").value = "";
  say({ text }, text);
});
$("camera-select").addEventListener("change", (ev) => startCamera(ev.target.value));
$("camera-restart").addEventListener("click", () => startCamera($("camera-select").value || null));
$("image-file").addEventListener("change", (ev) => { if (ev.target.files[0]) showImageFile(ev.target.files[0]); ev.target.value = ""; });
$("import-file").addEventListener("change", (ev) => { if (ev.target.files[0]) importZip(ev.target.files[0]); ev.target.value = ""; });
$("examples-close").addEventListener("click", () => { $("examples-box").hidden = true; });
if (token) $("export").href = `/api/export?token=${encodeURIComponent(token)}`;

connect();
refreshLabels();
startCamera(null);
requestAnimationFrame(draw);
predictionLoop();
