// Reading a `.material` file (docs/material-format.md) in the browser: the safetensors
// header, its checks, the plan of progressive byte ranges, and the layers as btf-render
// uploads them (crates/btf-render/src/gpu.rs and shade.rs: lanes past k zeroed, the mip chain
// rounded to half floats level by level, each layer's mean summed in f64). No DOM and no GPU
// here, so node runs the same code in the tests (web/test/unit.test.mjs).

/** A material that cannot be shown, with a message naming the file and the field. */
export class MaterialError extends Error {}

// The header limit, the texture limit and the dtype and symmetry tables come from Rust. They
// are Maps, not plain objects: a name from the file such as "constructor" or "__proto__" must
// not find an inherited property.
import {
  COLOUR_MODELS, DTYPE_BYTES, FACTOR_DTYPES, FORMAT, HEADER_FIELDS, MAX_BRUSHED, MAX_COMPONENTS, MAX_DIRECTIONS, MAX_HEADER,
  MAX_LOOKUP_RESOLUTION, MAX_TEXELS, OPTIONAL_FIELDS, STATE_FIELDS, STATE_KINDS, SYMMETRY, VERSION,
} from "./generated.js";

const NAME = /^[A-Za-z0-9_-]+$/;

const f32 = new Float32Array(1);
const u32 = new Uint32Array(f32.buffer);

/** The f32 value of half-float bits. */
export function fromHalf(h) {
  const sign = h & 0x8000 ? -1 : 1;
  const e = (h >> 10) & 0x1f;
  const m = h & 0x3ff;
  if (e === 0) return sign * m * 2 ** -24;
  if (e === 31) return m ? NaN : sign * Infinity;
  return sign * (1 + m / 1024) * 2 ** (e - 15);
}

/** Half-float bits of `x` (as an f32), rounded to nearest even like half::f16::from_f32. */
export function toHalf(x) {
  f32[0] = x;
  const b = u32[0];
  const sign = (b >>> 16) & 0x8000;
  const exp = (b >>> 23) & 0xff;
  let mant = b & 0x7fffff;
  if (exp === 0xff) return sign | 0x7c00 | (mant ? 0x200 : 0);
  const e = exp - 112;
  if (e >= 31) return sign | 0x7c00;
  if (e <= 0) {
    if (e < -10) return sign;
    mant |= 0x800000;
    const shift = 14 - e;
    let h = mant >>> shift;
    const rem = mant & ((1 << shift) - 1);
    const half = 1 << (shift - 1);
    if (rem > half || (rem === half && h & 1)) h++;
    return sign | h;
  }
  let h = (e << 10) | (mant >>> 13);
  const rem = mant & 0x1fff;
  if (rem > 0x1000 || (rem === 0x1000 && h & 1)) h++;
  return sign | h;
}

/** The header length (bytes after the first 8) from the file's first 8 bytes. */
export function headerLength(first8, fileLength, file) {
  if (fileLength < 8 || first8.byteLength < 8) {
    throw new MaterialError(
      `'${file}' is ${fileLength} bytes: too short for a material (an 8-byte header length, ` +
        `a JSON header and the tensors)`,
    );
  }
  const v = new DataView(first8.buffer, first8.byteOffset, 8);
  const lo = v.getUint32(0, true);
  const hi = v.getUint32(4, true);
  const n = hi * 2 ** 32 + lo;
  if (hi !== 0 || n > MAX_HEADER || n < 2) {
    throw new MaterialError(
      `'${file}': header length ${n} bytes, expected 2 to ${MAX_HEADER} (is this a .material file?)`,
    );
  }
  if (8 + n > fileLength) {
    throw new MaterialError(
      `'${file}' is truncated: its header needs ${8 + n} bytes, the file has ${fileLength}`,
    );
  }
  return n;
}

function field(file, name, message) {
  return new MaterialError(`'${file}': field \`${name}\`: ${message}`);
}

