// fastvg teaching page: webcam (or image files) -> live guesses, chat with the tutor dialogue, labels.
// Chat and live predictions go over one WebSocket (/api/ws?session=ID, one dialogue per tab); the rest uses
// the HTTP API (/docs). The chat and the session id are kept in sessionStorage, so a reload keeps both.
"use strict";

const $ = (id) => document.getElementById(id);
const token = new URLSearchParams(location.search).get("token");
const PREDICTION_INTERVAL_MS = 100;   // at most 10 live predictions a second, at least 5 when the server keeps up
const LIVE_SIDE = 224;                // the encoder's input size: live frames are sent at this size
const CHAT_MAX_SIDE = 1024;           // frames sent with an utterance keep up to this resolution (what is stored)
const HOLD_INTERVAL_MS = 300;         // hold to teach: about three frames a second
const ANNOUNCE_EVERY_MS = 3000;       // the screen reader hears the live guess at most this often, when it changed
const TOAST_MS = 10000;               // how long Undo is offered
const HISTORY_KEY = "fastvg.chat", SESSION_KEY = "fastvg.session", HISTORY_MAX = 200;
// tier bounds until the server says (hello.tiers); the server also sends each prediction's tier
const DEFAULT_TIERS = { sure: 0.8, likely: 0.5, unsure: 0.3 };

// Everything the page knows; exposed as window.fastvg for debugging and the browser test.
const state = {
  source: "none", stream: null, image: null, cameraGeneration: 0, cameraError: null, deviceId: null,
  serverFrame: null, session: null,
  ws: null, wsReady: false, everConnected: false, nextId: 1, pending: new Map(),
  predictions: [], guessText: null, predictedAt: 0, predictionCount: 0, predictionTimes: [],
  labels: [], learned: 0, threshold: 5, status: null, chatsInFlight: 0, tiers: DEFAULT_TIERS,
  awaiting: null, holding: false, heldStored: 0, announced: "", announcedAt: 0, toastTimer: null, lastReply: null,
};
window.fastvg = state;

const video = $("video");
const view = $("view");
const ctx = view.getContext("2d");
// grounding (static/scene.js): click or drag on the picture to point at "this"; boxes of what a reply is about
const scene = window.FastvgScene
  ? window.FastvgScene.attach(view, { announce: (text) => { $("point-status").textContent = text; } })
  : null;
state.scene = scene;
view.addEventListener("fastvg-ask", () => $("ask-button").click());
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const spoken = (label) => label.replace(/_/g, " ");
const plural = (n, word) => `${n} ${word}${n === 1 ? "" : "s"}`;

// ------------------------------------------------------------------ the session: one dialogue per tab
function sessionId() {
  let id = null;
  try { id = sessionStorage.getItem(SESSION_KEY); } catch (e) { id = null; }
  if (!id || !/^[A-Za-z0-9_-]{8,64}$/.test(id)) {
    const bytes = new Uint8Array(16);
    crypto.getRandomValues(bytes);
    id = Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
    try { sessionStorage.setItem(SESSION_KEY, id); } catch (e) { /* private mode: this page load only */ }
  }
  return id;
}
state.session = sessionId();

// ------------------------------------------------------------------ HTTP helpers
function authHeaders(extra = {}) {
  return token ? { ...extra, "X-Fastvg-Token": token } : extra;
}

const OFFLINE = "I can't reach the fastvg server: is it still running? The page reconnects by itself.";

async function request(method, url, body, json = false) {
  const init = { method, headers: authHeaders(json ? { "Content-Type": "application/json" } : {}) };
  if (body !== undefined) init.body = json ? JSON.stringify(body) : body;
  let r;
  try { r = await fetch(url, init); } catch (e) { throw new Error(OFFLINE); }
  if (!r.ok) {
    let message = `The server answered ${r.status} ${r.statusText}.`;
    try { message = (await r.json()).message || message; } catch (e) { /* not JSON */ }
    throw new Error(message);
  }
  return r;
}

async function api(method, url, body, json = false) {
  return (await request(method, url, body, json)).json();
}

