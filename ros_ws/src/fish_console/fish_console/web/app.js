// fishrig console page: hand-written, no libraries. Live data over one websocket (/ws): JSON text
// messages (state ~10/s, steps) and binary frame packets (see fish_console/frames.py); control and
// set-up requests are POSTs carrying the access token (header X-Fishrig-Token).
'use strict';

const $ = (id) => document.getElementById(id);
const COL = {
  real: '#2a8cff',
  virtual: '#ff7a1a',
  target: '#3cc83c',
  viewport: '#ffd400',
  grid: 'rgba(30,50,70,.55)',
  right: 'rgba(79,179,255,.16)',
  left: 'rgba(255,160,60,.16)',
  reward: '#3ccf7a',
};
const TOPICS = [
  'camera/image_raw',
  'tracker/debug_image',
  'school/centroid',
  'virtual/centroid',
  'agent/step',
  'agent/reward',
  'display/image',
  'protocol/status',
];
const SERIES_N = 300;

// ---- token ------------------------------------------------------------------------------------
let token = sessionStorage.getItem('fishrig-token') || '';
(function takeTokenFromUrl() {
  const m = /(?:^#|&)token=([^&]+)/.exec(location.hash);
  if (m) {
    token = decodeURIComponent(m[1]);
    sessionStorage.setItem('fishrig-token', token);
    history.replaceState(null, '', location.pathname + location.search); // keep it off the screen
  }
})();
let control = false;

async function checkToken() {
  if (!token) {
    setControl(false);
    return;
  }
  try {
    const r = await fetch('/api/hello', { headers: { 'X-Fishrig-Token': token } });
    const j = await r.json();
    setControl(!!j.control);
    if (!j.control) toast('the token was not accepted: read-only', 'bad');
  } catch (e) {
    setControl(false);
  }
}
function setControl(on) {
  control = on;
  document.body.classList.toggle('locked', !on);
  $('access').textContent = on ? 'control unlocked' : 'read-only';
  $('access').className = 'pill ' + (on ? 'ok' : '');
  $('unlock').textContent = on ? 'lock' : 'unlock…';
}

let toastTimer = null;
function toast(text, kind) {
  const t = $('toast');
  t.textContent = text;
  t.className = 'show ' + (kind || '');
  clearTimeout(toastTimer);
  toastTimer = setTimeout(
    () => {
      t.className = '';
    },
    kind === 'bad' ? 8000 : 4000,
  );
}

async function post(path, body, quiet) {
  let r, j;
  try {
    r = await fetch(path, {
      method: 'POST',
      headers: { 'Content-Type': 'application/json', 'X-Fishrig-Token': token },
      body: JSON.stringify(body || {}),
    });
    j = await r.json();
  } catch (e) {
    toast(`${path}: ${e}`, 'bad');
    return null;
  }
  if (!r.ok || !j.ok) {
    toast(`refused (${r.status}): ${j.error || r.statusText}`, 'bad');
    return null;
  }
  if (!quiet) toast(j.message || 'done', 'ok');
  return j;
}

// ---- live data ----------------------------------------------------------------------------------
const live = { state: null, steps: [], frames: {}, bitmaps: {}, lastStateWall: 0, overlay: null };
const stats = {
  frames: { camera: [], mask: [], display: [] },
  received: { camera: 0, mask: 0, display: 0 },
  painted: { camera: 0, mask: 0, display: 0 },
  stateLatency: [],
};
window.fishrigStats = stats; // read by the benchmarks and tests
let ws = null,
  backoff = 500;

function wantedChannels() {
  const ch = [];
  if (document.hidden) return ch; // a tab nobody sees gets no frames (the console encodes fewer)
  const run = !$('tab-run').hidden;
  const maskOn = run ? layerOn('mask') : $('s-mask').checked;
  ch.push(maskOn ? 'mask' : 'camera');
  if (maskOn) ch.push('camera'); // the plain frame too, for when the mask stream pauses
  if (run && $('disp-frames').checked) ch.push('display');
  return ch;
}
function subscribe() {
  if (ws && ws.readyState === 1) ws.send(JSON.stringify({ type: 'subscribe', channels: wantedChannels() }));
}

function connect() {
  const url = (location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/ws';
  ws = new WebSocket(url);
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => {
    backoff = 500;
    setConn('live', 'ok');
    subscribe();
  };
  ws.onclose = () => {
    setConn('disconnected: retrying', 'bad');
    setTimeout(connect, backoff);
    backoff = Math.min(backoff * 2, 5000);
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data === 'string') onText(JSON.parse(ev.data));
    else onFrame(ev.data);
  };
}
function setConn(text, kind) {
  $('conn').textContent = text;
  $('conn').className = 'pill ' + kind;
}

function onText(m) {
  if (m.type === 'state') {
    live.state = m;
    live.lastStateWall = Date.now();
    if (m.step && m.step.stamp && Math.abs(Date.now() / 1000 - m.step.stamp) < 3600) {
      stats.stateLatency.push(Date.now() / 1000 - m.wall);
      if (stats.stateLatency.length > 500) stats.stateLatency.shift();
    }
    renderState(m);
  } else if (m.type === 'steps') {
    for (const s of m.steps) live.steps.push(s);
    if (live.steps.length > 1200) live.steps.splice(0, live.steps.length - 1200);
    drawSeries();
  } else if (m.type === 'hello') {
    live.steps = [];
  }
}

const CH = { 1: 'camera', 2: 'mask', 3: 'display' };
function onFrame(buf) {
  const dv = new DataView(buf);
  const channel = CH[dv.getUint8(0)];
  const n = dv.getUint32(4, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 8, n)));
  stats.received[channel] += 1;
  const blob = new Blob([new Uint8Array(buf, 8 + n)], { type: 'image/jpeg' });
  createImageBitmap(blob)
    .then((bmp) => {
      const old = live.bitmaps[channel];
      live.bitmaps[channel] = { bmp, header, t: Date.now() };
      if (old) old.bmp.close();
      requestAnimationFrame(() => paint(channel));
    })
    .catch(() => {});
}

