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
    $('note' + this.key).textContent = 'fitting the hand mesh...';
    const planeRequest = getJSON(`/api/clips/${id}/plane`).catch((e) => ({ model: null, why: String(e.message || e) }));
    const data = parseMesh(await getBytes(`/api/clips/${id}/mesh`));
    if (data.V !== state.faces.V) throw new Error(`mesh has ${data.V} vertices, faces are for ${state.faces.V}`);
    if (this.mesh) { this.scene.remove(this.mesh); this.mesh.geometry.dispose(); }
    if (this.bones) { this.scene.remove(this.bones); this.bones.geometry.dispose(); }
    const geom = new THREE.BufferGeometry();
    geom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(data.V * 3), 3));
    geom.setIndex(new THREE.BufferAttribute(state.faces.index, 1));
    this.mesh = new THREE.Mesh(geom, new THREE.MeshStandardMaterial({ color: 0xe0ac8c, roughness: 0.65, side: THREE.DoubleSide }));
    const bgeom = new THREE.BufferGeometry();
    bgeom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(state.bones.length * 6), 3));
    this.bones = new THREE.LineSegments(bgeom, new THREE.LineBasicMaterial({ color: 0x1d3b8b }));
    this.bones.material.depthTest = false;
    this.bones.renderOrder = 1;
    this.scene.add(this.mesh, this.bones);
    this.clip = { ...data, info };
    this.frame = -1;
    this.frameCamera();
    this.applyVisibility();
    this.plane = await planeRequest;
    $('note' + this.key).textContent = this.plane.model
      ? (this.plane.fields
        ? `one PCA plane for the sequence's gestures; the field of the gesture playing; red: this clip`
        : `PCA plane of ${this.plane.gesture}'s real clips (grey), field of ${this.plane.model}; red: this clip`)
      : this.plane.why;
    this.drawPlane();
  }

  frameCamera() {
    const v = this.clip.vertices, c = new THREE.Vector3(), lo = new THREE.Vector3(Infinity, Infinity, Infinity);
    const hi = new THREE.Vector3(-Infinity, -Infinity, -Infinity);
    for (let i = 0; i < v.length; i += 3) {
      if (!Number.isFinite(v[i])) continue;
      lo.min(c.set(v[i], v[i + 1], v[i + 2])); hi.max(c);
    }
    const centre = lo.clone().add(hi).multiplyScalar(0.5), size = hi.clone().sub(lo).length() || 0.2;
    this.controls.target.copy(centre);
    this.camera.position.copy(centre).add(new THREE.Vector3(0, 0, 1.6 * size));
    this.camera.near = size / 50; this.camera.far = size * 50;
    this.camera.updateProjectionMatrix();
    this.controls.update();
  }

  applyVisibility() {
    if (!this.mesh) return;
    this.mesh.visible = $('mesh').checked;
    this.bones.visible = $('skeleton').checked;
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
    const cv = this.planeCanvas, g = cv.getContext('2d'), p = this.plane;
    g.clearRect(0, 0, cv.width, cv.height);
    if (!p || !p.model) return;
    const [lo, hi] = p.bounds, m = 14;
    const sx = (cv.width - 2 * m) / (hi[0] - lo[0]), sy = (cv.height - 2 * m) / (hi[1] - lo[1]);
    const X = (x) => m + (x - lo[0]) * sx, Y = (y) => cv.height - m - (y - lo[1]) * sy;
    // a sequence carries one field per gesture: draw the one that drives the current frame
    const k = Math.max(0, this.frame);
    const which = p.fields ? p.frame_field[Math.min(k, p.frame_field.length - 1)] : 0;
    const arrows = p.fields ? (which >= 0 ? p.fields[which].arrows : null) : p.arrows;
    g.strokeStyle = '#9aa3ad'; g.fillStyle = '#9aa3ad'; g.lineWidth = 1;
    if (arrows) p.grid.forEach(([x, y], i) => {
      const [dx, dy] = arrows[i], x2 = x + dx, y2 = y + dy;
      g.beginPath(); g.moveTo(X(x), Y(y)); g.lineTo(X(x2), Y(y2)); g.stroke();
      const a = Math.atan2(Y(y2) - Y(y), X(x2) - X(x)), len = Math.hypot(X(x2) - X(x), Y(y2) - Y(y));
      if (len > 2) {
        g.beginPath(); g.moveTo(X(x2), Y(y2));
        g.lineTo(X(x2) - 4 * Math.cos(a - 0.5), Y(y2) - 4 * Math.sin(a - 0.5));
        g.lineTo(X(x2) - 4 * Math.cos(a + 0.5), Y(y2) - 4 * Math.sin(a + 0.5)); g.closePath(); g.fill();
      }
    });
    const path = (pts, colour, width) => {
      g.strokeStyle = colour; g.lineWidth = width; g.beginPath(); let pen = false;
      for (const q of pts) { if (!q) { pen = false; continue; } if (pen) g.lineTo(X(q[0]), Y(q[1])); else g.moveTo(X(q[0]), Y(q[1])); pen = true; }
      g.stroke();
    };
    p.others.forEach((o) => path(o, 'rgba(60, 60, 60, 0.25)', 1));
    path(p.trajectory, '#c0392b', 2);
    const q = p.trajectory[Math.max(0, this.frame)];
    if (q) { g.fillStyle = '#c0392b'; g.beginPath(); g.arc(X(q[0]), Y(q[1]), 5, 0, 2 * Math.PI); g.fill(); }
    g.fillStyle = '#555'; g.font = '11px system-ui';
    const now = p.fields ? `; now: ${which >= 0 ? p.fields[which].gesture : 'return'}` : '';
    g.fillText(`PC1 ${Math.round(100 * p.explained[0])}%, PC2 ${Math.round(100 * p.explained[1])}%${now}`, m, 12);
    document.body.dataset['field' + this.key] = p.fields ? (which >= 0 ? p.fields[which].gesture : 'return') : p.gesture;
  }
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
  document.body.dataset.ready = '0';
  setStatus(`loading ${label(state.clips.find((c) => c.id === id))}...`);
  await view.load(id);
  view.resize();
  view.frame = -1;
  showTime();
  setStatus(`${state.clips.length} clips; drag to turn, wheel to zoom`);
  document.body.dataset.ready = state.views.every((v) => v.clip) ? '1' : '0';
}

