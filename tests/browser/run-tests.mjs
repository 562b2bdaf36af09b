// Browser end-to-end tests of the operator page against a running `farhand serve`.
//
//   node run-tests.mjs --base http://127.0.0.1:PORT --token TOKEN [--tls-port PORT]
//     [--only desktop,typed,vr,ar,narrow,reconnect,calibration,game,dashboard,https]
//
// The page is loaded through a small TCP proxy (proxy.mjs) so a test can drop the client's
// sockets the way a flaky link or a restarting server would. Robot state is read from the
// server's REST API (GET /api/robots). Screenshots go to artifacts/ at the repository root.
import { launch, open, screenshot, robotPixels, sleep, until } from './lib.mjs';
import { startProxy } from './proxy.mjs';

const args = Object.fromEntries(process.argv.slice(2).reduce((acc, a, i, all) => {
  if (a.startsWith('--')) acc.push([a.slice(2), all[i + 1]]);
  return acc;
}, []));
const BASE = args.base;
const TOKEN = args.token || '';
const ONLY = args.only ? args.only.split(',') : null;
const ROBOT = 'sim-1';
if (!BASE) { console.error('usage: node run-tests.mjs --base URL --token T'); process.exit(2); }

// Tolerances, stated once.
const MOVE_TOL_MM = 2; // typed "move 10 cm left": 100 +- 2 mm
const FOLLOW_TOL_MM = 15; // hand path vs robot path under follow

async function robot() {
  const r = await fetch(`${BASE}/api/robots`);
  if (!r.ok) throw new Error(`GET /api/robots: ${r.status}`);
  const list = await r.json();
  const me = list.find((x) => x.id === ROBOT);
  if (!me) throw new Error(`robot ${ROBOT} not in ${JSON.stringify(list)}`);
  return me;
}

// Puts the robot back in a known state (out of any e-stop, at home) through the REST API.
async function reset() {
  for (const text of ['stop_follow', 'resume', 'home']) {
    const r = await fetch(`${BASE}/api/robots/${ROBOT}/instruction`, {
      method: 'POST',
      headers: { 'content-type': 'application/json', authorization: `Bearer ${TOKEN}` },
      body: JSON.stringify({ text }),
    });
    if (!r.ok) throw new Error(`POST instruction ${text}: ${r.status} ${await r.text()}`);
  }
  await sleep(300);
  await settled();
}

// Waits until the end-effector has not moved more than 0.3 mm for `quietMs`.
async function settled(quietMs = 800, timeoutMs = 20000) {
  const end = Date.now() + timeoutMs;
  let last = (await robot()).ee_mm;
  let since = Date.now();
  while (Date.now() < end) {
    await sleep(100);
    const now = (await robot()).ee_mm;
    const d = Math.hypot(now[0] - last[0], now[1] - last[1], now[2] - last[2]);
    if (d > 0.3) { since = Date.now(); last = now; } else if (Date.now() - since >= quietMs) return now;
  }
  throw new Error('robot did not settle');
}

function check(cond, msg) { if (!cond) throw new Error(msg); }

// Robot states the server's pacer held back from operators so far (`/metrics`).
async function counter(name) {
  const r = await fetch(`${BASE}/metrics`);
  if (!r.ok) throw new Error(`GET /metrics: ${r.status}`);
  const m = (await r.text()).match(new RegExp(`^${name} (\\d+)`, 'm'));
  if (!m) throw new Error(`${name} missing from /metrics`);
  return Number(m[1]);
}

// The largest lateness of an operator's hand frames the server reports now (ms).
async function handLateMs() {
  const r = await fetch(`${BASE}/api/sessions`);
  if (!r.ok) throw new Error(`GET /api/sessions: ${r.status}`);
  return Math.max(0, ...(await r.json()).map((s) => s.hand_late_ms ?? 0));
}

const pacedStates = () => counter('farhand_paced_states_total');
// Hand frames the server did not follow because they reached it too late.
const lateHandFrames = () => counter('farhand_late_hand_frames_total');

const proxy = await startProxy(new URL(BASE), Number(args['proxy-port'] || 0));
const PAGE = `http://127.0.0.1:${proxy.port}/`;
const q = (extra = '') => `${PAGE}?token=${encodeURIComponent(TOKEN)}${extra}`;

const { context, close } = await launch();
const results = [];
async function test(name, fn) {
  if (ONLY && !ONLY.includes(name)) return;
  const t0 = Date.now();
  try {
    const detail = await fn();
    results.push({ name, ok: true, ms: Date.now() - t0, detail });
    console.log(`ok   ${name} (${Date.now() - t0} ms) ${detail || ''}`);
  } catch (e) {
    results.push({ name, ok: false, ms: Date.now() - t0, error: String(e.stack || e) });
    console.log(`FAIL ${name}: ${e.stack || e}`);
  }
  // A test that failed half-way leaves its page open, still controlling the robot: close
  // it, so the next test is judged on its own.
  for (const p of context.pages()) await p.close().catch(() => {});
}

