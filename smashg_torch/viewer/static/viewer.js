// smashg viewer: two clips side by side on one clock, each a 3-D hand (mesh + skeleton) and
// its path in the PCA plane of its gesture's vector field. Talks only to the server that sent it.
import * as THREE from './vendor/three.bundle.min.js';

const $ = (id) => document.getElementById(id);
const state = { t: 0, playing: false, speed: 1, last: null, views: [], clips: [], bones: [], faces: null };

function setStatus(text) { $('status').textContent = text; }

async function getJSON(url) {
  const r = await fetch(url);
  if (!r.ok) throw new Error(`${url}: ${r.status} ${(await r.text()).slice(0, 200)}`);
  return r.json();
}

async function getBytes(url) {
  const r = await fetch(url);
  if (!r.ok) throw new Error(`${url}: ${r.status} ${(await r.text()).slice(0, 200)}`);
  return r.arrayBuffer();
}

// an sRGB colour (0-255, as the videos use it) in the linear space three.js renders in, so that it
// comes out on screen as the same sRGB colour
function linear(rgb) { return new THREE.Color().setRGB(rgb[0] / 255, rgb[1] / 255, rgb[2] / 255, THREE.SRGBColorSpace); }

function magic(buf) { return String.fromCharCode(...new Uint8Array(buf, 0, 4)); }

function parseFaces(buf) {
  if (magic(buf) !== 'SMGF') throw new Error('not a faces payload');
  const h = new DataView(buf);
  const F = h.getUint32(8, true), V = h.getUint32(12, true);
  return { F, V, index: new Uint32Array(buf, 16, F * 3) };
}

function parseMesh(buf) {
  if (magic(buf) !== 'SMGV') throw new Error('not a mesh payload');
  const h = new DataView(buf);
  const T = h.getUint32(8, true), V = h.getUint32(12, true), K = h.getUint32(16, true), fps = h.getFloat32(20, true);
  let o = 24;
  const vertices = new Float32Array(buf, o, T * V * 3); o += vertices.byteLength;
  const keypoints = new Float32Array(buf, o, T * K * 3); o += keypoints.byteLength;
  const mask = new Uint8Array(buf, o, T);
  return { T, V, K, fps, vertices, keypoints, mask };
}

