// Farhand operator dashboard: live robots, sessions, link impairment and metrics from
// /ws/dashboard (JSON events), link presets and robot commands through the REST API.
"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const robots = new Map();
let link = {};
let sessions = [];
// Palm poses per session and hand, raw and filtered, from the server's "palm" events.
const hands = new Map();

const $ = (sel) => document.querySelector(sel);
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
const fmt = (v, d = 1) => (typeof v === "number" ? v.toFixed(d) : "-");

function statusOf(f) {
  if (!f) return "connecting";
  if (f.estop) return "estop";
  if (f.paused) return "paused";
  if (f.deadman) return "deadman";
  if (f.error) return "error";
  if (f.collision) return "collision";
  if (f.following) return "following";
  if (f.moving) return "moving";
  return "idle";
}

async function api(method, path, body) {
  const headers = { "content-type": "application/json" };
  if (token) headers.authorization = "Bearer " + token;
  const r = await fetch(path, { method, headers, body: body ? JSON.stringify(body) : undefined });
  const j = await r.json().catch(() => ({}));
  if (!r.ok) throw new Error(j.error || r.statusText);
  return j;
}

function renderRobots() {
  const rows = [];
  for (const [id, r] of robots) {
    const st = r.status || statusOf(r.flags);
    const cls = st === "estop" || st === "error" || st === "collision" ? "bad" : st === "deadman" || st === "paused" ? "warn" : "ok";
    const joints = (r.joints || []).map((j) => fmt((j * 180) / Math.PI, 1)).join(", ");
    const ee = r.ee_mm || (r.ee ? r.ee.position.map((v) => v * 1000) : null);
    const cmds = ["follow", "pause", "resume", "stop", "home", "open", "close"]
      .map((c) => `<button data-robot="${esc(id)}" data-cmd="${c}">${c}</button>`).join("");
    // why, as the robot said it, while its state says error
    const why = r.flags && r.flags.error && r.reason ? ` <span class="why">${esc(r.reason)}</span>` : "";
    rows.push(`<tr><td>${esc(id)}</td><td><span class="pill ${cls}">${esc(st)}</span>${why}</td><td>${joints}</td>` +
      `<td>${ee ? ee.map((v) => fmt(v, 1)).join(", ") : "-"}</td><td>${fmt(r.gripper, 2)}</td>` +
      `<td>${r.controller ?? "-"}</td><td>${cmds}</td></tr>`);
  }
  $("#robots tbody").innerHTML = rows.join("") || `<tr><td colspan="7">no robots connected</td></tr>`;
}

function renderLink() {
  const html = ["operator", "robot"].map((leg) => {
    const p = link[leg] || {};
    const active = (link.active || {})[leg];
    // The presets are the server's (GET /api/link, in the snapshot).
    const btns = (link.presets || []).map((name) => `<button data-leg="${leg}" data-preset="${name}" class="${active === name ? "active" : ""}">${name}</button>`).join("");
    const desc = `loss ${fmt((p.loss || 0) * 100, 1)}% burst ${fmt(p.burst, 1)} corrupt ${fmt((p.corrupt || 0) * 100, 1)}% ` +
      `delay ${fmt(p.delay_ms, p.delay_ms < 10 ? 1 : 0)}±${fmt(p.jitter_ms, p.jitter_ms < 10 ? 1 : 0)} ms reorder ${fmt((p.reorder || 0) * 100, 1)}% dup ${fmt((p.duplicate || 0) * 100, 1)}% ` +
      `rate ${!p.rate_bps ? "unlimited" : p.rate_bps >= 1e6 ? fmt(p.rate_bps / 1e6, 0) + " Mb/s" : fmt(p.rate_bps / 1000, 0) + " kb/s"}`;
    const inputs = CUSTOM_FIELDS.map(([field, label, scale]) =>
      `<label>${label} <input type="number" min="0" step="any" name="${field}" value="${+((p[field] || 0) / scale).toFixed(3)}"></label>`).join(" ");
    return `<div class="leg"><b>${leg}</b> ${btns} <code>${esc(active || "custom")}: ${desc}</code>` +
      `<details><summary>custom</summary><form class="custom" data-leg="${leg}">${inputs} <button type="submit">apply</button></form></details></div>`;
  }).join("");
  $("#legs").innerHTML = html;
}

// Fields of the custom-impairment form: [parameter, label, parameter units per shown unit].
const CUSTOM_FIELDS = [
  ["loss", "loss %", 0.01], ["burst", "burst", 1], ["delay_ms", "delay ms", 1], ["jitter_ms", "jitter ms", 1],
  ["reorder", "reorder %", 0.01], ["duplicate", "dup %", 0.01], ["corrupt", "corrupt %", 0.01], ["rate_bps", "rate kb/s (0: unlimited)", 1000],
];