async function main() {
  const info = await getJSON('/api/info');
  state.bones = info.bones;
  state.clips = await getJSON('/api/clips');
  if (!state.clips.length) { setStatus(`no hand clips under ${info.folders.join(', ')}`); return; }
  state.faces = parseFaces(await getBytes('/api/faces'));
  state.views = [new View('A'), new View('B')];
  const real = state.clips.find((c) => c.kind === 'real') || state.clips[0];
  const synth = state.clips.find((c) => c.kind === 'synthesised' && c.label === real.label)
    || state.clips.find((c) => c.kind === 'synthesised') || state.clips[Math.min(1, state.clips.length - 1)];
  [['clipA', real], ['clipB', synth]].forEach(([sel, pick], i) => {
    const el = $(sel);
    for (const c of state.clips) el.add(new Option(label(c), String(c.id), false, c.id === pick.id));
    el.addEventListener('change', () => choose(state.views[i], Number(el.value)).catch(fail));
  });
  $('play').addEventListener('click', () => {
    state.playing = !state.playing;
    $('play').textContent = state.playing ? 'pause' : 'play';
  });
  $('frame').addEventListener('input', () => {
    const ref = reference();
    if (ref) { state.t = Number($('frame').value) / ref.fps; showTime(); }
  });
  $('speed').addEventListener('change', () => { state.speed = Number($('speed').value); });
  $('skeleton').addEventListener('change', () => state.views.forEach((v) => v.applyVisibility()));
  $('mesh').addEventListener('change', () => state.views.forEach((v) => v.applyVisibility()));
  window.addEventListener('resize', () => state.views.forEach((v) => v.resize()));
  await choose(state.views[0], real.id);
  await choose(state.views[1], synth.id);
  requestAnimationFrame(tick);
}

function fail(e) { setStatus(`error: ${e.message || e}`); document.body.dataset.error = String(e.message || e); console.error(e); }

main().catch(fail);
