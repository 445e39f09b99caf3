// The painted direction texture (crates/btf-render/src/brush.rs, ported line for line): each
// texel holds (du, dv, s, 0), the unit direction in uv the fibres were brushed towards and the
// strength. A stroke is the centripetal Catmull-Rom curve through its points; its strength
// falls from 1 (up to radius * (1 - softness) from the curve) to 0 at radius, its direction is
// the curve's tangent averaged over the pieces within two radii (weights length x
// (1 - (d/reach)^2)^2), and it is laid over what is there: v = (1 - s) v_old + s dir, s = |v|.
// Each paint is one undo step. Saved as the viewer's own format: an OpenEXR file, RGBA float,
// R = du, G = dv, B = s, A = 1 (what `btf view` writes with `S` and reads with `O`).

const f32 = Math.fround;
// The most pieces per span, how far (in stroke radii) the pieces' tangents reach into a
// texel's direction, and the most texel visits one stroke's painting may take: brush.rs's.
import { DIRECTION_REACH, MAX_PIECES, PAINT_BUDGET } from "./generated.js";

/**
 * The stroke through `points` as a polyline of short pieces (brush.rs stroke_curve): finite,
 * distinct points, each span on the centripetal Catmull-Rom spline in pieces of at most a
 * quarter of the radius; two points give the straight segment. Empty with fewer than two.
 */
export function strokeCurve(points, radius) {
  const p = [];
  for (const [u, v] of points) {
    const q = [f32(u), f32(v)];
    if (!Number.isFinite(q[0]) || !Number.isFinite(q[1])) continue;
    const l = p[p.length - 1];
    if (!l || Math.hypot(q[0] - l[0], q[1] - l[1]) > 1e-6) p.push(q);
  }
  if (p.length < 2) return [];
  const n = p.length;
  if (n === 2) return p;
  const ext = (i) =>
    i < 0 ? [2 * p[0][0] - p[1][0], 2 * p[0][1] - p[1][1]]
      : i >= n ? [2 * p[n - 1][0] - p[n - 2][0], 2 * p[n - 1][1] - p[n - 2][1]]
        : p[i];
  const out = [p[0]];
  for (let i = 0; i < n - 1; i++) {
    const q = [ext(i - 1), p[i], p[i + 1], ext(i + 2)];
    const span = Math.hypot(q[2][0] - q[1][0], q[2][1] - q[1][1]);
    const pieces = Math.min(Math.max(Math.ceil(span / (0.25 * radius)), 1), MAX_PIECES);
    // Knots: t_{j+1} = t_j + |q_{j+1} - q_j|^(1/2) (a floor keeps them increasing).
    const t = [0, 0, 0, 0];
    for (let j = 1; j < 4; j++) {
      t[j] = t[j - 1] + Math.max(Math.sqrt(Math.hypot(q[j][0] - q[j - 1][0], q[j][1] - q[j - 1][1])), 1e-6);
    }
    for (let k = 1; k <= pieces; k++) {
      const u = t[1] + ((t[2] - t[1]) * k) / pieces;
      out.push(k === pieces ? q[2] : catmullRom(q, t, u));
    }
  }
  return out;
}

// The Barry and Goldman pyramid of a Catmull-Rom span at parameter u in [t1, t2].
function catmullRom(q, t, u) {
  const lerp = (a, b, ta, tb) => {
    const wa = (tb - u) / (tb - ta);
    const wb = (u - ta) / (tb - ta);
    return [a[0] * wa + b[0] * wb, a[1] * wa + b[1] * wb];
  };
  const a1 = lerp(q[0], q[1], t[0], t[1]);
  const a2 = lerp(q[1], q[2], t[1], t[2]);
  const a3 = lerp(q[2], q[3], t[2], t[3]);
  return lerp(lerp(a1, a2, t[0], t[2]), lerp(a2, a3, t[1], t[3]), t[1], t[2]);
}

// Texels within r of the points' bounding box, clamped to the texture; null when empty.
function texelBox(points, r, w, h) {
  const lo = [Infinity, Infinity];
  const hi = [-Infinity, -Infinity];
  for (const p of points) {
    for (const k of [0, 1]) {
      lo[k] = Math.min(lo[k], p[k]);
      hi[k] = Math.max(hi[k], p[k]);
    }
  }
  const clampTo = (v, n) => Math.min(Math.max(v, 0), n);
  const rect = {
    x0: clampTo(Math.floor((lo[0] - r) * w), w),
    y0: clampTo(Math.floor((lo[1] - r) * h), h),
    x1: clampTo(Math.ceil((hi[0] + r) * w), w),
    y1: clampTo(Math.ceil((hi[1] + r) * h), h),
  };
  return rect.x1 > rect.x0 && rect.y1 > rect.y0 ? rect : null;
}

export class DirectionTexture {
  constructor(width, height) {
    this.width = width;
    this.height = height;
    this.texels = new Float32Array(width * height * 4);
    for (let i = 0; i < width * height; i++) this.texels[4 * i] = 1;
    this.undoStack = [];
  }

