// `cargo xtask bench web`: the viewer in headless Chromium (WebGPU on SwiftShader) loading a
// material progressively and, as the baseline, whole (`?whole=1`), on loopback and over a
// link throttled by DevTools' network emulation: when the first frame and the last were done,
// the bytes fetched before the first, and the frame time. `node web/test/bench.mjs JOB.json`
// with {chromium, url, out, runs: [{name, query, mbit}], frames}; writes `out` as JSON.

import { readFileSync, writeFileSync } from "node:fs";
import { launch } from "./chromium.mjs";

const job = JSON.parse(readFileSync(process.argv[2], "utf8"));
const results = [];
for (const run of job.runs) {
  const browser = await launch(job.chromium);
  try {
    const page = await browser.newPage({ viewport: { width: 1800, height: 1100 } });
    if (run.mbit) {
      const cdp = await page.context().newCDPSession(page);
      await cdp.send("Network.enable");
      const bytesPerSecond = (run.mbit * 1e6) / 8;
      await cdp.send("Network.emulateNetworkConditions", { offline: false, latency: 20, downloadThroughput: bytesPerSecond, uploadThroughput: bytesPerSecond });
    }
    await page.goto(`${job.url}${run.query}`);
    await page.waitForFunction(() => ["ready", "error"].includes(window.btfViewer?.phase), null, { timeout: 900000, polling: 100 });
    await page.waitForFunction(() => window.btfViewer.idle?.() || window.btfViewer.phase === "error", null, { timeout: 300000, polling: 100 });
    const v = await page.evaluate(() => JSON.parse(JSON.stringify(window.btfViewer)));
    if (v.phase === "error") throw new Error(`${run.name}: ${v.error}`);
    const msPerFrame = await page.evaluate((n) => window.btfViewer.timeFrames(n), job.frames ?? 3);
    const done = v.stepMs.filter((x) => x !== null && x !== undefined);
    results.push({
      name: run.name,
      mbit: run.mbit ?? null,
      steps: v.steps,
      firstFrameMs: done[0],
      lastFrameMs: v.stepMs[v.steps.length - 1],
      bytesBeforeFirst: v.stepBytes[0],
      bytes: v.bytes,
      requests: v.requests.length,
      msPerFrame,
      adapter: v.adapter,
    });
    console.log(JSON.stringify(results[results.length - 1]));
  } finally {
    await browser.close();
  }
}
writeFileSync(job.out, JSON.stringify(results, null, 1));

// The table: each progressive run against the whole-file run on the same link.
const s = (ms) => (ms / 1000).toFixed(1);
const mb = (b) => (b / 1e6).toFixed(1);
let md = `| run | link | first frame (s) | bytes before it (MB) | all components (s) | bytes (MB) | requests | first frame vs whole | ms per frame |\n|---|---|---|---|---|---|---|---|---|\n`;
for (const r of results) {
  const base = results.find((x) => x.mbit === r.mbit && x.name.startsWith("whole"));
  const ratio = base ? (r.firstFrameMs / base.firstFrameMs).toFixed(2) : "";
  md += `| ${r.name} | ${r.mbit ? `${r.mbit} Mbit/s` : "loopback"} | ${s(r.firstFrameMs)} | ${mb(r.bytesBeforeFirst)} | ${s(r.lastFrameMs)} | ${mb(r.bytes)} | ${r.requests} | ${ratio} | ${r.msPerFrame.toFixed(0)} |\n`;
}
md += `\nSteps (components per channel): ${results.find((r) => r.name.startsWith("progressive"))?.steps.map((x) => x.join("/")).join(", ")}; adapter: ${results[0]?.adapter}.\n`;
writeFileSync(job.out.replace(/\.json$/, ".md"), md);
console.log(md);