function positiveInt(file, obj, name, max = 2 ** 31) {
  const v = obj[name];
  if (!Number.isInteger(v) || v <= 0 || v > max) {
    throw field(file, name, `${JSON.stringify(v)}, expected 1 to ${max}`);
  }
  return v;
}

const isUint = (v, max) => Number.isInteger(v) && v >= 0 && v <= max;
/** What a field of the header must be, as the Rust reader's types (btf-merge format.rs). */
const KINDS = {
  string: [(v) => typeof v === "string", "a string"],
  u32: [(v) => isUint(v, 0xffffffff), "an integer in 0..=4294967295"],
  u64: [(v) => isUint(v, Number.MAX_SAFE_INTEGER), "a non-negative integer"],
  i32: [(v) => Number.isInteger(v) && v >= -(2 ** 31) && v < 2 ** 31, "a 32-bit integer"],
  number: [(v) => typeof v === "number", "a number"],
  "number?": [(v) => v === undefined || v === null || typeof v === "number", "a number or null"],
  strings: [(v) => Array.isArray(v) && v.every((x) => typeof x === "string"), "a list of strings"],
  u32s: [(v) => Array.isArray(v) && v.every((x) => isUint(x, 0xffffffff)), "a list of integers"],
  list: [(v) => Array.isArray(v), "a list"],
  "object?": [(v) => v === undefined || v === null || (typeof v === "object" && !Array.isArray(v)), "an object or null"],
  "string map": [(v) => v !== null && typeof v === "object" && !Array.isArray(v) && Object.values(v).every((x) => typeof x === "string"), "an object of strings"],
};
/** Checks `obj` has exactly the fields of `spec`, each of its kind (`prefix` names them). */
function checkFields(file, obj, spec, prefix) {
  if (obj === null || typeof obj !== "object" || Array.isArray(obj)) throw field(file, prefix || "__metadata__.btf-material", "expected an object");
  for (const key of Object.keys(obj)) {
    if (!Object.hasOwn(spec, key)) throw field(file, `${prefix}${key}`, `unknown field (this viewer reads ${FORMAT} version ${VERSION})`);
  }
  for (const [key, kind] of Object.entries(spec)) {
    if (OPTIONAL_FIELDS.has(key) && obj[key] === undefined) continue;
    const [ok, what] = KINDS[kind];
    if (!ok(obj[key])) throw field(file, `${prefix}${key}`, `${JSON.stringify(obj[key]) ?? "missing"}, expected ${what}`);
  }
}

/**
 * Parses and checks the header (`json`: the N bytes after the first 8) of a material file of
 * `fileLength` bytes: every tensor contiguous and inside the file, the metadata a viewer
 * needs, and the dtype and shape of every tensor it reads. Returns
 * `{ header, tensors: Map(name -> {dtype, shape, start, end}), dataStart, fileLength }`,
 * offsets absolute in the file.
 */