  /**
   * Paints a stroke: `points` in the direction texture's uv, with a radius and a soft edge
   * (brush.rs DirectionTexture::paint). Returns the changed rectangle or null; one undo step.
   */
  paint(points, radius, softness) {
    const r = f32(radius);
    if (!(Number.isFinite(r) && r > 0)) return null;
    let curve = strokeCurve(points, r);
    if (curve.length < 2) return null;
    const soft = Math.min(Math.max(f32(softness), 0), 1);
    const { width: w, height: h } = this;
    const rect = texelBox(curve, r, w, h);
    if (!rect) return null;
    const reach = DIRECTION_REACH * r;
    // A hostile stroke must not hang (brush.rs PAINT_BUDGET): past the budget, every other
    // piece is merged until it fits.
    const work = (c) => {
      let n = 0;
      for (let j = 0; j + 1 < c.length; j++) {
        const b = texelBox([c[j], c[j + 1]], reach, w, h);
        if (b) n += (b.x1 - b.x0) * (b.y1 - b.y0);
      }
      return n;
    };
    while (curve.length > 2 && work(curve) > PAINT_BUDGET) {
      const last = curve[curve.length - 1];
      curve = curve.filter((_, i) => i % 2 === 0);
      if (curve[curve.length - 1] !== last) curve.push(last);
    }
    const rw = rect.x1 - rect.x0;
    const area = rw * (rect.y1 - rect.y0);
    // Per texel of the rectangle: the weighted tangent sum, and the distance to the curve.
    const sum = new Float64Array(2 * area);
    const nearest = new Float64Array(area).fill(Infinity);
    for (let j = 0; j + 1 < curve.length; j++) {
      const a = curve[j];
      const d = [curve[j + 1][0] - a[0], curve[j + 1][1] - a[1]];
      const len2 = d[0] * d[0] + d[1] * d[1];
      const len = Math.sqrt(len2);
      const dir = [d[0] / len, d[1] / len];
      const b = texelBox([a, curve[j + 1]], reach, w, h);
      if (!b) continue;
      // (Texels past the stroke's radius are never painted: the box stays in rect.)
      for (let y = Math.max(b.y0, rect.y0); y < Math.min(b.y1, rect.y1); y++) {
        for (let x = Math.max(b.x0, rect.x0); x < Math.min(b.x1, rect.x1); x++) {
          const c = [(x + 0.5) / w, (y + 0.5) / h];
          const t = Math.min(Math.max(((c[0] - a[0]) * d[0] + (c[1] - a[1]) * d[1]) / len2, 0), 1);
          const dist = Math.hypot(c[0] - (a[0] + d[0] * t), c[1] - (a[1] + d[1] * t));
          if (dist >= reach) continue;
          const k = (y - rect.y0) * rw + (x - rect.x0);
          const q = 1 - (dist / reach) * (dist / reach);
          sum[2 * k] += dir[0] * (q * q * len);
          sum[2 * k + 1] += dir[1] * (q * q * len);
          nearest[k] = Math.min(nearest[k], dist);
        }
      }
    }
    const before = this.region(rect);
    let changed = false;
    for (let y = rect.y0; y < rect.y1; y++) {
      for (let x = rect.x0; x < rect.x1; x++) {
        const i = y * w + x;
        const k = (y - rect.y0) * rw + (x - rect.x0);
        const dist = nearest[k];
        let s;
        if (dist >= r) s = 0;
        else if (soft === 0 || dist <= r * (1 - soft)) s = 1;
        else s = (r - dist) / (r * soft);
        const n = Math.hypot(sum[2 * k], sum[2 * k + 1]);
        if (s <= 0 || !(n > 0 && Number.isFinite(n))) continue;
        const dir = [sum[2 * k] / n, sum[2 * k + 1] / n];
        const t = this.texels.slice(4 * i, 4 * i + 4);
        const finite = Number.isFinite(t[0]) && Number.isFinite(t[1]) && Number.isFinite(t[2]);
        const so = finite ? Math.min(Math.max(t[2], 0), 1) : 0;
        const old = finite ? [t[0] * so, t[1] * so] : [0, 0];
        const v = [old[0] * (1 - s) + dir[0] * s, old[1] * (1 - s) + dir[1] * s];
        const m = Math.hypot(v[0], v[1]);
        this.texels.set(m > 1e-6 ? [v[0] / m, v[1] / m, Math.min(m, 1), 0] : [dir[0], dir[1], 0, 0], 4 * i);
        for (let c = 0; c < 4; c++) if (this.texels[4 * i + c] !== t[c]) changed = true;
      }
    }
    if (!changed) return null;
    this.undoStack.push({ rect, before });
    return rect;
  }

  /** Undoes the last stroke; returns the rectangle to upload again (null: nothing to undo). */
  undo() {
    const step = this.undoStack.pop();
    if (!step) return null;
    const { rect, before } = step;
    const rw = rect.x1 - rect.x0;
    for (let y = rect.y0; y < rect.y1; y++) {
      this.texels.set(before.subarray(4 * (y - rect.y0) * rw, 4 * (y - rect.y0 + 1) * rw), 4 * (y * this.width + rect.x0));
    }
    return rect;
  }

