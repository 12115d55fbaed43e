// The 3D view of a labelled trial: three.js's camera, projection and OrbitControls (rotate, pan, zoom)
// over a 2D canvas. Drawing with the 2D canvas instead of WebGL keeps playback above 30 frames/s on
// clinic PCs and servers without a GPU, where software WebGL drew 3-6 frames/s (benchmarks/results/webapp.md).
// A frame is drawn from one Float32Array of every frame's points: moving in time copies nothing.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const EXTRA = "#8a8f98";
const LOW = "#f08c00";
const MANUAL = "#0b7285";

export function markerColour(i, n) {
  // distinct hues, left/right markers of a pair stay apart; fixed lightness so names stay readable
  const hue = (i * 137.508) % 360;
  return `hsl(${hue.toFixed(1)}, 70%, 42%)`;
}

export class View3D {
  /** canvas: the element; data: {markers, n_channels, n_frames, points (Float32Array), confidence,
   *  manual, segments, vertical_axis, low_confidence}. */
  constructor(canvas, data) {
    this.canvas = canvas;
    // opaque and desynchronized: the cheapest canvas to composite when there is no GPU
    this.ctx = canvas.getContext("2d", { alpha: false, desynchronized: true });
    this.data = data;
    this.frame = 0;
    this.selected = new Set();
    this.names = data.markers.length <= 40;  // a full-body set's names would hide the body
    this.colours = data.markers.map((_, i) => markerColour(i, data.markers.length));
    // each marker's dot drawn once: copying a bitmap is far cheaper than filling an arc (no GPU)
    this._dots = this.colours.map((c) => {
      const dot = document.createElement("canvas");
      dot.width = dot.height = 14;
      const g = dot.getContext("2d");
      g.fillStyle = c;
      g.beginPath();
      g.arc(7, 7, 5.5, 0, 2 * Math.PI);
      g.fill();
      return dot;
    });
    this.stats = { rendered: 0, drawMs: 0 };  // draws and the time they took (benchmarks read them)
    this._v = new THREE.Vector3();
    const { centre, size } = this._bounds();
    this.centre = centre;
    this.size = size;
    const up = [0, 0, 0];
    up[data.vertical_axis] = 1;
    this.camera = new THREE.PerspectiveCamera(35, canvas.width / canvas.height, 10, 1e6);
    this.camera.up.set(up[0], up[1], up[2]);
    const side = this._sideDirection(up);
    // follow the subject (as Nexus does): the camera keeps its offset from the body's centre
    this.follow = true;
    const body = this._frameCentre(0) || centre;
    this._followed = body.clone();
    const dist = Math.max(size, 1000) * 2.1;
    this.camera.position.set(
      body.x + side[0] * dist + up[0] * dist * 0.3,
      body.y + side[1] * dist + up[1] * dist * 0.3,
      body.z + side[2] * dist + up[2] * dist * 0.3,
    );
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.copy(body);
    this.controls.enableDamping = false;
    this.controls.update();
    this.controls.addEventListener("change", () => this.render());
    this._grid = this._floorGrid(up);
    this._proj = new Float32Array(data.n_channels * 3);
    this.resize();
  }