export function parseHeader(json, headerLen, fileLength, file) {
  let top;
  try {
    top = JSON.parse(new TextDecoder("utf-8", { fatal: true }).decode(json));
  } catch (e) {
    throw new MaterialError(`'${file}': the header is not valid JSON (${e.message})`);
  }
  if (top === null || typeof top !== "object" || Array.isArray(top)) {
    throw new MaterialError(`'${file}': the header is not a JSON object`);
  }
  const dataStart = 8 + headerLen;
  const tensors = new Map();
  for (const [name, t] of Object.entries(top)) {
    if (name === "__metadata__") continue;
    const ok =
      t &&
      typeof t === "object" &&
      DTYPE_BYTES.get(t.dtype) &&
      Array.isArray(t.shape) &&
      t.shape.every((d) => Number.isInteger(d) && d >= 0) &&
      Array.isArray(t.data_offsets) &&
      t.data_offsets.length === 2 &&
      t.data_offsets.every((d) => Number.isSafeInteger(d) && d >= 0);
    if (!ok) {
      throw field(file, name, "expected {dtype: F16|F32|U32, shape: [...], data_offsets: [a, b]}");
    }
    const [a, b] = t.data_offsets;
    const bytes = t.shape.reduce((p, d) => p * d, 1) * DTYPE_BYTES.get(t.dtype);
    if (b < a || b - a !== bytes) {
      throw field(file, `${name}.data_offsets`, `[${a}, ${b}] hold ${b - a} bytes, ${t.dtype} ${JSON.stringify(t.shape)} needs ${bytes}`);
    }
    tensors.set(name, { dtype: t.dtype, shape: t.shape, start: dataStart + a, end: dataStart + b });
  }
  // Contiguous from the end of the header to the end of the file (safetensors' own rule).
  const sorted = [...tensors.entries()].sort((x, y) => x[1].start - y[1].start || x[1].end - y[1].end);
  let at = dataStart;
  for (const [name, t] of sorted) {
    if (t.start !== at) {
      throw field(file, `${name}.data_offsets`, `starts at byte ${t.start - dataStart} of the data, expected ${at - dataStart} (tensors must be contiguous)`);
    }
    at = t.end;
  }
  if (at > fileLength) {
    throw new MaterialError(`'${file}' is truncated: its tensors end at byte ${at}, the file has ${fileLength}`);
  }
  if (at !== fileLength) {
    throw new MaterialError(`'${file}': ${fileLength - at} bytes after the last tensor (expected none)`);
  }
  const metaText = top.__metadata__?.["btf-material"];
  if (typeof metaText !== "string") {
    throw field(file, "__metadata__.btf-material", "missing: this safetensors file is not a btf material");
  }
  let h;
  try {
    h = JSON.parse(metaText);
  } catch (e) {
    throw field(file, "__metadata__.btf-material", `not valid JSON (${e.message})`);
  }
  checkFields(file, h, HEADER_FIELDS, "");
  if (h.format !== FORMAT) throw field(file, "format", `${JSON.stringify(h.format)}, expected "${FORMAT}"`);
  if (h.version !== VERSION) throw field(file, "version", `${JSON.stringify(h.version)}, expected ${VERSION} (this viewer reads version ${VERSION})`);
  const { width, height } = h;
  if (width === 0 || height === 0 || width * height > MAX_TEXELS) {
    throw field(file, "width x height", `${width} x ${height} texels, expected 1 to ${MAX_TEXELS} texels in all (8192 x 8192)`);
  }
  if (h.channel_names.length !== 3) throw field(file, "channel_names", `${h.channel_names.length} channels, expected 3`);
  const nViews = positiveInt(file, h, "n_views", MAX_DIRECTIONS);
  const nLights = positiveInt(file, h, "n_lights", MAX_DIRECTIONS);
  const lut = positiveInt(file, h, "lookup_resolution", MAX_LOOKUP_RESOLUTION);
  if (!COLOUR_MODELS.includes(h.colour_model)) throw field(file, "colour_model", `${JSON.stringify(h.colour_model)}, expected ${COLOUR_MODELS.join(" or ")}`);
  if (h.cosine_flag !== 0 && h.cosine_flag !== 1) throw field(file, "cosine_flag", `${JSON.stringify(h.cosine_flag)}, expected 0 or 1`);
  const symmetry = typeof h.symmetry === "string" ? SYMMETRY.get(h.symmetry) : undefined;
  if (symmetry === undefined) throw field(file, "symmetry", `${JSON.stringify(h.symmetry)}, expected none, perpendicular-reversal or isotropic`);
  const dominant = h.dominant_direction_deg ?? null;
  const states = h.states.map((s, i) => {
    const f = (n) => `states[${i}].${n}`;
    checkFields(file, s, STATE_FIELDS, `states[${i}].`);
    if (!NAME.test(s.name)) throw field(file, f("name"), `${JSON.stringify(s.name)}, expected ASCII letters, digits, - and _`);
    if (!STATE_KINDS.includes(s.kind)) throw field(file, f("kind"), `${JSON.stringify(s.kind)}, expected ${STATE_KINDS.join(" or ")}`);
    if (s.components.length !== 3 || !s.components.every((k) => k > 0 && k <= MAX_COMPONENTS)) {
      throw field(file, f("components"), `${JSON.stringify(s.components)}, expected three counts in 1..=${MAX_COMPONENTS}`);
    }
    if (s.dtypes.length !== 3 || !s.dtypes.every((d) => FACTOR_DTYPES.includes(d))) {
      throw field(file, f("dtypes"), `${JSON.stringify(s.dtypes)}, expected three of ${FACTOR_DTYPES.join(", ")}`);
    }
    return { name: s.name, kind: s.kind, angleDeg: s.brush_angle_deg, components: s.components, dtypes: s.dtypes };
  });
  if (states.filter((s) => s.kind === "initial").length !== 1) throw field(file, "states", "expected exactly one state of kind initial");
  const expect = (name, dtype, shape) => {
    const t = tensors.get(name);
    if (!t) throw field(file, name, "missing tensor");
    if (t.dtype !== dtype || JSON.stringify(t.shape) !== JSON.stringify(shape)) {
      throw field(file, name, `${t.dtype} ${JSON.stringify(t.shape)}, expected ${dtype} ${JSON.stringify(shape)}`);
    }
    return t;
  };
  for (const s of states) {
    for (let c = 0; c < 3; c++) {
      const layers = Math.ceil(s.components[c] / 4);
      expect(`${s.name}.c${c}.textures`, s.dtypes[c], [layers, height, width, 4]);
      expect(`${s.name}.c${c}.abrdfs`, s.dtypes[c], [layers, nViews, nLights, 4]);
      expect(`${s.name}.c${c}.singular_values`, "F32", [s.components[c]]);
    }
  }
  expect("grid.views", "F32", [nViews, 2]);
  expect("grid.lights", "F32", [nLights, 2]);
  // The dye split and a stored recolour (btf-merge recolour.rs; docs/material-format.md).
  const triple = (v) => Array.isArray(v) && v.length === 3 && v.every((x) => typeof x === "number" && Number.isFinite(x) && x >= 0);
  let dye = null;
  if (h.dye) {
    if (!triple(h.dye.measured_albedo)) throw field(file, "dye.measured_albedo", `${JSON.stringify(h.dye.measured_albedo)}, expected three non-negative numbers`);
    expect("dye.chroma", "F32", [height, width, 2]);
    expect("dye.albedo", "F32", [height, width, 4]);
    dye = { measured: h.dye.measured_albedo, white: h.dye.white_albedo };
  }
  let recolour = null;
  if (h.recolour) {
    if (!dye) throw field(file, "recolour", "a recolour without the dye split (`dye`) it applies to");
    if (!triple(h.recolour.to) || !triple(h.recolour.factors)) throw field(file, "recolour", "expected `to` and `factors` as three non-negative numbers each");
    if (h.recolour.masked) expect("recolour.mask", "F32", [height, width]);
    recolour = { to: h.recolour.to, factors: h.recolour.factors, masked: h.recolour.masked === true };
  }
  for (const which of ["views", "lights"]) {
    expect(`lookup.${which}.indices`, "U32", [lut, lut, 4]);
    expect(`lookup.${which}.weights`, "F32", [lut, lut, 4]);
  }
  return {
    file,
    fileLength,
    dataStart,
    tensors,
    header: { name: h.name ?? "", width, height, nViews, nLights, lut, colourModel: h.colour_model, cosine: h.cosine_flag, symmetry, dominant, states, dye, recolour },
  };
}