// ------------------------------------------------------------------ WebSocket
function connect() {
  const url = new URL("/api/ws", location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (token) url.searchParams.set("token", token);
  url.searchParams.set("session", state.session);
  const ws = new WebSocket(url);
  state.ws = ws;
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") {
      const reconnected = state.everConnected;
      state.wsReady = true;
      state.everConnected = true;
      state.status = msg;
      if (msg.tiers) state.tiers = msg.tiers;
      showStatus();
      listCameras();
      if (reconnected) { addMessage("note", "Connected to the server again."); refreshLabels(); }
      else {  // after a reload: the last answer again, with Yes / No when its question is still open
        const last = history.filter((m) => m.kind === "agent").pop();
        if (last) showAnswer(last.text, msg.awaiting);
      }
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
    const was = state.wsReady;
    state.wsReady = false;
    for (const w of state.pending.values()) w.reject(new Error("The connection to the server was lost; reconnecting…"));
    state.pending.clear();
    showStatus();
    if (was) addMessage("error", "The connection to the server was lost; the page reconnects by itself.");
    setTimeout(connect, 1000);
  };
}

function wsRequest(message, timeoutMs = 120000) {
  if (!state.wsReady) return Promise.reject(new Error(state.everConnected
    ? "The server is not connected right now; the page is reconnecting. Try again in a moment."
    : "Still connecting to the server; try again in a moment."));
  const id = state.nextId++;
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => { state.pending.delete(id); reject(new Error("The server did not answer in time; try again.")); }, timeoutMs);
    state.pending.set(id, {
      resolve: (m) => { clearTimeout(timer); resolve(m); },
      reject: (e) => { clearTimeout(timer); reject(e); },
    });
    state.ws.send(JSON.stringify({ ...message, id }));
  });
}

function showStatus() {
  const el = $("status");
  if (!state.wsReady) {
    el.textContent = state.everConnected ? "Reconnecting to the server…" : "Connecting to the server…";
    return;
  }
  const n = state.labels.length;
  const learning = n - state.learned;
  el.textContent = n === 0 ? "Connected · knows nothing yet"
    : `Connected · knows ${plural(state.learned, "thing")}${learning ? `, learning ${learning} more` : ""}`;
  const s = state.status;
  if (s) $("model-info").textContent = `Model: ${s.encoder} + ${s.head} head, fastvg ${s.version}.`;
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

// Another picture in the view (a camera started, an image shown): the boxes drawn and the point made were
// about the one before, so they go; a reply to an utterance sent before draws no boxes (say).
function newPicture() {
  state.cameraGeneration += 1;
  if (scene) scene.clear();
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
  if (options.length === 0) options.push(["", "no camera found"]);
  select.replaceChildren(...options.map(([value, text]) => {
    const o = document.createElement("option");
    o.value = value;
    o.textContent = text;
    return o;
  }));
  if (state.source === "server") select.value = "server";
  else if (state.deviceId) select.value = state.deviceId;
}

// The server's own camera (fastvg serve --camera): its frames are fetched for display; utterances and
// live guesses then use the server's frame instead of sending one.
async function startServerCamera() {
  stopCamera();
  state.source = "server";
  state.image = null;
  newPicture();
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
    newPicture();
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
    newPicture();
    notice(`Showing ${file.name}. Press “Restart camera” to go back to the camera.`);
  };
  img.onerror = () => notice(`${file.name} is not an image the browser can show; pick a PNG or JPEG file.`);
  img.src = url;
}

// ------------------------------------------------------------------ the overlay: the guess in the chat's words
// a fallback only: the server sends each prediction's tier; a bound of null is a tier this memory never uses
function tierOf(score) {
  const t = state.tiers;
  const at = (bound) => bound !== null && bound !== undefined && score >= bound;
  if (at(t.sure)) return "sure";
  if (at(t.likely)) return "likely";
  if (at(t.unsure)) return "unsure";
  return "unknown";
}

// [lines, tier] the overlay shows now: each line is [text, score|null]
function overlayLines() {
  const fresh = performance.now() - state.predictedAt < 2000;
  if (!state.wsReady) return [[[state.everConnected ? "Reconnecting to the server…" : "Connecting…", null]], "offline"];
  if (state.holding) return [[[`Storing pictures… ${state.heldStored}`, null]], "hold"];
  if (state.learned === 0) return [[[`Teach me: ${state.threshold} examples make a label learned`, null]], "info"];
  if (!sourceElement()) return [[["No picture: start the camera or show an image", null]], "info"];
  if (!fresh || state.predictions.length === 0) return [[["Looking…", null]], "info"];
  const best = state.predictions[0];
  const tier = best.tier || tierOf(best.score);
  if (tier === "unknown") return [[["? I don't know what this is", null]], tier];
  const lines = [[state.guessText || spoken(best.label), best.score]];
  for (const p of state.predictions.slice(1, 3)) lines.push([spoken(p.label), p.score]);
  return [lines, tier];
}

