// Farhand operator page: the thin shim between the browser and the wasm client.
// It owns the I/O the wasm cannot: the WebSocket, the WebXR session and its frame loop,
// Web Speech, the DOM. All decisions (handshake, resume, backoff, hand frames, transcripts,
// calibration, the scene) are made in Rust (client-wasm); this file only moves data.
//
// Page API: window.farhand.say(text), .status(), .enterXR(mode), .exitXR(), and with
// ?emulate=quest3 also .emulator (the IWER XRDevice).

import init, { Client } from './pkg/farhand_client.js';

const params = new URLSearchParams(location.search);
const token = params.get('token') || '';
// What the page itself could not do (speech, a replay file, XR, the game); shown beside the
// client's own error, never overwritten by it.
let pageError = '';
const robotId = params.get('robot') || 'sim-1';
const startMode = params.get('mode') || 'desktop';
const emulate = params.get('emulate');
const $ = (id) => document.getElementById(id);
const now = () => performance.now();

const JOINTS = [
  'wrist', 'thumb-metacarpal', 'thumb-phalanx-proximal', 'thumb-phalanx-distal', 'thumb-tip',
  'index-finger-metacarpal', 'index-finger-phalanx-proximal', 'index-finger-phalanx-intermediate',
  'index-finger-phalanx-distal', 'index-finger-tip',
  'middle-finger-metacarpal', 'middle-finger-phalanx-proximal', 'middle-finger-phalanx-intermediate',
  'middle-finger-phalanx-distal', 'middle-finger-tip',
  'ring-finger-metacarpal', 'ring-finger-phalanx-proximal', 'ring-finger-phalanx-intermediate',
  'ring-finger-phalanx-distal', 'ring-finger-tip',
  'pinky-finger-metacarpal', 'pinky-finger-phalanx-proximal', 'pinky-finger-phalanx-intermediate',
  'pinky-finger-phalanx-distal', 'pinky-finger-tip',
];

let emulator = null;
if (emulate === 'quest3') {
  // IWER emulates a Quest 3 with hand tracking; force-install over Chromium's native navigator.xr.
  const iwer = await import('./vendor/iwer.module.js');
  emulator = new iwer.XRDevice(iwer.metaQuest3);
  emulator.stereoEnabled = true;
  emulator.primaryInputMode = 'hand';
  emulator.installRuntime({ forceInstall: true });
}

const canvas = $('scene');
function fitCanvas() {
  const dpr = Math.min(window.devicePixelRatio || 1, 2);
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
  const h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
}
fitCanvas();
// The WebGL2 context must be XR-compatible before wgpu adopts it.
const gl = canvas.getContext('webgl2', { xrCompatible: true, antialias: false, alpha: true, premultipliedAlpha: true });
if (!gl) throw new Error('WebGL2 is not available');

await init();
const client = await Client.create(canvas, JSON.stringify({ token, robot: robotId, name: 'operator', mode: 'desktop', both_hands: params.get('hands') === 'both' }), now());
console.info(`farhand client on ${client.adapter()}`);

