// Headless-Chromium check of an mcscan evaluate report (tests/pipeline/test_evaluate.cpp runs it).
// Opens the HTML from disk through the DevTools protocol, fails on console errors, uncaught
// exceptions or any request that leaves the file (http/https/ws), waits until the report says
// its 3D view has rendered (window.__mcscanReport.ready), and saves a screenshot of that view.
//
// node report_check.mjs --html FILE --screenshot OUT.png [--chromium /usr/bin/chromium]
//                       [--modules DIR (report/node_modules, for `ws`)] [--selector CSS] [--timeout-s 30]
// Prints one JSON line {ok, errors[], requests_blocked[], ready, webgl, clip}; exit 0 when ok.
import { spawn } from 'node:child_process';
import { mkdtempSync, rmSync, writeFileSync, existsSync } from 'node:fs';
import { createRequire } from 'node:module';
import { tmpdir } from 'node:os';
import { join, resolve, dirname } from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';

const args = {};
for (let i = 2; i < process.argv.length; i += 2) args[process.argv[i].replace(/^--/, '')] = process.argv[i + 1];
const here = dirname(fileURLToPath(import.meta.url));
const modules = resolve(args.modules || process.env.MCSCAN_REPORT_MODULES || join(here, '../../report/node_modules'));
const chromium = args.chromium || '/usr/bin/chromium';
const selector = args.selector || '#view3d';
const timeoutMs = 1000 * Number(args['timeout-s'] || 30);
if (!args.html || !args.screenshot) {
  console.error('usage: node report_check.mjs --html FILE --screenshot OUT.png [--chromium PATH] [--modules DIR]');
  process.exit(2);
}
if (!existsSync(join(modules, 'ws'))) {
  console.error(`report_check: the 'ws' package is not in ${modules}: run scripts/report-deps`);
  process.exit(2);
}
const WebSocket = createRequire(join(modules, 'noop.js'))('ws');

const profile = mkdtempSync(join(tmpdir(), 'mcscan-chromium-'));
const flags = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync',
  '--enable-unsafe-swiftshader', '--use-angle=swiftshader', '--window-size=1280,1000',
  `--user-data-dir=${profile}`, '--remote-debugging-port=0', 'about:blank'];
// TMPDIR inside the profile: Chromium's own scratch folders go away with it.
const browser = spawn(chromium, flags, { stdio: ['ignore', 'ignore', 'pipe'], env: { ...process.env, TMPDIR: profile } });
let exited = false;
browser.on('exit', () => { exited = true; });
let stderrText = '';
const result = { ok: false, errors: [], requests_blocked: [], ready: false, webgl: false };
let finishing = false;
const done = (code) => {
  if (finishing) return;
  finishing = true;
  console.log(JSON.stringify(result));
  const cleanup = () => {
    try { rmSync(profile, { recursive: true, force: true }); } catch { /* best effort */ }
    process.exit(code);
  };
  if (exited) return cleanup();
  browser.on('exit', cleanup);
  setTimeout(cleanup, 3000);  // do not hang on a browser that will not die
  try { browser.kill('SIGKILL'); } catch { cleanup(); }
};
const timer = setTimeout(() => { result.errors.push(`timeout after ${timeoutMs} ms`); done(1); }, timeoutMs);
browser.on('error', (e) => { result.errors.push(`cannot start ${chromium}: ${e.message}`); done(2); });

const endpoint = await new Promise((res) => {
  browser.stderr.on('data', (d) => {
    stderrText += d.toString();
    const m = stderrText.match(/DevTools listening on (ws:\/\/\S+)/);
    if (m) res(m[1]);
  });
  browser.on('exit', () => { if (!finishing) { result.errors.push('chromium exited early: ' + stderrText.slice(-500)); done(2); } });
});