function draw() {
  const src = sourceElement();
  if (src) {
    const [el, w, h] = src;
    const width = 640;
    const height = Math.round(width * h / w);
    if (view.width !== width || view.height !== height) {
      view.width = width;
      view.height = height;
      if (scene) scene.clear();  // boxes and points are in canvas pixels of the old size
    }
    ctx.drawImage(el, 0, 0, width, height);
  } else {
    ctx.fillStyle = "#111";
    ctx.fillRect(0, 0, view.width, view.height);
  }
  if (scene) scene.draw(ctx);
  drawGuesses();
  requestAnimationFrame(draw);
}

const TIER_COLOURS = { sure: "#1f8a4c", likely: "#1565d8", unsure: "#b86e00", unknown: "#6b7280" };

function drawGuesses() {
  // sizes in CSS pixels, scaled to the canvas: legible whatever size the canvas is shown at
  // (object-fit: contain: the picture is scaled by the larger of the two ratios)
  const k = Math.max(view.width / Math.max(1, view.clientWidth || view.width),
                     view.height / Math.max(1, view.clientHeight || view.height));
  const big = Math.round(18 * k), small = Math.round(15 * k), pad = Math.round(8 * k), gap = Math.round(6 * k);
  const [lines, tier] = overlayLines();
  const fonts = lines.map((_, i) => `${i === 0 ? "600 " : ""}${i === 0 ? big : small}px system-ui, sans-serif`);
  const maxW = view.width - 2 * pad - 2 * gap;
  const texts = lines.map(([text, score], i) => {
    ctx.font = fonts[i];
    let t = score === null || i === 0 && tier === "unknown" ? text : `${text} ${score.toFixed(2)}`;
    while (ctx.measureText(t).width > maxW && t.length > 4) t = t.slice(0, -2) + "…";  // never past the box
    return t;
  });
  let boxW = 0;
  texts.forEach((t, i) => { ctx.font = fonts[i]; boxW = Math.max(boxW, ctx.measureText(t).width); });
  boxW += 2 * pad + (tier in TIER_COLOURS ? Math.round(6 * k) : 0);
  const heights = lines.map((_, i) => Math.round((i === 0 ? big : small) * 1.35));
  const boxH = heights.reduce((a, b) => a + b, 0) + 2 * pad;
  // what is drawn, for the browser test: the lines, their tier, the box and the widest line (canvas pixels)
  let widest = 0;
  texts.forEach((t, i) => { ctx.font = fonts[i]; widest = Math.max(widest, ctx.measureText(t).width); });
  state.overlay = { lines: texts, tier, box: [gap, gap, boxW, boxH], widest, canvas: [view.width, view.height],
                    fontPx: big / k };
  // an opaque dark box: white text on it is legible on any picture
  ctx.fillStyle = "rgba(17, 20, 26, 0.86)";
  ctx.fillRect(gap, gap, boxW, boxH);
  if (tier in TIER_COLOURS) { ctx.fillStyle = TIER_COLOURS[tier]; ctx.fillRect(gap, gap, Math.round(6 * k), boxH); }
  let y = gap + pad;
  texts.forEach((t, i) => {
    const [, score] = lines[i];
    if (score !== null && i > 0) {  // a bar under the other guesses shows how close they are
      ctx.fillStyle = "rgba(255,255,255,0.22)";
      ctx.fillRect(gap + pad + Math.round(6 * k), y + heights[i] - Math.round(4 * k), (boxW - 2 * pad) * score, Math.round(3 * k));
    }
    ctx.fillStyle = i === 0 ? "#fff" : "#d7dbe2";
    ctx.font = fonts[i];
    ctx.textBaseline = "top";
    ctx.fillText(t, gap + pad + (tier in TIER_COLOURS ? Math.round(6 * k) : 0), y + Math.round(2 * k));
    y += heights[i];
  });
  const times = state.predictionTimes;
  if (performance.now() - state.predictedAt < 2000 && times.length > 1) {
    const rate = (times.length - 1) / ((times[times.length - 1] - times[0]) / 1000);
    const label = `${rate.toFixed(1)} guesses/s`;
    ctx.font = `${small}px system-ui, sans-serif`;
    const w = ctx.measureText(label).width + 2 * pad;
    ctx.fillStyle = "rgba(17, 20, 26, 0.75)";
    ctx.fillRect(view.width - w - gap, view.height - small * 1.6 - gap, w, small * 1.6);
    ctx.fillStyle = "#fff";
    ctx.fillText(label, view.width - w - gap + pad, view.height - small * 1.6 - gap + small * 0.3);
  }
}