async function connectedPage(url) {
  const { page, errors } = await open(context, url);
  await until('the client to connect and control the robot', () => page.evaluate(() => { const s = window.farhand.status(); return s.connected && s.controller; }), 30000);
  return { page, errors };
}

await test('desktop', async () => {
  const { page, errors } = await connectedPage(q());
  await until('robot state on the page', () => page.evaluate(() => window.farhand.status().ee_mm !== null), 10000);
  await sleep(500);
  const { file, png } = await screenshot(page, 'desktop.png');
  // The robot stands in the middle of the default view.
  const [n] = await robotPixels(page, png, [[0.25, 0.05, 0.75, 0.8]]);
  const s = await page.evaluate(() => window.farhand.status());
  await page.close();
  check(errors.length === 0, `console errors: ${JSON.stringify(errors)}`);
  check(n > 2000, `only ${n} robot-coloured pixels in the robot's region of ${file}`);
  check(s.mode === 'desktop' && s.robot === ROBOT, `status ${JSON.stringify(s)}`);
  check(s.link.rtt_ms !== null, 'no RTT shown');
  return `${n} robot pixels, rtt ${s.link.rtt_ms.toFixed(1)} ms, ${file}`;
});

await test('typed', async () => {
  await reset();
  const { page, errors } = await connectedPage(q());
  const before = await settled();
  // The text box path (source "typed"), exactly as an operator would type it.
  await page.fill('#say-text', 'move 10 cm left');
  await page.press('#say-text', 'Enter');
  const fb = await until('feedback for the command', () => page.evaluate(() => window.farhand.status().feedback), 15000);
  const after = await until('the robot to move', async () => {
    const r = (await robot()).ee_mm;
    return Math.abs(r[1] - before[1]) > 50 ? r : null;
  }, 15000).catch(async (e) => {
    throw new Error(`${e.message}; feedback ${JSON.stringify(fb)}; robot ${JSON.stringify(await robot())}; page ${JSON.stringify(await page.evaluate(() => window.farhand.status()))}`);
  }).then(() => settled());
  await screenshot(page, 'desktop-after-move.png');
  // Words it cannot act on: the lamp shows "not understood" for two seconds, then ready.
  await page.fill('#say-text', 'blorp the frobnicator');
  await page.press('#say-text', 'Enter');
  await until('the lamp to show not understood', () => page.evaluate(() => window.farhand.status().lamp === 'not_understood' || null), 10000);
  await until('the lamp back to ready', () => page.evaluate(() => window.farhand.status().lamp === 'ready' || null), 5000);
  await page.close();
  const d = after.map((c, i) => c - before[i]);
  check(errors.length === 0, `console errors: ${JSON.stringify(errors)}`);
  check(fb.understood, `not understood: ${JSON.stringify(fb)}`);
  // Robot base frame (REP 103): +y is the robot's left.
  check(Math.abs(d[1] - 100) <= MOVE_TOL_MM, `moved ${d[1].toFixed(2)} mm left, expected 100 +- ${MOVE_TOL_MM}`);
  check(Math.abs(d[0]) <= MOVE_TOL_MM && Math.abs(d[2]) <= MOVE_TOL_MM, `off-axis motion ${d.map((c) => c.toFixed(2))}`);
  return `instruction ${fb.text}, moved [${d.map((c) => c.toFixed(2)).join(', ')}] mm`;
});

