// The page's HTTP reads: fetch with a stall timeout, a cap on every body, retries while the
// server is busy (503) and If-Range against the version first read. Apart from the DOM, so
// node runs it against hostile servers (test/unit.test.mjs).

import { MaterialError } from "./material.js";

/** A read gives up after this long without a byte. */
export const FETCH_TIMEOUT_MS = 30_000;

/** The most bytes any one answer may bring: the scene and mesh are small, a material fits a browser's memory. */
export const LIMIT_SCENE = 16 << 20;
export const LIMIT_MESH = 1 << 30;
export const LIMIT_MATERIAL = 4 * 2 ** 30;
/** Tries of a request the server answered 503 (busy), waiting its Retry-After (at most 5 s) between them. */
const BUSY_TRIES = 8;

/**
 * fetch with a timeout that restarts whenever bytes arrive (a stalled server never hangs the
 * page), a cap of `limit` bytes on the body (a hostile or wrong server cannot fill the tab's
 * memory), retries while the server answers 503, and `ifRange` sent as If-Range.
 */
export async function fetchBytes(url, range, onBytes, limit, ifRange) {
  for (let tries = 1; ; tries++) {
    const r = await fetchOnce(url, range, onBytes, limit, ifRange);
    if (r.status !== 503) return r;
    if (tries >= BUSY_TRIES) throw new MaterialError(`'${url}': the server was busy (503) ${tries} times in a row, gave up`);
    const wait = Math.min(Math.max(Number(r.retryAfter) || 1, 0.1), 5);
    await new Promise((done) => setTimeout(done, wait * 1000));
  }
}

async function fetchOnce(url, range, onBytes, limit, ifRange) {
  const ctl = new AbortController();
  let timer = setTimeout(() => ctl.abort(), FETCH_TIMEOUT_MS);
  const kick = () => {
    clearTimeout(timer);
    timer = setTimeout(() => ctl.abort(), FETCH_TIMEOUT_MS);
  };
  try {
    const headers = range ? { Range: `bytes=${range[0]}-${range[1] - 1}` } : {};
    if (range && ifRange) headers["If-Range"] = ifRange;
    const res = await fetch(url, { headers, signal: ctl.signal, cache: "no-store" });
    if (res.status === 503) {
      await res.body?.cancel();
      return { status: 503, retryAfter: res.headers.get("Retry-After") };
    }
    if (!(res.status === 200 || res.status === 206)) {
      throw new MaterialError(`'${url}': the server answered ${res.status} ${res.statusText}${range ? ` to a request for bytes ${range[0]}-${range[1] - 1}` : ""}`);
    }
    const length = Number(res.headers.get("Content-Length") ?? NaN);
    // A 206 brings the range asked for; a 200 the whole resource, which may be no longer than `limit`.
    const most = res.status === 206 ? range[1] - range[0] : limit;
    if (Number.isFinite(length) && length > most) {
      await res.body?.cancel();
      throw new MaterialError(`'${url}': the server announced ${length} bytes, more than the ${most} this page accepts here`);
    }
    const reader = res.body.getReader();
    const chunks = [];
    let got = 0;
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      kick();
      chunks.push(value);
      got += value.length;
      onBytes?.(value.length);
      if (got > most || (Number.isFinite(length) && got > length)) {
        await reader.cancel();
        throw new MaterialError(`'${url}': the server sent more than the ${Math.min(most, Number.isFinite(length) ? length : most)} bytes it may`);
      }
    }
    if (Number.isFinite(length) && got !== length) {
      throw new MaterialError(`'${url}': the connection ended after ${got} of ${length} bytes`);
    }
    const body = new Uint8Array(got);
    let at = 0;
    for (const c of chunks) {
      body.set(c, at);
      at += c.length;
    }
    return { status: res.status, body, contentRange: res.headers.get("Content-Range"), etag: res.headers.get("ETag") };
  } catch (e) {
    if (e.name === "AbortError") throw new MaterialError(`'${url}': no bytes for ${FETCH_TIMEOUT_MS / 1000} s, gave up`);
    if (e instanceof MaterialError) throw e;
    throw new MaterialError(`'${url}': ${e.message}`);
  } finally {
    clearTimeout(timer);
  }
}