// A custom impairment: the leg's current parameters with the form's fields replaced; the
// server checks them (a bad value comes back as its error).
document.addEventListener("submit", async (ev) => {
  const form = ev.target.closest("form.custom");
  if (!form) return;
  ev.preventDefault();
  $("#link-error").textContent = "";
  const leg = form.dataset.leg;
  const body = { ...(link[leg] || {}) };
  for (const [field, , scale] of CUSTOM_FIELDS) {
    const v = Number(form.elements[field].value);
    body[field] = Number.isFinite(v) ? v * scale : NaN;
  }
  try {
    await api("PUT", `/api/link/${leg}`, body);
  } catch (err) {
    $("#link-error").textContent = String(err.message || err);
  }
});

function stride(n) {
  return n == null ? "" : n === 1 ? "all" : `1 in ${n} (paced)`;
}

function renderSessions() {
  $("#sessions tbody").innerHTML = sessions.map((s) =>
    `<tr><td>${s.id}</td><td>${esc(s.role)}</td><td>${esc(s.name)}</td><td>${esc(s.transport)}</td><td>${esc(s.remote)}</td>` +
    `<td>${esc(s.robot ?? "-")}</td><td>${s.controller ? "yes" : ""}</td><td>${s.queue_depth}</td>` +
    `<td>${s.rtt_ms == null ? "-" : fmt(s.rtt_ms, 1)}</td>` +
    // The server's pacers thin motion targets to a robot, and robot states to an
    // operator, whose path queues them.
    `<td>${stride(s.motion_stride ?? s.state_stride)}</td>` +
    `<td>${s.hand_late_ms == null ? "" : fmt(s.hand_late_ms, 0) + (s.hand_too_late ? " (held)" : "")}</td>` +
    `<td>${fmt(s.age_s, 0)}</td></tr>`).join("");
}

function renderMetrics(m) {
  const fin = m.frames_in || {};
  const rows = [
    ["frames in (hand / state / command)", `${fin.hand ?? 0} / ${fin.state ?? 0} / ${fin.command ?? 0}`],
    ["motion targets to robots", m.motion_targets],
    ["instructions", m.instructions],
    ["CRC failures", m.crc_failures],
    ["UDP datagrams refused as not sealed with the token (bad tag, unsealed, bad challenge, unencrypted)", m.udp_auth_failures ?? 0],
    // Frames that waited so long on a slow uplink that the arm held instead of following them.
    ["operators' hand frames too late to follow", m.late_hand_frames ?? 0],
    ["hand filter: positions refused as jumps / restarts", `${m.hand_samples_gated ?? 0} / ${m.hand_filter_restarts ?? 0}`],
    ["retransmitted / fitted / skipped (protocol sessions)", `${m.retransmissions ?? 0} / ${m.fitted_samples ?? 0} / ${m.skipped_samples ?? 0}`],
    ["relay latency p50 / p99 (bucket upper bound)", `${m.relay_latency_p50_le_s != null ? fmt(m.relay_latency_p50_le_s * 1e6, 0) + " µs" : "-"} / ${m.relay_latency_p99_le_s != null ? fmt(m.relay_latency_p99_le_s * 1e6, 0) + " µs" : "-"}`],
    ["connections (operators and robots / dashboards)", `${m.connections ?? 0} / ${m.dashboards ?? 0}`],
    // A rising refusal or timeout count is a client retrying too hard, or someone flooding the server.
    ["TCP connections open / refused at a cap / closed for a slow request head / failed TLS handshakes", `${m.http_connections ?? 0} / ${m.http_refused ?? 0} / ${m.http_header_timeouts ?? 0} / ${m.tls_handshake_failures ?? 0}`],
    ["WebSocket upgrades refused (token, origin, limits)", m.ws_refused ?? 0],
  ];
  $("#metrics tbody").innerHTML = rows.map(([k, v]) => `<tr><th>${k}</th><td>${esc(v)}</td></tr>`).join("");
}

// Newest first; an event kept by the server carries its own time (at_ms).
function logEvent(e) {
  const el = $("#events");
  const { at_ms, ...rest } = e;
  const at = new Date(typeof at_ms === "number" ? at_ms : Date.now()).toLocaleTimeString();
  el.textContent = (at + " " + JSON.stringify(rest) + "\n" + el.textContent).slice(0, 20000);
}

