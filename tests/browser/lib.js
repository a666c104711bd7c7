// Shared pieces of the browser tests and the viewer benchmark: start `matryoshka view`, launch
// Debian's chromium through puppeteer-core, raw HTTP/WebSocket requests, and a small PNG decoder
// (independent of libpng and of the browser) to compare pixels.
'use strict';

const { spawn, execFileSync } = require('child_process');
const fs = require('fs');
const http = require('http');
const os = require('os');
const path = require('path');
const zlib = require('zlib');

const CLI = process.env.MATRYOSHKA_CLI || path.resolve(__dirname, '../../build/matryoshka');
const SHARED = process.env.MATRYOSHKA_SHARED_DATA || path.resolve(__dirname, '../../../shared/data');

function tempDir(prefix) {
  const base = process.env.MATRYOSHKA_TEST_TMP || os.tmpdir();
  fs.mkdirSync(base, { recursive: true });
  return fs.mkdtempSync(path.join(base, prefix));
}

function run(args, options = {}) {
  return execFileSync(CLI, args, { encoding: 'utf8', stdio: ['ignore', 'pipe', 'pipe'], ...options });
}

// Starts the viewer; resolves once it printed its URL line.
function startViewer(args, { cwd } = {}) {
  return new Promise((resolve, reject) => {
    const proc = spawn(CLI, ['view', ...args, '--port', '0'], { cwd, stdio: ['ignore', 'pipe', 'pipe'] });
    let out = '', err = '';
    const timer = setTimeout(() => { proc.kill('SIGKILL'); reject(new Error('viewer printed no URL in 20 s: ' + err)); }, 20000);
    proc.stderr.on('data', d => { err += d; });
    proc.stdout.on('data', d => {
      out += d;
      const m = /^matryoshka view: (http:\/\/([^/]+)\/\?token=([0-9a-f]+))\n/.exec(out);
      if (m) {
        clearTimeout(timer);
        resolve({ proc, url: m[1], host: m[2], base: 'http://' + m[2], token: m[3], stderr: () => err,
                  exited: new Promise(r => proc.on('exit', (code, signal) => r({ code, signal }))) });
      }
    });
    proc.on('exit', code => { clearTimeout(timer); reject(new Error(`viewer exited with ${code}: ${err}`)); });
  });
}

async function stopViewer(v) {
  if (v.proc.exitCode !== null) return v.proc.exitCode;
  v.proc.kill('SIGTERM');
  const timer = setTimeout(() => v.proc.kill('SIGKILL'), 10000);
  const { code } = await v.exited;
  clearTimeout(timer);
  return code;
}

// GET with a raw path (no normalisation), optional headers; resolves {status, headers, body}.
function get(host, rawPath, headers = {}) {
  const [hostname, port] = host.split(':');
  return new Promise((resolve, reject) => {
    // A fresh connection per request (agent: false): a kept-alive socket that the server closes after
    // its idle timeout would race with the next request ("socket hang up").
    const req = http.request({ hostname, port, path: rawPath, method: 'GET', headers, agent: false }, res => {
      const chunks = [];
      res.on('data', c => chunks.push(c));
      res.on('end', () => resolve({ status: res.statusCode, headers: res.headers, body: Buffer.concat(chunks) }));
    });
    req.on('upgrade', (res, socket) => { socket.destroy(); resolve({ status: res.statusCode, headers: res.headers, body: Buffer.alloc(0) }); });
    req.on('error', reject);
    req.setTimeout(30000, () => req.destroy(new Error('timeout')));
    req.end();
  });
}

function upgradeHeaders(extra = {}) {
  return { Connection: 'Upgrade', Upgrade: 'websocket', 'Sec-WebSocket-Version': '13',
           'Sec-WebSocket-Key': 'dGhlIHNhbXBsZSBub25jZQ==', 'Sec-WebSocket-Protocol': 'matryoshka-view', ...extra };
}

function chromiumPath() {
  for (const p of ['/usr/lib/chromium/chromium', process.env.CHROMIUM, '/usr/bin/chromium'])
    if (p && fs.existsSync(p)) return p;
  throw new Error('chromium not found (scripts/install-deps.sh installs it)');
}

async function launchBrowser() {
  const puppeteer = require('puppeteer-core');
  return puppeteer.launch({
    executablePath: chromiumPath(),
    headless: true,
    args: ['--no-sandbox', '--disable-gpu', '--disable-dev-shm-usage', '--no-first-run', '--mute-audio',
           '--disable-background-timer-throttling', '--disable-renderer-backgrounding', '--disable-backgrounding-occluded-windows'],
  });
}

async function openViewer(browser, url, { width = 900, height = 640, fragment = '' } = {}) {
  const page = await browser.newPage();
  await page.setViewport({ width, height });
  const errors = [];
  page.on('pageerror', e => errors.push(String(e)));
  await page.goto(url + fragment, { waitUntil: 'load' });
  await page.waitForFunction(() => window.viewer && window.viewer.ready(), { timeout: 60000, polling: 50 });
  page.errors = errors;
  return page;
}