  _bounds() {
    const p = this.data.points;
    const lo = [Infinity, Infinity, Infinity];
    const hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < p.length; i += 3) {
      if (!Number.isFinite(p[i])) continue;
      for (let a = 0; a < 3; a++) {
        if (p[i + a] < lo[a]) lo[a] = p[i + a];
        if (p[i + a] > hi[a]) hi[a] = p[i + a];
      }
    }
    if (!Number.isFinite(lo[0])) return { centre: new THREE.Vector3(0, 0, 0), size: 2000 };
    this.lo = lo;
    this.hi = hi;
    const centre = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
    const v = this.data.vertical_axis;
    return { centre, size: hi[v] - lo[v] };
  }

  /** Mean of the labelled markers of frame t (the body's centre); with none labelled, of every point of
   * the frame (a trial the labeller could not label is still framed where the subject is); null: empty. */
  _frameCentre(t) {
    const { points: P, n_channels: C, markers } = this.data;
    let x = 0, y = 0, z = 0, k = 0;
    for (let pass = 0; pass < 2 && !k; pass++) {
      for (let i = pass ? markers.length : 0; i < (pass ? C : markers.length); i++) {
        const o = (t * C + i) * 3;
        if (!Number.isFinite(P[o])) continue;
        x += P[o]; y += P[o + 1]; z += P[o + 2]; k++;
      }
    }
    return k ? new THREE.Vector3(x / k, y / k, z / k) : null;
  }

  _sideDirection(up) {
    // look across the longest horizontal extent (the walking direction), from the side as in a gait lab
    const v = this.data.vertical_axis;
    const axes = [0, 1, 2].filter((a) => a !== v);
    const ext = axes.map((a) => (this.hi ? this.hi[a] - this.lo[a] : 1));
    const across = ext[0] >= ext[1] ? axes[1] : axes[0];
    const d = [0, 0, 0];
    d[across] = -1;
    return d;
  }

  _floorGrid(up) {
    // lines on the floor (the lowest point of the trial) every 500 mm around the capture
    const v = this.data.vertical_axis;
    const axes = [0, 1, 2].filter((a) => a !== v);
    const floor = this.lo ? this.lo[v] : 0;
    const lines = [];
    const step = 500;
    const range = axes.map((a) => [
      Math.floor(((this.lo ? this.lo[a] : -1000) - 500) / step) * step,
      Math.ceil(((this.hi ? this.hi[a] : 1000) + 500) / step) * step,
    ]);
    for (let k = 0; k < 2; k++) {
      const [a, b] = k === 0 ? axes : [axes[1], axes[0]];
      const [ra, rb] = k === 0 ? range : [range[1], range[0]];
      for (let x = ra[0]; x <= ra[1]; x += step) {
        const p = [0, 0, 0];
        const q = [0, 0, 0];
        p[a] = x; q[a] = x; p[b] = rb[0]; q[b] = rb[1]; p[v] = floor; q[v] = floor;
        lines.push([p, q]);
      }
    }
    return lines;
  }

  resize() {
    const r = this.canvas.getBoundingClientRect();
    const dpr = Math.min(window.devicePixelRatio || 1, 2);
    const w = Math.max(320, Math.round(r.width || this.canvas.width));
    const h = Math.max(240, Math.round(r.height || this.canvas.height));
    this.canvas.width = Math.round(w * dpr);
    this.canvas.height = Math.round(h * dpr);
    this.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    this.w = w;
    this.h = h;
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  setData(data) {
    this.data = data;
    this._proj = new Float32Array(data.n_channels * 3);
    this.render();
  }

  setFrame(t) {
    this.frame = Math.max(0, Math.min(this.data.n_frames - 1, t | 0));
    const c = this.follow ? this._frameCentre(this.frame) : null;
    if (c) {
      const d = c.clone().sub(this._followed);
      this._followed.copy(c);
      this.camera.position.add(d);
      this.controls.target.add(d);
    }
    this.render();
  }

  _project(x, y, z, out, o) {
    const v = this._v.set(x, y, z).project(this.camera);
    out[o] = (v.x * 0.5 + 0.5) * this.w;
    out[o + 1] = (-v.y * 0.5 + 0.5) * this.h;
    out[o + 2] = v.z;
  }

  /** Channel index under the pixel (x, y) of the canvas, or -1. */
  pick(x, y) {
    let best = -1;
    let bestD = 14 * 14;
    const pr = this._proj;
    for (let c = 0; c < this.data.n_channels; c++) {
      if (!Number.isFinite(pr[c * 3])) continue;
      const dx = pr[c * 3] - x;
      const dy = pr[c * 3 + 1] - y;
      const d = dx * dx + dy * dy;
      if (d < bestD) { bestD = d; best = c; }
    }
    return best;
  }

  render() {
    const started = performance.now();
    const { ctx, data } = this;
    const n = data.markers.length;
    const C = data.n_channels;
    const t = this.frame;
    const base = t * C * 3;
    const P = data.points;
    const pr = this._proj;
    this.camera.updateMatrixWorld();
    ctx.fillStyle = "#fbfcfd";
    ctx.fillRect(0, 0, this.w, this.h);
    // floor grid
    ctx.strokeStyle = "#e3e7ec";
    ctx.lineWidth = 1;
    ctx.beginPath();
    const a = [0, 0, 0];
    const b = [0, 0, 0];
    for (const [p, q] of this._grid) {
      this._project(p[0], p[1], p[2], a, 0);
      this._project(q[0], q[1], q[2], b, 0);
      if (a[2] > 1 || b[2] > 1) continue;
      ctx.moveTo(a[0], a[1]);
      ctx.lineTo(b[0], b[1]);
    }
    ctx.stroke();
    for (let c = 0; c < C; c++) {
      const o = base + c * 3;
      if (Number.isFinite(P[o]) && Number.isFinite(P[o + 1]) && Number.isFinite(P[o + 2])) {
        this._project(P[o], P[o + 1], P[o + 2], pr, c * 3);
        if (pr[c * 3 + 2] > 1) pr[c * 3] = NaN;
      } else {
        pr[c * 3] = NaN;
      }
    }
    // sticks between the markers of a segment
    ctx.strokeStyle = "#5c6773";
    ctx.lineWidth = 2.2;
    ctx.beginPath();
    for (const [i, j] of data.segments) {
      if (!Number.isFinite(pr[i * 3]) || !Number.isFinite(pr[j * 3])) continue;
      ctx.moveTo(pr[i * 3], pr[i * 3 + 1]);
      ctx.lineTo(pr[j * 3], pr[j * 3 + 1]);
    }
    ctx.stroke();
    // unlabelled points (ghosts, or markers the labeller left out): grey diamonds
    ctx.fillStyle = EXTRA;
    ctx.font = "11px system-ui, sans-serif";
    for (let c = n; c < C; c++) {
      const x = pr[c * 3];
      if (!Number.isFinite(x)) continue;
      const y = pr[c * 3 + 1];
      ctx.beginPath();
      ctx.moveTo(x, y - 6); ctx.lineTo(x + 6, y); ctx.lineTo(x, y + 6); ctx.lineTo(x - 6, y);
      ctx.closePath();
      ctx.fill();
      if (this.selected.has(c)) this._ring(x, y, 10, "#1c7ed6", 2.5);
      ctx.fillText(`*${c - n}`, x + 8, y + 4);
    }
    // labelled markers: a filled dot in the marker's colour and its name
    const conf = data.confidence;
    const man = data.manual;
    const low = data.low_confidence;
    ctx.font = "600 11px system-ui, sans-serif";
    for (let i = 0; i < n; i++) {
      const x = pr[i * 3];
      if (!Number.isFinite(x)) continue;
      const y = pr[i * 3 + 1];
      const k = t * n + i;
      ctx.drawImage(this._dots[i], x - 7, y - 7);
      if (man[k]) this._ring(x, y, 9, MANUAL, 2);
      else if (conf[k] < low) this._ring(x, y, 9, LOW, 2.5);
      const picked = this.selected.has(i);
      if (picked) this._ring(x, y, 12.5, "#1c7ed6", 2.5);
      if (this.names || picked || man[k] || conf[k] < low) {
        ctx.fillStyle = "#1f2933";
        ctx.fillText(data.markers[i], x + 8, y - 6);
      }
    }
    // markers with no point in this frame cannot be drawn: name them
    const missing = [];
    for (let i = 0; i < n; i++) if (!Number.isFinite(P[base + i * 3])) missing.push(data.markers[i]);
    if (missing.length) {
      ctx.font = "600 12px system-ui, sans-serif";
      ctx.fillStyle = "#c92a2a";
      ctx.fillText(`not labelled in this frame: ${missing.join(", ")}`, 12, this.h - 12);
    }
    this.stats.rendered++;
    this.stats.drawMs += performance.now() - started;
  }

  _ring(x, y, r, colour, width) {
    const { ctx } = this;
    ctx.strokeStyle = colour;
    ctx.lineWidth = width;
    ctx.beginPath();
    ctx.arc(x, y, r, 0, 2 * Math.PI);
    ctx.stroke();
  }
}