function paint(channel) {
  const f = live.bitmaps[channel];
  if (!f || f.painted) return;
  f.painted = true;
  if (channel === 'display') drawDisplay();
  else drawCamera();
  // topic -> pixel: the frame's own stamp (wall-clock stamped sources) and console receive -> paint
  const now = Date.now() / 1000;
  stats.painted[channel] += 1;
  const arr = stats.frames[channel];
  arr.push({
    seq: f.header.seq,
    stamp: f.header.stamp,
    recv: f.header.recv,
    paint: now,
    fromStamp: now - f.header.stamp,
    fromRecv: now - f.header.recv,
  });
  if (arr.length > 2000) arr.shift();
}

// ---- drawing ----------------------------------------------------------------------------------------
function layerOn(name) {
  const el = document.querySelector(`#cam-toggles input[data-layer="${name}"]`);
  return el ? el.checked : false;
}

function fitCanvas(cv, w, h) {
  if (cv.width !== w || cv.height !== h) {
    cv.width = w;
    cv.height = h;
  }
}

function cameraFrame(maskWanted) {
  const mask = live.bitmaps.mask,
    cam = live.bitmaps.camera;
  if (maskWanted && mask && Date.now() - mask.t < 1500) return mask;
  return cam;
}

// a frozen camera frame for labelling classifier pixels (set-up tab)
const frozen = { id: null, img: null, w: 0, h: 0 };
const labels = { real: [], virtual: [] };

function drawFrozen(cv) {
  fitCanvas(cv, frozen.w, frozen.h);
  const g = cv.getContext('2d');
  g.drawImage(frozen.img, 0, 0);
  const r = Number($('cls-radius').value) || 4;
  for (const [kind, col] of [['real', '#ff3030'], ['virtual', '#3090ff']]) {
    g.strokeStyle = col;
    g.lineWidth = 2;
    for (const [u, v] of labels[kind]) {
      g.beginPath();
      g.arc(u, v, Math.max(3, r), 0, 2 * Math.PI);
      g.stroke();
    }
  }
  setText('s-cam-info', `frozen frame ${frozen.w}×${frozen.h}: click real / virtual fish`);
}

function drawCamera() {
  const run = !$('tab-run').hidden;
  const cv = run ? $('cam') : $('scam');
  if (!run && frozen.img) {
    drawFrozen(cv);
    return;
  }
  const maskWanted = run ? layerOn('mask') : $('s-mask').checked;
  const f = cameraFrame(maskWanted);
  if (!f) return;
  fitCanvas(cv, f.header.width, f.header.height);
  const g = cv.getContext('2d');
  g.drawImage(f.bmp, 0, 0);
  const info =
    `${f.header.src_width}×${f.header.src_height}` + (f === live.bitmaps.mask ? ' · tracker mask' : '');
  (run ? $('cam-info') : $('s-cam-info')).textContent = info;
  const ov = live.state && live.state.overlay;
  if (ov) {
    const k = f.header.width / f.header.src_width;
    const layers = run
      ? ['viewport', 'grid', 'target', 'virtual', 'real'].filter(layerOn)
      : ['viewport', 'grid'];
    drawPrims(g, ov.camera.prims, k, layers);
  }
  if (!run) drawClicks(g, f.header.width / f.header.src_width);
}

function drawPrims(g, p, k, layers) {
  const P = (q) => [q[0] * k, q[1] * k];
  g.save();
  g.lineWidth = 2;
  if (layers.includes('grid') && p.grid) {
    // dark dashes over light ones: visible on the bright backlit tank and on dark frames alike
    for (const [col, dash] of [
      ['rgba(255,255,255,.55)', []],
      [COL.grid, [6, 4]],
    ]) {
      g.strokeStyle = col;
      g.lineWidth = 1;
      g.setLineDash(dash);
      for (const s of p.grid) {
        g.beginPath();
        g.moveTo(s[0] * k, s[1] * k);
        g.lineTo(s[2] * k, s[3] * k);
        g.stroke();
      }
    }
    g.setLineDash([]);
    g.lineWidth = 2;
  }
  if (layers.includes('target') && p.target) {
    g.fillStyle = 'rgba(60,200,60,.18)';
    g.strokeStyle = COL.target;
    poly(g, p.target.rect.map(P));
    g.fill();
    g.stroke();
    if (p.target.point) cross(g, P(p.target.point), 7, COL.target, true);
  }
  if (layers.includes('viewport') && p.viewport) {
    g.strokeStyle = COL.viewport;
    poly(g, p.viewport.map(P));
    g.stroke();
  }
  if (layers.includes('virtual') && p.virtual) {
    const [x, y] = P(p.virtual.point);
    g.strokeStyle = COL.virtual;
    g.beginPath();
    g.arc(x, y, Math.max(4, p.virtual.r * k), 0, 2 * Math.PI);
    g.stroke();
    cross(g, [x, y], 6, COL.virtual);
  }
  if (layers.includes('real') && p.real) {
    const [x, y] = P(p.real);
    cross(g, [x, y], 11, COL.real);
    g.strokeStyle = COL.real;
    g.beginPath();
    g.arc(x, y, 6, 0, 2 * Math.PI);
    g.stroke();
  }
  g.restore();
}
function poly(g, pts) {
  g.beginPath();
  pts.forEach((q, i) => (i ? g.lineTo(q[0], q[1]) : g.moveTo(q[0], q[1])));
  g.closePath();
}
function cross(g, [x, y], r, col, tilted) {
  g.strokeStyle = col;
  g.lineWidth = 2;
  g.beginPath();
  if (tilted) {
    g.moveTo(x - r, y - r);
    g.lineTo(x + r, y + r);
    g.moveTo(x - r, y + r);
    g.lineTo(x + r, y - r);
  } else {
    g.moveTo(x - r, y);
    g.lineTo(x + r, y);
    g.moveTo(x, y - r);
    g.lineTo(x, y + r);
  }
  g.stroke();
}

