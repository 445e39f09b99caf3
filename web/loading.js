// Loading a material progressively: ranged reads of the file (the whole file once where the
// server ignores ranges) and the layers of one progressive step, checked as they land.

import * as M from "./material.js";
import { fetchBytes, LIMIT_MATERIAL } from "./fetch.js";

/** The material file: its length and ranged reads (the whole file once where the server ignores ranges). */
export class Remote {
  /** `status` counts the requests and bytes (the page's `window.btfViewer`); `progress` shows them. */
  constructor(url, status, progress) {
    this.url = url;
    this.whole = null;
    this.status = status;
    this.progress = progress;
  }

  async open(whole) {
    const status = this.status;
    const progress = this.progress;
    if (whole) {
      // Not progressive (the benchmark's baseline): the whole file in one request.
      status.requests.push([0, null]);
      this.whole = (await fetchBytes(this.url, null, (n) => {
        status.bytes += n;
        progress();
      }, LIMIT_MATERIAL)).body;
      this.length = this.whole.length;
      return this.whole;
    }
    const first = await fetchBytes(this.url, [0, 65536], (n) => (status.bytes += n), LIMIT_MATERIAL);
    // The version every later range must come from (btf web sends a strong ETag).
    this.etag = first.etag;
    status.requests.push([0, 65536]);
    if (first.status === 200) {
      // The server ignored the range: it sent the whole file. Everything is here; the steps
      // below still refine in order, without further requests.
      this.whole = first.body;
      this.length = first.body.length;
      status.rangeSupport = false;
      return first.body;
    }
    const m = /^bytes (\d+)-(\d+)\/(\d+)$/.exec(first.contentRange ?? "");
    if (!m || Number(m[1]) !== 0) {
      throw new M.MaterialError(`'${this.url}': a 206 answer without a valid Content-Range ('${first.contentRange}')`);
    }
    this.length = Number(m[3]);
    this.head = first.body;
    status.rangeSupport = true;
    return first.body;
  }

  async read(start, end) {
    const status = this.status;
    const progress = this.progress;
    if (this.whole) return this.whole.subarray(start, end);
    if (end <= this.head.length) return this.head.subarray(start, end);
    status.requests.push([start, end]);
    const r = await fetchBytes(this.url, [start, end], (n) => {
      status.bytes += n;
      progress();
    }, LIMIT_MATERIAL, this.etag);
    if (this.etag && r.etag !== this.etag) {
      throw new M.MaterialError(`'${this.url}': the material changed on the server while the page loaded it (ETag ${this.etag}, now ${r.etag}); reload the page`);
    }
    if (r.status === 200) {
      if (r.body.length !== this.length) {
        throw new M.MaterialError(`'${this.url}': the server sent the whole file of ${r.body.length} bytes, not the ${this.length} it had`);
      }
      return r.body.subarray(start, end);
    }
    if (r.body.length !== end - start) {
      throw new M.MaterialError(`'${this.url}': asked for bytes ${start}-${end - 1}, got ${r.body.length} bytes`);
    }
    return r.body;
  }
}

/** Opens the material at `remote` (the whole file at once with `whole`) and parses its header. */
export async function openMaterial(remote, whole) {
  const first = await remote.open(whole);
  const n = M.headerLength(first.subarray(0, 8), remote.length, remote.url);
  const json = 8 + n <= first.length ? first.subarray(8, 8 + n) : await remote.read(8, 8 + n);
  return M.parseHeader(json, n, remote.length, remote.url);
}

/** Reads one step's coalesced `ranges` of material `m` into `values` (key -> bytes), four requests at a time, every float layer checked finite. */
export async function readStep(remote, m, ranges, values) {
  const queue = [...ranges];
  const worker = async () => {
    for (let r = queue.shift(); r; r = queue.shift()) {
      const bytes = await remote.read(r.start, r.end);
      for (const p of r.parts) {
        const part = bytes.subarray(p.start - r.start, p.end - r.start);
        if (!p.key.startsWith("lookup.")) {
          const tensor = p.key.replace(/\.\d+$/, "");
          M.checkFinite(part, m.tensors.get(tensor).dtype, `${tensor} layer ${p.key.split(".").pop()}`, remote.url);
        }
        values.set(p.key, part);
      }
    }
  };
  await Promise.all([worker(), worker(), worker(), worker()]);
}