  /** Texels of a rectangle, row by row (for writeTexture). */
  region(rect) {
    const rw = rect.x1 - rect.x0;
    const out = new Float32Array(rw * (rect.y1 - rect.y0) * 4);
    for (let y = rect.y0; y < rect.y1; y++) {
      out.set(this.texels.subarray(4 * (y * this.width + rect.x0), 4 * (y * this.width + rect.x1)), 4 * (y - rect.y0) * rw);
    }
    return out;
  }

  /** Texels with strength above zero. */
  painted() {
    let n = 0;
    for (let i = 2; i < this.texels.length; i += 4) if (this.texels[i] > 0) n++;
    return n;
  }

  /** The texture as an uncompressed scanline OpenEXR file (channels A, B, G, R as float). */
  toExr() {
    const { width: w, height: h } = this;
    const enc = new TextEncoder();
    const parts = [];
    const u8 = (...b) => parts.push(Uint8Array.from(b));
    const i32 = (v) => {
      const b = new Uint8Array(4);
      new DataView(b.buffer).setInt32(0, v, true);
      parts.push(b);
    };
    const f32 = (v) => {
      const b = new Uint8Array(4);
      new DataView(b.buffer).setFloat32(0, v, true);
      parts.push(b);
    };
    const str = (s) => parts.push(enc.encode(s + "\0"));
    const attr = (name, type, size, write) => {
      str(name);
      str(type);
      i32(size);
      write();
    };
    u8(0x76, 0x2f, 0x31, 0x01, 2, 0, 0, 0);
    const channels = ["A", "B", "G", "R"];
    attr("channels", "chlist", channels.length * 18 + 1, () => {
      for (const c of channels) {
        str(c);
        i32(2); // FLOAT
        u8(0, 0, 0, 0); // pLinear, reserved
        i32(1);
        i32(1);
      }
      u8(0);
    });
    attr("compression", "compression", 1, () => u8(0));
    const box = () => {
      i32(0);
      i32(0);
      i32(w - 1);
      i32(h - 1);
    };
    attr("dataWindow", "box2i", 16, box);
    attr("displayWindow", "box2i", 16, box);
    attr("lineOrder", "lineOrder", 1, () => u8(0));
    attr("pixelAspectRatio", "float", 4, () => f32(1));
    attr("screenWindowCenter", "v2f", 8, () => {
      f32(0);
      f32(0);
    });
    attr("screenWindowWidth", "float", 4, () => f32(1));
    u8(0);
    const headerBytes = parts.reduce((n, p) => n + p.length, 0);
    const line = w * 4 * 4;
    const table = new Uint8Array(8 * h);
    const tv = new DataView(table.buffer);
    const blocks = new Uint8Array((8 + line) * h);
    const bv = new DataView(blocks.buffer);
    const lanes = { A: -1, B: 2, G: 1, R: 0 };
    for (let y = 0; y < h; y++) {
      const at = y * (8 + line);
      tv.setBigUint64(8 * y, BigInt(headerBytes + table.length + at), true);
      bv.setInt32(at, y, true);
      bv.setInt32(at + 4, line, true);
      channels.forEach((c, k) => {
        for (let x = 0; x < w; x++) {
          const v = lanes[c] < 0 ? 1 : this.texels[4 * (y * w + x) + lanes[c]];
          bv.setFloat32(at + 8 + (k * w + x) * 4, v, true);
        }
      });
    }
    return new Blob([...parts, table, blocks], { type: "image/x-exr" });
  }
}

/**
 * A stroke being drawn with the mouse (brush.rs Drag): each move repaints the whole stroke,
 * undoing its previous paint, so the curve is smooth through every point and the stroke is one
 * undo step; a sample becomes a point of the curve half a radius (at least two texels) from the
 * last kept one. `extend` returns the rectangle to upload; a null uv ends the stroke.
 */
export class Drag {
  constructor() {
    this.points = [];
    this.painted = false;
  }

  extend(texture, uv, radius, softness) {
    if (!uv) {
      this.points = [];
      this.painted = false;
      return null;
    }
    const spacing = Math.max(0.5 * radius, 2 / Math.max(texture.width, texture.height));
    const last = this.points[this.points.length - 1];
    const far = !last || Math.hypot(uv[0] - last[0], uv[1] - last[1]) >= spacing;
    const points = [...this.points, uv];
    if (far) this.points.push(uv);
    const undone = this.painted ? texture.undo() : null;
    const painted = texture.paint(points, radius, softness);
    this.painted = !!painted;
    return undone || painted ? union(undone, painted) : null;
  }
}

function union(a, b) {
  if (!a) return { ...b };
  if (!b) return { ...a };
  return { x0: Math.min(a.x0, b.x0), y0: Math.min(a.y0, b.y0), x1: Math.max(a.x1, b.x1), y1: Math.max(a.y1, b.y1) };
}
