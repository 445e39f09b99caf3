// The page's own readers (material.js) on material files from disk, for the Rust tests that
// hold the page and the renderer to the same answers (crates/btf-cli/tests/it/web.rs):
//
//   node parity.mjs header FILE...
//     one JSON line per file: {"file", "ok", "error"} from the page's header checks;
//   node parity.mjs plan FILE KY,KU,KV LEVELS OUT
//     the page's upload plan for those components and mip levels (material.js uploadPlan)
//     as OUT.json (half, layers, layer_base) and OUT.{textures,abrdfs,means}.bin, the bytes
//     the page writes into its textures, in gpu.rs's layer-major order; with a last
//     argument `recolour`, the recolour layer (material.js recolourLayer) after the states'.

import fs from "node:fs";
import * as M from "../material.js";
import { DirectionTexture } from "../brush.js";

function open(file) {
  const bytes = new Uint8Array(fs.readFileSync(file));
  const n = M.headerLength(bytes.subarray(0, 8), bytes.length, file);
  return { bytes, m: M.parseHeader(bytes.subarray(8, 8 + n), n, bytes.length, file) };
}

function header(files) {
  for (const file of files) {
    try {
      open(file);
      console.log(JSON.stringify({ file, ok: true }));
    } catch (e) {
      if (!(e instanceof M.MaterialError)) throw e;
      console.log(JSON.stringify({ file, ok: false, error: e.message }));
    }
  }
}

function plan(file, components, levels, out, recolour) {
  const { bytes, m } = open(file);
  const raw = new Map();
  for (const r of M.stepRanges(m, components, null)) raw.set(r.key, bytes.subarray(r.start, r.end));
  let layer = null;
  if (recolour === "recolour") {
    const t = m.tensors.get("dye.chroma");
    layer = M.recolourLayer(m, M.decodeValues(bytes.slice(t.start, t.end), "F32"), null, levels);
  }
  const p = M.uploadPlan(m, raw, components, levels, new Map(), layer);
  const concat = (arrays) => Buffer.concat(arrays.map((a) => Buffer.from(a.buffer, a.byteOffset, a.byteLength)));
  fs.writeFileSync(`${out}.textures.bin`, concat(p.entries.flatMap((e) => e.levels)));
  fs.writeFileSync(`${out}.abrdfs.bin`, concat(p.entries.map((e) => e.abrdf)));
  fs.writeFileSync(`${out}.means.bin`, concat([new Float32Array(p.entries.flatMap((e) => e.mean))]));
  fs.writeFileSync(`${out}.json`, JSON.stringify({ half: p.half, layers: p.entries.length, layer_base: p.layerBase }));
}

function brush(w, h, strokes, out) {
  const t = new DirectionTexture(w, h);
  for (const s of JSON.parse(fs.readFileSync(strokes, "utf8"))) t.paint(s.points, s.radius, s.softness ?? 0.5);
  fs.writeFileSync(out, Buffer.from(t.texels.buffer));
}

const [command, ...args] = process.argv.slice(2);
if (command === "header") header(args);
else if (command === "brush") brush(Number(args[0]), Number(args[1]), args[2], args[3]);
else if (command === "plan") plan(args[0], args[1].split(",").map(Number), Number(args[2]), args[3], args[4]);
else {
  console.error("usage: node parity.mjs header FILE... | plan FILE KY,KU,KV LEVELS OUT [recolour] | brush W H STROKES.json OUT");
  process.exit(2);
}