// Immersive session through IWER: both eyes render, the right hand moves along a path and
// the robot follows (server state via the API).
// `engage`: how follow mode is turned on: 'say' (the typed/spoken command) or 'lamp' (the
// left index fingertip touches the status lamp, as a headset operator without a keyboard does).
async function immersive(mode, shot, engage) {
  await reset();
  const pacedBefore = await pacedStates();
  const { page, errors } = await connectedPage(q('&emulate=quest3'));
  // Head behind and above the robot so both eyes see it.
  await page.evaluate(() => window.farhand.emulator.position.set(0.0, 1.55, 0.9));
  await page.evaluate((m) => window.farhand.enterXR(m), mode);
  // Right hand at the registration anchor (IWER moves hands only inside a session).
  await page.evaluate(async () => {
    const d = window.farhand.emulator;
    await d.remote.dispatch('set_transform', { device: 'hand-right', position: { x: 0.0, y: 1.2, z: -0.4 } });
    await d.remote.dispatch('set_transform', { device: 'hand-left', position: { x: -0.4, y: 1.0, z: -0.2 } });
  });
  const xr = await until('XR frames in both eyes', () => page.evaluate(() => {
    const s = window.farhand.status();
    return s.xr && s.xr.frames > 30 && s.xr.views === 2 ? s.xr : null;
  }), 20000);
  check(xr.viewports[0][0] !== xr.viewports[1][0], `eyes share a viewport: ${JSON.stringify(xr.viewports)}`);
  const { file, png } = await screenshot(page, shot);
  const [left, right] = await robotPixels(page, png, [[0, 0, 0.5, 1], [0.5, 0, 1, 1]]);
  check(left > 300 && right > 300, `robot pixels per eye: left ${left}, right ${right} (${file})`);
  // Follow mode, then the hand path. The lamp beside the robot (all a headset operator
  // sees of the panel) turns from ready to following.
  const lampBefore = await page.evaluate(() => window.farhand.status().lamp);
  check(lampBefore === 'ready', `lamp ${lampBefore} before following`);
  if (engage === 'lamp') {
    // IWER places the hand by its wrist: put it at the lamp, then shift it by where the
    // fingertip landed so the fingertip itself touches the lamp.
    const lamp = await page.evaluate(() => window.farhand.status().lamp_center);
    const place = (p) => page.evaluate((pos) => window.farhand.emulator.remote.dispatch('set_transform', { device: 'hand-left', position: pos }), p);
    let at = { x: lamp[0], y: lamp[1] + 0.15, z: lamp[2] };
    await place(at);
    const tip = await until('the left fingertip tracked', () => page.evaluate(() => window.farhand.status().left_index_tip), 5000);
    at = { x: at.x + lamp[0] - tip[0], y: at.y + lamp[1] - tip[1], z: at.z + lamp[2] - tip[2] };
    await place(at);
    await until('the left fingertip at the lamp', () => page.evaluate((l) => {
      const t = window.farhand.status().left_index_tip;
      return t && Math.hypot(t[0] - l[0], t[1] - l[1], t[2] - l[2]) < 0.03 ? t : null;
    }, lamp), 5000);
    // Away again, so the hand is out of the way.
    await place({ x: -0.4, y: 1.0, z: -0.2 });
  } else {
    await page.evaluate(() => window.farhand.say('follow'));
  }
  await until('follow mode', async () => (await robot()).status === 'following', 10000).catch(async (e) => {
    throw new Error(`${e.message}; robot ${JSON.stringify(await robot())}; page ${JSON.stringify(await page.evaluate(() => window.farhand.status()))}`);
  });
  await until('the lamp to show following', () => page.evaluate(() => window.farhand.status().lamp === 'following' || null), 5000);
  const start = await settled(600);
  const path = [];
  for (let i = 1; i <= 20; i++) path.push({ x: 0.005 * i, y: 1.2 + 0.0025 * i, z: -0.4 });
  for (const p of path) {
    await page.evaluate((pos) => window.farhand.emulator.remote.dispatch('set_transform', { device: 'hand-right', position: pos }), p);
    await sleep(50);
  }
  const end = await settled(600);
  await screenshot(page, shot.replace('.png', '-after-follow.png'));
  const sent = await page.evaluate(() => window.farhand.status().hand_frames_sent);
  // A loopback link passes everything on: the page must not have paced its hand frames,
  // however late a busy page handled the acks (its RTT).
  const link = await page.evaluate(() => window.farhand.status().link);
  // Nor may the server have paced the robot states it sent the page.
  const statesPaced = (await pacedStates()) - pacedBefore;
  await page.evaluate(() => window.farhand.say('stop_follow'));
  await page.evaluate(() => window.farhand.exitXR());
  await page.close();
  // Hand moved +10 cm in client x (operator's right) and +5 cm up: the robot's -y and +z.
  const d = end.map((c, i) => c - start[i]);
  const expect = [0, -100, 50];
  const err = Math.hypot(d[0] - expect[0], d[1] - expect[1], d[2] - expect[2]);
  check(errors.length === 0, `console errors: ${JSON.stringify(errors)}`);
  check(err <= FOLLOW_TOL_MM, `robot moved [${d.map((c) => c.toFixed(1))}] mm, expected [${expect}] +- ${FOLLOW_TOL_MM} mm`);
  check(link.hand_stride === 1 && link.hand_frames_paced === 0, `hand frames paced on loopback: ${JSON.stringify(link)}`);
  check(statesPaced === 0, `${statesPaced} robot states paced on loopback`);
  return `follow by ${engage === 'lamp' ? 'touching the lamp' : 'command'}, eyes ${left}/${right} robot px, ${sent} hand frames (none paced, send backlog at most ${link.send_backlog_max} B, rtt ${link.client_rtt_ms?.toFixed(0)} ms), no robot state paced, robot moved [${d.map((c) => c.toFixed(1)).join(', ')}] mm (error ${err.toFixed(1)} mm), ${file}`;
}

await test('vr', () => immersive('immersive-vr', 'immersive-vr.png', 'say'));
await test('ar', () => immersive('immersive-ar', 'immersive-ar.png', 'lamp'));