// 8-bit RGBA or RGB, non-interlaced PNG -> {width, height, rgba: Buffer}.
function decodePng(buffer) {
  const signature = Buffer.from([137, 80, 78, 71, 13, 10, 26, 10]);
  if (!buffer.subarray(0, 8).equals(signature)) throw new Error('not a PNG');
  let pos = 8, width = 0, height = 0, colorType = 0;
  const idat = [];
  while (pos < buffer.length) {
    const length = buffer.readUInt32BE(pos);
    const type = buffer.toString('latin1', pos + 4, pos + 8);
    const data = buffer.subarray(pos + 8, pos + 8 + length);
    if (type === 'IHDR') {
      width = data.readUInt32BE(0); height = data.readUInt32BE(4);
      if (data[8] !== 8 || data[12] !== 0) throw new Error('only 8-bit non-interlaced PNGs');
      colorType = data[9];
    } else if (type === 'IDAT') idat.push(data);
    else if (type === 'IEND') break;
    pos += 12 + length;
  }
  const channels = colorType === 6 ? 4 : colorType === 2 ? 3 : 0;
  if (!channels) throw new Error('only RGB/RGBA PNGs');
  const raw = zlib.inflateSync(Buffer.concat(idat));
  const stride = width * channels;
  const out = Buffer.alloc(width * height * 4);
  let prev = Buffer.alloc(stride), line = Buffer.alloc(stride);
  for (let y = 0; y < height; ++y) {
    const filter = raw[y * (stride + 1)];
    const src = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let i = 0; i < stride; ++i) {
      const a = i >= channels ? line[i - channels] : 0, b = prev[i], c = i >= channels ? prev[i - channels] : 0;
      let v = src[i];
      if (filter === 1) v += a;
      else if (filter === 2) v += b;
      else if (filter === 3) v += (a + b) >> 1;
      else if (filter === 4) {
        const p = a + b - c, pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c);
        v += pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
      }
      line[i] = v & 255;
    }
    for (let x = 0; x < width; ++x)
      for (let k = 0; k < 4; ++k) out[(y * width + x) * 4 + k] = k < channels ? line[x * channels + k] : 255;
    [prev, line] = [line, prev];
  }
  return { width, height, rgba: out };
}

// The canvas' pixels as RGBA bytes.
async function canvasPixels(page) {
  const r = await page.evaluate(() => {
    const c = document.getElementById('frame');
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    let s = '';
    for (let i = 0; i < d.length; i += 32768) s += String.fromCharCode.apply(null, d.subarray(i, i + 32768));
    return { width: c.width, height: c.height, data: btoa(s) };
  });
  return { width: r.width, height: r.height, rgba: Buffer.from(r.data, 'base64') };
}

function median(values) {
  if (!values.length) return NaN;
  const s = [...values].sort((a, b) => a - b);
  return s.length % 2 ? s[(s.length - 1) / 2] : (s[s.length / 2 - 1] + s[s.length / 2]) / 2;
}

// A drag across the canvas: `steps` pointer moves, `interval` ms apart.
async function drag(page, { dx = 300, dy = 60, steps = 40, interval = 16 } = {}) {
  const box = await (await page.$('#frame')).boundingBox();
  const x0 = box.x + box.width / 2 - dx / 2, y0 = box.y + box.height / 2 - dy / 2;
  await page.mouse.move(x0, y0);
  await page.mouse.down();
  for (let i = 1; i <= steps; ++i) {
    await page.mouse.move(x0 + (dx * i) / steps, y0 + (dy * i) / steps);
    await new Promise(r => setTimeout(r, interval));
  }
  await page.mouse.up();
}

// The same drag as pointer events dispatched inside the page: works in tabs that are not in front,
// whose real input events the browser holds back.
async function dragInPage(page, { dx = 300, dy = 60, steps = 40, interval = 16 } = {}) {
  await page.evaluate(async (dx, dy, steps, interval) => {
    const c = document.getElementById('frame');
    const r = c.getBoundingClientRect();
    const x0 = r.left + r.width / 2 - dx / 2, y0 = r.top + r.height / 2 - dy / 2;
    const fire = (type, x, y) => c.dispatchEvent(new PointerEvent(type, { clientX: x, clientY: y, pointerId: 7, bubbles: true, buttons: 1 }));
    fire('pointerdown', x0, y0);
    for (let i = 1; i <= steps; ++i) {
      fire('pointermove', x0 + (dx * i) / steps, y0 + (dy * i) / steps);
      await new Promise(res => setTimeout(res, interval));
    }
    fire('pointerup', x0 + dx, y0 + dy);
  }, dx, dy, steps, interval);
}

// Test harness: named steps, a summary line ctest and CI read ("N passed, N failed").
function harness() {
  const results = [];
  return {
    async step(name, fn) {
      const start = Date.now();
      try {
        await fn();
        results.push([name, true]);
        console.log(`[ PASS ] ${name} (${Date.now() - start} ms)`);
      } catch (e) {
        results.push([name, false]);
        console.log(`[ FAIL ] ${name}: ${e && e.stack ? e.stack : e}`);
      }
    },
    finish() {
      const passed = results.filter(r => r[1]).length, failed = results.length - passed;
      console.log(`${passed} passed, ${failed} failed`);
      process.exitCode = failed || !results.length ? 1 : 0;
    },
  };
}

function assert(condition, message) { if (!condition) throw new Error(message); }

module.exports = { CLI, SHARED, tempDir, run, startViewer, stopViewer, get, upgradeHeaders, launchBrowser, openViewer,
                   decodePng, canvasPixels, median, drag, dragInPage, harness, assert };