function drawDisplay() {
  const cv = $('disp');
  const g = cv.getContext('2d');
  const f = live.bitmaps.display;
  const ov = live.state && live.state.overlay;
  if ($('disp-frames').checked && f && Date.now() - f.t < 2000) {
    fitCanvas(cv, f.header.width, f.header.height);
    g.drawImage(f.bmp, 0, 0);
    $('disp-info').textContent = `display/image ${f.header.src_width}×${f.header.src_height}`;
    if (ov) drawPrims(g, ov.display.prims, f.header.width / f.header.src_width, ['target']);
    return;
  }
  // no rendered frames (sim, or a window display): the virtual group drawn from virtual/centroid
  if (!ov) return;
  const [dw, dh] = ov.display.map.size;
  const w = 640,
    h = Math.round((640 * dh) / dw),
    k = w / dw;
  fitCanvas(cv, w, h);
  g.fillStyle = '#dce6f0';
  g.fillRect(0, 0, w, h);
  drawPrims(g, ov.display.prims, k, ['grid', 'target']);
  const v = ov.display.prims.virtual;
  const s = live.state;
  if (v) {
    const [x, y] = [v.point[0] * k, v.point[1] * k];
    const dir = s.step && s.step.action_absolute < 0 ? -1 : 1;
    const offs = [
      [0.075, 0.005],
      [0.005, -0.075],
      [-0.005, 0.07],
      [-0.07, 0],
    ];
    for (const [ox, oy] of offs)
      fish(
        g,
        x + dir * ox * ov.display.map.sx * k,
        y + oy * ov.display.map.sy * k,
        0.12 * ov.display.map.sx * k,
        dir,
      );
  }
  if (ov.display.prims.real)
    cross(
      g,
      ov.display.prims.real.map((q) => q * k),
      9,
      COL.real,
    );
  $('disp-info').textContent = v ? 'drawn from virtual/centroid' : 'no virtual fish shown';
}
function fish(g, x, y, len, dir) {
  g.save();
  g.translate(x, y);
  g.scale(dir, 1);
  g.fillStyle = '#585e66';
  g.beginPath();
  g.ellipse(0, 0, len * 0.4, len * 0.11, 0, 0, 2 * Math.PI);
  g.fill();
  g.fillStyle = '#c23b2b';
  g.beginPath();
  g.ellipse(len * 0.28, 0, len * 0.1, len * 0.08, 0, 0, 2 * Math.PI);
  g.fill();
  g.fillStyle = '#222';
  g.beginPath();
  g.moveTo(-len * 0.35, 0);
  g.lineTo(-len * 0.55, -len * 0.1);
  g.lineTo(-len * 0.55, len * 0.1);
  g.fill();
  g.restore();
}

function drawSeries() {
  const cv = $('series');
  const w = cv.clientWidth || 1200;
  fitCanvas(cv, Math.round(w), 220);
  const g = cv.getContext('2d');
  const W = cv.width,
    H = cv.height,
    L = 34,
    R = 34,
    T = 8,
    B = 18;
  g.fillStyle = '#05080b';
  g.fillRect(0, 0, W, H);
  const steps = live.steps.slice(-SERIES_N);
  const pw = (W - L - R) / SERIES_N;
  const X = (i) => L + (i + SERIES_N - steps.length) * pw;
  const Y = (v) => T + (1 - v) * (H - T - B);
  const YR = (r) => T + (1 - (r + 1) / 2) * (H - T - B);
  // target direction shading as contiguous bands (no_stimulus steps unshaded)
  let b0 = 0;
  for (let i = 1; i <= steps.length; i++) {
    const a = steps[b0],
      s = steps[i];
    const key = (q) => (q.mode === 'no_stimulus' ? 0 : q.direction);
    if (i === steps.length || key(s) !== key(a)) {
      if (key(a) !== 0) {
        g.fillStyle = key(a) > 0 ? COL.right : COL.left;
        g.fillRect(X(b0), T, X(i) - X(b0), H - T - B);
      }
      b0 = i;
    }
  }
  g.strokeStyle = '#2c3641';
  g.lineWidth = 1;
  g.fillStyle = '#8796a5';
  g.font = '11px system-ui';
  for (const v of [0, 0.5, 1]) {
    g.beginPath();
    g.moveTo(L, Y(v));
    g.lineTo(W - R, Y(v));
    g.stroke();
    g.fillText(v.toFixed(1), 6, Y(v) + 4);
  }
  g.fillText('x', 6, T + 24);
  g.fillStyle = COL.reward;
  g.fillText('+1', W - R + 6, YR(1) + 10);
  g.fillText('−1', W - R + 6, YR(-1));
  const line = (key, col, yf, dash) => {
    g.strokeStyle = col;
    g.lineWidth = 1.6;
    g.setLineDash(dash || []);
    g.beginPath();
    let pen = false;
    steps.forEach((s, i) => {
      const v = s[key];
      if (v === null || v === undefined) {
        pen = false;
        return;
      }
      const x = X(i) + pw / 2,
        y = yf(v);
      if (pen) g.lineTo(x, y);
      else g.moveTo(x, y);
      pen = true;
    });
    g.stroke();
    g.setLineDash([]);
  };
  line('reward_avg', COL.reward, YR, [4, 3]);
  line('x_virtual', COL.virtual, Y);
  line('x_real', COL.real, Y);
  g.fillStyle = COL.real;
  g.fillText('x_real', L + 6, H - 4);
  g.fillStyle = COL.virtual;
  g.fillText('x_virtual', L + 56, H - 4);
  if (steps.length) {
    g.fillStyle = '#8796a5';
    g.fillText(`step ${steps[steps.length - 1].step}`, W - R - 70, H - 4);
  }
}