// A narrow link in front of the page (the proxy's token buckets; the rest waits in the
// kernel's socket buffers, as in a deep bottleneck, never in the page's bufferedAmount):
// about half of what the desktop hand's frames (one per rendered frame: about 17 a second
// in this headless browser, 3.6 kB/s) and the robot's 30 Hz states (2.4 kB/s) need, as the
// paper's 45 kb/s is for a headset's 60 Hz hand frames. The page paces its hand frames, the
// server its robot states, and the robot still ends where the hand ended, soon after.
const NARROW_UP = 2000; // bytes/s, page to server (16 kb/s)
const NARROW_DOWN = 1500; // bytes/s, server to page (12 kb/s)
const NARROW_LAG_MS = 3000; // the robot where the hand stopped, at most this long after
await test('narrow', async () => {
  await reset();
  const pacedBefore = await pacedStates();
  const lateBefore = await lateHandFrames();
  const { page, errors } = await connectedPage(q());
  const tip = (p) => page.evaluate(([x, y, z]) => window.farhand.client.place_fingertip(x, y, z), p);
  await tip([0.0, 1.2, -0.4]);
  await page.evaluate(() => window.farhand.say('follow'));
  await until('follow mode', async () => (await robot()).status === 'following', 10000);
  const start = await settled(600);
  proxy.setRates({ up: NARROW_UP, down: NARROW_DOWN });
  const t0 = Date.now();
  const bytes0 = proxy.bytes();
  const sent0 = await page.evaluate(() => window.farhand.status().hand_frames_sent);
  // 10 s of the hand wandering around where it was, then it stops 10 cm right and 5 cm up.
  let lateMax = 0;
  for (let i = 0; Date.now() - t0 < 10000; i++) {
    await tip([0.04 * Math.sin(i / 6), 1.2 + 0.03 * Math.sin(i / 9), -0.4]);
    if (i % 16 === 0) lateMax = Math.max(lateMax, await handLateMs());
    await sleep(30);
  }
  await tip([0.1, 1.25, -0.4]);
  const tLast = Date.now();
  const sent = (await page.evaluate(() => window.farhand.status().hand_frames_sent)) - sent0;
  const expect = [start[0], start[1] - 100, start[2] + 50];
  const arrived = await until('the robot where the hand stopped', async () => {
    const r = (await robot()).ee_mm;
    return Math.hypot(r[0] - expect[0], r[1] - expect[1], r[2] - expect[2]) <= 3 ? Date.now() : null;
  }, 30000, 20).catch(async (e) => {
    throw new Error(`${e.message}; robot ${JSON.stringify((await robot()).ee_mm)}, expected ${expect}; page ${JSON.stringify(await page.evaluate(() => window.farhand.status().link))}`);
  });
  const link = await page.evaluate(() => window.farhand.status().link);
  const statesPaced = (await pacedStates()) - pacedBefore;
  const late = (await lateHandFrames()) - lateBefore;
  const bytes1 = proxy.bytes();
  const secs = (Date.now() - t0) / 1000;
  proxy.setRates({});
  await page.evaluate(() => window.farhand.say('stop_follow'));
  await page.close();
  const lag = arrived - tLast;
  check(errors.length === 0, `console errors: ${JSON.stringify(errors)}`);
  // Unthrottled the robot arrives about 0.7 s after the hand stops (its speed limits and
  // the filter); with neither pacer, 9 s (measured).
  check(lag <= NARROW_LAG_MS, `the robot arrived ${lag} ms after the hand stopped (at most ${NARROW_LAG_MS}); page ${JSON.stringify(link)}`);
  return `uplink ${NARROW_UP} B/s (carried ${((bytes1.up - bytes0.up) / secs).toFixed(0)}), downlink ${NARROW_DOWN} B/s (carried ${((bytes1.down - bytes0.down) / secs).toFixed(0)}): ${sent} hand frames sent, ${link.hand_frames_paced} paced, ${link.hand_joints_thinned} without joints (narrow ${link.uplink_narrow}, stride ${link.hand_stride}, send backlog at most ${link.send_backlog_max} B, rtt ${link.client_rtt_ms?.toFixed(0)} ms, page lag ${link.page_lag_ms?.toFixed(0)} ms), ${statesPaced} robot states paced, ${late} hand frames too late to follow (the latest ${lateMax.toFixed(0)} ms late); the robot arrived ${lag} ms after the hand stopped`;
});