// the screen reader hears the current guess in words, at most every few seconds and only when it changes
function announceGuess() {
  const [lines, tier] = overlayLines();
  const text = tier === "unknown" ? "I don't know what this is." : lines[0][0];
  const now = performance.now();
  if (text !== state.announced && now - state.announcedAt >= ANNOUNCE_EVERY_MS) {
    state.announced = text;
    state.announcedAt = now;
    $("live-guess").textContent = `Live guess: ${text}`;
  }
}

async function predictionLoop() {
  for (;;) {
    const t0 = performance.now();
    // live guesses give way to utterances: the reply the tutor waits for comes first
    if (state.learned > 0 && state.wsReady && state.chatsInFlight === 0 && sourceElement()) {
      // live: a frame of the page's camera (not a picture it shows), recognised with its last frames of the object
      const frame = state.source === "server" ? { camera: "server" }
                                              : { image: captureFrame(LIVE_SIDE, "image/jpeg", true),
                                                  live: state.source === "camera" };
      try {
        const msg = await wsRequest({ type: "frame", ...frame }, 10000);
        state.predictions = msg.predictions;
        state.guessText = msg.text || null;
        state.predictedAt = performance.now();
        state.predictionCount += 1;
        state.predictionTimes.push(state.predictedAt);
        if (state.predictionTimes.length > 20) state.predictionTimes.shift();
      } catch (e) {
        await sleep(500);
      }
    }
    announceGuess();
    await sleep(Math.max(0, PREDICTION_INTERVAL_MS - (performance.now() - t0)));
  }
}

// ------------------------------------------------------------------ chat (kept in sessionStorage)
let history = [];

function saveHistory() {
  try { sessionStorage.setItem(HISTORY_KEY, JSON.stringify(history.slice(-HISTORY_MAX))); } catch (e) { /* full */ }
}

function addMessage(kind, text, data = {}, thumb = null, keep = true) {
  const log = $("chat-log");
  const el = document.createElement("div");
  el.className = `msg ${kind}`;
  el.textContent = text;
  for (const [k, v] of Object.entries(data)) if (v !== null && v !== undefined) el.dataset[k] = String(v);
  if (thumb) attachThumb(el, thumb);
  log.appendChild(el);
  log.scrollTop = log.scrollHeight;
  if (keep) {
    history.push({ kind, text, data });
    saveHistory();
  }
  return el;
}

function restoreHistory() {
  try { history = JSON.parse(sessionStorage.getItem(HISTORY_KEY) || "[]"); } catch (e) { history = []; }
  if (!Array.isArray(history)) history = [];
  for (const m of history) addMessage(m.kind, m.text, m.data || {}, null, false);
  if (history.length === 0) {
    addMessage("note greeting", "Hi! I learn the names of things from you. Show me an object with the camera " +
               "(or press “Show an image…”), type its name and press “This is a …”, or hold “Hold to teach” " +
               "while you move it. Five examples make a name learned; then ask me “What is this?”.");
  }
}

function attachThumb(el, thumb) {
  const img = document.createElement("img");
  img.src = thumb;
  img.alt = "the picture this is about";
  el.appendChild(img);
}

function speak(text) {
  if (!$("speak").checked || !window.speechSynthesis) return;
  window.speechSynthesis.cancel();
  window.speechSynthesis.speak(new SpeechSynthesisUtterance(text));
}