/** The loaded states: the initial one first, then the brushed ones in file order (at most MAX_BRUSHED). */
export function loadedStates(m) {
  const s = m.header.states;
  return [s.find((x) => x.kind === "initial"), ...s.filter((x) => x.kind === "brushed")].slice(0, 1 + MAX_BRUSHED);
}

/** Components per channel the loaded states share (the fewest any has). */
export function sharedComponents(m) {
  const states = loadedStates(m);
  return [0, 1, 2].map((c) => Math.min(...states.map((s) => s.components[c])));
}

/**
 * The progressive steps: components per channel, the viewer's presets 4/1/1, 8/2/2, 16/4/4
 * and then everything (each capped by what the material has; repeats dropped). Components are
 * ordered by singular value, so each step is a prefix of the next.
 */
export function progressiveSteps(m, limit = null) {
  const k = sharedComponents(m);
  const cap = limit ? k.map((x, c) => Math.min(x, limit[c])) : k;
  const steps = [];
  for (const p of [[4, 1, 1], [8, 2, 2], [16, 4, 4], cap]) {
    const s = p.map((x, c) => Math.min(x, cap[c]));
    const last = steps[steps.length - 1];
    if (!last || s.some((x, c) => x !== last[c])) steps.push(s);
  }
  return steps;
}

