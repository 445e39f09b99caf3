// The camera as btf-render has it (crates/btf-render/src/cpu.rs View::new: glam's right-handed
// look-at and Direct3D-style perspective, clip z in [0, 1], near 0.01, far 100), the picking
// ray through a pixel and the ray-mesh intersection (cpu.rs pick), and the viewer's orbit.
// Matrices are column-major Float32Arrays, as WGSL reads a mat4x4<f32>.

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const scale = (a, k) => [a[0] * k, a[1] * k, a[2] * k];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
export const normalize = (a) => scale(a, 1 / Math.hypot(a[0], a[1], a[2]));

/** The camera: eye, target, up, vertical field of view, image size. */
export class View {
  constructor(eye, target, up, fovDeg, width, height) {
    this.eye = eye;
    this.width = width;
    this.height = height;
    const f = normalize(sub(target, eye));
    const s = normalize(cross(f, up));
    const u = cross(s, f);
    this.basis = { f, s, u };
    this.tanHalf = Math.tan((fovDeg * Math.PI) / 360);
    this.aspect = width / height;
    const view = [s[0], u[0], -f[0], 0, s[1], u[1], -f[1], 0, s[2], u[2], -f[2], 0, -dot(s, eye), -dot(u, eye), dot(f, eye), 1];
    const h = 1 / this.tanHalf;
    const w = h / this.aspect;
    const [near, far] = [0.01, 100];
    const r = far / (near - far);
    const proj = [w, 0, 0, 0, 0, h, 0, 0, 0, 0, r, -1, 0, 0, r * near, 0];
    this.viewProj = new Float32Array(16);
    for (let c = 0; c < 4; c++) {
      for (let row = 0; row < 4; row++) {
        let acc = 0;
        for (let k = 0; k < 4; k++) acc += proj[k * 4 + row] * view[c * 4 + k];
        this.viewProj[c * 4 + row] = acc;
      }
    }
  }

  /** The world ray through pixel coordinates (x right, y down, continuous: a pixel's centre is at +0.5). */
  ray(x, y) {
    const nx = (2 * x) / this.width - 1;
    const ny = 1 - (2 * y) / this.height;
    const { f, s, u } = this.basis;
    const d = add(f, add(scale(s, nx * this.tanHalf * this.aspect), scale(u, ny * this.tanHalf)));
    return [this.eye, normalize(d)];
  }
}

/** The uv where a ray first meets the mesh (Moller-Trumbore per triangle), or null. */
export function pick(mesh, origin, dir) {
  let best = null;
  const p = (i) => [mesh.vertices[11 * i], mesh.vertices[11 * i + 1], mesh.vertices[11 * i + 2]];
  const uv = (i) => [mesh.vertices[11 * i + 9], mesh.vertices[11 * i + 10]];
  for (let k = 0; k + 2 < mesh.indices.length; k += 3) {
    const [a, b, c] = [mesh.indices[k], mesh.indices[k + 1], mesh.indices[k + 2]];
    const p0 = p(a);
    const e1 = sub(p(b), p0);
    const e2 = sub(p(c), p0);
    const pv = cross(dir, e2);
    const det = dot(e1, pv);
    if (Math.abs(det) < 1e-12) continue;
    const tv = sub(origin, p0);
    const bu = dot(tv, pv) / det;
    const qv = cross(tv, e1);
    const bv = dot(dir, qv) / det;
    const t = dot(e2, qv) / det;
    if (bu < 0 || bv < 0 || bu + bv > 1 || t <= 0) continue;
    if (!best || t < best.t) {
      const [ua, ub, uc] = [uv(a), uv(b), uv(c)];
      const w0 = 1 - bu - bv;
      best = { t, uv: [ua[0] * w0 + ub[0] * bu + uc[0] * bv, ua[1] * w0 + ub[1] * bu + uc[1] * bv] };
    }
  }
  return best ? best.uv : null;
}

/** The viewer's orbit about the target (viewer.rs Orbit): distance, azimuth, elevation. */
export class Orbit {
  constructor(eye, target) {
    const d = sub(eye, target);
    this.target = target;
    this.distance = Math.hypot(d[0], d[1], d[2]);
    this.azimuth = Math.atan2(d[1], d[0]);
    this.elevation = Math.asin(d[2] / this.distance);
    this.moved = false;
    this.start = { eye, distance: this.distance };
  }

  /** The eye: exactly the scene's until the orbit moves (no round trip through angles). */
  eye() {
    if (!this.moved) return this.start.eye;
    const ce = Math.cos(this.elevation);
    return add(this.target, scale([ce * Math.cos(this.azimuth), ce * Math.sin(this.azimuth), Math.sin(this.elevation)], this.distance));
  }

  rotate(dx, dy) {
    this.azimuth -= dx * 0.01;
    this.elevation = Math.min(Math.max(this.elevation + dy * 0.01, -1.5), 1.5);
    this.moved = true;
  }

  zoom(factor) {
    this.distance = Math.min(Math.max(this.distance * factor, 0.1), 50);
    this.moved = true;
  }
}