// ---- state -> DOM -------------------------------------------------------------------------------------
const fmt = (v, d = 3) => (v === null || v === undefined || Number.isNaN(v) ? '–' : Number(v).toFixed(d));
function setText(id, v) {
  const e = $(id);
  if (e && e.textContent !== String(v)) e.textContent = v;
}

function renderState(s) {
  // alarms
  const al = $('alarms');
  const html =
    s.alarms.map((a) => `<div class="alarm">⚠ ${esc(a)}</div>`).join('') +
    s.warnings.map((a) => `<div class="warning">${esc(a)}</div>`).join('');
  if (al.dataset.html !== html) {
    al.innerHTML = html;
    al.dataset.html = html;
  }
  // tanks
  const sel = $('tank');
  const tanks = (s.tanks && s.tanks.length ? s.tanks : [s.namespace]).slice();
  if (!tanks.includes(s.namespace)) tanks.push(s.namespace);
  const key = tanks.join('|') + '#' + s.namespace;
  if (sel.dataset.key !== key) {
    sel.innerHTML = tanks
      .map((t) => `<option${t === s.namespace ? ' selected' : ''}>${esc(t)}</option>`)
      .join('');
    sel.dataset.key = key;
  }
  // agent
  const st = s.step;
  if (st) {
    setText('a-mode', st.mode);
    setText('a-dir', st.direction > 0 ? 'right ▶' : '◀ left');
    setText('a-step', st.step);
    setText('a-estep', st.episode_step);
    setText('a-eps', fmt(st.epsilon, 3));
    setText('a-state', st.w_virtual >= 0 ? `(${st.w_real}, ${st.w_virtual})` : `(${st.w_real}, –)`);
    setText('a-action', st.mode === 'no_stimulus' ? '–' : (st.action > 0 ? '+' : '') + st.action);
    setText('a-target', st.w_target >= 0 ? st.w_target : '–');
    setText('a-xreal', fmt(st.x_real));
    setText('a-xvirt', fmt(st.x_virtual));
    setText('a-reward', fmt(st.reward));
    setText('agent-age', `step ${fmt(s.health.ages['agent/step'], 1)} s ago`);
  }
  setText('a-ravg', fmt(s.reward_avg));
  drawQBars();
  // protocol
  const p = s.protocol;
  $('p-none').hidden = !!p;
  $('p-box').hidden = !p;
  if (p) {
    setText('p-phase', `${p.phase || '–'} (${p.mode || '–'})`);
    setText('p-index', p.phases ? `${Math.min((p.index ?? 0) + 1, p.phases)} of ${p.phases}` : '–');
    setText('p-step', p.steps ? `${p.step} of ${p.steps}` : '–');
    setText('p-time', `${fmtTime(p.elapsed_s)} / ${fmtTime(p.eta_s)}`);
    $('p-bar').style.width = p.steps ? `${Math.min(100, (100 * p.step) / p.steps)}%` : '0';
    setText('p-dir', p.run_dir ? `run folder ${p.run_dir}` : p.error || '');
    setText('p-age', `updated ${fmt(s.protocol_age, 1)} s ago`);
  }
  // health
  const tb = $('h-topics').tBodies[0];
  if (!tb.rows.length)
    tb.innerHTML = TOPICS.map((t) => `<tr data-t="${t}"><td>${t}</td><td></td><td></td></tr>`).join('');
  for (const row of tb.rows) {
    const t = row.dataset.t,
      r = s.health.rates[t],
      a = s.health.ages[t];
    row.cells[1].textContent = fmt(r, 1);
    row.cells[2].textContent = a === null ? 'never' : fmt(a, 1);
    const stalled = s.alarms.some((x) => x.startsWith(t + ':'));
    row.cells[2].className = stalled ? 'stall' : a === null ? 'dead' : '';
  }
  const tr = s.health.tracker;
  setText('h-tracker', tr ? `${fmt(tr.ms_per_frame, 2)}` : '–');
  setText('h-frames', tr ? `${tr.frames} / ${tr.no_fish} / ${tr.skipped}` : '–');
  const lat = s.health.step_latency_ms;
  setText('h-lat', lat && lat.n ? `${fmt(lat.p50, 1)} / ${fmt(lat.p99, 1)} ms` : '–');
  setText('h-missed', s.health.missed_boundaries);
  const dr = s.health.tracker_dropped;
  setText('h-drops', dr === null || dr === undefined ? '–' : `${(100 * dr).toFixed(1)} %`);
  setText('h-follow', fmt(s.health.following_r, 2));
  const nodes = Object.entries(s.health.nodes)
    .map(([n, alive]) => `<span class="${alive ? '' : 'gone'}">${esc(n)}</span>`)
    .join('');
  if ($('h-nodes').dataset.html !== nodes) {
    $('h-nodes').innerHTML = nodes;
    $('h-nodes').dataset.html = nodes;
  }
  // logs
  const logs = s.logs
    .slice(-30)
    .reverse()
    .map(
      (l) =>
        `<li class="${l.level}">${new Date(l.wall * 1000).toLocaleTimeString()} ` +
        `[${esc(l.name)}] ${esc(l.text)}</li>`,
    )
    .join('');
  if ($('logs').dataset.html !== logs) {
    $('logs').innerHTML = logs;
    $('logs').dataset.html = logs;
  }
  // control status
  const rec = s.recording;
  setText('c-rec', rec && rec.running ? '■ stop recording' : '● record');
  setText(
    'rec-status',
    rec ? (rec.running ? `recording to ${rec.path}` : `last: ${rec.path} (exit ${rec.exit_code})`) : '',
  );
  setText('c-pause', s.display.paused ? 'resume display' : 'pause display');
  setText(
    'disp-status',
    s.display.paused
      ? 'display paused (background only)'
      : s.display.pattern === 'aruco'
        ? 'calibration pattern shown'
        : '',
  );
  // set-up
  renderChecklist(s.checklist);
  renderProtocolRun(s.protocol_run, s.checklist);
  renderSetup(s);
  if (!live.bitmaps.display || !$('disp-frames').checked) requestAnimationFrame(drawDisplay);
  if (!live.bitmaps.camera && !live.bitmaps.mask) requestAnimationFrame(drawCamera);
}
// the Run tab's set-up checklist; the Run controls that need a set-up rig say why they are disabled
const NEEDS_SETUP = ['c-apply', 'c-left', 'c-right'];
function renderChecklist(ck) {
  if (!ck) return;
  const html = ck.items
    .map((i) => {
      const link = i.panel && !i.ok ? ` <a href="#${i.panel}" data-panel="${i.panel}">open its Set-up panel</a>` : '';
      const cls = i.ok ? 'ok' : i.waits || i.key === 'tracking' ? 'waits' : 'missing';
      return `<li class="${cls}" data-key="${esc(i.key)}"><b>${esc(i.label)}</b>` +
        `<small>${esc(i.detail)}</small>${link}</li>`;
    })
    .join('');
  if ($('ck-items').dataset.html !== html) {
    $('ck-items').innerHTML = html;
    $('ck-items').dataset.html = html;
  }
  setText('ck-summary', ck.ready ? 'the rig is set up' : ck.blocked);
  setText('c-blocked', ck.blocked ? `mode and guiding are off until then: ${ck.blocked}` : '');
  for (const id of NEEDS_SETUP) {
    $(id).disabled = !ck.ready;
    $(id).title = ck.blocked || '';
  }
}
function openSetupPanel(id) {
  document.querySelector("header nav button[data-tab='setup']").click();
  $(id).scrollIntoView({ block: 'start' });
}

