// The page's logic in node (no browser, no GPU): the material header and its checks against
// hostile files, the order and extent of the progressive byte ranges, half floats, the mip
// chain, the brush and its EXR. `cargo test` runs this file (crates/btf-cli/tests/it/web.rs).

import test from "node:test";
import assert from "node:assert/strict";
import * as M from "../material.js";
import { DirectionTexture } from "../brush.js";
import { fetchBytes } from "../fetch.js";
import http from "node:http";

/** A material file in memory: `states` of [K_Y, K_U, K_V] components, F16, W x H texels. */
function material({ w = 4, h = 2, nv = 3, nl = 5, r = 2, states = [["initial", "initial", [6, 1, 1]], ["along", "brushed", [6, 2, 1]]], edit } = {}) {
  const tensors = [];
  const add = (name, dtype, shape) => tensors.push({ name, dtype, shape });
  for (const [name, , k] of states) {
    for (let c = 0; c < 3; c++) {
      const l = Math.ceil(k[c] / 4);
      add(`${name}.c${c}.abrdfs`, "F16", [l, nv, nl, 4]);
      add(`${name}.c${c}.singular_values`, "F32", [k[c]]);
      add(`${name}.c${c}.textures`, "F16", [l, h, w, 4]);
    }
  }
  add("grid.lights", "F32", [nl, 2]);
  add("grid.views", "F32", [nv, 2]);
  for (const which of ["lights", "views"]) {
    add(`lookup.${which}.indices`, "U32", [r, r, 4]);
    add(`lookup.${which}.weights`, "F32", [r, r, 4]);
  }
  const size = { F16: 2, F32: 4, U32: 4 };
  // Every field the Rust writer writes (btf-merge format.rs `Header`), as it writes them.
  const meta = {
    format: "btf-material", version: 1, name: "t", description: "", dominant_direction_deg: 0, symmetry: "none",
    width: w, height: h, colour_model: 11, channel_names: ["Y", "U", "V"], cosine_flag: 0, ppmm: 1, n_views: nv, n_lights: nl, lookup_resolution: r,
    states: states.map(([name, kind, k]) => ({ name, kind, brush_angle_deg: 0, components: k, dtypes: ["F16", "F16", "F16"], bytes: 0, source: "" })),
    provenance: {},
  };
  const top = { __metadata__: { "btf-material": JSON.stringify(meta) } };
  let at = 0;
  for (const t of tensors) {
    const n = t.shape.reduce((a, b) => a * b, 1) * size[t.dtype];
    top[t.name] = { dtype: t.dtype, shape: t.shape, data_offsets: [at, at + n] };
    at += n;
  }
  edit?.(top, meta);
  if (edit) top.__metadata__["btf-material"] = JSON.stringify(meta);
  const json = new TextEncoder().encode(JSON.stringify(top));
  const file = new Uint8Array(8 + json.length + at);
  new DataView(file.buffer).setUint32(0, json.length, true);
  file.set(json, 8);
  return { file, json, top };
}

const parse = (file, length = file.length) => {
  const n = M.headerLength(file.subarray(0, 8), length, "m.material");
  return M.parseHeader(file.subarray(8, 8 + n), n, length, "m.material");
};

test("half floats: every finite half round-trips, and f32 rounds to nearest even", () => {
  for (let hbits = 0; hbits < 0x10000; hbits++) {
    const v = M.fromHalf(hbits);
    if (Number.isNaN(v)) continue;
    assert.equal(M.toHalf(v), hbits, `0x${hbits.toString(16)}`);
  }
  assert.equal(M.toHalf(1 + 2 ** -11), 0x3c00); // tie: to even
  assert.equal(M.toHalf(1 + 3 * 2 ** -11), 0x3c02);
  assert.equal(M.toHalf(65520), 0x7c00); // overflow to infinity
  assert.equal(M.toHalf(2 ** -25), 0); // tie below the smallest subnormal: to even (0)
  assert.equal(M.toHalf(2 ** -24), 1);
});