// the latest answer sits under the camera, with Yes / No when it is a question
function showAnswer(text, awaiting) {
  state.awaiting = awaiting || null;
  $("answer-text").textContent = text;
  const question = awaiting === "confirm" || awaiting === "forget_all";
  $("answer-actions").hidden = !question;
  for (const b of document.querySelectorAll("#chat-log .choices")) b.remove();
  if (question) {
    const last = $("chat-log").lastElementChild;
    if (last) {
      const box = document.createElement("div");
      box.className = "choices";
      for (const word of ["Yes", "No"]) {
        const b = document.createElement("button");
        b.type = "button";
        b.textContent = word;
        b.setAttribute("aria-label", `${word}: answer “${text}”`);
        b.onclick = () => say({ text: word.toLowerCase() }, word, false);
        box.appendChild(b);
      }
      last.appendChild(box);
    }
  }
  if (awaiting === "label") $("teach-label").focus();
}

// Size (w, h) of the frame an utterance sends: captureFrame(maxSide)'s, or the server camera's frame.
function frameSize(maxSide) {
  const src = sourceElement();
  if (!src) return [0, 0];
  const [, w, h] = src;
  if (state.source === "server") return [w, h];
  const scale = Math.min(1, maxSide / Math.max(w, h));
  return [Math.max(1, Math.round(w * scale)), Math.max(1, Math.round(h * scale))];
}

// The frame a reply refers to is captured here, when the utterance is sent. point: whether the utterance
// takes the pointing (what "this" is); the Yes / No / Undo buttons answer the last reply and leave it for
// the next question.
async function say(payload, shown, point = true) {
  const image = state.source === "server" ? null : captureFrame(CHAT_MAX_SIDE, "image/png");
  const [fw, fh] = frameSize(CHAT_MAX_SIDE);
  const generation = state.cameraGeneration;
  const pointing = scene && fw && point ? scene.takePointing(fw, fh) : {};  // {} or {x, y} or {box}, in its pixels
  const thumb = captureFrame(96, "image/jpeg");
  const userEl = shown ? addMessage("user", shown) : null;
  state.chatsInFlight += 1;
  try {
    const where = state.source === "server" ? { camera: "server" } : { image, live: state.source === "camera" };
    const msg = await wsRequest({ type: "chat", ...payload, ...where, ...pointing });
    const r = msg.reply;
    state.lastReply = r;
    if (scene && fw && generation === state.cameraGeneration) scene.showReply(r, fw, fh);  // still that picture
    // the frame is shown with the utterance it was about (teaching or asking), not with "yes" or "help"
    const about = (r.intent === "teach" || r.intent === "ask") ? thumb : null;
    if (!userEl) addMessage("user", msg.utterance, {}, about);
    else if (about) attachThumb(userEl, about);
    addMessage("agent", r.text, { intent: r.intent, label: r.label, confidence: r.confidence, actions: r.actions.join(" ") });
    showAnswer(r.text, r.awaiting);
    speak(r.text);
    if (r.undo) offerUndo(undoWording(r), r.undo);
    if (r.actions.length) await refreshLabels();
    return r;
  } catch (e) {
    addMessage("error", e.message);
    return null;
  } finally {
    state.chatsInFlight -= 1;
  }
}

function undoWording(r) {
  if (r.actions.includes("forget_all")) return "Forgot everything.";
  if (r.actions.includes("forget")) return `Forgot ${spoken(r.label || "the label")}.`;
  return `Removed the last example${r.label ? ` of ${spoken(r.label)}` : ""}.`;
}