await test('reconnect', async () => {
  const { page, errors } = await connectedPage(q());
  const s0 = await page.evaluate(() => window.farhand.status());
  // Keep a command stream going, then cut every socket mid-stream.
  await page.evaluate(() => window.farhand.client.set_driving(true));
  await sleep(500);
  const dropped = proxy.dropAll();
  check(dropped > 0, 'no socket to drop');
  await until('the page to notice the drop', () => page.evaluate(() => !window.farhand.status().connected), 5000, 20);
  const lampOffline = await page.evaluate(() => window.farhand.status().lamp);
  const s1 = await until('reconnect and resumed claim', () => page.evaluate(() => {
    const s = window.farhand.status();
    return s.connected && s.controller && s.link.connects >= 2 ? s : null;
  }), 20000);
  await page.evaluate(() => window.farhand.client.set_driving(false));
  // The claim survived: still our robot, and typed commands still reach it.
  const fbBefore = await page.evaluate(() => window.farhand.status().feedback);
  await page.evaluate(() => window.farhand.say('stop_follow'));
  const fb = await until('feedback after reconnect', () => page.evaluate((prev) => {
    const f = window.farhand.status().feedback;
    return f && JSON.stringify(f) !== JSON.stringify(prev) ? f : null;
  }, fbBefore), 10000);
  await screenshot(page, 'reconnect.png');
  await page.close();
  const sockErrors = errors.filter((e) => !/WebSocket/.test(e));
  check(sockErrors.length === 0, `console errors: ${JSON.stringify(sockErrors)}`);
  check(s1.robot === ROBOT, `robot after reconnect: ${s1.robot}`);
  check(lampOffline === 'offline', `lamp ${lampOffline} while disconnected`);
  // A wrong token: the server's bye says so on the page, which stops reconnecting (the
  // token once went in the socket's URL, refused before the upgrade, and the page retried
  // for good saying only "connecting").
  const { page: wrong } = await open(context, `${PAGE}?token=wrong-token`);
  const refused = await until('the page to be refused', () => wrong.evaluate(() => {
    const s = window.farhand.status();
    return s.link.phase === 'refused' ? s : null;
  }), 10000);
  await sleep(2000);
  const after = await wrong.evaluate(() => ({ s: window.farhand.status(), shown: document.getElementById('error').textContent }));
  await wrong.close();
  check(/bad_token/.test(after.shown), `error shown for a wrong token: "${after.shown}"`);
  check(after.s.link.connects === refused.link.connects, `reconnected after the refusal: ${refused.link.connects} -> ${after.s.link.connects}`);
  return `lamp offline while disconnected, connects ${s0.link.connects} -> ${s1.link.connects}, resumed ${s1.link.resumes}, feedback "${fb.text}"; wrong token: "${after.shown}"`;
});

// Calibration (the paper's coordinate registration) from the page: the desktop hand's index
// fingertip touches four points and presses "record" at each; the server solves the rigid
// transform and the page shows its answer. (1) The corners where the scene draws them: solved
// with a residual under 1 mm, the scene stays. (2) The corners 5 cm to the operator's right
// of the drawn ones (the model seen off from the real plate): solved, and the scene moves 5 cm
// right (the lamp beside the robot with it). (3) Four points that are no rectangle of the
// plate's size: refused with the reason, the scene stays where (2) put it.
await test('calibration', async () => {
  const { page, errors } = await connectedPage(q());
  // Each point is taken by holding the fingertip still on it for a second (the headset
  // flow), or, with `click`, by the "record" button as soon as the fingertip is there. (A
  // click after the fingertip has been still for a second records the point a second time:
  // on a loaded machine the click can come that late, so only the last round, whose points
  // are refused either way, clicks.)
  const round = async (points, click = false) => {
    await page.click('#calibrate');
    for (const [i, p] of points.entries()) {
      await page.evaluate((t) => window.farhand.client.place_fingertip(t[0], t[1], t[2]), p);
      if (click) {
        // "record" takes the tip of the latest hand frame, made on the next animation frame
        await until('the fingertip at the corner', () => page.evaluate((t) => {
          const r = window.farhand.status().right_index_tip;
          return r && Math.hypot(r[0] - t[0], r[1] - t[1], r[2] - t[2]) < 1e-4;
        }, p), 10000);
        await page.click('#record');
      }
      await until(`point ${i + 1} taken`, () => page.evaluate((k) => {
        const c = window.farhand.status().calibration;
        return c.state !== 'touching' || c.index > k;
      }, i), 10000);
    }
    const c = await until('the server\'s calibration answer', () => page.evaluate(() => {
      const c = window.farhand.status().calibration;
      return c.state === 'done' ? c.result : null;
    }), 10000);
    const text = await until('the page to show the answer', () => page.evaluate(() => {
      const t = document.getElementById('calib').textContent;
      return /residual|failed/.test(t) ? t : null;
    }), 5000);
    const lamp = await page.evaluate(() => window.farhand.status().lamp_center);
    return { c, text, lamp };
  };
  const lamp0 = await page.evaluate(() => window.farhand.status().lamp_center);
  const drawn = JSON.parse(await page.evaluate(() => window.farhand.client.calibration_targets()));
  check(drawn.length === 4, `targets ${JSON.stringify(drawn)}`);
  const exact = await round(drawn);
  check(exact.c.ok && exact.c.points === 4 && exact.c.residual_mm < 1, `exact corners: ${JSON.stringify(exact.c)}`);
  check(/residual/.test(exact.text), `page shows "${exact.text}"`);
  const moved = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
  check(moved(exact.lamp, lamp0) < 0.002, `the scene moved ${moved(exact.lamp, lamp0)} m on an exact calibration`);
  const shifted = await round(drawn.map((p) => [p[0] + 0.05, p[1], p[2]]));
  check(shifted.c.ok && shifted.c.residual_mm < 1, `shifted corners: ${JSON.stringify(shifted.c)}`);
  const d = shifted.lamp.map((v, i) => v - lamp0[i]);
  check(Math.abs(d[0] - 0.05) < 0.003 && Math.abs(d[1]) < 0.003 && Math.abs(d[2]) < 0.003, `the scene moved [${d.map((v) => v.toFixed(4))}] m, expected [0.05, 0, 0]`);
  const wrong = await round([[0.0, 1.2, -0.4], [0.05, 1.2, -0.4], [0.05, 1.2, -0.3], [0.0, 1.25, -0.3]], true);
  check(!wrong.c.ok && /failed/.test(wrong.text), `a wrong shape: ${JSON.stringify(wrong.c)}, page "${wrong.text}"`);
  check(moved(wrong.lamp, shifted.lamp) < 0.002, 'a refused calibration moved the scene');
  await page.evaluate(() => window.farhand.client.set_driving(false));
  await screenshot(page, 'calibration.png');
  await page.close();
  check(errors.length === 0, `console errors: ${JSON.stringify(errors)}`);
  return `exact ${exact.c.residual_mm.toFixed(2)} mm, shifted 5 cm: ${shifted.c.residual_mm.toFixed(2)} mm and the scene moved [${d.map((v) => (1000 * v).toFixed(1)).join(', ')}] mm, wrong shape: ${wrong.text}`;
});