test("a well-formed material parses, and its steps fetch layers in order, each once", () => {
  const { file } = material();
  const m = parse(file);
  assert.equal(m.header.states.length, 2);
  const steps = M.progressiveSteps(m);
  assert.deepEqual(steps, [[4, 1, 1], [6, 1, 1]]);
  const first = M.stepRanges(m, steps[0], null);
  // The lookup tables and layer 0 of every loaded state's channels, textures and ABRDFs.
  assert.deepEqual(first.map((r) => r.key).filter((k) => !k.startsWith("lookup")).sort(), ["along", "initial"].flatMap((s) => [0, 1, 2].flatMap((c) => [`${s}.c${c}.abrdfs.0`, `${s}.c${c}.textures.0`])).sort());
  const second = M.stepRanges(m, steps[1], steps[0]);
  assert.deepEqual(second.map((r) => r.key).sort(), ["along.c0.abrdfs.1", "along.c0.textures.1", "initial.c0.abrdfs.1", "initial.c0.textures.1"]);
  // Together: every byte of every textures, abrdfs and lookup tensor, nothing twice.
  const all = [...first, ...second].sort((a, b) => a.start - b.start);
  for (let i = 1; i < all.length; i++) assert.ok(all[i].start >= all[i - 1].end);
  const want = [...m.tensors].filter(([n]) => /textures|abrdfs|lookup/.test(n)).reduce((a, [, t]) => a + t.end - t.start, 0);
  assert.equal(all.reduce((a, r) => a + r.end - r.start, 0), want);
  // A step's ranges merge where they touch (fewer requests), covering the same bytes.
  const merged = M.coalesce(first);
  assert.ok(merged.length < first.length);
  assert.equal(merged.reduce((a, r) => a + r.end - r.start, 0), first.reduce((a, r) => a + r.end - r.start, 0));
  // A scene's component limit caps the steps.
  assert.deepEqual(M.progressiveSteps(m, [4, 1, 1]), [[4, 1, 1]]);
});