// ------------------------------------------------------------------ hold to teach: a burst while held
async function holdTeach() {
  const label = $("teach-label").value.trim();
  if (!label) {
    addMessage("error", "Type the name of the thing first, then hold the button.");
    $("teach-label").focus();
    return;
  }
  if (state.holding) return;
  state.holding = true;
  state.heldStored = 0;
  const button = $("hold-button");
  button.classList.add("holding");
  button.setAttribute("aria-pressed", "true");
  button.textContent = "Storing… release to stop";
  let last = null, failed = null;
  const thumb = captureFrame(96, "image/jpeg");
  state.chatsInFlight += 1;
  try {
    while (state.holding) {
      const t0 = performance.now();
      const where = state.source === "server" ? { camera: "server" } : { image: captureFrame(CHAT_MAX_SIDE, "image/png") };
      try {
        const msg = await wsRequest({ type: "chat", teach: label, ...where });
        last = msg;
        if (msg.reply.actions.includes("store")) state.heldStored += 1;
        else { failed = msg.reply.text; break; }
      } catch (e) { failed = e.message; break; }
      await sleep(Math.max(0, HOLD_INTERVAL_MS - (performance.now() - t0)));
    }
  } finally {
    state.chatsInFlight -= 1;
    state.holding = false;
    button.classList.remove("holding");
    button.setAttribute("aria-pressed", "false");
    button.textContent = "Hold to teach";
  }
  if (last) {
    addMessage("user", `${last.utterance} (held: ${plural(state.heldStored, "picture")})`, {}, thumb);
    addMessage("agent", last.reply.text, { intent: "teach", label: last.reply.label, held: state.heldStored,
                                           actions: last.reply.actions.join(" ") });
    addMessage("note", `Stored ${plural(state.heldStored, "picture")} of ${spoken(last.reply.label || label)} while ` +
               "the button was held.");
    showAnswer(last.reply.text, null);
    speak(last.reply.text);
    await refreshLabels();
  }
  if (failed) addMessage("error", failed);
}

function stopHold() { state.holding = false; }

// ------------------------------------------------------------------ teaching from files and folders
function labelOfPath(path, fallback) {
  const parts = path.split("/").filter(Boolean);
  return parts.length >= 2 ? parts[parts.length - 2] : fallback;
}

// items: [{file, label}] -> each stored under its label over POST /api/examples; one summary in the chat
async function teachFiles(items) {
  const images = items.filter((it) => it.file.type.startsWith("image/") || /\.(png|jpe?g|gif|bmp|webp)$/i.test(it.file.name));
  const skipped = items.length - images.length;
  if (images.length === 0) { addMessage("error", "None of those files is an image; use PNG or JPEG files."); return; }
  const missing = images.filter((it) => !it.label);
  if (missing.length) {
    addMessage("error", "Type the name of the thing first (or drop a folder named after it), then add the files.");
    $("teach-label").focus();
    return;
  }
  addMessage("note", `Adding ${plural(images.length, "image")}…`);
  const per = new Map();
  const refused = [];
  for (const it of images) {
    const form = new FormData();
    form.append("image", it.file, it.file.name);
    form.append("label", it.label);
    try {
      const out = await api("POST", "/api/examples", form);
      per.set(out.label, (per.get(out.label) || 0) + 1);
    } catch (e) {
      refused.push(`${it.file.name}: ${e.message}`);
      if (e.message === OFFLINE) break;
    }
  }
  const parts = [...per].map(([l, n]) => `${spoken(l)} ${n}`);
  const total = [...per.values()].reduce((a, b) => a + b, 0);
  addMessage("note", `Added ${plural(total, "image")}${parts.length ? ` (${parts.join(", ")})` : ""}` +
             `${refused.length ? `; ${refused.length} refused` : ""}${skipped ? `; ${skipped} not images` : ""}.`);
  for (const r of refused.slice(0, 3)) addMessage("error", r);
  await refreshLabels();
}

function filesWithLabels(fileList) {
  const typed = $("teach-label").value.trim();
  return Array.from(fileList, (file) => ({ file, label: labelOfPath(file.webkitRelativePath || file.name, typed) }));
}

// every file under dropped entries (folders walked), with the path it had in the drop
async function droppedFiles(dataTransfer) {
  const entries = Array.from(dataTransfer.items || []).map((i) => i.webkitGetAsEntry && i.webkitGetAsEntry()).filter(Boolean);
  if (entries.length === 0) return Array.from(dataTransfer.files || [], (f) => [f, f.name]);
  const out = [];
  const walk = async (entry, path) => {
    if (entry.isFile) {
      const file = await new Promise((res, rej) => entry.file(res, rej));
      out.push([file, path + entry.name]);
    } else if (entry.isDirectory) {
      const reader = entry.createReader();
      for (;;) {
        const batch = await new Promise((res, rej) => reader.readEntries(res, rej));
        if (batch.length === 0) break;
        for (const e of batch) await walk(e, `${path}${entry.name}/`);
      }
    }
  };
  for (const e of entries) await walk(e, "");
  return out;
}

