// Drives headless Chromium over the DevTools protocol on a pipe (--remote-debugging-pipe: no WebSocket, no npm
// package, works with Debian 12's node 18) against the operator console:
//   1. opens the page and waits until its event stream is live (prints "LIVE" so the caller can start the landing);
//   2. waits until the DOM shows the state "deviating" and an alert row, and records when each first appeared;
//   3. clicks "I have control" with a real mouse event at the button and waits until the row is acknowledged;
//   4. saves a screenshot and prints one JSON line with what it saw.
// usage: node console_browser.js CHROMIUM URL SCREENSHOT.png [TIMEOUT_S]   (environment: SHOT_SCALE, default 1)
'use strict';
const { spawn } = require('child_process');
const fs = require('fs');
const os = require('os');
const path = require('path');

const [chromium, url, shot, timeoutArg] = process.argv.slice(2);
if (!chromium || !url || !shot) {
  console.error('usage: node console_browser.js CHROMIUM URL SCREENSHOT.png [TIMEOUT_S]');
  process.exit(2);
}
const deadline = Date.now() + 1000 * Number(timeoutArg || 90);
const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'console-chromium-'));
const args = ['--headless=new', '--remote-debugging-pipe', '--disable-gpu', '--no-first-run', '--no-default-browser-check',
  '--disable-extensions', '--disable-background-networking', '--window-size=1280,1100', `--user-data-dir=${profile}`];
if (process.getuid && process.getuid() === 0) args.push('--no-sandbox');  // root (CI containers): no user namespace sandbox
const browser = spawn(chromium, [...args, 'about:blank'], { stdio: ['ignore', 'ignore', 'pipe', 'pipe', 'pipe'] });
let stderr = '';
browser.stdio[2].on('data', (d) => { stderr = (stderr + d).slice(-4000); });

// Messages are JSON, each ended by a NUL byte: fd 3 to the browser, fd 4 from it.
const pending = new Map();
let nextId = 1, inbuf = '';
browser.stdio[4].on('data', (chunk) => {
  inbuf += chunk.toString('utf8');
  let nul;
  while ((nul = inbuf.indexOf('\0')) >= 0) {
    const msg = JSON.parse(inbuf.slice(0, nul));
    inbuf = inbuf.slice(nul + 1);
    const p = msg.id && pending.get(msg.id);
    if (!p) continue;
    pending.delete(msg.id);
    if (msg.error) p.reject(new Error(`${p.method}: ${msg.error.message}`)); else p.resolve(msg.result);
  }
});
function send(method, params = {}, sessionId) {
  const id = nextId++;
  browser.stdio[3].write(JSON.stringify({ id, method, params, sessionId }) + '\0');
  return new Promise((resolve, reject) => pending.set(id, { resolve, reject, method }));
}

function fail(why) {
  console.error(`console_browser: FAIL: ${why}`);
  if (stderr) console.error(`chromium stderr (end):\n${stderr}`);
  browser.kill('SIGKILL');
  try { fs.rmSync(profile, { recursive: true, force: true }); } catch (e) { /* left in the temp folder */ }
  process.exit(1);
}
browser.on('exit', (code) => { if (pending.size) fail(`chromium exited (${code}) with requests unanswered`); });

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
async function main() {
  const { targetId } = await send('Target.createTarget', { url: 'about:blank' });
  const { sessionId } = await send('Target.attachToTarget', { targetId, flatten: true });
  const page = (method, params) => send(method, params, sessionId);
  const evaluate = async (expression) => {
    const r = await page('Runtime.evaluate', { expression, returnByValue: true, awaitPromise: true });
    if (r.exceptionDetails) throw new Error(`in the page: ${r.exceptionDetails.text} (${expression})`);
    return r.result.value;
  };
  const waitFor = async (what, expression) => {
    for (;;) {
      const v = await evaluate(expression);
      if (v) return v;
      if (Date.now() > deadline) fail(`timed out waiting for ${what}; the page shows: ` +
        JSON.stringify(await evaluate(`({state: document.body.dataset.state, reason: $('reason').textContent,
          link: $('link').textContent, rows: document.querySelectorAll('#alerts tr.alert-row').length,
          ack: $('ack-status').textContent})`)));
      await sleep(50);
    }
  };
  await page('Runtime.enable');
  await page('Page.enable');
  await page('Emulation.setDeviceMetricsOverride', { width: 1280, height: 1100, deviceScaleFactor: 1, mobile: false });
  await page('Page.navigate', { url });
  // Not 'complete': the MJPEG view keeps loading for as long as the stream lasts.
  await waitFor('the page to load', `document.readyState !== 'loading' && typeof $ === 'function'`);
  await waitFor('the event stream', `$('link').textContent === 'live'`);
  console.log('LIVE');
  // Recorded by the page itself at the moment it rendered them (Date.now(), the machine's clock).
  const deviatingAt = await waitFor('the state DEVIATING',
    `document.body.dataset.state === 'deviating' && $('state').textContent === 'DEVIATING' &&
     Number(document.body.dataset.stateSince)`);
  const alertRow = await waitFor('an alert row', `(() => {
    const tr = document.querySelector('#alerts tr.alert-row.deviation_alert');
    return tr && { id: tr.dataset.id, seen_ms: Number(tr.dataset.seenMs), text: tr.textContent };
  })()`);
  await waitFor('the button to be enabled', `!$('ack').disabled && $('ack').dataset.alertId === ${JSON.stringify(alertRow.id)}`);
  const box = await evaluate(`(() => { const r = $('ack').getBoundingClientRect();
    return { x: r.x + r.width / 2, y: r.y + r.height / 2 }; })()`);
  for (const type of ['mouseMoved', 'mousePressed', 'mouseReleased'])
    await page('Input.dispatchMouseEvent', { type, x: box.x, y: box.y, button: 'left', clickCount: 1 });
  const acked = await waitFor('the acknowledgement', `(() => {
    const tr = document.querySelector('#alerts tr.alert-row[data-id=${JSON.stringify(alertRow.id)}]');
    return tr && tr.dataset.acked === 'yes' && $('ack').disabled && $('ack-status').textContent; })()`);
  // Let the view and the timeline catch up for the picture.
  await waitFor('a frame in the view', `$('view').naturalWidth > 0`);
  await sleep(1500);
  // SHOT_SCALE (e.g. 0.7): a smaller picture, for the docs.
  const scale = Number(process.env.SHOT_SCALE || 1);
  const { data } = await page('Page.captureScreenshot',
    { format: 'png', clip: { x: 0, y: 0, width: 1280, height: 1100, scale } });
  fs.writeFileSync(shot, Buffer.from(data, 'base64'));
  const dom = await evaluate(`({ state: document.body.dataset.state, reason: $('reason').textContent,
    stage: $('stage').textContent, counters: $('counters').textContent,
    rows: [...document.querySelectorAll('#alerts tr.alert-row')].map((tr) => tr.textContent) })`);
  console.log(JSON.stringify({ deviating_ms: deviatingAt, alert_id: alertRow.id, alert_seen_ms: alertRow.seen_ms,
    ack_status: acked, dom }));
  const exited = new Promise((r) => browser.once('exit', r));
  await send('Browser.close').catch(() => {});
  await Promise.race([exited, sleep(5000)]);  // the profile folder is written until the browser has exited
  try { fs.rmSync(profile, { recursive: true, force: true }); } catch (e) { /* left in the temp folder */ }
  process.exit(0);
}
main().catch((e) => fail(e.message));
