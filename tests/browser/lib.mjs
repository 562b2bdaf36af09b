// Shared helpers of the browser tests: launching Debian's Chromium with the flags that work
// headless here, collecting console errors, and counting robot-coloured pixels of a screenshot.
import { chromium } from 'playwright-core';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

export const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';
export const ARTIFACTS = process.env.ARTIFACTS || path.resolve(path.dirname(new URL(import.meta.url).pathname), '../../artifacts');

// `args`: more Chromium flags; `ignoreHTTPSErrors`: accept any certificate (what a user
// who clicked through the warning for a self-signed one gets).
export async function launch({ args = [], ignoreHTTPSErrors = false } = {}) {
  const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'farhand-chromium-'));
  const context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: CHROMIUM,
    headless: true,
    ignoreHTTPSErrors,
    viewport: { width: 1024, height: 640 },
    args: ['--headless', '--no-sandbox', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync', '--disable-quic', ...args],
  });
  return { context, close: async () => { await context.close(); fs.rmSync(userDataDir, { recursive: true, force: true }); } };
}

// Opens a page and records console errors and uncaught exceptions; waits until `ready`
// holds in the page (by default: the operator page's API exists).
export async function open(context, url, ready = () => window.farhand !== undefined) {
  const page = await context.newPage();
  const errors = [];
  page.on('console', (m) => { if (m.type() === 'error') errors.push(m.text()); });
  page.on('pageerror', (e) => errors.push(String(e)));
  await page.goto(url);
  await page.waitForFunction(ready, null, { timeout: 60000 });
  return { page, errors };
}

export async function screenshot(page, name) {
  fs.mkdirSync(ARTIFACTS, { recursive: true });
  const file = path.join(ARTIFACTS, name);
  const png = await page.screenshot({ path: file });
  return { file, png };
}

// Counts robot-orange pixels of a PNG inside rectangles (fractions of the image), decoding
// the PNG in the page itself (no image library needed). Returns one count per rectangle.
export async function robotPixels(page, png, rects = [[0, 0, 1, 1]]) {
  return page.evaluate(async ({ b64, rects }) => {
    const img = new Image();
    img.src = `data:image/png;base64,${b64}`;
    await img.decode();
    const c = document.createElement('canvas');
    c.width = img.width; c.height = img.height;
    const ctx = c.getContext('2d');
    ctx.drawImage(img, 0, 0);
    const d = ctx.getImageData(0, 0, c.width, c.height).data;
    return rects.map(([x0, y0, x1, y1]) => {
      let n = 0;
      for (let y = Math.floor(y0 * c.height); y < Math.floor(y1 * c.height); y++) {
        for (let x = Math.floor(x0 * c.width); x < Math.floor(x1 * c.width); x++) {
          const i = 4 * (y * c.width + x);
          const r = d[i], g = d[i + 1], b = d[i + 2];
          if (r > 120 && r > 1.4 * g && b < 0.5 * r) n++;
        }
      }
      return n;
    });
  }, { b64: png.toString('base64'), rects });
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

export async function until(what, fn, timeoutMs = 20000, everyMs = 100) {
  const end = Date.now() + timeoutMs;
  let last;
  while (Date.now() < end) {
    last = await fn();
    if (last) return last;
    await sleep(everyMs);
  }
  throw new Error(`timed out after ${timeoutMs} ms waiting for ${what}`);
}
