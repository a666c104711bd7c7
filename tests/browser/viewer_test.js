// `matryoshka view` in a real Chromium: token and path rules, drags and sliders, pixels against
// `matryoshka render`, hostile messages, several tabs, the busy answer, background tree builds and
// a clean stop on SIGTERM.
'use strict';

const fs = require('fs');
const path = require('path');
const lib = require('./lib');
const { assert } = lib;

async function main() {
  const t = lib.harness();
  const dir = lib.tempDir('viewer-');
  const vol = path.join(dir, 'noise.vol');
  lib.run(['generate', 'noise', '--dims', '96', '80', '72', '-o', vol]);
  lib.run(['preprocess', vol, '-o', path.join(dir, 'noise.tree'), '--tree', 'ordered']);
  const info = JSON.parse(lib.run(['info', vol, '--json']));
  const mid = Math.round((info.min + info.max) / 2);
  const viewer = await lib.startViewer([vol, '--iso', String(mid)]);
  const browser = await lib.launchBrowser();
  const host = viewer.host, token = viewer.token;

  try {
    await t.step('every request without the token gets 403', async () => {
      for (const p of ['/', '/index.html', '/viewer.js', '/viewer.css', '/frame.png', '/info.json', '/nothing', '/?token=0000', '/?token=' + token.slice(0, -1)]) {
        const r = await lib.get(host, p);
        assert(r.status === 403, `${p}: ${r.status}`);
      }
      const ws = await lib.get(host, '/ws', lib.upgradeHeaders());
      assert(ws.status === 403, `WebSocket upgrade without token: ${ws.status}`);
      const wrong = await lib.get(host, '/ws?token=deadbeef', lib.upgradeHeaders());
      assert(wrong.status === 403, `WebSocket upgrade with a wrong token: ${wrong.status}`);
      const cookie = await lib.get(host, '/viewer.js', { Cookie: 'matryoshka_token_1=' + token });
      assert(cookie.status === 403, `a cookie for another port must not count: ${cookie.status}`);
      const foreign = await lib.get(host, '/ws?token=' + token, lib.upgradeHeaders({ Origin: 'http://evil.example' }));
      assert(foreign.status === 403, `WebSocket from a foreign origin: ${foreign.status}`);
    });

    await t.step('paths outside the assets are 404, and nothing outside is served', async () => {
      const q = '?token=' + token;
      for (const p of ['/../../etc/passwd', '/%2e%2e/%2e%2e/etc/passwd', '/..%2f..%2fetc%2fpasswd', '/%252e%252e/etc/passwd',
                       '/etc/passwd', '//etc/passwd', '/viewer.js/../../../etc/passwd', '/assets/viewer.js', '/.%2e/.%2e/etc/passwd',
                       '/' + path.basename(vol)]) {
        const r = await lib.get(host, p + q);
        assert(r.status === 404 || r.status === 400 || r.status === 403, `${p}: status ${r.status}`);
        assert(r.status === 404, `${p}: expected 404, got ${r.status}`);
        assert(!r.body.toString('latin1').includes('root:'), `${p}: served /etc/passwd`);
      }
      // libwebsockets drops a request whose path decodes to a NUL before it reaches the server's
      // code: the connection closes and nothing is served.
      const nul = await lib.get(host, '/index.html%00.png' + q).catch(e => ({ status: 'closed', body: Buffer.alloc(0) }));
      assert(nul.status === 404 || nul.status === 'closed', '%00: ' + nul.status);
      const ok = await lib.get(host, '/viewer.js' + q);
      assert(ok.status === 200 && ok.headers['content-type'].startsWith('text/javascript'), 'viewer.js with the token');
      const page = await lib.get(host, '/' + q);
      assert(/HttpOnly/.test(page.headers['set-cookie']), 'the page sets an HttpOnly cookie');
      assert(/default-src 'none'/.test(page.headers['content-security-policy']), 'the page has a CSP');
    });

    let page;
    await t.step('the page loads and shows a frame', async () => {
      page = await lib.openViewer(browser, viewer.url);
      const s = await page.evaluate(() => window.viewer.state());
      for (const k of ['azimuth', 'elevation', 'zoom', 'width', 'height', 'method', 'surfaces', 'frame'])
        assert(k in s, 'state has ' + k);
      assert(s.frame.id >= 1 && s.frame.active_cells > 0, 'a frame with active cells: ' + JSON.stringify(s.frame));
      assert(s.surfaces.length === 1 && s.surfaces[0].isovalue === mid, 'the --iso surface');
      assert(page.errors.length === 0, 'page errors: ' + page.errors.join('; '));
    });

    await t.step('a drag changes azimuth and elevation and delivers new frames', async () => {
      await page.evaluate(() => window.viewer.set({ width: 256, height: 256 }));
      const before = await page.evaluate(() => window.viewer.state());
      await lib.drag(page, { dx: 200, dy: 80, steps: 30, interval: 20 });
      await page.waitForFunction(f => window.viewer.state().frame.final && window.viewer.state().frame.id > f, { timeout: 20000, polling: 20 }, before.frame.id);
      const after = await page.evaluate(() => window.viewer.state());
      assert(Math.abs(after.azimuth - before.azimuth) > 10, `azimuth ${before.azimuth} -> ${after.azimuth}`);
      assert(after.elevation > before.elevation + 5, `elevation ${before.elevation} -> ${after.elevation}`);
      assert(after.frame.id >= before.frame.id + 3, `frames ${before.frame.id} -> ${after.frame.id}`);
      // The URL fragment holds the state: reopening it restores the view.
      await new Promise(r => setTimeout(r, 300));
      const href = await page.evaluate(() => location.href);
      assert(href.includes('#state='), 'the fragment holds the state');
      const again = await lib.openViewer(browser, href);
      const restored = await again.evaluate(() => window.viewer.state());
      assert(Math.abs(restored.azimuth - after.azimuth) < 1e-9 && Math.abs(restored.elevation - after.elevation) < 1e-9,
             `link restores the camera: ${restored.azimuth},${restored.elevation} vs ${after.azimuth},${after.elevation}`);
      await again.close();
    });

    const scenes = [
      { azimuth: 30, elevation: 25, zoom: 1, width: 240, height: 200, method: 'exact',
        surfaces: [{ isovalue: mid, color: [0.9, 0.75, 0.55], opacity: 1 }] },
      { azimuth: 217.5, elevation: -40, zoom: 1.7, width: 321, height: 177, method: 'exact',
        surfaces: [{ isovalue: mid - 20, color: [0.3, 0.5, 0.9], opacity: 0.35 }, { isovalue: mid + 15, color: [0.9, 0.7, 0.5], opacity: 1 }] },
      { azimuth: 90, elevation: 0, zoom: 0.8, width: 200, height: 200, method: 'marmitt',
        surfaces: [{ isovalue: mid, color: [0.5, 0.9, 0.5], opacity: 1 }] },
    ];
    const cliPng = (s, name) => {
      const scene = { volume: vol, surfaces: s.surfaces, camera: { azimuth: s.azimuth, elevation: s.elevation, zoom: s.zoom },
                      image: { width: s.width, height: s.height }, method: s.method };
      const file = path.join(dir, name + '.json');
      fs.writeFileSync(file, JSON.stringify(scene));
      const png = path.join(dir, name + '.png');
      lib.run(['render', '--scene', file, '-o', png]);
      return fs.readFileSync(png);
    };

    await t.step('viewer.set(state) shows the pixels matryoshka render writes', async () => {
      for (const [i, s] of scenes.entries()) {
        await page.evaluate(st => window.viewer.set(st), s);
        const shown = await lib.canvasPixels(page);
        const expected = lib.decodePng(cliPng(s, 'scene' + i));
        assert(shown.width === expected.width && shown.height === expected.height, `scene ${i}: size ${shown.width}x${shown.height}`);
        let differing = 0;
        for (let k = 0; k < shown.rgba.length; ++k) if (shown.rgba[k] !== expected.rgba[k]) ++differing;
        assert(differing === 0, `scene ${i}: ${differing} of ${shown.rgba.length} bytes differ`);
      }
    });

    await t.step('/frame.png and Save PNG are byte-identical to matryoshka render', async () => {
      const s = scenes[1];
      const r = await lib.get(host, '/frame.png?token=' + token + '&state=' + encodeURIComponent(JSON.stringify(s)));
      assert(r.status === 200 && r.headers['content-type'] === 'image/png', 'frame.png: ' + r.status);
      assert(r.body.equals(cliPng(s, 'still')), 'frame.png bytes differ from the CLI PNG');
      await page.evaluate(st => window.viewer.set(st), s);
      const href = await page.$eval('#save', a => a.href);
      const saved = await page.evaluate(async h => { const b = await (await fetch(h)).arrayBuffer(); return btoa(String.fromCharCode(...new Uint8Array(b))); }, href);
      assert(Buffer.from(saved, 'base64').equals(r.body), 'Save PNG bytes differ');
      const bad = await lib.get(host, '/frame.png?token=' + token + '&state=' + encodeURIComponent('{"width":100000,"height":-5}'));
      assert(bad.status === 400 && /'(width|height)' must be between 1 and 4096/.test(bad.body.toString()),
             'frame.png refuses a huge or negative size: ' + bad.status + ' ' + bad.body);
    });

    await t.step('the isovalue slider changes the surface and its active cells match the tree', async () => {
      await page.evaluate(st => window.viewer.set(st), scenes[0]);
      for (const q of [mid - 25, mid + 10, mid + 30]) {
        const before = await page.evaluate(() => window.viewer.state().frame.id);
        await page.$eval('.surface input.isovalue', (el, v) => { el.value = v; el.dispatchEvent(new Event('input', { bubbles: true })); }, q);
        await page.waitForFunction((f, v) => { const s = window.viewer.state(); return s.frame.id > f && s.frame.final && s.surfaces[0].isovalue === v; },
                                   { timeout: 20000, polling: 20 }, before, q);
        const s = await page.evaluate(() => window.viewer.state());
        const count = JSON.parse(lib.run(['query', path.join(dir, 'noise.tree'), '--volume', vol, '--isovalue', String(q), '--json']));
        const expected = count.queries[0].active_cells;
        assert(s.frame.active_cells === expected, `q=${q}: viewer ${s.frame.active_cells}, tree ${expected}`);
        const label = await page.$eval('.surface .count', el => el.textContent);
        assert(label.replace(/,/g, '').startsWith(String(expected)), 'count label: ' + label);
      }
    });

    await t.step('hostile messages get an error back and the server keeps serving', async () => {
      const replies = await page.evaluate(async () => {
        const ws = new WebSocket(`ws://${location.host}/ws`, 'matryoshka-view');
        ws.binaryType = 'arraybuffer';
        const got = [];
        ws.onmessage = e => { if (typeof e.data === 'string') got.push(JSON.parse(e.data)); };
        await new Promise((res, rej) => { ws.onopen = res; ws.onerror = rej; });
        const big = 'x'.repeat(70000);
        const many = Array.from({ length: 10000 }, () => ({ isovalue: 1 }));
        const messages = [
          'not json', '{"type":"state","state":{"azimuth":NaN}}', '{"type":"state","state":{"azimuth":1e308}}',
          '{"type":"state","state":{"width":-5}}', '{"type":"state","state":{"width":100000,"height":100000}}',
          JSON.stringify({ type: 'state', state: { surfaces: many } }), '{"type":"state","state":{"zoom":0}}',
          '{"type":"state","state":{"surfaces":[{"isovalue":"x"}]}}', '{"type":"state","state":{"method":"../../etc"}}',
          '{"type":"launch"}', '[]', '{"type":"state","seq":-1,"state":{}}', '{"type":"state","state":{"surfaces":[]}}',
          JSON.stringify({ type: 'state', state: { azimuth: 1 }, pad: big }),
          '{"type":"state","state":{"surfaces":[{"isovalue":1e308}]}}', '{"type":"state","state":{"elevation":1e-320,"width":1.5}}',
        ];
        for (const m of messages) ws.send(m);
        ws.send(new Uint8Array([1, 2, 3, 255]).buffer);
        await new Promise(r => setTimeout(r, 1500));
        ws.close();
        return { sent: messages.length + 1, got };
      });
      const errors = replies.got.filter(m => m.type === 'error');
      assert(errors.length >= replies.sent - 1, `${errors.length} errors for ${replies.sent} hostile messages: ` +
             JSON.stringify(replies.got.map(m => m.message)));
      for (const e of errors) assert(typeof e.message === 'string' && e.message.length < 400, 'a one-line message');
      const s = await page.evaluate(st => window.viewer.set(st), scenes[0]);
      assert(s.frame.final && s.frame.id > 0, 'still serving after hostile messages');
    });

    await t.step('four tabs dragging at once all keep getting frames', async () => {
      const tabs = [];
      for (let i = 0; i < 4; ++i) {
        const p = await lib.openViewer(browser, viewer.url, { width: 600, height: 500 });
        await p.evaluate(() => window.viewer.set({ width: 256, height: 256 }));
        tabs.push(p);
      }
      const before = await Promise.all(tabs.map(p => p.evaluate(() => window.viewer.state().frame.id)));
      await Promise.all(tabs.map(p => lib.dragInPage(p, { dx: 250, dy: 40, steps: 40, interval: 25 })));
      await Promise.all(tabs.map((p, i) => p.waitForFunction(f => window.viewer.state().frame.id > f + 2 && window.viewer.state().frame.final,
                                                            { timeout: 30000, polling: 50 }, before[i])));
      const after = await Promise.all(tabs.map(p => p.evaluate(() => window.viewer.state().frame.id)));
      for (let i = 0; i < 4; ++i) assert(after[i] > before[i] + 2, `tab ${i}: ${before[i]} -> ${after[i]} frames`);
      const r = await lib.get(host, '/info.json?token=' + token);
      assert(r.status === 200, 'server up after the tabs');
      await Promise.all(tabs.map(p => p.close()));
    });
    await page.close();
  } finally {
    await t.step('SIGTERM stops the viewer cleanly', async () => {
      const code = await lib.stopViewer(viewer);
      assert(code === 0, 'exit code ' + code + ': ' + viewer.stderr());
    });
  }

  await t.step('a missing tree is built in the background with progress, and a tiny budget answers busy', async () => {
    const big = path.join(dir, 'big.vol');
    // 224³ takes about 2.3 s to index here in 14 MB (200³: 0.9 s; under ASan 14 times as long):
    // the page (opened before the viewer starts) must connect while the build is still running,
    // on a machine twice as fast too.
    lib.run(['generate', 'noise', '--dims', '224', '224', '224', '-o', big]);
    const before = fs.readdirSync(dir).sort();
    const bigInfo = JSON.parse(lib.run(['info', big, '--json']));
    const p = await browser.newPage();
    const v = await lib.startViewer([big, '--build-tree', 'normal', '--memory', String(14 << 20), '--iso', String(bigInfo.max - 2)]);
    try {
      const seen = [];
      await p.goto(v.url + '#state=' + encodeURIComponent(JSON.stringify({ width: 128, height: 128 })), { waitUntil: 'load' });
      const start = Date.now();
      while (Date.now() - start < 180000) {  // a bound for a sanitizer build, not a wait
        const st = await p.evaluate(() => ({ overlay: !document.getElementById('overlay').hidden,
                                             text: document.getElementById('overlay-text').textContent,
                                             ready: window.viewer.ready() }));
        seen.push(st);
        if (st.ready) break;
        await new Promise(r => setTimeout(r, 50));
      }
      assert(seen.some(s => s.overlay && /Building the interval tree/.test(s.text)), 'progress shown: ' + JSON.stringify(seen.slice(0, 3)));
      assert(seen[seen.length - 1].ready, 'a frame once the tree is built');
      assert(fs.existsSync(path.join(dir, 'big.tree')), 'the tree file is written beside the volume');
      // The first tab holds most of the 14 MB budget; a second connection is refused with a clear message.
      const q = await browser.newPage();
      await q.goto(v.url, { waitUntil: 'load' });
      await q.waitForFunction(() => /busy/.test(document.getElementById('overlay-text').textContent), { timeout: 20000, polling: 50 });
      await p.close();
      await q.close();
    } finally {
      assert((await lib.stopViewer(v)) === 0, 'clean exit');
    }
    const after = fs.readdirSync(dir).sort();
    const added = after.filter(f => !before.includes(f));
    assert(added.length === 1 && added[0] === 'big.tree', 'only the tree was added: ' + added.join(', '));
  });

  await t.step('SIGTERM during a background tree build leaves no file behind', async () => {
    const huge = path.join(dir, 'huge.vol');
    // 256³: 1.3 s to index here, 11 s under ASan; what matters is catching its writing phase.
    lib.run(['generate', 'sphere', '--dims', '256', '256', '256', '-o', huge]);
    const before = fs.readdirSync(dir).sort();
    const v = await lib.startViewer([huge, '--build-tree', 'normal']);
    try {
      // SIGTERM once the build has begun writing its output, not after a fixed sleep that a fast
      // machine outruns or a slow one never reaches. The output is an unnamed O_TMPFILE in `dir`
      // (the link reads "DIR/#INODE (deleted)") or, without O_TMPFILE, ".huge.tree.tmp.PID.*".
      const fdDir = '/proc/' + v.proc.pid + '/fd';
      const writing = () => {
        if (fs.readdirSync(dir).some(f => f.startsWith('.huge.tree.tmp.'))) return true;
        let fds = [];
        try { fds = fs.readdirSync(fdDir); } catch (e) { return false; }
        return fds.some(fd => {
          try { return fs.readlinkSync(path.join(fdDir, fd)).startsWith(path.join(dir, '#')); } catch (e) { return false; }
        });
      };
      const start = Date.now();
      while (!writing() && !fs.existsSync(path.join(dir, 'huge.tree')) && Date.now() - start < 180000) {
        await new Promise(r => setTimeout(r, 2));
      }
      assert(writing(), 'the build was seen writing its temporary file');
    } finally {
      // Stopped whatever happened above: a viewer left running keeps this script from exiting.
      const code = await lib.stopViewer(v);
      assert(code === 0, 'exit code ' + code);
    }
    const after = fs.readdirSync(dir).sort();
    assert(JSON.stringify(after) === JSON.stringify(before), 'left behind: ' + after.filter(f => !before.includes(f)).join(', '));
  });

  await t.step('with levels of detail, zooming out draws a coarser level and zooming in level 0', async () => {
    const lvol = path.join(dir, 'levels.vol');
    lib.run(['generate', 'noise', '--dims', '128', '128', '128', '-o', lvol]);
    lib.run(['preprocess', lvol, '-o', path.join(dir, 'levels.tree'), '--levels', '2']);
    const v = await lib.startViewer([lvol]);
    try {
      const p = await lib.openViewer(browser, v.url);
      const far = await p.evaluate(() => window.viewer.set({ width: 128, height: 128, zoom: 0.3 }));
      assert(far.frame.level >= 1, 'zoomed out: level ' + far.frame.level);
      const status = await p.$eval('#status', el => el.textContent);
      assert(status.includes('level ' + far.frame.level), 'the status line shows the level: ' + status);
      const near = await p.evaluate(() => window.viewer.set({ width: 512, height: 512, zoom: 4 }));
      assert(near.frame.level === 0, 'zoomed in: level ' + near.frame.level);
      await p.close();
    } finally {
      assert((await lib.stopViewer(v)) === 0, 'clean exit');
    }
  });

  await browser.close();
  fs.rmSync(dir, { recursive: true, force: true });
  t.finish();
}

main().catch(e => { console.error(e); console.log('0 passed, 1 failed'); process.exit(1); });