class View {
  constructor(key) {
    this.key = key;
    this.canvas = $('hand' + key);
    this.planeCanvas = $('plane' + key);
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setClearColor(0xffffff, 1);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.005, 10);
    // the keypoints are in the recording camera's axes (x right, y down, z away from it): look
    // from that camera's side with y down on screen, so a hand stands as the camera saw it
    this.camera.up.set(0, -1, 0);
    this.controls = new THREE.OrbitControls(this.camera, this.canvas);
    this.controls.addEventListener('change', () => this.draw());
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x886655, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.8);
    sun.position.set(0.3, 0.5, 1.0);
    this.scene.add(sun);
    this.clip = null;
    this.frame = -1;
  }

  async load(id) {
    const info = state.clips.find((c) => c.id === id);
    $('caption' + this.key).textContent = `${info.label} - ${info.name} (${info.kind}, ${info.folder})`;
    this.setNote('fitting the hand mesh (the first time for this clip: a few seconds); the plane is on its way');
    this.plane = null;
    this.drawPlane();
    const planeRequest = getJSON(`/api/clips/${id}/plane`).catch((e) => ({ model: null, why: String(e.message || e) }));
    const data = parseMesh(await getBytes(`/api/clips/${id}/mesh`));
    if (this.wanted !== id) return; // another clip was picked meanwhile
    if (data.V !== state.faces.V) throw new Error(`mesh has ${data.V} vertices, faces are for ${state.faces.V}`);
    if (this.mesh) { this.scene.remove(this.mesh); this.mesh.geometry.dispose(); }
    if (this.bones) { this.scene.remove(this.bones); this.bones.geometry.dispose(); this.joints.geometry.dispose(); }
    const geom = new THREE.BufferGeometry();
    geom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(data.V * 3), 3));
    geom.setIndex(new THREE.BufferAttribute(state.faces.index, 1));
    this.mesh = new THREE.Mesh(geom, new THREE.MeshStandardMaterial({ color: 0xe0ac8c, roughness: 0.65, side: THREE.DoubleSide }));
    this.mesh.frustumCulled = false; // its bounds change every frame: never cull it
    const bgeom = new THREE.BufferGeometry();
    bgeom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(state.bones.length * 6), 3));
    const colours = new Float32Array(state.bones.length * 6);
    state.boneColours.forEach((rgb, i) => { for (let e = 0; e < 2; e++) linear(rgb).toArray(colours, i * 6 + e * 3); });
    bgeom.setAttribute('color', new THREE.BufferAttribute(colours, 3));
    this.bones = new THREE.LineSegments(bgeom, new THREE.LineBasicMaterial({ vertexColors: true }));
    this.bones.frustumCulled = false;
    this.bones.renderOrder = 1;
    // the keypoints as dots in their finger's colour (the wrist grey), as the videos draw them
    const pgeom = new THREE.BufferGeometry();
    pgeom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(data.K * 3), 3));
    const pcol = new Float32Array(data.K * 3);
    state.keypointColours.forEach((rgb, i) => linear(rgb).toArray(pcol, i * 3));
    pgeom.setAttribute('color', new THREE.BufferAttribute(pcol, 3));
    this.joints = new THREE.Points(pgeom, new THREE.PointsMaterial({ size: 8, sizeAttenuation: false, vertexColors: true, depthTest: false }));
    this.joints.frustumCulled = false;
    this.joints.renderOrder = 2;
    this.bones.add(this.joints);
    this.scene.add(this.mesh, this.bones);
    this.clip = { ...data, info };
    this.frame = -1;
    this.frameCamera();
    this.applyVisibility();
    this.resize();
    this.show(0);
    document.body.dataset['hand' + this.key] = '1';
    this.setNote('hand mesh ready; computing the PCA plane...');
    const plane = await planeRequest;
    if (this.wanted !== id) return;
    this.plane = plane;
    this.setNote(plane.model
      ? (plane.fields
        ? `one PCA plane for the sequence's gestures; the field of the gesture playing; red: this clip`
        : `PCA plane of ${plane.gesture}'s real clips (grey) and the field of ${plane.model}; red: this clip`)
      : plane.why);
    this.drawPlane();
  }

  setNote(text) { $('note' + this.key).textContent = text; }

  frameCamera() {
    const v = this.clip.vertices, c = new THREE.Vector3(), lo = new THREE.Vector3(Infinity, Infinity, Infinity);
    const hi = new THREE.Vector3(-Infinity, -Infinity, -Infinity);
    for (let i = 0; i < v.length; i += 3) {
      if (!Number.isFinite(v[i])) continue;
      lo.min(c.set(v[i], v[i + 1], v[i + 2])); hi.max(c);
    }
    const centre = lo.clone().add(hi).multiplyScalar(0.5), size = hi.clone().sub(lo).length() || 0.2;
    this.home = { centre, size };
    this.camera.near = size / 50; this.camera.far = size * 50;
    this.setView('front');
  }

  // front: from the recording camera's side (-z), as the videos show it; side: from +x; top:
  // from above the hand (-y, with a hair of -z so that "up" stays defined)
  setView(which) {
    if (!this.home) return;
    const { centre, size } = this.home, d = 1.6 * size;
    const offset = { front: [0, 0, -d], side: [d, 0, 0], top: [0, -d, -0.02 * d] }[which] || [0, 0, -d];
    this.controls.target.copy(centre);
    this.camera.position.copy(centre).add(new THREE.Vector3(...offset));
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.draw();
  }

  applyVisibility() {
    if (!this.mesh) return;
    const mesh = $('mesh').checked, bones = $('skeleton').checked;
    this.mesh.visible = mesh;
    this.bones.visible = bones && (!this.clip || this.clip.mask[Math.max(0, this.frame)] === 1);
    // with the skeleton on, the hand is translucent and the bones show inside it, not on top of it
    Object.assign(this.mesh.material, { transparent: bones, opacity: bones ? 0.45 : 1, depthWrite: !bones });
    this.mesh.material.needsUpdate = true;
    this.draw();
  }

  show(k) {
    if (!this.clip) return;
    k = Math.max(0, Math.min(this.clip.T - 1, k));
    if (k === this.frame) return;
    this.frame = k;
    const { V, K, vertices, keypoints } = this.clip;
    const pos = this.mesh.geometry.attributes.position;
    pos.array.set(vertices.subarray(k * V * 3, (k + 1) * V * 3));
    pos.needsUpdate = true;
    this.mesh.geometry.computeVertexNormals();
    const b = this.bones.geometry.attributes.position.array;
    const kp = keypoints.subarray(k * K * 3, (k + 1) * K * 3);
    state.bones.forEach(([p, c], i) => {
      for (let d = 0; d < 3; d++) { b[i * 6 + d] = kp[p * 3 + d]; b[i * 6 + 3 + d] = kp[c * 3 + d]; }
    });
    this.bones.visible = $('skeleton').checked && this.clip.mask[k] === 1;
    this.bones.geometry.attributes.position.needsUpdate = true;
    this.joints.geometry.attributes.position.array.set(kp);
    this.joints.geometry.attributes.position.needsUpdate = true;
    this.draw();
    this.drawPlane();
  }

  resize() {
    const w = this.canvas.clientWidth, h = this.canvas.clientHeight;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.draw();
  }

  draw() { this.renderer.render(this.scene, this.camera); }

  drawPlane() {
    const cv = this.planeCanvas, p = this.plane, dpr = window.devicePixelRatio || 1;
    const cssW = cv.clientWidth || 360, cssH = cv.clientHeight || 260;
    if (cv.width !== Math.round(cssW * dpr) || cv.height !== Math.round(cssH * dpr)) {
      cv.width = Math.round(cssW * dpr); cv.height = Math.round(cssH * dpr);
    }
    const g = cv.getContext('2d');
    g.setTransform(dpr, 0, 0, dpr, 0, 0); // draw in CSS pixels, sharp on high-DPI screens
    g.clearRect(0, 0, cssW, cssH);
    g.font = '11px system-ui, sans-serif';
    if (!p) { g.fillStyle = '#777'; g.fillText('PCA plane: waiting for the server...', 10, 20); return; }
    if (!p.bounds) { // nothing to draw: say why and what to run
      g.fillStyle = '#555'; wrap(g, p.why || 'no plane for this clip', 10, 20, cssW - 20, 14);
      return;
    }
    const left = 50, right = 8, top = 22, bottom = 30, w = cssW - left - right, h = cssH - top - bottom;
    const [lo, hi] = p.bounds;
    const sx = w / (hi[0] - lo[0]), sy = h / (hi[1] - lo[1]);
    const X = (x) => left + (x - lo[0]) * sx, Y = (y) => top + h - (y - lo[1]) * sy;
    // axes with ticks and the variance each component explains
    g.strokeStyle = '#888'; g.fillStyle = '#555'; g.lineWidth = 1;
    g.strokeRect(left, top, w, h);
    for (const [axis, a, b] of [[0, lo[0], hi[0]], [1, lo[1], hi[1]]]) {
      for (const t of ticks(a, b, 5)) {
        if (axis === 0) { g.beginPath(); g.moveTo(X(t), top + h); g.lineTo(X(t), top + h + 4); g.stroke(); g.fillText(fmt(t), X(t) - 8, top + h + 15); }
        else {
          g.beginPath(); g.moveTo(left - 4, Y(t)); g.lineTo(left, Y(t)); g.stroke();
          g.textAlign = 'right'; g.fillText(fmt(t), left - 6, Y(t) + 4); g.textAlign = 'left';
        }
      }
    }
    const ev = p.explained || [0, 0];
    g.fillText(`PC 1 (${Math.round(100 * ev[0])}% of the variance)`, left + w / 2 - 60, cssH - 3);
    g.save(); g.translate(11, top + h / 2 + 50); g.rotate(-Math.PI / 2); g.fillText(`PC 2 (${Math.round(100 * ev[1])}%)`, 0, 0); g.restore();
    // a sequence carries one field per gesture: draw the one that drives the current frame
    const k = Math.max(0, this.frame);
    const which = p.fields ? p.frame_field[Math.min(k, p.frame_field.length - 1)] : 0;
    const arrows = p.fields ? (which >= 0 ? p.fields[which].arrows : null) : p.arrows;
    g.save(); g.beginPath(); g.rect(left, top, w, h); g.clip();
    let title = p.model ? `field of ${p.model}` : `${p.gesture}: real clips, no model`;
    if (arrows && arrows.length) {
      // as Figure 3: one step can span many cells, so the longest arrow is drawn 1.5 cells long;
      // the colour says its true length
      const n = Math.round(Math.sqrt(p.grid.length)), cell = Math.min(w, h) / Math.max(1, n - 1);
      const len = arrows.map(([dx, dy]) => Math.hypot(dx * sx, dy * sy)), longest = Math.max(...len, 1e-12);
      const shrink = (1.5 * cell) / longest;
      p.grid.forEach(([x, y], i) => {
        const [dx, dy] = arrows[i], x1 = X(x), y1 = Y(y), x2 = x1 + dx * sx * shrink, y2 = y1 - dy * sy * shrink;
        const colour = viridis(len[i] / longest);
        g.strokeStyle = colour; g.fillStyle = colour;
        g.beginPath(); g.moveTo(x1, y1); g.lineTo(x2, y2); g.stroke();
        const a = Math.atan2(y2 - y1, x2 - x1);
        if (Math.hypot(x2 - x1, y2 - y1) > 3) {
          g.beginPath(); g.moveTo(x2, y2);
          g.lineTo(x2 - 4 * Math.cos(a - 0.5), y2 - 4 * Math.sin(a - 0.5));
          g.lineTo(x2 - 4 * Math.cos(a + 0.5), y2 - 4 * Math.sin(a + 0.5)); g.closePath(); g.fill();
        }
      });
      title += `; arrows x${(shrink / Math.max(sx, 1e-12)).toPrecision(2)} (colour: step length)`;
    }
    const path = (pts, colour, width) => {
      g.strokeStyle = colour; g.lineWidth = width; g.beginPath(); let pen = false;
      for (const q of pts) { if (!q) { pen = false; continue; } if (pen) g.lineTo(X(q[0]), Y(q[1])); else g.moveTo(X(q[0]), Y(q[1])); pen = true; }
      g.stroke();
    };
    p.others.forEach((o) => path(o, 'rgba(60, 60, 60, 0.3)', 1));
    path(p.trajectory, '#c0392b', 2);
    const valid = p.trajectory.filter((q) => q);
    if (valid.length) { // start: hollow circle; end: filled square
      const a = valid[0], b = valid[valid.length - 1];
      g.strokeStyle = '#c0392b'; g.lineWidth = 2; g.beginPath(); g.arc(X(a[0]), Y(a[1]), 5, 0, 2 * Math.PI); g.stroke();
      g.fillStyle = '#c0392b'; g.fillRect(X(b[0]) - 4, Y(b[1]) - 4, 8, 8);
    }
    const q = p.trajectory[Math.max(0, this.frame)];
    if (q) { g.fillStyle = '#2d3a4a'; g.beginPath(); g.arc(X(q[0]), Y(q[1]), 4, 0, 2 * Math.PI); g.fill(); }
    g.restore();
    // title above the plot, legend below it: neither sits on the arrows
    g.fillStyle = '#333';
    const now = p.fields ? `; now: ${which >= 0 ? p.fields[which].gesture : 'return'}` : '';
    g.fillText(title + now, left, 14);
    legend(g, left + w - 4, top + 4, [['line', '#c0392b', 'this clip'], ['line', 'rgba(60,60,60,0.5)', 'other real clips'],
      ['circle', '#c0392b', 'start'], ['square', '#c0392b', 'end'], ['dot', '#2d3a4a', 'now']]);
    document.body.dataset['field' + this.key] = p.fields ? (which >= 0 ? p.fields[which].gesture : 'return') : (p.gesture || '');
  }
}