test("hostile and truncated files give messages that name the file and the field", () => {
  const { file } = material();
  const bad = (f, pattern, length) => assert.throws(() => parse(f, length), (e) => e instanceof M.MaterialError && pattern.test(e.message) && e.message.includes("m.material"), pattern.toString());
  bad(file, /truncated: its tensors end at byte/, file.length - 1);
  bad(file.subarray(0, 5), /too short/, 5);
  const huge = file.slice();
  new DataView(huge.buffer).setUint32(4, 1, true);
  bad(huge, /header length \d+ bytes, expected 2 to/);
  const long = file.slice();
  new DataView(long.buffer).setUint32(0, file.length, true);
  bad(long, /truncated: its header needs/);
  const garbage = file.slice();
  garbage[8] = 0x5b; // '['
  garbage[9] = 0x7b;
  bad(garbage, /not valid JSON/);
  bad(material({ edit: (t) => (t["initial.c0.textures"].data_offsets[1] += 2) }).file, /data_offsets/);
  bad(material({ edit: (t) => delete t["lookup.views.weights"] }).file, /bytes after the last tensor|lookup\.views\.weights/);
  bad(material({ edit: (t, meta) => (meta.version = 2) }).file, /field `version`: 2, expected 1/);
  bad(material({ edit: (t, meta) => (meta.states[0].components = [6, 1, 0]) }).file, /states\[0\]\.components/);
  bad(material({ edit: (t, meta) => (meta.width = 5) }).file, /initial\.c0\.abrdfs|initial\.c0\.textures/);
  bad(material({ edit: (t, meta) => (meta.states[1].kind = "initial") }).file, /exactly one state of kind initial/);
  bad(material({ edit: (t, meta) => (meta.states[0].name = "../x") }).file, /states\[0\]\.name/);
  // As the Rust reader (crates/btf-cli/tests/it/web.rs runs both on the same files).
  bad(material({ edit: (t, meta) => (meta.states[0].brush_angle_deg = null) }).file, /states\[0\]\.brush_angle_deg/);
  bad(material({ edit: (t, meta) => (meta.colour_model = 5) }).file, /field `colour_model`/);
  bad(material({ edit: (t, meta) => (meta.cosine_flag = 2) }).file, /field `cosine_flag`/);
  bad(material({ edit: (t, meta) => (meta.states[0].dtypes[0] = "U32") }).file, /states\[0\]\.dtypes/);
  bad(material({ edit: (t, meta) => (meta.extra = 1) }).file, /field `extra`: unknown field/);
  bad(material({ edit: (t, meta) => delete meta.ppmm }).file, /field `ppmm`: missing/);
  bad(material({ edit: (t, meta) => (meta.width = 1 << 14) && (meta.height = 1 << 14) }).file, /width x height/);
  const renamed = (from, to) => (t) => {
    t[to] = t[from];
    delete t[from];
  };
  bad(material({ edit: renamed("initial.c1.singular_values", "initial.c1.s") }).file, /initial\.c1\.singular_values`: missing tensor/);
  bad(material({ edit: renamed("grid.lights", "grid.l") }).file, /grid\.lights`: missing tensor/);
  // Names that a plain object would find on its prototype.
  for (const name of ["constructor", "__proto__", "toString", "hasOwnProperty"]) {
    bad(material({ edit: (t, meta) => (meta.symmetry = name) }).file, /field `symmetry`/);
    bad(material({ edit: (t) => (t["grid.views"].dtype = name) }).file, /grid\.views/);
  }
  // Values: NaN in a layer, an index past the grid.
  const nan = new Uint8Array([0x00, 0x7e, 0, 0]);
  assert.throws(() => M.checkFinite(nan, "F16", "initial.c0.textures layer 0", "m.material"), /initial\.c0\.textures layer 0 holds NaN at value 0/);
  assert.throws(() => M.checkFinite(new Uint8Array([0, 0, 0x80, 0xff]), "F32", "t", "m.material"), /t holds -Infinity at value 0/);
  M.checkFinite(new Uint8Array([0xff, 0x7b, 0, 0]), "F16", "t", "m.material"); // 65504 and 0 are finite
  const { file: f2 } = material();
  const m = parse(f2);
  const bytes = new Map();
  for (const n of ["lookup.views.indices", "lookup.views.weights", "lookup.lights.indices", "lookup.lights.weights"]) {
    const t = m.tensors.get(n);
    bytes.set(n, f2.slice(t.start, t.end));
  }
  new DataView(bytes.get("lookup.views.indices").buffer).setUint32(0, 3, true);
  assert.throws(() => M.decodeLookups(m, bytes), /lookup\.views\.indices`: index 3 at value 0, the grid has 3 directions/);
});

test("the mip chain and layer means follow shade.rs", () => {
  // 3 x 2 -> 1 x 1 (sizes halve rounded down; the odd column is clamped).
  const l0 = new Float32Array([1, 0, 0, 0, 2, 0, 0, 0, 4, 0, 0, 0, 3, 0, 0, 0, 5, 0, 0, 0, 7, 0, 0, 0]);
  assert.equal(M.mipLevels(3, 2), 2);
  const chain = M.mipChain(l0, 3, 2, 2, true);
  assert.equal(chain.length, 2);
  assert.deepEqual(Array.from(chain[1]), [2.75, 0, 0, 0]);
  assert.deepEqual(M.layerMean(l0), [Math.fround(22 / 6), 0, 0, 0]);
  // Lanes past k are zero in the last layer.
  assert.deepEqual(Array.from(M.zeroLanes(new Float32Array([1, 2, 3, 4]), 1, 6)), [1, 2, 0, 0]);
});

test("the brush paints a soft stroke, undo restores it, and the EXR has its layout", async () => {
  const t = new DirectionTexture(64, 64);
  const rect = t.paint([[0.2, 0.5], [0.8, 0.5]], 0.1, 0.5);
  assert.ok(rect.x0 >= 5 && rect.x1 <= 59 && rect.y0 >= 24 && rect.y1 <= 40, JSON.stringify(rect));
  const at = (u, v) => Array.from(t.texels.subarray(4 * (Math.floor(v * 64) * 64 + Math.floor(u * 64)), 4 * (Math.floor(v * 64) * 64 + Math.floor(u * 64)) + 4));
  assert.deepEqual(at(0.5, 0.5), [1, 0, 1, 0]);
  const a = at(0.5, 0.56)[2];
  const b = at(0.5, 0.585)[2];
  assert.ok(a > b && b > 0 && a < 1, `${a} ${b}`);
  assert.equal(at(0.5, 0.7)[2], 0);
  assert.equal(t.paint([[0.3, 0.3], [0.3, 0.3]], 0.1, 0.5), null, "a zero-length segment paints nothing");
  // The download: an uncompressed scanline OpenEXR file, its header, then one offset per
  // line, then each line as y, its byte count and the A, B, G, R planes (A = 1, B = strength,
  // G = dv, R = du), every texel as the texture holds it.
  const exr = new Uint8Array(await t.toExr().arrayBuffer());
  const v = new DataView(exr.buffer);
  assert.equal(v.getUint32(0, true), 20000630, "the OpenEXR magic number");
  assert.equal(v.getUint32(4, true), 2, "version 2, single-part scanline");
  const head = new TextDecoder().decode(exr.subarray(8, 400));
  for (const name of ["channels\0chlist", "compression\0compression", "dataWindow\0box2i", "lineOrder\0lineOrder"]) {
    assert.ok(head.includes(name), name);
  }
  const line = 64 * 4 * 4;
  const table = exr.length - 64 * 8 - 64 * (8 + line);
  assert.equal(Number(v.getBigUint64(table, true)), table + 64 * 8, "the first line follows the table");
  for (let y = 0; y < 64; y++) {
    const off = Number(v.getBigUint64(table + 8 * y, true));
    assert.equal(v.getInt32(off, true), y);
    assert.equal(v.getInt32(off + 4, true), line);
    for (let x = 0; x < 64; x++) {
      const plane = (k) => v.getFloat32(off + 8 + (k * 64 + x) * 4, true);
      const texel = t.texels.subarray(4 * (y * 64 + x), 4 * (y * 64 + x) + 3);
      assert.deepEqual([plane(3), plane(2), plane(1), plane(0)], [...texel, 1], `texel ${x}, ${y}`);
    }
  }
  t.undo();
  assert.equal(t.painted(), 0);
  assert.equal(t.undo(), null);
});

test("reads are capped, retried while the server is busy, and sent with If-Range", async () => {
  const seen = [];
  let busy = 2;
  const server = http.createServer((req, res) => {
    seen.push([req.url, req.headers["if-range"]]);
    if (req.url === "/announced") {
      res.writeHead(200, { "Content-Length": 5000 });
      res.end(Buffer.alloc(5000));
    } else if (req.url === "/streamed") {
      // No length: the cap must stop it while it streams.
      res.writeHead(200);
      for (let i = 0; i < 10; i++) res.write(Buffer.alloc(1000));
      res.end();
    } else if (req.url === "/overlong-range") {
      res.writeHead(206, { "Content-Range": "bytes 0-9/100" });
      res.end(Buffer.alloc(50));
    } else if (req.url === "/busy") {
      if (busy-- > 0) {
        res.writeHead(503, { "Retry-After": "0.1", "Content-Length": 4 });
        res.end("busy");
      } else {
        res.writeHead(206, { "Content-Range": "bytes 0-3/10", "Content-Length": 4, ETag: '"v1"' });
        res.end(Buffer.from([1, 2, 3, 4]));
      }
    } else {
      res.writeHead(404);
      res.end();
    }
  });
  await new Promise((done) => server.listen(0, "127.0.0.1", done));
  const url = (p) => `http://127.0.0.1:${server.address().port}${p}`;
  try {
    await assert.rejects(fetchBytes(url("/announced"), null, null, 1000), /announced 5000 bytes, more than the 1000/);
    await assert.rejects(fetchBytes(url("/streamed"), null, null, 1000), /sent more than the 1000 bytes/);
    await assert.rejects(fetchBytes(url("/overlong-range"), [0, 10], null, 1 << 20), /sent more than the 10 bytes/);
    const r = await fetchBytes(url("/busy"), [0, 4], null, 1 << 20, '"v1"');
    assert.equal(r.status, 206);
    assert.deepEqual([...r.body], [1, 2, 3, 4]);
    assert.equal(r.etag, '"v1"');
    const busyTries = seen.filter(([u]) => u === "/busy");
    assert.equal(busyTries.length, 3);
    assert.ok(busyTries.every(([, tag]) => tag === '"v1"'));
  } finally {
    server.close();
  }
});