// ------------------------------------------------------------------ labels
function card(l) {
  const li = document.createElement("li");
  li.className = "card";
  li.dataset.label = l.label;
  const img = document.createElement("img");
  img.src = l.thumbnail;
  img.alt = `an example of ${l.name}`;
  const name = document.createElement("div");
  name.className = "name";
  name.textContent = l.name;
  const count = document.createElement("div");
  count.className = "count";
  count.textContent = plural(l.count, "example");
  const badge = document.createElement("div");
  badge.className = `badge ${l.learned ? "learned" : "learning"}`;
  badge.textContent = l.learned ? "learned" : `learning ${l.count}/${state.threshold}`;
  const actions = document.createElement("div");
  actions.className = "actions";
  const button = (text, aria, fn) => {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = text;
    b.setAttribute("aria-label", aria);
    b.onclick = fn;
    actions.appendChild(b);
  };
  button("Examples", `Examples of ${l.name}`, () => showExamples(l.label));
  button("Rename", `Rename ${l.name}`, () => renameLabel(l));
  button("Forget", `Forget ${l.name}`, () => forgetLabel(l));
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
    $("examples-title").textContent = `${spoken(label)}: ${plural(data.count, "example")}`;
    $("examples").replaceChildren(...data.examples.map((ex, i) => {
      const div = document.createElement("div");
      div.className = "example";
      const img = document.createElement("img");
      img.src = ex.image_url;
      img.alt = `example ${i + 1} of ${spoken(label)}`;
      const rm = document.createElement("button");
      rm.type = "button";
      rm.textContent = "×";
      rm.setAttribute("aria-label", `Remove example ${i + 1} of ${spoken(label)}`);
      rm.onclick = async () => {
        try {
          const out = await api("DELETE", `/api/examples/${ex.id}`);
          addMessage("note", `Removed an example of ${spoken(label)}; ${plural(out.count, "example")} left.`);
          if (out.undo) offerUndo(`Removed an example of ${spoken(label)}.`, out.undo);
          await refreshLabels();
          if (out.count > 0) await showExamples(label); else $("examples-box").hidden = true;
        } catch (e) { addMessage("error", e.message); }
      };
      div.append(img, rm);
      return div;
    }));
    $("examples-box").hidden = false;
    $("examples-title").focus();
  } catch (e) {
    addMessage("error", e.message);
  }
}

async function renameLabel(l) {
  const name = window.prompt(`New name for ${l.name}:`, l.name);
  if (!name || name.trim() === l.name) return;
  try {
    const out = await api("PATCH", `/api/labels/${encodeURIComponent(l.label)}`, { label: name }, true);
    addMessage("note", `Renamed ${l.name} to ${spoken(out.label)} (${plural(out.moved, "example")}).`);
    if ($("teach-label").value.trim() === l.name || $("teach-label").value.trim() === l.label) {
      $("teach-label").value = spoken(out.label);
    }
    $("examples-box").hidden = true;
  } catch (e) { addMessage("error", e.message); }
  await refreshLabels();
}

async function forgetLabel(l) {
  try {
    const out = await api("DELETE", `/api/labels/${encodeURIComponent(l.label)}`);
    addMessage("note", `Forgot ${l.name} (${plural(out.removed, "example")}).`);
    if (out.undo) offerUndo(`Forgot ${l.name}.`, out.undo);
  } catch (e) { addMessage("error", e.message); }
  $("examples-box").hidden = true;
  await refreshLabels();
}

// ------------------------------------------------------------------ undo toast
function offerUndo(text, undoToken) {
  const toast = $("toast");
  $("toast-text").textContent = `${text} `;
  toast.dataset.token = undoToken;
  toast.hidden = false;
  clearTimeout(state.toastTimer);
  state.toastTimer = setTimeout(hideToast, TOAST_MS);
}

function hideToast() {
  $("toast").hidden = true;
  delete $("toast").dataset.token;
}

async function undoRemoval() {
  const undoToken = $("toast").dataset.token;
  hideToast();
  if (!undoToken) return;
  try {
    const out = await api("POST", `/api/undo/${encodeURIComponent(undoToken)}`);
    addMessage("note", `Undone: ${plural(out.restored, "example")} of ${out.labels.map(spoken).join(", ")} put back.`);
  } catch (e) { addMessage("error", e.message); }
  await refreshLabels();
}