/** Layers (of 4 components) holding `components`. */
export function layersOf(components) {
  return components.map((k) => Math.ceil(k / 4));
}

/**
 * Byte ranges a step needs beyond those of the steps before it: the lookup tables (first
 * step), then for every loaded state and channel the eigen-texture and eigen-ABRDF layers not
 * yet fetched. Each is `{key, start, end}`; a layer is one contiguous range of its tensor.
 */
export function stepRanges(m, step, previous) {
  const out = [];
  if (!previous) {
    for (const n of ["lookup.views.indices", "lookup.views.weights", "lookup.lights.indices", "lookup.lights.weights"]) {
      const t = m.tensors.get(n);
      out.push({ key: n, start: t.start, end: t.end });
    }
  }
  const have = previous ? layersOf(previous) : [0, 0, 0];
  const need = layersOf(step);
  for (const s of loadedStates(m)) {
    for (let c = 0; c < 3; c++) {
      for (const part of ["textures", "abrdfs"]) {
        const t = m.tensors.get(`${s.name}.c${c}.${part}`);
        const per = (t.end - t.start) / t.shape[0];
        for (let l = have[c]; l < need[c]; l++) {
          out.push({ key: `${s.name}.c${c}.${part}.${l}`, start: t.start + l * per, end: t.start + (l + 1) * per });
        }
      }
    }
  }
  return out;
}

/** Ranges merged where they touch, so that a step takes few requests. */
export function coalesce(ranges) {
  const sorted = [...ranges].sort((a, b) => a.start - b.start);
  const out = [];
  for (const r of sorted) {
    const last = out[out.length - 1];
    if (last && last.end === r.start) {
      last.end = r.end;
      last.parts.push(r);
    } else {
      out.push({ start: r.start, end: r.end, parts: [r] });
    }
  }
  return out;
}

/** Values of fetched bytes (a layer or a table) as f32. */
export function decodeValues(bytes, dtype) {
  const n = bytes.byteLength / DTYPE_BYTES.get(dtype);
  const out = new Float32Array(n);
  const v = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  if (dtype === "F16") for (let i = 0; i < n; i++) out[i] = fromHalf(v.getUint16(2 * i, true));
  else for (let i = 0; i < n; i++) out[i] = v.getFloat32(4 * i, true);
  return out;
}

/** Refuses NaN and infinity in fetched bytes by name (a bit test, no conversion). */
export function checkFinite(bytes, dtype, what, file) {
  const v = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const half = dtype === "F16";
  const n = bytes.byteLength / (half ? 2 : 4);
  for (let i = 0; i < n; i++) {
    const bad = half ? (v.getUint16(2 * i, true) & 0x7c00) === 0x7c00 : (v.getUint32(4 * i, true) & 0x7f800000) === 0x7f800000;
    if (bad) {
      const x = half ? fromHalf(v.getUint16(2 * i, true)) : v.getFloat32(4 * i, true);
      throw new MaterialError(`'${file}': ${what} holds ${x} at value ${i} (expected finite numbers)`);
    }
  }
}