function renderHands() {
  const now = Date.now();
  const mm = (p) => p.map((v) => fmt(v * 1000, 1)).join(", ");
  const rows = [...hands.values()].map((h) => {
    const d = Math.hypot(...h.raw.position.map((v, i) => v - h.filtered.position[i])) * 1000;
    const stale = now - h.seen > 2000;
    const head = h.head_motion == null ? "-" : h.head_motion ? "yes" : "no";
    return `<tr class="${stale ? "stale" : ""}"><td>${h.session}</td><td>${esc(h.hand)}</td><td>${mm(h.raw.position)}</td>` +
      `<td>${mm(h.filtered.position)}</td><td>${fmt(d, 2)}</td><td>${h.head_r2 == null ? "-" : fmt(h.head_r2, 2)}</td>` +
      `<td>${head}</td><td>${fmt((now - h.seen) / 1000, 1)}</td></tr>`;
  });
  $("#hands tbody").innerHTML = rows.join("") || `<tr><td colspan="8">no hand poses yet (an operator driving with a hand)</td></tr>`;
}

function onEvent(e) {
  switch (e.type) {
    case "snapshot":
      robots.clear();
      hands.clear();
      for (const r of e.robots) robots.set(r.id, { ...r, reason: r.error_reason });
      sessions = e.sessions;
      link = e.link;
      $("#events").textContent = "";
      for (const past of e.recent_events || []) logEvent(past);
      renderRobots(); renderLink(); renderSessions(); renderHands();
      break;
    case "robot_state": {
      const prev = robots.get(e.robot) || {};
      // (a reason is the error's: gone with it)
      const reason = e.flags && e.flags.error ? prev.reason : undefined;
      robots.set(e.robot, { ...prev, ...e, reason, ee_mm: e.ee.position.map((v) => v * 1000) });
      renderRobots();
      break;
    }
    case "robot_refused": {
      const r = robots.get(e.robot);
      if (r) { r.reason = e.reason; renderRobots(); }
      logEvent(e);
      break;
    }
    case "metrics":
      sessions = e.sessions || sessions;
      if (typeof e.uptime_s === "number") {
        const u = e.uptime_s;
        $("#uptime").textContent = "server up " + (u < 60 ? `${fmt(u, 0)} s` : u < 7200 ? `${fmt(u / 60, 0)} min` : `${fmt(u / 3600, 1)} h`);
      }
      renderMetrics(e); renderSessions(); renderHands();
      break;
    case "link":
      link[e.leg] = e.params;
      link.active = { ...(link.active || {}), [e.leg]: e.preset };
      renderLink(); logEvent(e);
      break;
    case "palm":
      hands.set(`${e.session}/${e.hand}`, { ...e, seen: Date.now() });
      renderHands();
      break;
    case "game": {
      const g = e.game || {};
      const sc = g.view ? g.view.score : null;
      $("#game").textContent = `${e.robot}: ${g.on ? "on" : "off"}` + (sc ? ` · robot ${sc.robot} : ${sc.operator} operator, ${sc.draws} draws · rounds ${g.rounds.length}` : "");
      if (e.event) logEvent(e.event);
      break;
    }
    case "lagged":
      // Events were missed: start over from a fresh snapshot.
      logEvent(e);
      if (socket) socket.close();
      break;
    case "session_close":
      for (const [id, r] of robots) if (r.session === e.session) robots.delete(id);
      for (const [k, h] of hands) if (h.session === e.session) hands.delete(k);
      renderRobots(); renderHands(); logEvent(e);
      break;
    default:
      logEvent(e);
  }
}

let socket = null;

function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws/dashboard");
  socket = ws;
  ws.onopen = () => { $("#conn").textContent = "live"; $("#conn").className = "pill ok"; };
  ws.onmessage = (m) => { try { onEvent(JSON.parse(m.data)); } catch (err) { logEvent({ error: String(err) }); } };
  ws.onclose = () => {
    $("#conn").textContent = "disconnected"; $("#conn").className = "pill bad";
    setTimeout(connect, 1000);
  };
}

document.addEventListener("click", async (ev) => {
  const b = ev.target.closest("button");
  if (!b) return;
  $("#link-error").textContent = "";
  try {
    if (b.dataset.leg) {
      // The server's "link" event marks the preset that took effect.
      await api("PUT", `/api/link/${b.dataset.leg}`, { preset: b.dataset.preset });
    } else if (b.dataset.cmd) {
      await api("POST", `/api/robots/${encodeURIComponent(b.dataset.robot)}/instruction`, { text: b.dataset.cmd });
    }
  } catch (err) {
    $("#link-error").textContent = String(err.message || err);
  }
});

// The hint on writes matters only to a page opened without the token.
$("#token-hint").hidden = !!token;
connect();
