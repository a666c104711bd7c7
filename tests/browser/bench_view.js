// Viewer latencies in a real headless Chromium: pointer drag -> frame on screen, frames shown in a
// 2-second drag, isovalue slider -> frame (each frame checked against the tree's count for its
// isovalue), and four tabs dragging at once. Prints a table; --json FILE writes the numbers.
//
//   NODE_PATH=build/browser/node_modules node tests/browser/bench_view.js [--volume V.vol] [--iso 56] [--size 512] [--json F]
//
// Without --volume it imports ../shared/data/aneurism (or generates a 256^3 noise volume).
'use strict';

const fs = require('fs');
const path = require('path');
const lib = require('./lib');

function option(name, fallback) {
  const i = process.argv.indexOf(name);
  return i >= 0 && i + 1 < process.argv.length ? process.argv[i + 1] : fallback;
}
if (process.argv.includes('--help')) {
  console.log('usage: bench_view.js [--volume V.vol] [--iso Q] [--size N] [--seconds S] [--json FILE]');
  process.exit(0);
}

async function main() {
  const dir = lib.tempDir('bench-view-');
  let vol = option('--volume', '');
  if (!vol) {
    const aneurism = path.join(lib.SHARED, 'aneurism', 'aneurism.nhdr');
    vol = path.join(dir, 'volume.vol');
    if (fs.existsSync(aneurism)) lib.run(['import', aneurism, '-o', vol]);
    else lib.run(['generate', 'noise', '--dims', '256', '256', '256', '-o', vol]);
  }
  const tree = vol.replace(/\.[^./]*$/, '') + '.tree';
  if (!fs.existsSync(tree)) lib.run(['preprocess', vol, '-o', tree]);
  const iso = Number(option('--iso', '56'));
  const size = Number(option('--size', '512'));
  const seconds = Number(option('--seconds', '2'));
  const surface = { isovalue: iso, color: [0.9, 0.75, 0.55], opacity: 1 };
  const viewer = await lib.startViewer([vol, '--iso', String(iso)]);
  const browser = await lib.launchBrowser();
  const results = { volume: vol, size, iso, seconds };
  try {
    const page = await lib.openViewer(browser, viewer.url, { width: size + 340, height: size + 40 });
    await page.evaluate((s, surf) => window.viewer.set({ width: s, height: s, azimuth: 30, elevation: 25, zoom: 1, surfaces: [surf] }), size, surface);

    // 1. A continuous drag with real pointer events, one move per 16 ms.
    const before = await page.evaluate(() => { window.viewer.clearLatencies(); return window.viewer.state().frame.id; });
    const t0 = Date.now();
    await lib.drag(page, { dx: 400, dy: 100, steps: Math.round((seconds * 1000) / 16), interval: 16 });
    const dragMs = Date.now() - t0;
    const frames = await page.evaluate(f => window.viewer.frames().filter(x => x.id > f), before);
    // Frames shown in the first `seconds` of the drag (puppeteer's moves may stretch the drag itself).
    const dragFrames = frames.filter(x => x.at <= frames[0].at + seconds * 1000);
    const lat = await page.evaluate(() => window.viewer.latencies());
    results.drag = { ms: dragMs, frames_displayed: dragFrames.length, latency_median_ms: lib.median(lat),
                     latency_p90_ms: lat.sort((a, b) => a - b)[Math.floor(lat.length * 0.9)] || NaN, samples: lat.length,
                     resolution: [...new Set(dragFrames.map(x => x.width + 'x' + x.height))].join(' '),
                     server_ms_median: lib.median(dragFrames.map(x => x.seconds * 1000)) };

    // 2. The isovalue slider dragged across a range, one input per 16 ms.
    const info = JSON.parse(lib.run(['info', vol, '--json']));
    const lo = Math.max(info.min, iso - 40), hi = Math.min(info.max, iso + 40);
    const counts = new Map();
    const integer = !/f32|f64/.test(info.type);
    await page.evaluate(s => window.viewer.set({ surfaces: [s] }), surface);
    const before2 = await page.evaluate(() => { window.viewer.clearLatencies(); return window.viewer.state().frame.id; });
    await page.evaluate(async (lo, hi, steps) => {
      const el = document.querySelector('.surface input.isovalue');
      for (let i = 0; i <= steps; ++i) {
        el.value = lo + ((hi - lo) * i) / steps;
        el.dispatchEvent(new Event('input', { bubbles: true }));
        await new Promise(r => setTimeout(r, 16));
      }
    }, lo, hi, Math.round((seconds * 1000) / 16));
    await page.waitForFunction(f => window.viewer.state().frame.final && window.viewer.state().frame.id > f, { polling: 20, timeout: 30000 }, before2);
    const sliderFrames = await page.evaluate(f => window.viewer.frames().filter(x => x.id > f), before2);
    const sliderLat = await page.evaluate(() => window.viewer.latencies());
    let mismatched = 0;
    for (const f of sliderFrames) {
      const q = f.isovalues[0];
      if (!counts.has(q)) {
        const r = JSON.parse(lib.run(['query', tree, '--volume', vol, '--isovalue', String(q), '--json']));
        counts.set(q, r.queries[0].active_cells);
      }
      if (counts.get(q) !== f.active_cells) ++mismatched;
    }
    results.slider = { frames_displayed: sliderFrames.length, latency_median_ms: lib.median(sliderLat), samples: sliderLat.length,
                       isovalues: counts.size, frames_not_matching_their_isovalue: mismatched, integer_volume: integer };

    // 3. Four tabs dragging at once.
    const tabs = [];
    for (let i = 0; i < 4; ++i) {
      const p = await lib.openViewer(browser, viewer.url, { width: size + 340, height: size + 40 });
      await p.evaluate((s, surf) => window.viewer.set({ width: s, height: s, surfaces: [surf] }), size, surface);
      tabs.push(p);
    }
    const ids = await Promise.all(tabs.map(p => p.evaluate(() => window.viewer.state().frame.id)));
    await Promise.all(tabs.map(p => lib.dragInPage(p, { dx: 300, dy: 50, steps: Math.round((seconds * 1000) / 16), interval: 16 })));
    await new Promise(r => setTimeout(r, 500));
    const perTab = await Promise.all(tabs.map((p, i) => p.evaluate(f => window.viewer.state().frame.id - f, ids[i])));
    const up = await lib.get(viewer.host, '/info.json?token=' + viewer.token);
    results.tabs = { frames_per_tab: perTab, server_up: up.status === 200 };
    await Promise.all(tabs.map(p => p.close()));
  } finally {
    await browser.close();
    await lib.stopViewer(viewer);
  }
  const r = results;
  const rows = [
    ['what', 'result', 'target'],
    [`pointer move -> frame, median (${size}², ${r.drag.samples} samples)`, `${r.drag.latency_median_ms.toFixed(1)} ms (p90 ${r.drag.latency_p90_ms.toFixed(1)})`, '<= 50 ms'],
    [`distinct frames in the first ${seconds} s of a drag`, `${r.drag.frames_displayed} (${r.drag.resolution}; server ${r.drag.server_ms_median.toFixed(1)} ms/frame)`, '>= 20'],
    [`slider input -> frame, median (${r.slider.samples} samples)`, `${r.slider.latency_median_ms.toFixed(1)} ms`, '<= 80 ms'],
    ['slider frames whose active cells differ from the tree', `${r.slider.frames_not_matching_their_isovalue} of ${r.slider.frames_displayed}`, '0'],
    ['4 tabs dragging at once: frames per tab', r.tabs.frames_per_tab.join(', ') + (r.tabs.server_up ? ', server up' : ', SERVER DOWN'), 'all > 0'],
  ];
  const width = rows.reduce((w, row) => w.map((x, i) => Math.max(x, String(row[i]).length)), [0, 0, 0]);
  for (const row of rows) console.log('| ' + row.map((x, i) => String(x).padEnd(width[i])).join(' | ') + ' |');
  const out = option('--json', '');
  if (out) fs.writeFileSync(out, JSON.stringify(results, null, 2));
  fs.rmSync(dir, { recursive: true, force: true });
}

main().catch(e => { console.error(e); process.exit(1); });