/** The lookup tables, with indices checked against the grid. */
export function decodeLookups(m, bytes) {
  const out = {};
  for (const [which, n] of [["views", m.header.nViews], ["lights", m.header.nLights]]) {
    const ib = bytes.get(`lookup.${which}.indices`);
    const indices = new Uint32Array(ib.byteLength / 4);
    const v = new DataView(ib.buffer, ib.byteOffset, ib.byteLength);
    for (let i = 0; i < indices.length; i++) {
      indices[i] = v.getUint32(4 * i, true);
      if (i % 4 !== 3 && indices[i] >= n) {
        throw field(m.file, `lookup.${which}.indices`, `index ${indices[i]} at value ${i}, the grid has ${n} directions`);
      }
    }
    checkFinite(bytes.get(`lookup.${which}.weights`), "F32", `lookup.${which}.weights`, m.file);
    const weights = decodeValues(bytes.get(`lookup.${which}.weights`), "F32");
    if (weights.some((w) => w < -1e-3 || w > 1 + 1e-3)) {
      throw field(m.file, `lookup.${which}.weights`, "a weight outside [0, 1]");
    }
    out[which] = { indices, weights };
  }
  return out;
}

/** Mip levels of a width x height texture (halving, rounded down, to 1 x 1): shade.rs mip_levels. */
export function mipLevels(w, h) {
  return 32 - Math.clz32(Math.max(w, h, 1));
}

/** Size of mip level `l`. */
export function levelSize(w, h, l) {
  return [Math.max(w >> l, 1), Math.max(h >> l, 1)];
}

/**
 * Levels 1.. of the box-filtered mip chain of one layer (shade.rs mip_chain, the same f32
 * operations in the same order; with `half`, each level rounded to half floats before the
 * next is built). Returns an array of Float32Array, level 0 first (the input).
 */
export function mipChain(level0, w, h, levels, half) {
  const out = [level0];
  let prev = level0;
  const quarter = Math.fround(0.25);
  for (let l = 1; l < levels; l++) {
    const [pw, ph] = levelSize(w, h, l - 1);
    const [lw, lh] = levelSize(w, h, l);
    const next = new Float32Array(lw * lh * 4);
    for (let y = 0; y < lh; y++) {
      for (let x = 0; x < lw; x++) {
        for (let j = 0; j < 4; j++) {
          let acc = 0;
          for (const [dx, dy] of [[0, 0], [1, 0], [0, 1], [1, 1]]) {
            const sx = Math.min(2 * x + dx, pw - 1);
            const sy = Math.min(2 * y + dy, ph - 1);
            acc = Math.fround(acc + Math.fround(quarter * prev[(sy * pw + sx) * 4 + j]));
          }
          next[(y * lw + x) * 4 + j] = half ? fromHalf(toHalf(acc)) : acc;
        }
      }
    }
    out.push(next);
    prev = next;
  }
  return out;
}

/** The mean of one layer's level 0 (f64 sums, then f32): shade.rs layer_mean. */
export function layerMean(values) {
  const acc = [0, 0, 0, 0];
  const n = values.length / 4;
  for (let i = 0; i < n; i++) for (let j = 0; j < 4; j++) acc[j] += values[4 * i + j];
  return acc.map((a) => Math.fround(a / Math.max(n, 1)));
}

/** Zeroes lanes past component `k` in layer `layer` (values: [items][4]). */
export function zeroLanes(values, layer, k) {
  const from = k - 4 * layer;
  if (from >= 4) return values;
  const out = new Float32Array(values);
  for (let i = 0; i < out.length; i += 4) for (let j = Math.max(from, 0); j < 4; j++) out[i + j] = 0;
  return out;
}

