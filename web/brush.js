// The painted direction texture (crates/btf-render/src/brush.rs, ported line for line): each
// texel holds (du, dv, s, 0), the unit direction in uv the fibres were brushed towards and the
// strength. A stroke segment paints its direction where its strength (1 up to
// radius * (1 - softness) from the segment, falling linearly to 0 at radius) is at least the
// texel's; undo restores whole drags. Saved as the viewer's own format: an OpenEXR file, RGBA
// float, R = du, G = dv, B = s, A = 1 (what `btf view` writes with `S` and reads with `O`).

export class DirectionTexture {
  constructor(width, height) {
    this.width = width;
    this.height = height;
    this.texels = new Float32Array(width * height * 4);
    for (let i = 0; i < width * height; i++) this.texels[4 * i] = 1;
    this.undoStack = [];
  }

  /** Starts a drag: one undo step for everything it paints. */
  begin() {
    this.undoStack.push({ rect: null, before: new Map() });
  }

  /**
   * Paints a stroke: `points`, a polyline in the direction texture's uv, with a radius and a
   * soft edge (brush.rs DirectionTexture::paint). Returns the changed rectangle or null.
   */
  paint(points, radius, softness) {
    const pts = points.filter((p) => Number.isFinite(p[0]) && Number.isFinite(p[1]));
    const r = radius;
    if (!(Number.isFinite(r) && r > 0) || pts.length < 2) return null;
    const soft = Math.min(Math.max(softness, 0), 1);
    const { width: w, height: h } = this;
    const lo = [Infinity, Infinity];
    const hi = [-Infinity, -Infinity];
    for (const p of pts) {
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
    if (rect.x1 <= rect.x0 || rect.y1 <= rect.y0) return null;
    // Segments with a direction (zero-length or NaN-length ones carry none).
    const segs = [];
    for (let k = 0; k + 1 < pts.length; k++) {
      const d = [pts[k + 1][0] - pts[k][0], pts[k + 1][1] - pts[k][1]];
      const len2 = d[0] * d[0] + d[1] * d[1];
      if (Number.isNaN(len2) || len2 <= 1e-12) continue;
      segs.push({ a: pts[k], d, len2, dir: [d[0] / Math.sqrt(len2), d[1] / Math.sqrt(len2)] });
    }
    if (!segs.length) return null;
    const step = this.undoStack[this.undoStack.length - 1];
    let changed = false;
    for (let y = rect.y0; y < rect.y1; y++) {
      for (let x = rect.x0; x < rect.x1; x++) {
        const i = y * w + x;
        const c = [(x + 0.5) / w, (y + 0.5) / h];
        let best = null;
        for (const g of segs) {
          const t = Math.min(Math.max(((c[0] - g.a[0]) * g.d[0] + (c[1] - g.a[1]) * g.d[1]) / g.len2, 0), 1);
          const dist = Math.hypot(c[0] - (g.a[0] + g.d[0] * t), c[1] - (g.a[1] + g.d[1] * t));
          if (!best || dist < best.dist) best = { dist, dir: g.dir };
        }
        const { dist, dir } = best;
        let s;
        if (dist >= r) s = 0;
        else if (soft === 0 || dist <= r * (1 - soft)) s = 1;
        else s = (r - dist) / (r * soft);
        const old = Math.min(Math.max(this.texels[4 * i + 2], 0), 1);
        if (s > 0 && s >= old) {
          if (step && !step.before.has(i)) step.before.set(i, this.texels.slice(4 * i, 4 * i + 4));
          this.texels.set([dir[0], dir[1], s, 0], 4 * i);
          changed = true;
        }
      }
    }
    if (!changed) return null;
    if (step) step.rect = union(step.rect, rect);
    return rect;
  }

  /** Undoes the last drag; returns the rectangle to upload again (null: nothing to undo). */
  undo() {
    while (this.undoStack.length) {
      const step = this.undoStack.pop();
      if (!step.rect) continue;
      for (const [i, t] of step.before) this.texels.set(t, 4 * i);
      return step.rect;
    }
    return null;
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

function union(a, b) {
  if (!a) return { ...b };
  return { x0: Math.min(a.x0, b.x0), y0: Math.min(a.y0, b.y0), x1: Math.max(a.x1, b.x1), y1: Math.max(a.y1, b.y1) };
}