// ---- connection: the socket is I/O only; Link (Rust) decides when to open and what to send.
let ws = null;
// The token goes in the session's hello, not the URL: a wrong one is then answered with a
// bye the page shows (a refused upgrade looks like any failed connection to a page).
const wsUrl = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws/operator`;
// Sockets in a row that closed without opening (the server down or unreachable).
let failedOpens = 0;
function flush() {
  if (!ws || ws.readyState !== WebSocket.OPEN) return;
  // What the socket has not passed on of earlier sends (read before this flush's, which
  // count until the browser hands them over): a backlog means the uplink is too narrow.
  client.set_send_backlog(ws.bufferedAmount);
  for (let b = client.poll_transmit(); b !== undefined; b = client.poll_transmit()) ws.send(b);
}
function pump() {
  client.tick(now());
  for (let why = client.take_close_request(); why !== undefined; why = client.take_close_request()) {
    if (ws) {
      const s = ws;
      ws = null;
      s.onclose = null;
      // the reason is already cut to the 123 bytes a close frame holds
      try { s.close(1000, why); } catch (e) { try { s.close(); } catch (_) { /* closed */ } }
    }
  }
  if (!ws && client.wants_socket(now())) {
    const s = new WebSocket(wsUrl);
    s.binaryType = 'arraybuffer';
    s.onopen = () => { s.everOpened = true; failedOpens = 0; client.on_open(now()); flush(); };
    s.onmessage = (ev) => {
      if (ev.data instanceof ArrayBuffer) {
        client.on_bytes(now(), new Uint8Array(ev.data));
        // Answers (the claim after the welcome) go out at once, acks when the session's
        // ack timer fires, not on the next 100 ms pump (which would inflate the RTT).
        flush();
        armTimer();
      }
    };
    s.onclose = () => {
      if (!s.everOpened) failedOpens += 1;
      if (ws === s) { ws = null; client.on_close(now()); }
    };
    s.onerror = () => {};
    ws = s;
  }
  flush();
  armTimer();
}
setInterval(pump, 100);
// The page's own lateness: a busy page (slow rendering) runs timers and handles acks late,
// which raises the RTT without any queue in the path; the client discounts it before it
// takes a high RTT for a narrow uplink.
let lagProbeAt = now();
setInterval(() => {
  const t = now();
  client.set_page_lag(t, t - lagProbeAt - 100);
  lagProbeAt = t;
}, 100);
// One timer at the link's next deadline (acks, retransmissions), besides the 100 ms pump.
let timer = null;
let timerAt = Infinity;
function armTimer() {
  const t = client.next_timer();
  if (t === undefined || t >= timerAt) return;
  clearTimeout(timer);
  timerAt = t;
  timer = setTimeout(() => { timerAt = Infinity; pump(); }, Math.max(0, t - now()));
}
// Leaving the page releases the robot at once (instead of after the server's resume grace).
window.addEventListener('pagehide', () => {
  client.goodbye(now());
  flush();
  if (ws) { ws.onclose = null; ws.close(1000, 'page closed'); ws = null; }
});

// ---- transcripts: speech, the text box and farhand.say share one path.
function transcript(text, final, source, confidence = 1) {
  try {
    client.say(now(), JSON.stringify({ text, final, source, confidence }));
    flush();
    return true;
  } catch (e) {
    return false;
  }
}
$('say-form').addEventListener('submit', (ev) => {
  ev.preventDefault();
  const t = $('say-text').value;
  if (transcript(t, true, 'typed')) $('say-text').value = '';
});
const SR = window.SpeechRecognition || window.webkitSpeechRecognition;
if (SR) {
  let rec = null;
  $('mic').hidden = false;
  $('mic').addEventListener('click', () => {
    if (rec) { rec.stop(); return; }
    rec = new SR();
    rec.continuous = true;
    rec.interimResults = true;
    rec.onresult = (ev) => {
      if (pageError.startsWith('speech:')) pageError = '';
      for (let i = ev.resultIndex; i < ev.results.length; i++) {
        const r = ev.results[i];
        transcript(r[0].transcript, r.isFinal, 'speech', r[0].confidence || 0);
      }
    };
    rec.onerror = (ev) => { pageError = `speech: ${ev.error} (use the text box)`; };
    rec.onend = () => { rec = null; $('mic').classList.remove('on'); };
    rec.start();
    $('mic').classList.add('on');
  });
}

// ---- desktop input
let dragging = null;
canvas.addEventListener('pointerdown', (ev) => { dragging = { x: ev.clientX, y: ev.clientY }; canvas.setPointerCapture(ev.pointerId); canvas.focus(); });
canvas.addEventListener('pointerup', (ev) => { dragging = null; canvas.releasePointerCapture(ev.pointerId); });
canvas.addEventListener('pointermove', (ev) => {
  if (ev.shiftKey) {
    const r = canvas.getBoundingClientRect();
    client.mouse_hand(ev.clientX - r.left, ev.clientY - r.top, r.width, r.height);
  } else if (dragging) {
    client.drag(ev.clientX - dragging.x, ev.clientY - dragging.y);
    dragging = { x: ev.clientX, y: ev.clientY };
  }
});
canvas.addEventListener('wheel', (ev) => { ev.preventDefault(); client.wheel(ev.deltaY); }, { passive: false });
const typing = () => document.activeElement && document.activeElement.tagName === 'INPUT';
window.addEventListener('keydown', (ev) => { if (!typing() && client.key(ev.code, true)) ev.preventDefault(); });
window.addEventListener('keyup', (ev) => { if (!typing()) client.key(ev.code, false); });
$('drive').addEventListener('click', () => { client.set_driving(!JSON.parse(client.status()).driving); });
$('calibrate').addEventListener('click', () => client.calibrate());
$('record').addEventListener('click', () => { client.calibrate_record(now()); flush(); });
$('replay').addEventListener('change', async (ev) => {
  const f = ev.target.files[0];
  if (!f) return;
  pageError = '';
  try { client.replay(now(), await f.text()); } catch (e) { pageError = `replay: ${e}`; }
  ev.target.value = '';
});

// ---- frame loops: desktop (window rAF) and XR (session rAF), one renderer.
let xr = null; // { session, space, layer, frames, views, viewports }
let desktopFrames = 0;
function desktopLoop() {
  if (xr) return;
  fitCanvas();
  pump();
  try { client.render_desktop(canvas.width, canvas.height); desktopFrames++; } catch (e) { console.warn(String(e)); }
  requestAnimationFrame(desktopLoop);
}

function jointArray(frame, hand, space) {
  const out = new Float32Array(25 * 8);
  for (let i = 0; i < 25; i++) {
    const joint = hand.get(JOINTS[i]);
    const pose = joint && frame.getJointPose(joint, space);
    if (!pose) return new Float32Array(0);
    const p = pose.transform.position, q = pose.transform.orientation;
    out.set([p.x, p.y, p.z, q.x, q.y, q.z, q.w, pose.radius || 0.01], i * 8);
  }
  return out;
}

function xrLoop(t, frame) {
  if (!xr) return;
  const { session, space, layer } = xr;
  session.requestAnimationFrame(xrLoop);
  const pose = frame.getViewerPose(space);
  if (!pose) return;
  const w = layer.framebufferWidth, h = layer.framebufferHeight;
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  const views = new Float32Array(pose.views.length * 36);
  const viewports = [];
  pose.views.forEach((v, i) => {
    const vp = layer.getViewport(v);
    viewports.push([vp.x, vp.y, vp.width, vp.height]);
    views.set([vp.x, vp.y, vp.width, vp.height], i * 36);
    views.set(v.projectionMatrix, i * 36 + 4);
    views.set(v.transform.inverse.matrix, i * 36 + 20);
  });
  let left = new Float32Array(0), right = new Float32Array(0);
  for (const src of session.inputSources) {
    if (!src.hand) continue;
    const a = jointArray(frame, src.hand, space);
    if (src.handedness === 'left') left = a; else if (src.handedness === 'right') right = a;
  }
  pump();
  try {
    client.xr_frame(now(), w, h, views, left, right);
    xr.frames++;
    xr.views = pose.views.length;
    xr.viewports = viewports;
  } catch (e) { console.warn(String(e)); return; }
  flush();
  // A real headset gives an opaque framebuffer: copy the canvas image into it. (Under IWER
  // and inline sessions the framebuffer is null and the canvas itself is shown.)
  if (layer.framebuffer) {
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, null);
    gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, layer.framebuffer);
    gl.blitFramebuffer(0, 0, w, h, 0, 0, w, h, gl.COLOR_BUFFER_BIT, gl.NEAREST);
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, null);
    gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
  }
}

async function enterXR(mode) {
  if (xr) return true;
  if (!navigator.xr) throw new Error('WebXR is not available');
  if (!(await navigator.xr.isSessionSupported(mode))) throw new Error(`${mode} is not supported`);
  const session = await navigator.xr.requestSession(mode, {
    requiredFeatures: ['hand-tracking'],
    optionalFeatures: ['local-floor'],
  });
  let space;
  try { space = await session.requestReferenceSpace('local-floor'); } catch { space = await session.requestReferenceSpace('local'); }
  await gl.makeXRCompatible();
  const layer = new XRWebGLLayer(session, gl, { antialias: false, depth: false, alpha: mode === 'immersive-ar' });
  session.updateRenderState({ baseLayer: layer });
  client.set_mode(mode);
  document.body.classList.add('in-xr');
  xr = { session, space, layer, frames: 0, views: 0, viewports: [] };
  session.addEventListener('end', () => {
    xr = null;
    document.body.classList.remove('in-xr');
    client.set_mode('desktop');
    fitCanvas();
    requestAnimationFrame(desktopLoop);
  });
  session.requestAnimationFrame(xrLoop);
  return true;
}

async function setupXRButtons() {
  // Browsers hide navigator.xr from pages that are not a secure context.
  $('xr-hint').hidden = window.isSecureContext;
  if (!navigator.xr) return;
  for (const [id, mode] of [['enter-vr', 'immersive-vr'], ['enter-ar', 'immersive-ar']]) {
    try {
      if (await navigator.xr.isSessionSupported(mode)) {
        $(id).hidden = false;
        $(id).addEventListener('click', () => enterXR(mode).catch((e) => { pageError = String(e); }));
      }
    } catch { /* not supported */ }
  }
}

// ---- status panel
function status() {
  const s = JSON.parse(client.status());
  s.frames = client.frames();
  s.xr = xr ? { frames: xr.frames, views: xr.views, viewports: xr.viewports } : null;
  return s;
}
function fmt(v, digits, unit = '') { return v === null || v === undefined ? '–' : `${v.toFixed(digits)}${unit}`; }
function showStatus() {
  const s = status();
  $('conn-dot').classList.toggle('ok', s.connected);
  const notControlling = s.claim_refused && /disconnected|unknown robot/.test(s.claim_refused)
    ? 'robot not connected' : 'watching (another session controls the robot)';
  $('conn-text').textContent = s.connected ? `${s.controller ? 'connected' : notControlling} · ${s.mode}` : `${s.link.phase || 'offline'} · ${s.mode}`;
  const l = s.link;
  // Figures from both ends: the server's session (its LinkStats) and this page's own.
  $('link').textContent = `rtt ${fmt(l.rtt_ms, 1, ' ms')} · loss ${l.loss == null ? '–' : (100 * l.loss).toFixed(1) + ' %'} · fitted ${l.fitted}/${l.client_fitted} · retransmitted ${l.retransmitted}/${l.client_retransmitted} (server/here) · bad frames ${l.client_bad_frames} · reconnects ${Math.max(0, l.connects - 1)}${l.hand_stride > 1 ? ` · hand frames every ${l.hand_stride}th (uplink queueing)` : ''}${l.hand_joints_thinned > 0 ? ` · ${l.hand_joints_thinned} sent without joints` : ''}${l.viewer_poses_thinned > 0 ? ` · ${l.viewer_poses_thinned} headset poses not sent` : ''}`;
  const ee = s.ee_mm ? s.ee_mm.map((c) => c.toFixed(0)).join(', ') : '–';
  $('robot').textContent = `robot ${s.robot || robotId} · tool [${ee}] mm ${s.robot_silent && s.connected ? 'no state from the robot' : s.robot_flags.join(' ')}`;
  $('heard').textContent = s.heard || '–';
  $('gesture').textContent = s.gesture ? `${s.gesture[0]} (${(100 * s.gesture[1]).toFixed(0)} %)` : '–';
  const fb = s.feedback;
  $('instruction').textContent = fb ? (fb.understood ? `${fb.text} (${(100 * fb.confidence).toFixed(0)} %)` : fb.text) : '–';
  $('instruction').classList.toggle('bad', !!fb && !fb.understood);
  const c = s.calibration;
  $('calib').textContent = 'calibration: ' + (c.state === 'touching' ? `touch corner ${c.index + 1} of 4 with the right index fingertip and hold still`
    : c.state === 'waiting' ? 'solving…'
    : c.state === 'done' ? (c.result.ok ? `done, residual ${c.result.residual_mm.toFixed(1)} mm over ${c.result.points} points` : `failed: ${c.result.reason}`)
    : '–');
  $('cue').textContent = s.cue ? `hand: ${s.cue}` : '';
  $('drive').classList.toggle('on', s.driving);
  const unreachable = !s.connected && failedOpens >= 3 ? `no connection to the server (${failedOpens} attempts in a row)` : '';
  $('error').textContent = [s.error, pageError, unreachable].filter(Boolean).join(' · ');
}
setInterval(showStatus, 200);

// ---- the finger-guessing game: the server plays it (its hand-shape model predicts the
// throw from the first frames; the robot's gripper answers). The page turns it on and off
// and shows both hands' shapes and the score.
const gameUrl = () => `/api/robots/${encodeURIComponent(robotId)}/game`;
let gameOn = false;
function showGame(g) {
  gameOn = !!g.on;
  $('game-toggle').textContent = gameOn ? 'Stop the game' : 'Play rock-paper-scissors';
  $('game').hidden = !gameOn && !(g.rounds && g.rounds.length);
  const v = g.view;
  if (!v) { $('game').textContent = gameOn ? 'game on: make a fist to start a round' : ''; return; }
  const shape = (s) => s || '–';
  const p = v.phase || {};
  const phase = p.phase === 'ready' ? 'fist seen: throw on the beat'
    : p.phase === 'committed' ? `robot answered ${shape(p.robot)} (predicted your ${shape(p.predicted)})`
    : 'make a fist to start a round';
  const last = v.last_round ? ` · last: you ${v.last_round.operator}, robot ${v.last_round.robot} → ${v.last_round.outcome.replace('_', ' ')}${v.last_round.early ? ' (answered before your hand finished)' : ''}` : '';
  const sc = v.score;
  $('game').textContent = `${gameOn ? '' : '(stopped) '}you ${shape(v.operator_shape)} · robot ${shape(v.robot_shape)} · ${phase} · score robot ${sc.robot} : ${sc.operator} you, ${sc.draws} draws${last}`;
}
async function game(on) {
  const r = await fetch(gameUrl(), {
    method: on === undefined ? 'GET' : 'PUT',
    headers: { 'content-type': 'application/json', ...(token ? { authorization: `Bearer ${token}` } : {}) },
    body: on === undefined ? undefined : JSON.stringify({ on }),
  });
  const g = await r.json();
  if (!r.ok) throw new Error(g.error || `HTTP ${r.status}`);
  if (pageError.startsWith('game:')) pageError = '';
  showGame(g);
  return g;
}
$('game-toggle').addEventListener('click', () => game(!gameOn).catch((e) => { pageError = `game: ${e.message}`; }));
setInterval(() => { if (gameOn) game().catch(() => {}); }, 250);

window.farhand = {
  game,
  say: (text) => transcript(String(text), true, 'test'),
  status,
  enterXR,
  exitXR: async () => { if (xr) await xr.session.end(); },
  emulator,
  client,
};

await setupXRButtons();
requestAnimationFrame(desktopLoop);
if (startMode !== 'desktop') enterXR(startMode).catch((e) => { pageError = String(e); });
