// Drives the viewer in a real headless Chromium (Debian's package, WebGPU on its SwiftShader
// adapter) with playwright-core: `node web/test/drive.mjs JOB.json`. The job lists runs, each a
// fresh browser and a list of actions:
//   {goto: URL}                      open the page
//   {wait: "ready" | "error", ms}    wait for window.btfViewer.phase
//   {drag: [[x, y], ...], steps}     left-button drag through canvas pixels (synthetic mouse events)
//   {orbit: [dx, dy]}                right-button drag by canvas pixels (the orbit)
//   {select: [SELECTOR, VALUE]}      choose an option (the components in use)
//   {set: [SELECTOR, VALUE]}         move a slider (the first light)
//   {key: "z"}                       press a key
//   {shot: PATH}                     once the GPU is idle, a screenshot of the canvas (PNG)
//   {download: PATH}                 click "Download direction texture" and save the file
//   {report: PATH, timeFrames: N}    window.btfViewer and the message shown, as JSON (with
//                                    timeFrames, the mean of N frames drawn back to back)
// A run with `webgpu: false` starts Chromium without WebGPU (the fallback message).
// `crates/btf-cli/tests/it/web.rs` writes the jobs and checks what comes back.

import { readFileSync, writeFileSync } from "node:fs";
import { launch } from "./chromium.mjs";

const job = JSON.parse(readFileSync(process.argv[2], "utf8"));

/** Waits for `fn` on the page; on a timeout, says what the page was doing. */
async function until(page, run, what, fn, arg, ms, log) {
  try {
    await page.waitForFunction(fn, arg, { timeout: ms, polling: 100 });
  } catch (e) {
    const state = await page.evaluate(() => JSON.stringify(window.btfViewer ?? null)).catch(() => "(none)");
    throw new Error(`${run.name}: waited ${ms} ms for ${what}: ${e.message}\nstate: ${state}\n${log.join("\n")}`);
  }
}

for (const run of job.runs) {
  const browser = await launch(job.chromium, run.webgpu !== false);
  try {
    const page = await browser.newPage({ viewport: { width: 1600, height: 1000 }, deviceScaleFactor: 1, acceptDownloads: true });
    const log = [];
    page.on("console", (m) => log.push(`${m.type()}: ${m.text()}`));
    page.on("pageerror", (e) => log.push(`pageerror: ${e.message}`));
    for (const a of run.actions) {
      if (a.goto) {
        await page.goto(a.goto);
      } else if (a.wait) {
        await until(page, run, `phase '${a.wait}'`, (want) => window.btfViewer && (window.btfViewer.phase === want || window.btfViewer.phase === "error"), a.wait, a.ms ?? 120000, log);
        const phase = await page.evaluate(() => window.btfViewer.phase);
        if (phase !== a.wait) {
          const error = await page.evaluate(() => window.btfViewer.error);
          throw new Error(`${run.name}: expected phase '${a.wait}', got '${phase}': ${error}\n${log.join("\n")}`);
        }
      } else if (a.drag) {
        const box = await page.locator("#canvas").boundingBox();
        const at = (p) => [box.x + p[0], box.y + p[1]];
        const pts = a.drag;
        await page.mouse.move(...at(pts[0]));
        await page.mouse.down();
        for (let i = 0; i + 1 < pts.length; i++) {
          const [x0, y0] = pts[i];
          const [x1, y1] = pts[i + 1];
          const n = a.steps ?? 16;
          for (let k = 1; k <= n; k++) await page.mouse.move(...at([x0 + ((x1 - x0) * k) / n, y0 + ((y1 - y0) * k) / n]));
        }
        await page.mouse.up();
      } else if (a.orbit) {
        // A right-button drag by (dx, dy) canvas pixels from the canvas's centre.
        const box = await page.locator("#canvas").boundingBox();
        const [cx, cy] = [box.x + box.width / 2, box.y + box.height / 2];
        await page.mouse.move(cx, cy);
        await page.mouse.down({ button: "right" });
        await page.mouse.move(cx + a.orbit[0], cy + a.orbit[1], { steps: 10 });
        await page.mouse.up({ button: "right" });
      } else if (a.select) {
        await page.selectOption(a.select[0], a.select[1]);
      } else if (a.set) {
        // A slider moved: its value set and its input event fired, as a drag of it would.
        await page.evaluate(([sel, v]) => {
          const el = document.querySelector(sel);
          el.value = v;
          el.dispatchEvent(new Event("input"));
        }, a.set);
      } else if (a.key) {
        await page.keyboard.press(a.key);
      } else if (a.shot) {
        await until(page, run, "an idle GPU", () => window.btfViewer.idle?.(), null, 120000, log);
        // Two more animation frames, so that the compositor shows the last presented frame.
        await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
        await page.locator("#canvas").screenshot({ path: a.shot });
      } else if (a.download) {
        const [download] = await Promise.all([page.waitForEvent("download"), page.click("#download")]);
        await download.saveAs(a.download);
      } else if (a.report) {
        const report = await page.evaluate(() => ({
          viewer: JSON.parse(JSON.stringify(window.btfViewer ?? null)),
          painted: window.btfViewer?.painted?.() ?? null,
          message: document.getElementById("message").textContent,
          messageShown: getComputedStyle(document.getElementById("message")).display !== "none",
          progress: document.getElementById("progress-text").textContent,
        }));
        if (a.timeFrames) report.msPerFrame = await page.evaluate((n) => window.btfViewer.timeFrames(n), a.timeFrames);
        report.console = log;
        writeFileSync(a.report, JSON.stringify(report, null, 1));
      }
    }
  } finally {
    await browser.close();
  }
}