// a protocol run started from this page (tools/protocol --attach, a child of the console)
function renderProtocolRun(pr, ck) {
  if (!pr) return;
  const files = (pr.protocols || []).join('|');
  if ($('p-file').dataset.files !== files) {
    $('p-file').innerHTML = (pr.protocols || []).map((f) => `<option>${esc(f)}</option>`).join('');
    $('p-file').dataset.files = files;
  }
  const r = pr.run;
  const reason = pr.active ? 'a run is active on this tank' : pr.blocked || (ck && ck.blocked) || '';
  $('p-start').disabled = !!reason;
  $('p-start').title = reason;
  $('p-stop').disabled = !pr.active;
  let line = reason && !pr.active ? `start is off: ${reason}` : '';
  if (r) line = `${r.name}: ${r.state}` + (r.label ? ` (${r.label})` : '') + ` — results in ${r.out}`;
  setText('p-run', line);
  const base = r ? `/api/protocol/report/${encodeURIComponent(r.name)}/` : '';
  for (const [id, f] of [['p-report', 'report.md'], ['p-results', 'results.json']]) {
    const has = !!(r && r.report && r.report.includes(f));
    $(id).hidden = !has;
    if (has && $(id).getAttribute('href') !== base + f) $(id).setAttribute('href', base + f);
  }
}