/**
 * What the GPU gets for `components` (per channel) of the loaded states, from the fetched
 * layers (`raw`: key -> bytes as in the file): one texture array of eigen-textures with
 * `levels` mip levels and one of eigen-ABRDFs, layers of each state's channels contiguous,
 * the first layer of each in `layerBase`, and the layer means; half floats where every
 * channel is F16 (uploaded as they are), else f32. As gpu.rs with_device does. Each layer is
 * prepared once per count of lanes in use and kept in `cache`, so a refinement step prepares
 * only its new layers and the one whose lanes it fills.
 */
export function uploadPlan(m, raw, components, levels, cache = new Map(), recolourLayer = null) {
  const { width, height } = m.header;
  const states = loadedStates(m);
  const half = states.every((s) => s.dtypes.every((d) => d === "F16"));
  const layers = layersOf(components);
  const entries = [];
  const layerBase = [];
  const encode = (v) => {
    if (!half) return v;
    const out = new Uint16Array(v.length);
    for (let i = 0; i < v.length; i++) out[i] = toHalf(v[i]);
    return out;
  };
  for (const s of states) {
    const base = [];
    for (let c = 0; c < 3; c++) {
      base.push(entries.length);
      for (let l = 0; l < layers[c]; l++) {
        const lanes = Math.min(4, components[c] - 4 * l);
        const key = `${s.name}.c${c}.${l}.${lanes}.${levels}`;
        let e = cache.get(key);
        if (!e) {
          const dtype = s.dtypes[c];
          const t = zeroLanes(decodeValues(raw.get(`${s.name}.c${c}.textures.${l}`), dtype), l, components[c]);
          const a = zeroLanes(decodeValues(raw.get(`${s.name}.c${c}.abrdfs.${l}`), dtype), l, components[c]);
          e = {
            mean: layerMean(t),
            levels: mipChain(t, width, height, levels, half).map(encode),
            abrdf: encode(a),
          };
          cache.set(key, e);
        }
        entries.push(e);
      }
    }
    layerBase.push(base);
  }
  // The recolour's layer after every state's (gpu.rs pack_layers), its ABRDF layer zeros.
  if (recolourLayer) {
    layerBase[0][3] = entries.length;
    const rows = m.header.nViews * m.header.nLights * 4;
    entries.push({
      mean: recolourLayer.mean,
      levels: recolourLayer.levels.map(encode),
      abrdf: half ? new Uint16Array(rows) : new Float32Array(rows),
    });
  }
  return { half, layers, entries, layerBase };
}

/**
 * The recolour layer (shade.rs Evaluator::set_recolour): per texel the dye chroma (u, v)
 * from `dye.chroma` and the mask weight (`mask`, or 1), rounded to half floats, with its mip
 * chain (`levels` levels, each rounded to half) and its level-0 mean.
 */
export function recolourLayer(m, chroma, mask, levels) {
  const { width, height } = m.header;
  const n = width * height;
  const t = new Float32Array(4 * n);
  for (let i = 0; i < n; i++) {
    t[4 * i] = fromHalf(toHalf(chroma[2 * i]));
    t[4 * i + 1] = fromHalf(toHalf(chroma[2 * i + 1]));
    t[4 * i + 2] = fromHalf(toHalf(Math.min(Math.max(mask ? mask[i] : 1, 0), 1)));
    t[4 * i + 3] = 0;
  }
  return { mean: layerMean(t), levels: mipChain(t, width, height, levels, true) };
}

/** The state table as the shader reads it (btf-merge merge.rs state_table, f32 radians). */
export function stateTable(m) {
  const rad = (d) => Math.fround(Math.fround(d) * Math.fround(Math.fround(Math.PI) / 180));
  const brushed = loadedStates(m).slice(1);
  return {
    dominant: m.header.dominant === null ? 0 : rad(m.header.dominant),
    hasDominant: m.header.dominant === null ? 0 : 1,
    symmetry: m.header.symmetry,
    angles: brushed.map((s) => rad(s.angleDeg)),
  };
}