// The finger-guessing game: the page turns the game on and a recorded hand plays three throws
// of a held-out synthetic player, joints and all (made by `cargo run -p farhand-server
// --example throws -- 7 3`), one throw per round as an operator follows the countdown: each
// recording holds a fist through the countdown and throws just after the beat. The server
// predicts each throw and the robot's gripper answers; the page shows the score.
await test('game', async () => {
  await reset();
  const fs = await import('node:fs');
  const file = new URL('./fixtures/throws.jsonl', import.meta.url).pathname;
  const throws = fs.readFileSync(file, 'utf8').split(/^# throw.*$/m).map((t) => t.trim()).filter((t) => t);
  check(throws.length === 3, `${throws.length} throws in ${file}`);
  // A player holds the throw until the robot has answered: each recording (2.55 s, the
  // fist from its start) goes on with its last frame for up to 1.5 s more, until the round
  // is over. Without the hold a
  // slowly rendering page armed the third round so late (its fist held to the end) that
  // the recording ended before the rock counted (CI, 12 frames a second).
  const held = (text) => {
    const lines = text.split('\n').filter((l) => l.trim() && !l.startsWith('#'));
    const last = JSON.parse(lines.at(-1));
    for (let i = 1; i <= 30; i++) lines.push(JSON.stringify({ ...last, time_us: last.time_us + 50000 * i }));
    return lines.join('\n');
  };
  const { page, errors } = await connectedPage(q());
  await page.click('#game-toggle');
  await until('the game to be on', () => page.evaluate(() => /make a fist/.test(document.getElementById('game').textContent)), 5000);
  const game = async () => (await fetch(`${BASE}/api/robots/${ROBOT}/game`)).json();
  for (const [k, text] of throws.entries()) {
    await page.evaluate((t) => window.farhand.client.replay(performance.now(), t), held(text));
    try {
      await until(`round ${k + 1} over`, async () => ((await game()).rounds.length > k ? true : null), 15000);
    } catch (e) {
      const s = await page.evaluate(() => { const s = window.farhand.status(); return { sent: s.hand_frames_sent, stride: s.link.hand_stride, paced: s.link.hand_frames_paced, rtt_ms: s.link.client_rtt_ms }; });
      throw new Error(`${e.message}; page: ${JSON.stringify(s)}, game: ${JSON.stringify(await game())}`);
    }
    // The robot has answered: the hand drops (the hold stops).
    await page.evaluate(() => window.farhand.client.stop_replay());
    // The game's cooldown between rounds, without a hand.
    await sleep(1300);
  }
  const g = await game();
  const shown = await until('the page to show the final score', () => page.evaluate((want) => {
    const t = document.getElementById('game').textContent;
    return t.includes(want) ? t : null;
  }, `score robot ${g.view.score.robot} : ${g.view.score.operator}`), 5000);
  const gripper = (await robot()).gripper;
  await page.click('#game-toggle');
  await screenshot(page, 'game.png');
  await page.close();
  const wins = g.rounds.filter((r) => r.outcome === 'robot_wins').length;
  const last = g.rounds[g.rounds.length - 1];
  const opening = { rock: 0, scissors: 0.5, paper: 1 }[last.robot];
  check(errors.length === 0, `console errors: ${JSON.stringify(errors)}`);
  check(JSON.stringify(g.rounds.map((r) => r.operator)) === '["paper","scissors","rock"]', `the throws seen: ${JSON.stringify(g.rounds)}`);
  check(wins >= 2, `robot won ${wins} of ${g.rounds.length}: ${JSON.stringify(g.rounds)}`);
  check(new RegExp(`score robot ${g.view.score.robot} : ${g.view.score.operator}`).test(shown), `page shows "${shown}"`);
  check(Math.abs(gripper - opening) < 0.1, `gripper ${gripper} after answering ${last.robot}`);
  return `rounds ${g.rounds.map((r) => `${r.operator}/${r.robot}${r.early ? ' (early)' : ''}`).join(', ')}, robot won ${wins}; page: ${shown.slice(0, 70)}`;
});

// The operator dashboard: live robot state over /ws/dashboard, the events from before it
// opened, a link preset set by a click (marked active, read back through the REST API),
// an operator's raw and filtered palm in the hands table, the metrics table.
await test('dashboard', async () => {
  // Instructions through the REST API before the page opens: the server keeps them.
  await reset();
  const { page, errors } = await open(context, `${PAGE}dashboard.html?token=${encodeURIComponent(TOKEN)}`, () => document.readyState === 'complete');
  await until('the dashboard to go live', () => page.evaluate(() => document.querySelector('#conn').textContent === 'live'), 10000);
  const row = await until('the robot row with live state', () => page.evaluate((id) => {
    const tr = [...document.querySelectorAll('#robots tbody tr')].find((r) => r.cells[0] && r.cells[0].textContent === id);
    return tr && tr.cells[3].textContent !== '-' ? tr.cells[3].textContent : null;
  }, ROBOT), 10000);
  // The instructions and the robot's moves came before this page: the server kept them.
  const log = await page.evaluate(() => document.querySelector('#events').textContent);
  const home = log.split('\n').some((l) => ['"type":"instruction"', '"robot":"sim-1"', '"op":"home"'].every((k) => l.includes(k)));
  check(home, `the "home" instruction is not among the past events: ${log.slice(0, 400)}`);
  check(/"robot":"sim-1"[^\n]*"type":"robot_status"/.test(log), `no status change of the robot in the log: ${log.slice(0, 400)}`);
  const activePreset = (leg) => page.evaluate((l) => {
    const b = document.querySelector(`button[data-leg="${l}"].active`);
    return b ? b.dataset.preset : null;
  }, leg);
  await page.click('button[data-leg="robot"][data-preset="paper"]');
  const leg = await until('the robot leg to take the paper preset', async () => {
    const l = await (await fetch(`${BASE}/api/link`)).json();
    return l.robot && l.robot.loss > 0 && l.active.robot === 'paper' ? l.robot : null;
  }, 5000);
  await until('the paper button to be marked active', async () => (await activePreset('robot')) === 'paper', 5000);
  await page.click('button[data-leg="robot"][data-preset="lan"]');
  const back = await until('the robot leg back on lan', async () => {
    const l = await (await fetch(`${BASE}/api/link`)).json();
    return l.robot && l.robot.loss === 0 ? l.robot : null;
  }, 5000);
  await until('the lan button to be marked active', async () => (await activePreset('robot')) === 'lan', 5000);
  // A custom impairment from the form: 7 % loss, 40 ms delay; then a value the server refuses.
  const custom = async (fields) => {
    await page.evaluate((f) => {
      const form = document.querySelector('form.custom[data-leg="robot"]');
      form.closest('details').open = true;
      for (const [k, v] of Object.entries(f)) form.elements[k].value = String(v);
    }, fields);
    await page.click('form.custom[data-leg="robot"] button[type="submit"]');
  };
  await custom({ loss: 7, delay_ms: 40 });
  const mine = await until('the robot leg to take the custom values', async () => {
    const l = await (await fetch(`${BASE}/api/link`)).json();
    return Math.abs(l.robot.loss - 0.07) < 1e-9 && l.robot.delay_ms === 40 && l.active.robot === null ? l.robot : null;
  }, 5000);
  await until('the custom leg shown', () => page.evaluate(() => document.querySelector('#legs').textContent.includes('custom: loss 7.0%') || null), 5000);
  await custom({ loss: 150 });
  const refusal = await until('the server\'s refusal shown', () => page.evaluate(() => document.querySelector('#link-error').textContent || null), 5000);
  const after = (await (await fetch(`${BASE}/api/link`)).json()).robot;
  check(Math.abs(after.loss - 0.07) < 1e-9, `a refused custom value changed the leg: ${JSON.stringify(after)}`);
  await page.click('button[data-leg="robot"][data-preset="lan"]');
  await until('the robot leg back on lan again', async () => (await (await fetch(`${BASE}/api/link`)).json()).active.robot === 'lan' || null, 5000);
  // An operator drives the desktop hand: its raw and filtered palm appear, not in the log.
  const op = await connectedPage(q());
  await op.page.click('#drive');
  const hand = await until('the operator hand in the hands table', () => page.evaluate(() => {
    const tr = document.querySelector('#hands tbody tr');
    return tr && tr.cells.length === 8 ? [...tr.cells].map((c) => c.textContent) : null;
  }), 10000);
  const raw = hand[2].split(', ').map(Number);
  const filtered = hand[3].split(', ').map(Number);
  check(raw.length === 3 && filtered.length === 3 && raw.concat(filtered).every(Number.isFinite), `hand row ${JSON.stringify(hand)}`);
  check(Math.hypot(...raw.map((v, i) => v - filtered[i])) < 20, `raw ${raw} and filtered ${filtered} far apart`);
  const sent = await op.page.evaluate(() => window.farhand.status().hand_frames_sent);
  await op.page.close();
  check(op.errors.length === 0, `operator console errors: ${JSON.stringify(op.errors)}`);
  await until('the hand row to go with the operator', () => page.evaluate(() => !document.querySelector('#hands tbody tr td[colspan]') ? null : true), 10000);
  const log2 = await page.evaluate(() => document.querySelector('#events').textContent);
  check(!log2.includes('"type":"palm"'), 'palm poses flood the event log');
  const metrics = await until('the metrics table', () => page.evaluate(() => document.querySelectorAll('#metrics tbody tr').length || null), 10000);
  await screenshot(page, 'dashboard.png');
  await page.close();
  // The refused custom value is one 400 the browser logs; nothing else.
  const unexpected = errors.filter((e) => !/status of 400/.test(e));
  check(unexpected.length === 0 && errors.length - unexpected.length === 1, `console errors: ${JSON.stringify(errors)}`);
  check(back.delay_ms < leg.delay_ms, `lan delay ${back.delay_ms} not below paper ${leg.delay_ms}`);
  return `robot at [${row}] mm, past events shown, paper preset loss ${(100 * leg.loss).toFixed(1)} % then lan (marked active), custom ${(100 * mine.loss).toFixed(1)} % / ${mine.delay_ms} ms, 150 % refused: "${refusal}", hand (${sent} frames sent): raw [${raw}] filtered [${filtered}] mm, ${metrics} metric rows`;
});

// A headset on the network: the page comes from a name that is not localhost, so only
// https:// makes it a secure context (WebXR is offered to nothing else). Over plain http
// the page says so; over the server's own HTTPS (a certificate from `farhand cert`,
// accepted as a user accepts a self-signed one) it is secure, connects over wss:// and
// controls the HTTPS server's robot, and an immersive session starts.
await test('https', async () => {
  const tlsPort = Number(args['tls-port'] || 0);
  check(tlsPort > 0, 'no --tls-port: run.sh starts the HTTPS server');
  const other = await launch({ args: ['--host-resolver-rules=MAP farhand.test 127.0.0.1'], ignoreHTTPSErrors: true });
  try {
    const plain = await open(other.context, `http://farhand.test:${proxy.port}/?token=${encodeURIComponent(TOKEN)}`);
    const insecure = await plain.page.evaluate(() => ({ secure: window.isSecureContext, xr: 'xr' in navigator, hint: !document.getElementById('xr-hint').hidden }));
    await plain.page.close();
    check(!insecure.secure && !insecure.xr && insecure.hint, `plain http page: ${JSON.stringify(insecure)}`);

    const url = `https://farhand.test:${tlsPort}/?token=${encodeURIComponent(TOKEN)}&emulate=quest3`;
    const { page, errors } = await open(other.context, url);
    await until('the client to connect over wss and control the robot', () => page.evaluate(() => { const s = window.farhand.status(); return s.connected && s.controller && s.ee_mm !== null; }), 30000);
    const secure = await page.evaluate(() => ({ secure: window.isSecureContext, hint: !document.getElementById('xr-hint').hidden, proto: location.protocol }));
    const entered = await page.evaluate(() => window.farhand.enterXR('immersive-vr'));
    await until('XR frames', () => page.evaluate(() => (window.farhand.status().xr?.frames ?? 0) > 10 || null), 20000);
    const s = await page.evaluate(() => window.farhand.status());
    await page.close();
    check(secure.secure && !secure.hint && secure.proto === 'https:', `https page: ${JSON.stringify(secure)}`);
    check(entered === true && s.mode === 'immersive-vr', `mode ${s.mode}`);
    check(errors.length === 0, `console errors: ${JSON.stringify(errors)}`);
    return `http: secure context ${insecure.secure}, hint shown; https: secure context ${secure.secure}, ${s.mode}, rtt ${s.link.rtt_ms?.toFixed(1)} ms`;
  } finally {
    await other.close();
  }
});

await close();
proxy.close();
const failed = results.filter((r) => !r.ok);
console.log(`${results.length - failed.length}/${results.length} browser tests passed`);
process.exit(failed.length ? 1 : 0);