// --- drawing helpers -----------------------------------------------------------------------------
function ticks(a, b, n) {
  const step0 = (b - a) / n, mag = 10 ** Math.floor(Math.log10(step0)), f = step0 / mag;
  const step = (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * mag, out = [];
  for (let t = Math.ceil(a / step) * step; t <= b + 1e-9; t += step) out.push(Math.abs(t) < 1e-9 ? 0 : t);
  return out;
}
function fmt(t) { return Math.abs(t) >= 10 ? t.toFixed(0) : t.toFixed(1); }
function viridis(u) { // a few stops of matplotlib's viridis, linearly between them
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const x = Math.max(0, Math.min(1, u)) * (stops.length - 1), i = Math.min(stops.length - 2, Math.floor(x)), f = x - i;
  const c = stops[i].map((v, d) => Math.round(v + f * (stops[i + 1][d] - v)));
  return `rgb(${c[0]}, ${c[1]}, ${c[2]})`;
}
function wrap(g, text, x, y, width, lineHeight) {
  let line = '';
  for (const word of text.split(' ')) {
    if (g.measureText(line + word).width > width && line) { g.fillText(line, x, y); y += lineHeight; line = ''; }
    line += word + ' ';
  }
  g.fillText(line, x, y);
}
function legend(g, xRight, y, items) {
  const w = 112, h = 14 * items.length + 6, x = xRight - w;
  g.fillStyle = 'rgba(255, 255, 255, 0.85)'; g.fillRect(x, y, w, h); g.strokeStyle = '#bbb'; g.lineWidth = 1; g.strokeRect(x, y, w, h);
  items.forEach(([kind, colour, text], i) => {
    const cy = y + 11 + 14 * i;
    g.strokeStyle = colour; g.fillStyle = colour; g.lineWidth = 2;
    if (kind === 'line') { g.beginPath(); g.moveTo(x + 6, cy - 3); g.lineTo(x + 22, cy - 3); g.stroke(); }
    if (kind === 'circle') { g.beginPath(); g.arc(x + 14, cy - 3, 4, 0, 2 * Math.PI); g.stroke(); }
    if (kind === 'square') g.fillRect(x + 10, cy - 7, 8, 8);
    if (kind === 'dot') { g.beginPath(); g.arc(x + 14, cy - 3, 3.5, 0, 2 * Math.PI); g.fill(); }
    g.fillStyle = '#333'; g.fillText(text, x + 28, cy);
  });
}

// --- the shared clock ------------------------------------------------------------------------
function reference() {
  const loaded = state.views.filter((v) => v.clip);
  if (!loaded.length) return null;
  return loaded.reduce((a, b) => (b.clip.T / b.clip.fps > a.clip.T / a.clip.fps ? b : a)).clip;
}

function showTime() {
  const ref = reference();
  if (!ref) return;
  const k = Math.min(ref.T - 1, Math.floor(state.t * ref.fps + 1e-6));
  for (const v of state.views) if (v.clip) v.show(Math.floor(state.t * v.clip.fps + 1e-6));
  $('frame').max = String(ref.T - 1);
  $('frame').value = String(k);
  $('counter').textContent = `frame ${k + 1} / ${ref.T}  (${state.t.toFixed(2)} s)`;
  document.body.dataset.frame = String(k);
}

function tick(now) {
  if (state.playing && state.last !== null) {
    const ref = reference();
    if (ref) {
      state.t += ((now - state.last) / 1000) * state.speed;
      const duration = ref.T / ref.fps;
      if (state.t >= duration) state.t %= duration;
      showTime();
    }
  }
  state.last = now;
  requestAnimationFrame(tick);
}

function label(c) { return `${c.label} - ${c.name} (${c.kind}, ${c.folder})`; }

async function choose(view, id) {
  view.wanted = id;
  document.body.dataset.ready = '0';
  document.body.dataset['hand' + view.key] = '0';
  setStatus(`loading ${label(state.clips.find((c) => c.id === id))}...`);
  await view.load(id);
  if (view.wanted !== id) return;
  view.resize();
  view.frame = -1;
  showTime();
  const pending = state.views.filter((v) => !v.plane || !v.clip).length;
  setStatus(pending ? 'loading...' : `${state.clips.length} clips; drag to turn, wheel to zoom`);
  document.body.dataset.ready = state.views.every((v) => v.clip && v.plane) ? '1' : '0';
}

// the clip menus, grouped by gesture and by real / synthesised / sequence
function fillMenu(el, pick) {
  const kindOrder = ['real', 'synthesised', 'sequence'];
  const groups = new Map();
  for (const c of state.clips) {
    const kind = c.sequence ? 'sequence' : c.kind;
    const key = `${c.label} - ${kind}`;
    if (!groups.has(key)) groups.set(key, { label: c.label, kind, clips: [] });
    groups.get(key).clips.push(c);
  }
  const sorted = [...groups.values()].sort((a, b) => a.label.localeCompare(b.label) || kindOrder.indexOf(a.kind) - kindOrder.indexOf(b.kind));
  for (const grp of sorted) {
    const og = document.createElement('optgroup');
    og.label = `${grp.label} (${grp.kind})`;
    for (const c of grp.clips) og.appendChild(new Option(`${c.name} (${c.folder})`, String(c.id), false, c.id === pick.id));
    el.appendChild(og);
  }
}

function togglePlay() {
  state.playing = !state.playing;
  $('play').textContent = state.playing ? 'pause' : 'play';
}

function step(by) {
  const ref = reference();
  if (!ref) return;
  const k = Math.max(0, Math.min(ref.T - 1, Number($('frame').value) + by));
  state.t = k / ref.fps;
  showTime();
}

async function main() {
  const info = await getJSON('/api/info');
  state.bones = info.bones;
  state.boneColours = info.bone_colors;
  state.keypointColours = info.keypoint_colors;
  state.clips = await getJSON('/api/clips');
  if (!state.clips.length) { setStatus(`no hand clips under ${info.folders.join(', ')}`); return; }
  state.faces = parseFaces(await getBytes('/api/faces'));
  state.views = [new View('A'), new View('B')];
  const real = state.clips.find((c) => c.kind === 'real') || state.clips[0];
  const synth = state.clips.find((c) => c.kind === 'synthesised' && c.label === real.label)
    || state.clips.find((c) => c.kind === 'synthesised') || state.clips[Math.min(1, state.clips.length - 1)];
  [['clipA', real], ['clipB', synth]].forEach(([sel, pick], i) => {
    const el = $(sel);
    fillMenu(el, pick);
    el.addEventListener('change', () => choose(state.views[i], Number(el.value)).catch(fail));
  });
  $('play').addEventListener('click', togglePlay);
  $('frame').addEventListener('input', () => {
    const ref = reference();
    if (ref) { state.t = Number($('frame').value) / ref.fps; showTime(); }
  });
  $('speed').addEventListener('change', () => { state.speed = Number($('speed').value); });
  $('skeleton').addEventListener('change', () => state.views.forEach((v) => v.applyVisibility()));
  $('mesh').addEventListener('change', () => state.views.forEach((v) => v.applyVisibility()));
  for (const which of ['front', 'side', 'top']) {
    $('view-' + which).addEventListener('click', () => state.views.forEach((v) => v.setView(which)));
  }
  $('view-reset').addEventListener('click', () => state.views.forEach((v) => v.setView('front')));
  // Space plays and pauses, the arrows step a frame -- wherever the focus is, except in a menu
  document.addEventListener('keydown', (e) => {
    if (e.target && e.target.tagName === 'SELECT') return;
    if (e.key === ' ' || e.code === 'Space') { e.preventDefault(); togglePlay(); }
    else if (e.key === 'ArrowLeft') { e.preventDefault(); step(-1); }
    else if (e.key === 'ArrowRight') { e.preventDefault(); step(1); }
  });
  window.addEventListener('resize', () => state.views.forEach((v) => { v.resize(); v.drawPlane(); }));
  await Promise.all([choose(state.views[0], real.id), choose(state.views[1], synth.id)]); // A and B at once
  requestAnimationFrame(tick);
}

function fail(e) { setStatus(`error: ${e.message || e}`); document.body.dataset.error = String(e.message || e); console.error(e); }

main().catch(fail);