const ws = new WebSocket(endpoint, { perMessageDeflate: false });
await new Promise((res, rej) => { ws.on('open', res); ws.on('error', rej); });
let nextId = 1;
const pending = new Map();
const listeners = [];
ws.on('message', (raw) => {
  const msg = JSON.parse(raw.toString());
  if (msg.id && pending.has(msg.id)) {
    const { res, rej } = pending.get(msg.id);
    pending.delete(msg.id);
    msg.error ? rej(new Error(JSON.stringify(msg.error))) : res(msg.result);
  } else if (msg.method) {
    for (const l of listeners) l(msg);
  }
});
const send = (method, params = {}, sessionId) => new Promise((res, rej) => {
  const id = nextId++;
  pending.set(id, { res, rej });
  ws.send(JSON.stringify({ id, method, params, ...(sessionId ? { sessionId } : {}) }));
});

try {
  const { targetId } = await send('Target.createTarget', { url: 'about:blank' });
  const { sessionId } = await send('Target.attachToTarget', { targetId, flatten: true });
  let loaded = false;
  listeners.push((m) => {
    if (m.sessionId !== sessionId) return;
    if (m.method === 'Runtime.exceptionThrown') {
      const d = m.params.exceptionDetails;
      result.errors.push('exception: ' + (d.exception?.description || d.text));
    } else if (m.method === 'Runtime.consoleAPICalled' && ['error', 'assert'].includes(m.params.type)) {
      result.errors.push('console.' + m.params.type + ': ' + m.params.args.map((a) => a.value ?? a.description).join(' '));
    } else if (m.method === 'Log.entryAdded' && m.params.entry.level === 'error') {
      result.errors.push('log: ' + m.params.entry.text + (m.params.entry.url ? ' (' + m.params.entry.url + ')' : ''));
    } else if (m.method === 'Network.requestWillBeSent') {
      const url = m.params.request.url;
      if (!/^(file|data|blob|about):/.test(url)) result.requests_blocked.push(url);
    } else if (m.method === 'Page.loadEventFired') {
      loaded = true;
    }
  });
  await send('Runtime.enable', {}, sessionId);
  await send('Log.enable', {}, sessionId);
  await send('Page.enable', {}, sessionId);
  await send('Network.enable', {}, sessionId);
  await send('Emulation.setDeviceMetricsOverride', { width: 1280, height: 1000, deviceScaleFactor: 1, mobile: false }, sessionId);
  await send('Page.navigate', { url: pathToFileURL(resolve(args.html)).href }, sessionId);
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  const evaluate = async (expr) => (await send('Runtime.evaluate', { expression: expr, returnByValue: true }, sessionId)).result.value;
  while (!loaded) await sleep(50);
  for (;;) {
    const state = await evaluate('window.__mcscanReport ? JSON.stringify(window.__mcscanReport) : null');
    if (state) {
      const s = JSON.parse(state);
      if (s.error) { result.errors.push('report: ' + s.error); break; }
      if (s.ready) { result.ready = true; result.webgl = !!s.webgl; break; }
    }
    await sleep(100);
  }
  const rect = JSON.parse(await evaluate(`(() => { const e = document.querySelector(${JSON.stringify(selector)});
    if (!e) return 'null'; e.scrollIntoView(); const r = e.getBoundingClientRect();
    return JSON.stringify({x: r.left + window.scrollX, y: r.top + window.scrollY, width: r.width, height: r.height, scale: 1}); })()`));
  if (!rect || rect.width < 1 || rect.height < 1) {
    result.errors.push(`no visible element ${selector}`);
  } else {
    await sleep(300);  // let the render loop draw after scrolling
    const shot = await send('Page.captureScreenshot', { format: 'png', clip: rect, captureBeyondViewport: true }, sessionId);
    writeFileSync(args.screenshot, Buffer.from(shot.data, 'base64'));
    result.clip = rect;
  }
  await sleep(200);  // late console errors
} catch (e) {
  result.errors.push('devtools: ' + e.message);
}
clearTimeout(timer);
result.ok = result.ready && result.errors.length === 0 && result.requests_blocked.length === 0;
done(result.ok ? 0 : 1);
