// Debian's Chromium as the browser tests and the benchmark start it: headless, no network of
// its own, WebGPU on its SwiftShader adapter, and the canvas's swap chain through
// SwiftShader's Vulkan and ANGLE (without the last three flags, Chromium 148 headless cannot
// make the canvas's shared image, "Could not find SharedImageBackingFactory ...
// WebgpuSwapChainTexture", and destroys the device at the first getCurrentTexture()).

import { chromium } from "playwright-core";

export const BASE_ARGS = [
  "--no-sandbox",
  "--no-first-run",
  "--disable-background-networking",
  "--disable-component-update",
  "--disable-sync",
  "--disable-quic",
];

export const WEBGPU_ARGS = [
  "--enable-unsafe-webgpu",
  "--use-webgpu-adapter=swiftshader",
  "--use-vulkan=swiftshader",
  "--enable-features=Vulkan",
  "--use-angle=swiftshader",
];

/** Starts Chromium at `path`, with WebGPU unless `webgpu` is false (then with --disable-gpu). */
export function launch(path, webgpu = true) {
  return chromium.launch({
    executablePath: path,
    headless: true,
    args: [...BASE_ARGS, ...(webgpu ? WEBGPU_ARGS : ["--disable-gpu"])],
  });
}