// ------------------------------------------------------------------ export and import
async function download(url, name, what) {
  addMessage("note", `Preparing ${what}…`);
  try {
    const r = await request("GET", url);
    const blob = await r.blob();
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = name;
    document.body.appendChild(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 60000);
    addMessage("note", `Saved ${what} as ${name} (${(blob.size / 2 ** 20).toFixed(1)} MB).`);
  } catch (e) { addMessage("error", e.message); }
}

async function importZip(file) {
  const form = new FormData();
  form.append("archive", file);
  addMessage("note", `Importing ${file.name}…`);
  try {
    const out = await api("POST", "/api/import", form);
    const refused = out.refused.length ? `, ${out.refused.length} refused` : "";
    addMessage("note", `Imported ${plural(out.added, "example")} from ${file.name} (${out.skipped_duplicates} already known${refused}).`);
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
$("undo-button").addEventListener("click", () => say({ text: "undo" }, "undo", false));
$("yes-button").addEventListener("click", () => say({ text: "yes" }, "Yes", false));
$("no-button").addEventListener("click", () => say({ text: "no" }, "No", false));
$("chat-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const text = $("chat-input").value.trim();
  if (!text) return;
  $("chat-input").value = "";
  say({ text }, text);
});
const hold = $("hold-button");
hold.setAttribute("aria-pressed", "false");
hold.addEventListener("pointerdown", (ev) => { ev.preventDefault(); hold.setPointerCapture?.(ev.pointerId); holdTeach(); });
for (const type of ["pointerup", "pointercancel", "lostpointercapture"]) hold.addEventListener(type, stopHold);
hold.addEventListener("keydown", (ev) => {
  if (ev.key !== " " && ev.key !== "Enter") return;
  ev.preventDefault();
  if (!ev.repeat) holdTeach();
});
hold.addEventListener("keyup", (ev) => { if (ev.key === " " || ev.key === "Enter") stopHold(); });
hold.addEventListener("blur", stopHold);
hold.addEventListener("contextmenu", (ev) => ev.preventDefault());  // a long press on a phone is a hold, not a menu
$("camera-select").addEventListener("change", (ev) => startCamera(ev.target.value || null));
$("camera-restart").addEventListener("click", () => startCamera($("camera-select").value || null));
$("image-button").addEventListener("click", () => $("image-file").click());
$("image-file").addEventListener("change", (ev) => { if (ev.target.files[0]) showImageFile(ev.target.files[0]); ev.target.value = ""; });
$("add-files-button").addEventListener("click", () => $("add-files").click());
$("add-files").addEventListener("change", (ev) => { const items = filesWithLabels(ev.target.files); ev.target.value = ""; if (items.length) teachFiles(items); });
$("add-folder-button").addEventListener("click", () => $("add-folder").click());
$("add-folder").addEventListener("change", (ev) => { const items = filesWithLabels(ev.target.files); ev.target.value = ""; if (items.length) teachFiles(items); });
$("import-button").addEventListener("click", () => $("import-file").click());
$("import-file").addEventListener("change", (ev) => { if (ev.target.files[0]) importZip(ev.target.files[0]); ev.target.value = ""; });
$("export").addEventListener("click", () => download("/api/export", "fastvg-memory.zip", "the images (a zip)"));
$("export-model").addEventListener("click", () => download("/api/model/export", "fastvg-model.zip",
                                                            "the model (ONNX, labels and an example)"));
$("examples-close").addEventListener("click", () => { $("examples-box").hidden = true; });
$("toast-undo").addEventListener("click", undoRemoval);
$("toast-close").addEventListener("click", hideToast);

const box = $("view-box");
box.addEventListener("dragover", (ev) => { ev.preventDefault(); box.classList.add("dragging"); $("drop-hint").hidden = false; });
box.addEventListener("dragleave", () => { box.classList.remove("dragging"); $("drop-hint").hidden = true; });
box.addEventListener("drop", async (ev) => {
  ev.preventDefault();
  box.classList.remove("dragging");
  $("drop-hint").hidden = true;
  const typed = $("teach-label").value.trim();
  const files = await droppedFiles(ev.dataTransfer);
  teachFiles(files.map(([file, path]) => ({ file, label: labelOfPath(path, typed) })));
});

const footer = document.querySelector("footer");
const info = document.createElement("span");
info.id = "model-info";
footer.append(" ", info);

restoreHistory();
connect();
refreshLabels();
startCamera(null);
requestAnimationFrame(draw);
predictionLoop();
