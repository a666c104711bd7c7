// The viewer page: keeps the view state (also in the URL fragment), sends it to the server over a
// WebSocket, draws the frames that come back, and exposes window.viewer for automation.
'use strict';

(() => {
  const token = new URLSearchParams(location.search).get('token') || '';
  const canvas = document.getElementById('frame');
  const ctx = canvas.getContext('2d');
  const overlay = document.getElementById('overlay');
  const overlayText = document.getElementById('overlay-text');
  const progress = document.getElementById('progress');
  const progressBar = document.getElementById('progress-bar');
  const statusLine = document.getElementById('status');
  const messageLine = document.getElementById('message');
  const surfacesBox = document.getElementById('surfaces');
  const methodSelect = document.getElementById('method');
  const sizeSelect = document.getElementById('size');
  const saveLink = document.getElementById('save');
  const palette = [[0.92, 0.78, 0.58], [0.3, 0.55, 0.9], [0.85, 0.25, 0.2], [0.4, 0.8, 0.4], [0.9, 0.85, 0.3], [0.7, 0.4, 0.85]];
  const defaults = { azimuth: 30, elevation: 25, zoom: 1 };

  let socket = null;
  let hello = null;          // the server's description of the volume, limits, initial state
  let histogram = null;
  let state = null;          // {azimuth, elevation, zoom, width, height, method, surfaces}
  let fitWindow = true;      // image size follows the canvas' size on screen
  let seq = 0;               // sequence number of the newest state sent
  let frameId = 0;           // frames displayed so far
  let lastFrame = null;      // header of the frame on screen
  let activeCounts = [];     // active cells per surface of the frame on screen
  const sentAt = new Map();  // seq -> performance.now() of the input that produced it
  const latencies = [];      // ms from input to the first frame displayed for it (or a newer one)
  let firstShownSeq = 0;     // newest seq whose first frame has been displayed
  const waiters = [];        // viewer.set() promises: {seq, resolve, reject}
  const shown = [];          // the last 2000 frames displayed, for automation and benchmarks
  let drawChain = Promise.resolve();
  let newestArrived = 0;     // seq of the newest frame received (older ones still decoding are dropped)

  function clone(x) { return JSON.parse(JSON.stringify(x)); }
  function clamp(v, lo, hi) { return Math.min(hi, Math.max(lo, v)); }
  function hex(c) { return '#' + c.map(v => Math.round(clamp(v, 0, 1) * 255).toString(16).padStart(2, '0')).join(''); }
  function unhex(h) { return [1, 3, 5].map(i => parseInt(h.substr(i, 2), 16) / 255); }
  function showMessage(text) { messageLine.textContent = text || ''; }

  function readFragment() {
    const m = /(?:^#|&)state=([^&]*)/.exec(location.hash);
    if (!m) return null;
    try { return JSON.parse(decodeURIComponent(m[1])); } catch (e) { showMessage('ignored a malformed #state in the URL'); return null; }
  }
  let fragmentTimer = null;
  function writeFragment() {
    clearTimeout(fragmentTimer);
    fragmentTimer = setTimeout(() => {
      history.replaceState(null, '', location.pathname + location.search + '#state=' + encodeURIComponent(JSON.stringify(state)));
    }, 100);
  }
  function saveHref() {
    return '/frame.png?token=' + encodeURIComponent(token) + '&state=' + encodeURIComponent(JSON.stringify(state));
  }

  function fitSize() {
    const r = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const max = hello ? hello.limits.max_side : 4096;
    return [clamp(Math.round(r.width * dpr), 16, max), clamp(Math.round(r.height * dpr), 16, max)];
  }

  // ---- sending ----
  function send(interactive) {
    if (!socket || socket.readyState !== WebSocket.OPEN || !state) return seq;
    seq += 1;
    sentAt.set(seq, firstInputAt !== null ? firstInputAt : performance.now());
    firstInputAt = null;
    if (sentAt.size > 2000) sentAt.delete(sentAt.keys().next().value);
    socket.send(JSON.stringify({ type: 'state', seq, interactive, state }));
    writeFragment();
    saveLink.href = saveHref();
    return seq;
  }
  // Input is sent at once: the server renders only the newest state it has, so a burst of events
  // costs one frame, and waiting for an animation frame would only add latency.
  let firstInputAt = null;   // time of the oldest input not yet sent: latency counts from the event
  function changed() {
    if (firstInputAt === null) firstInputAt = performance.now();
    send(true);
  }

  // ---- frames ----
  function onFrame(buffer) {
    const view = new DataView(buffer);
    const headLength = view.getUint32(0, true);
    const head = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, headLength)));
    const blob = new Blob([new Uint8Array(buffer, 4 + headLength)], { type: head.format === 'png' ? 'image/png' : 'image/jpeg' });
    newestArrived = Math.max(newestArrived, head.seq);
    drawChain = drawChain.then(async () => {
      // A newer frame has arrived already: skip decoding this one, unless it is the final one of its state.
      if (head.seq < newestArrived && !head.final) return;
      const bitmap = await createImageBitmap(blob, { colorSpaceConversion: 'none', premultiplyAlpha: 'none' });
      if (canvas.width !== head.view_width || canvas.height !== head.view_height) {
        canvas.width = head.view_width;
        canvas.height = head.view_height;
      }
      ctx.imageSmoothingEnabled = head.width !== head.view_width;
      ctx.clearRect(0, 0, canvas.width, canvas.height);
      ctx.drawImage(bitmap, 0, 0, head.view_width, head.view_height);
      bitmap.close();
      frameId += 1;
      lastFrame = head;
      activeCounts = head.active_cells_per_surface || [];
      const now = performance.now();
      let latency = null;
      if (head.seq > firstShownSeq) {
        const t = sentAt.get(head.seq);
        if (t !== undefined) { latency = now - t; latencies.push(latency); }
        firstShownSeq = head.seq;
      }
      shown.push({ id: frameId, seq: head.seq, at: now, latency, final: head.final, format: head.format, width: head.width,
                   height: head.height, seconds: head.seconds, active_cells: head.active_cells,
                   active_cells_per_surface: head.active_cells_per_surface, isovalues: head.state.surfaces.map(x => x.isovalue) });
      if (shown.length > 2000) shown.shift();
      updateStatus(head);
      updateCounts();
      for (let i = waiters.length - 1; i >= 0; --i) {
        if (head.final && head.seq >= waiters[i].seq) { waiters[i].resolve(api.state()); waiters.splice(i, 1); }
      }
    }).catch(e => showMessage('could not draw a frame: ' + e));
  }

  function updateStatus(h) {
    const ms = (h.seconds * 1000).toFixed(1);
    const render = (h.render_seconds * 1000).toFixed(1), encode = (h.encode_seconds * 1000).toFixed(1);
    const mb = (h.bytes_touched / 1e6).toFixed(1);
    statusLine.textContent = `${ms} ms/frame (render ${render} + encode ${encode}) · ${h.active_cells.toLocaleString('en')} active cells · ` +
      `${mb} MB touched · ${h.width}×${h.height}${h.width !== h.view_width ? ' of ' + h.view_width + '×' + h.view_height : ''} · ` +
      `level ${h.level} · ${h.format.toUpperCase()}`;
  }

  // ---- surfaces UI ----
  function sliderStep() {
    if (!hello) return 1;
    const v = hello.volume;
    return v.integer ? 1 : (v.max - v.min) / 1000 || 1;
  }
  function drawHistogram(c, isovalue) {
    const w = c.width = c.clientWidth * (window.devicePixelRatio || 1) || 280;
    const h = c.height = 36 * (window.devicePixelRatio || 1);
    const g = c.getContext('2d');
    g.clearRect(0, 0, w, h);
    if (histogram && histogram.counts.length) {
      const counts = histogram.counts;
      let top = 0;
      for (const n of counts) top = Math.max(top, Math.log1p(n));
      g.fillStyle = '#4a5a78';
      for (let i = 0; i < counts.length; ++i) {
        const bh = top > 0 ? (Math.log1p(counts[i]) / top) * h : 0;
        g.fillRect((i / counts.length) * w, h - bh, Math.max(1, w / counts.length - 0.5), bh);
      }
    }
    if (hello) {
      const v = hello.volume;
      const x = v.max > v.min ? ((isovalue - v.min) / (v.max - v.min)) * w : 0;
      g.fillStyle = '#f0c060';
      g.fillRect(x - 1, 0, 2, h);
    }
  }
  function buildSurfaces() {
    surfacesBox.textContent = '';
    state.surfaces.forEach((s, index) => {
      const box = document.createElement('div');
      box.className = 'surface';
      const hist = document.createElement('canvas');
      hist.className = 'histogram';
      const row1 = document.createElement('div'); row1.className = 'row';
      const slider = document.createElement('input');
      slider.type = 'range'; slider.className = 'isovalue';
      slider.min = hello.volume.min; slider.max = hello.volume.max; slider.step = sliderStep(); slider.value = s.isovalue;
      const number = document.createElement('input');
      number.type = 'number'; number.className = 'isovalue-number';
      number.min = hello.volume.min; number.max = hello.volume.max; number.step = 'any'; number.value = s.isovalue;
      row1.append(slider, number);
      const row2 = document.createElement('div'); row2.className = 'row';
      const color = document.createElement('input');
      color.type = 'color'; color.value = hex(s.color); color.title = 'colour';
      const opacity = document.createElement('input');
      opacity.type = 'range'; opacity.className = 'opacity'; opacity.min = 0; opacity.max = 1; opacity.step = 0.01; opacity.value = s.opacity;
      opacity.title = 'opacity';
      const count = document.createElement('span'); count.className = 'count';
      const remove = document.createElement('button'); remove.type = 'button'; remove.className = 'remove'; remove.textContent = '×';
      remove.title = 'remove this surface'; remove.disabled = state.surfaces.length <= 1;
      row2.append(color, opacity, count, remove);
      box.append(hist, row1, row2);
      surfacesBox.append(box);
      const setIso = (v, fromNumber) => {
        if (!Number.isFinite(v)) return;
        s.isovalue = clamp(v, hello.volume.min, hello.volume.max);
        if (fromNumber) slider.value = s.isovalue; else number.value = s.isovalue;
        drawHistogram(hist, s.isovalue);
        changed();
      };
      slider.addEventListener('input', () => setIso(parseFloat(slider.value), false));
      number.addEventListener('input', () => setIso(parseFloat(number.value), true));
      color.addEventListener('input', () => { s.color = unhex(color.value); changed(); });
      opacity.addEventListener('input', () => { s.opacity = parseFloat(opacity.value); changed(); });
      remove.addEventListener('click', () => { state.surfaces.splice(index, 1); buildSurfaces(); changed(); });
      requestAnimationFrame(() => drawHistogram(hist, s.isovalue));
    });
    document.getElementById('add-surface').disabled = state.surfaces.length >= hello.limits.max_surfaces;
    updateCounts();
  }
  function updateCounts() {
    surfacesBox.querySelectorAll('.surface').forEach((box, i) => {
      const n = activeCounts[i];
      box.querySelector('.count').textContent = n === undefined ? '' : n.toLocaleString('en') + ' cells';
    });
  }
  function redrawHistograms() {
    surfacesBox.querySelectorAll('.surface').forEach((box, i) => {
      if (state.surfaces[i]) drawHistogram(box.querySelector('canvas.histogram'), state.surfaces[i].isovalue);
    });
  }

  // ---- camera interaction ----
  let drag = null;
  canvas.addEventListener('pointerdown', e => {
    drag = { x: e.clientX, y: e.clientY };
    try { canvas.setPointerCapture(e.pointerId); } catch (err) { /* a synthetic pointer (automation) has no capture */ }
    canvas.classList.add('dragging');
  });
  canvas.addEventListener('pointermove', e => {
    if (!drag || !state) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag = { x: e.clientX, y: e.clientY };
    state.azimuth = ((state.azimuth - dx * 0.4) % 360 + 360) % 360;
    state.elevation = clamp(state.elevation + dy * 0.4, -89, 89);
    changed();
  });
  const endDrag = () => { drag = null; canvas.classList.remove('dragging'); };
  canvas.addEventListener('pointerup', endDrag);
  canvas.addEventListener('pointercancel', endDrag);
  canvas.addEventListener('wheel', e => {
    if (!state) return;
    e.preventDefault();
    state.zoom = clamp(state.zoom * Math.exp(-e.deltaY * 0.0015), 0.05, 1000);
    changed();
  }, { passive: false });
  function resetView() {
    Object.assign(state, defaults);
    changed();
  }
  canvas.addEventListener('dblclick', resetView);
  document.getElementById('reset').addEventListener('click', resetView);
  methodSelect.addEventListener('change', () => { state.method = methodSelect.value; send(false); });
  sizeSelect.addEventListener('change', () => {
    fitWindow = sizeSelect.value === 'fit';
    const [w, h] = fitWindow ? fitSize() : [parseInt(sizeSelect.value, 10), parseInt(sizeSelect.value, 10)];
    state.width = w; state.height = h;
    send(false);
  });
  let resizeTimer = null;
  window.addEventListener('resize', () => {
    if (!fitWindow || !state) return;
    clearTimeout(resizeTimer);
    resizeTimer = setTimeout(() => {
      const [w, h] = fitSize();
      if (w !== state.width || h !== state.height) { state.width = w; state.height = h; send(false); }
      redrawHistograms();
    }, 200);
  });
  document.getElementById('add-surface').addEventListener('click', () => {
    const v = hello.volume;
    const used = state.surfaces.length;
    state.surfaces.push({ isovalue: v.integer ? Math.round((v.min + v.max) / 2) : (v.min + v.max) / 2,
                          color: palette[used % palette.length], opacity: 0.5 });
    buildSurfaces();
    changed();
  });
  document.getElementById('copy-link').addEventListener('click', async () => {
    writeFragment();
    const link = location.pathname + location.search + '#state=' + encodeURIComponent(JSON.stringify(state));
    try { await navigator.clipboard.writeText(location.origin + link); showMessage('link copied'); }
    catch (e) { showMessage('copy this page\'s address: it holds the whole view'); }
  });

  function syncControls() {
    methodSelect.value = state.method;
    const sizes = ['256', '512', '1024', '2048'];
    sizeSelect.value = !fitWindow && state.width === state.height && sizes.includes(String(state.width)) ? String(state.width) : 'fit';
    buildSurfaces();
  }

  // ---- tree progress, histogram ----
  function showTree(tree) {
    if (!tree || tree.state === 'ready') { overlay.hidden = true; return; }
    overlay.hidden = false;
    if (tree.state === 'building') {
      progress.hidden = false;
      progressBar.style.width = (100 * (tree.fraction || 0)).toFixed(1) + '%';
      overlayText.textContent = `Building the interval tree (${tree.label || 'preprocess'}): ${(100 * (tree.fraction || 0)).toFixed(0)}%`;
    } else {
      progress.hidden = true;
      overlayText.textContent = 'The tree could not be built: ' + (tree.message || 'unknown error');
    }
  }

  // ---- connection ----
  function connect() {
    overlay.hidden = false;
    overlayText.textContent = 'Connecting…';
    const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
    socket = new WebSocket(`${scheme}://${location.host}/ws?token=${encodeURIComponent(token)}`, 'matryoshka-view');
    socket.binaryType = 'arraybuffer';
    socket.onmessage = e => {
      if (typeof e.data !== 'string') { onFrame(e.data); return; }
      const m = JSON.parse(e.data);
      if (m.type === 'hello') {
        hello = m;
        histogram = m.histogram;
        const v = m.volume;
        document.getElementById('volume-info').textContent =
          `${v.name} · ${v.dims.join('×')} ${v.type} · values ${v.min}…${v.max}`;
        const fromUrl = readFragment();
        if (!state) {
          state = Object.assign(clone(m.state), fromUrl || {});
          if (fromUrl && fromUrl.width && fromUrl.height) fitWindow = false;
          if (fitWindow) { [state.width, state.height] = fitSize(); }
        }
        syncControls();
        showTree(m.tree);
        send(false);
      } else if (m.type === 'status') {
        if (m.histogram) { histogram = m.histogram; redrawHistograms(); }
        showTree(m.tree);
        if (m.tree && m.tree.state === 'ready') send(false);
      } else if (m.type === 'error') {
        showMessage(m.message);
        for (let i = waiters.length - 1; i >= 0; --i) {
          if (m.seq && waiters[i].seq === m.seq) { waiters[i].reject(new Error(m.message)); waiters.splice(i, 1); }
        }
      } else if (m.type === 'busy') {
        overlay.hidden = false;
        progress.hidden = true;
        overlayText.textContent = m.message;
      }
    };
    socket.onclose = e => {
      overlay.hidden = false;
      progress.hidden = true;
      if (overlayText.textContent.startsWith('busy')) return;
      overlayText.textContent = `Disconnected from the viewer (${e.code}${e.reason ? ': ' + e.reason : ''}). Reload to reconnect.`;
      for (const w of waiters.splice(0)) w.reject(new Error('disconnected'));
    };
  }

  // ---- automation ----
  const api = {
    state() {
      const s = state ? clone(state) : {};
      s.frame = lastFrame ? { id: frameId, seconds: lastFrame.seconds, active_cells: lastFrame.active_cells,
                              width: lastFrame.width, height: lastFrame.height, level: lastFrame.level,
                              format: lastFrame.format, final: lastFrame.final, seq: lastFrame.seq,
                              active_cells_per_surface: lastFrame.active_cells_per_surface,
                              bytes_touched: lastFrame.bytes_touched }
                          : { id: 0 };
      return s;
    },
    // Applies a partial state; resolves with the new state once its full-quality frame is on screen.
    set(partial) {
      return new Promise((resolve, reject) => {
        if (!state) { reject(new Error('not connected yet')); return; }
        const next = Object.assign(clone(state), clone(partial || {}));
        delete next.frame;
        if (partial && (partial.width || partial.height)) fitWindow = false;
        state = next;
        syncControls();
        const s = send(false);
        waiters.push({ seq: s, resolve, reject });
      });
    },
    // Input-to-frame latencies (ms) measured so far; clear() starts a new measurement.
    latencies() { return latencies.slice(); },
    // The frames displayed (newest last): {id, seq, at, latency, final, format, width, height, seconds,
    // active_cells, active_cells_per_surface, isovalues}.
    frames() { return shown.slice(); },
    clearLatencies() { latencies.length = 0; },
    ready() { return !!(hello && lastFrame); },
    saveUrl: saveHref,
  };
  window.viewer = api;
  connect();
})();