function esc(t) {
  return String(t).replace(
    /[&<>"']/g,
    (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' })[c],
  );
}
function fmtTime(s) {
  if (s === null || s === undefined) return '–';
  s = Math.round(s);
  return `${Math.floor(s / 60)}:${String(s % 60).padStart(2, '0')}`;
}

// ---- Q table ------------------------------------------------------------------------------------------
let qtable = null,
  qFetched = 0;
async function fetchQ() {
  try {
    const r = await fetch('/api/qtable');
    const j = await r.json();
    qtable = j.ok ? j.table : { error: j.error };
  } catch (e) {
    qtable = { error: String(e) };
  }
  qFetched = Date.now();
}
function qState() {
  const st = live.state && live.state.step;
  if (!qtable || !qtable.q || !st || st.w_virtual < 0) return null;
  let row = qtable.q[st.w_real] && qtable.q[st.w_real][st.w_virtual];
  if (row && qtable.variant === 'heading') row = row[0];
  return row;
}
let qBarsKey = '';
function drawPolicyBars(cv, g) {
  // policy:=ppo: the policy's probabilities of each delta w at the newest learned step (agent/policy)
  const pol = live.state && live.state.policy;
  setText('q-title', 'PPO π(Δw | observation)');
  setText('q-src', `${qtable.path.split('/').pop()}, MLP ${qtable.layers.join('-')}${pol && pol.step !== null ? `, step ${pol.step}` : ''}`);
  $('q-heat').disabled = true;
  if (!pol || !pol.probabilities.length) {
    g.fillStyle = '#8796a5';
    g.fillText('the policy acts in learned mode only: no probabilities yet', 6, 20);
    return;
  }
  const p = pol.probabilities,
    bw = cv.width / p.length,
    best = p.indexOf(Math.max(...p));
  p.forEach((v, i) => {
    const h = v * (cv.height - 26);
    g.fillStyle = i === best ? '#4fb3ff' : '#4a5866';
    g.fillRect(i * bw + 6, cv.height - 16 - h, bw - 12, Math.max(1, h));
    g.fillStyle = '#d9e1e8';
    g.fillText(`${qtable.actions[i] > 0 ? '+' : ''}${qtable.actions[i]}: ${v.toFixed(2)}`, i * bw + 6, cv.height - 3);
  });
}
function drawQBars() {
  if (Date.now() - qFetched > 10000) fetchQ();
  const st = live.state && live.state.step;
  const pol = live.state && live.state.policy;
  const key = `${qFetched}|${st ? st.w_real : ''}|${st ? st.w_virtual : ''}|${pol ? pol.step : ''}`;
  if (key === qBarsKey) return; // nothing new to draw
  qBarsKey = key;
  const cv = $('qbars'),
    g = cv.getContext('2d');
  g.fillStyle = '#05080b';
  g.fillRect(0, 0, cv.width, cv.height);
  g.font = '11px system-ui';
  if (qtable && qtable.kind === 'ppo') return drawPolicyBars(cv, g);
  setText('q-title', 'Q(state, ·)');
  $('q-heat').disabled = false;
  if (!qtable || qtable.error) {
    g.fillStyle = '#8796a5';
    const words = (qtable ? qtable.error : 'no Q table yet').split(' ');
    let line = '',
      y = 18;
    for (const w of words) {
      if (g.measureText(line + w).width > cv.width - 12) {
        g.fillText(line, 6, y);
        line = '';
        y += 14;
      }
      line += w + ' ';
    }
    g.fillText(line, 6, y);
    setText('q-src', '');
    return;
  }
  setText('q-src', `${qtable.path.split('/').pop()}, ${fmt(Date.now() / 1000 - qtable.mtime, 0)} s old`);
  const row = qState();
  if (!row) {
    g.fillStyle = '#8796a5';
    g.fillText('no virtual fish: no state', 6, 20);
    return;
  }
  const lo = Math.min(0, ...row),
    hi = Math.max(0, ...row),
    span = hi - lo || 1;
  const bw = cv.width / row.length,
    zero = 10 + (hi / span) * (cv.height - 26);
  const best = row.indexOf(Math.max(...row));
  row.forEach((v, i) => {
    const y = 10 + ((hi - v) / span) * (cv.height - 26);
    g.fillStyle = i === best ? '#4fb3ff' : '#4a5866';
    g.fillRect(i * bw + 6, Math.min(y, zero), bw - 12, Math.max(1, Math.abs(zero - y)));
    g.fillStyle = '#d9e1e8';
    g.fillText(
      `${qtable.actions[i] > 0 ? '+' : ''}${qtable.actions[i]}: ${v.toFixed(2)}`,
      i * bw + 6,
      cv.height - 3,
    );
  });
}
function drawHeat() {
  const cv = $('qheat'),
    g = cv.getContext('2d');
  g.fillStyle = '#05080b';
  g.fillRect(0, 0, cv.width, cv.height);
  if (!qtable || qtable.error) {
    g.fillStyle = '#ccc';
    g.fillText(qtable ? qtable.error : 'no table', 10, 20);
    return;
  }
  const m = qtable.max[0],
    a = qtable.argmax[0],
    W = m.length,
    pad = 36,
    c = (cv.width - pad) / W;
  const [lo, hi] = [Math.min(...m.flat()), Math.max(...m.flat())];
  g.font = '12px system-ui';
  g.textAlign = 'center';
  g.textBaseline = 'middle';
  for (let r = 0; r < W; r++)
    for (let v = 0; v < W; v++) {
      const t = (m[r][v] - lo) / (hi - lo || 1);
      const [cr, cg, cb] = [20 + 230 * t, 40 + 120 * t, 120 - 80 * t].map(Math.round);
      g.fillStyle = `rgb(${cr},${cg},${cb})`;
      g.fillRect(pad + v * c, r * c, c - 1, c - 1);
      g.fillStyle = t > 0.6 ? '#000' : '#fff';
      g.fillText(`${a[r][v] > 0 ? '+' : ''}${a[r][v]}`, pad + v * c + c / 2, r * c + c / 2);
    }
  const st = live.state && live.state.step;
  if (st && st.w_virtual >= 0) {
    g.strokeStyle = '#fff';
    g.lineWidth = 3;
    g.strokeRect(pad + st.w_virtual * c, st.w_real * c, c - 1, c - 1);
  }
  g.fillStyle = '#aaa';
  for (let i = 0; i < W; i++) {
    g.fillText(i, pad + i * c + c / 2, cv.height - 16 > W * c ? W * c + 10 : cv.height - 6);
    g.fillText(i, pad / 2, i * c + c / 2);
  }
  setText(
    'q-dialog-src',
    `${qtable.path}; rows w_real, columns w_virtual; range ${lo.toFixed(2)}..${hi.toFixed(2)}`,
  );
}

// ---- set-up --------------------------------------------------------------------------------------------
const clicks = {};
function renderSetup(s) {
  if (s.calibration) {
    setText('cal-path', s.calibration.path || '');
    const rows = 'abcdefgh'
      .split('')
      .map((k) => `<td>${k} = ${Number(s.calibration[k]).toPrecision(6)}</td>`);
    const html = `<tr>${rows.slice(0, 4).join('')}</tr><tr>${rows.slice(4).join('')}</tr>`;
    if ($('cal-now').dataset.html !== html) {
      $('cal-now').innerHTML = html;
      $('cal-now').dataset.html = html;
    }
  }
  const tp = s.tracker_params || {};
  for (const [id, k] of [
    ['t-threshold', 'threshold'],
    ['t-opening', 'opening_iterations'],
    ['t-kernel', 'kernel_size'],
  ]) {
    const el = $(id);
    if (tp[k] !== undefined && tp[k] !== null && document.activeElement !== el && !el.dataset.dirty)
      el.value = tp[k];
    setText(id + '-v', el.value);
  }
}
function drawClicks(g, k) {
  g.save();
  g.strokeStyle = '#ff4fd8';
  g.lineWidth = 2;
  g.fillStyle = '#ff4fd8';
  g.font = '12px system-ui';
  const W = g.canvas.width,
    H = g.canvas.height;
  for (const [name, v] of Object.entries(clicks)) {
    if (name === 'left' || name === 'right') {
      g.beginPath();
      g.moveTo(v * k, 0);
      g.lineTo(v * k, H);
      g.stroke();
      g.fillText(name, v * k + 3, 14);
    } else if (name === 'top' || name === 'bottom') {
      g.beginPath();
      g.moveTo(0, v * k);
      g.lineTo(W, v * k);
      g.stroke();
      g.fillText(name, 4, v * k - 3);
    } else {
      cross(g, [v[0] * k, v[1] * k], 8, '#ff4fd8', true);
      g.fillText(name, v[0] * k + 8, v[1] * k - 6);
    }
  }
  g.restore();
}
$('scam').addEventListener('click', (ev) => {
  const f = cameraFrame($('s-mask').checked);
  if (!f && !frozen.img) return;
  const [w, h] = frozen.img ? [frozen.w, frozen.h] : [f.header.src_width, f.header.src_height];
  const r = ev.target.getBoundingClientRect();
  const u = ((ev.clientX - r.left) / r.width) * w;
  const v = ((ev.clientY - r.top) / r.height) * h;
  const what = $('s-click').value;
  if (what === 'real' || what === 'virtual') {
    if (!frozen.img) {
      toast('freeze a camera frame first: the clicks label its pixels', 'bad');
      return;
    }
    labels[what].push([Math.round(u), Math.round(v)]);
    setText('cls-count', `${labels.real.length} real, ${labels.virtual.length} virtual`);
    drawCamera();
    return;
  }
  clicks[what] = what === 'left' || what === 'right' ? u : what === 'top' || what === 'bottom' ? v : [u, v];
  const order = ['left', 'right', 'top', 'bottom', 'p1', 'p2'];
  const next = order[(order.indexOf(what) + 1) % order.length];
  $('s-click').value = next;
  setText(
    's-clicks',
    Object.entries(clicks)
      .map(([n, x]) => `${n} ${Array.isArray(x) ? x.map((q) => q.toFixed(0)).join(',') : x.toFixed(0)}`)
      .join(' · '),
  );
  drawCamera();
});

function showCalibration(j) {
  toast('calibration computed: check the preview and the table, then write it', 'ok');
  $('cal-result').hidden = false;
  $('cal-preview').src = `/api/preview/${j.id}.jpg`;
  $('cal-write-path').textContent = j.path;
  $('cal-result').dataset.id = j.id;
  const r = j.report || {};
  const parts = [];
  if (r.markers_found !== undefined)
    parts.push(
      `${r.markers_found} of ${r.markers_shown} markers in ${r.frames} frames, ` +
        `residual ${fmt(r.rms_px, 2)} px rms (max ${fmt(r.max_px, 2)}), rotation ${fmt(r.rotation_deg, 2)}°`,
    );
  for (const w of r.warnings || []) parts.push('⚠ ' + w);
  $('cal-report').innerHTML = parts.map((p) => `<p>${esc(p)}</p>`).join('');
  const c = j.compare.constants;
  $('cal-compare').innerHTML =
    '<tr><th>constant</th><th>now</th><th>new</th></tr>' +
    Object.entries(c)
      .map(
        ([k, v]) =>
          `<tr><td>${k}</td><td>${v.old === null ? '–' : Number(v.old).toPrecision(6)}</td>` +
          `<td id="cal-new-${k}">${Number(v.new).toPrecision(6)}</td></tr>`,
      )
      .join('');
}

// ---- wiring ----------------------------------------------------------------------------------------------
function wire() {
  document.querySelectorAll('header nav button').forEach((b) =>
    b.addEventListener('click', () => {
      document.querySelectorAll('header nav button').forEach((x) => x.classList.toggle('active', x === b));
      $('tab-run').hidden = b.dataset.tab !== 'run';
      $('tab-setup').hidden = b.dataset.tab !== 'setup';
      subscribe();
      drawSeries();
    }),
  );
  document.querySelectorAll('#cam-toggles input').forEach((el) =>
    el.addEventListener('change', () => {
      subscribe();
      drawCamera();
    }),
  );
  $('s-mask').addEventListener('change', () => {
    subscribe();
    drawCamera();
  });
  $('disp-frames').addEventListener('change', () => {
    subscribe();
    drawDisplay();
  });
  $('unlock').addEventListener('click', () => {
    if (control) {
      token = '';
      sessionStorage.removeItem('fishrig-token');
      setControl(false);
      return;
    }
    $('token-input').value = '';
    $('token-dialog').showModal();
  });
  $('token-dialog').addEventListener('close', () => {
    if ($('token-dialog').returnValue === 'ok') {
      token = $('token-input').value.trim();
      sessionStorage.setItem('fishrig-token', token);
      checkToken();
    }
  });
  $('tank').addEventListener('change', (ev) => post('/api/tank', { namespace: ev.target.value }));
  $('ck-items').addEventListener('click', (ev) => {
    const a = ev.target.closest('a[data-panel]');
    if (!a) return;
    ev.preventDefault();
    openSetupPanel(a.dataset.panel);
  });
  $('p-start').addEventListener('click', () =>
    post('/api/protocol/start', { protocol: $('p-file').value, out: $('p-out').value.trim(), label: $('p-label').value }),
  );
  $('p-stop').addEventListener('click', () => {
    if (confirm('Stop the protocol run? (its phase ends, the bags are closed)')) post('/api/protocol/stop', {});
  });
  $('c-apply').addEventListener('click', () => post('/api/mode', { mode: $('c-mode').value, direction: 0 }));
  $('c-left').addEventListener('click', () => post('/api/mode', { mode: '', direction: -1 }));
  $('c-right').addEventListener('click', () => post('/api/mode', { mode: '', direction: 1 }));
  $('c-rec').addEventListener('click', () => {
    const rec = live.state && live.state.recording;
    post(
      '/api/record',
      rec && rec.running ? { action: 'stop' } : { action: 'start', label: $('c-label').value },
    );
  });
  $('c-pause').addEventListener('click', () =>
    post('/api/display', { paused: !(live.state && live.state.display.paused) }),
  );
  $('q-heat').addEventListener('click', async () => {
    await fetchQ();
    drawHeat();
    $('q-dialog').showModal();
  });
  // tracker sliders: applied as they move (debounced)
  let tTimer = null;
  for (const [id, k] of [
    ['t-threshold', 'threshold'],
    ['t-opening', 'opening_iterations'],
    ['t-kernel', 'kernel_size'],
  ]) {
    $(id).addEventListener('input', (ev) => {
      setText(id + '-v', ev.target.value);
      ev.target.dataset.dirty = '1';
      clearTimeout(tTimer);
      tTimer = setTimeout(async () => {
        await post('/api/tracker', { [k]: Number(ev.target.value) }, true);
        delete ev.target.dataset.dirty;
      }, 250);
    });
  }
  $('b-capture').addEventListener('click', async () => {
    toast('capturing the background…');
    const j = await post(
      '/api/background/capture',
      {
        frames: Number($('b-frames').value),
        every: Number($('b-every').value),
        pause_display: $('b-pause').checked,
      },
      true,
    );
    if (!j) return;
    $('b-result').hidden = false;
    $('b-result').dataset.id = j.id;
    $('b-preview').src = `/api/preview/${j.id}.jpg`;
    $('b-path').textContent = j.path;
  });
  $('b-confirm').addEventListener('click', async () => {
    if (!confirm(`Write the new background over ${$('b-path').textContent}?`)) return;
    if (await post('/api/background/confirm', { id: $('b-result').dataset.id })) $('b-result').hidden = true;
  });
  $('b-discard').addEventListener('click', async () => {
    await post('/api/discard', { id: $('b-result').dataset.id }, true);
    $('b-result').hidden = true;
  });
  $('cal-auto').addEventListener('click', async () => {
    toast('showing the markers and looking for them…');
    const j = await post('/api/calibration/auto', { mode: $('cal-mode').value }, true);
    if (j) showCalibration(j);
  });
  $('cal-manual').addEventListener('click', async () => {
    const need = ['left', 'right', 'top', 'bottom'].filter((k) => clicks[k] === undefined);
    if (need.length) {
      toast(`click ${need.join(', ')} on the camera frame first`, 'bad');
      return;
    }
    const body = { bounds: [clicks.left, clicks.right, clicks.top, clicks.bottom] };
    if (clicks.p1 && clicks.p2) {
      body.camera_points = [clicks.p1, clicks.p2];
      body.display_points = [$('cal-d1').value, $('cal-d2').value].map((t) => t.split(',').map(Number));
    }
    const j = await post('/api/calibration/manual', body, true);
    if (j) showCalibration(j);
  });
  $('cal-confirm').addEventListener('click', async () => {
    if (!confirm(`Write the new calibration over ${$('cal-write-path').textContent}?`)) return;
    if (await post('/api/calibration/confirm', { id: $('cal-result').dataset.id }))
      $('cal-result').hidden = true;
  });
  $('cal-discard').addEventListener('click', async () => {
    await post('/api/discard', { id: $('cal-result').dataset.id }, true);
    $('cal-result').hidden = true;
  });
  $('cls-freeze').addEventListener('click', async () => {
    const j = await post('/api/classifier/freeze', {}, true);
    if (!j) return;
    const img = new Image();
    img.onload = () => {
      Object.assign(frozen, { id: j.id, img, w: j.size[0], h: j.size[1] });
      labels.real = [];
      labels.virtual = [];
      setText('cls-count', '0 real, 0 virtual');
      $('cls-live').hidden = false;
      if (!['real', 'virtual'].includes($('s-click').value)) $('s-click').value = 'real';
      drawCamera();
    };
    img.src = `/api/preview/${j.id}.jpg`;
  });
  $('cls-live').addEventListener('click', () => {
    Object.assign(frozen, { id: null, img: null });
    $('cls-live').hidden = true;
    drawCamera();
  });
  $('cls-clear').addEventListener('click', () => {
    labels.real = [];
    labels.virtual = [];
    setText('cls-count', '0 real, 0 virtual');
    drawCamera();
  });
  $('cls-radius').addEventListener('input', drawCamera);
  $('cls-train').addEventListener('click', async () => {
    if (!frozen.id) {
      toast('freeze a camera frame and click some fish first', 'bad');
      return;
    }
    toast('training the SVM and compiling its colour table…');
    const j = await post(
      '/api/classifier/train',
      { id: frozen.id, real: labels.real, virtual: labels.virtual, radius: Number($('cls-radius').value) },
      true,
    );
    if (!j) return;
    const r = j.report;
    $('cls-result').hidden = false;
    $('cls-result').dataset.id = j.id;
    $('cls-preview').src = `/api/preview/${j.id}.jpg`;
    $('cls-write-path').textContent = `${j.path} (+ ${j.model_path.split('/').pop()})`;
    $('cls-report').innerHTML =
      `<p id="cls-accuracy">held-out accuracy ${(100 * r.accuracy).toFixed(1)} % ` +
      `(real ${(100 * r.accuracy_real).toFixed(1)} %, virtual ${(100 * r.accuracy_virtual).toFixed(1)} %)</p>` +
      `<p>${r.pixels_real} real and ${r.pixels_virtual} virtual pixels` +
      `${r.background_used ? ' (foreground only)' : ''}, ${r.support_vectors} support vectors, ` +
      `${(100 * r.real_colour_fraction).toFixed(1)} % of all colours called real</p>`;
    toast('trained: check the preview, then write it', 'ok');
  });
  $('cls-confirm').addEventListener('click', async () => {
    if (!confirm(`Write the new classifier over ${$('cls-write-path').textContent}?`)) return;
    if (await post('/api/classifier/confirm', { id: $('cls-result').dataset.id })) $('cls-result').hidden = true;
  });
  $('cls-discard').addEventListener('click', async () => {
    await post('/api/discard', { id: $('cls-result').dataset.id }, true);
    $('cls-result').hidden = true;
  });
  window.addEventListener('resize', drawSeries);
  document.addEventListener('visibilitychange', subscribe);
  // a state older than 3 s: the console itself stalled or the socket is stuck
  setInterval(() => {
    if (ws && ws.readyState === 1 && live.lastStateWall && Date.now() - live.lastStateWall > 3000)
      setConn('no data for ' + Math.round((Date.now() - live.lastStateWall) / 1000) + ' s', 'warn');
    else if (ws && ws.readyState === 1) setConn('live', 'ok');
  }, 1000);
}

wire();
setControl(false);
checkToken();
connect();
