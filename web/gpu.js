// The page's GPU: the device, the shaders (shaders/render.wgsl and present.wgsl, served
// unmodified by `btf web`), the material's bind-group layout (from btf-render, in
// generated.js) and the present pass that shows the RGBA16F frame on the canvas.

import * as Rust from "./generated.js";

/** A WebGPU adapter and device, or an Error whose message says what the browser lacks. */
export async function requestDevice() {
  if (!("gpu" in navigator)) {
    throw new Error(
      "This browser has no WebGPU (navigator.gpu is missing), so the material cannot be drawn.\n\n" +
        "Use a browser with WebGPU: Chrome or Edge 113 or later, Safari 26, Firefox 141 or later on Windows. " +
        "On Linux, Chrome needs it switched on: start it with --enable-unsafe-webgpu --enable-features=Vulkan " +
        "(or enable chrome://flags/#enable-unsafe-webgpu). The page must come from http://127.0.0.1, localhost or https.",
    );
  }
  let adapter = null;
  try {
    adapter = await navigator.gpu.requestAdapter({ powerPreference: "high-performance" });
  } catch (e) {
    adapter = null;
  }
  if (!adapter) {
    throw new Error(
      "WebGPU is present but no adapter is available (requestAdapter gave none), so the material cannot be drawn.\n\n" +
        "Switch on hardware acceleration in the browser's settings, or start Chrome with --enable-unsafe-webgpu " +
        "(with --use-webgpu-adapter=swiftshader it draws on the CPU, slowly). chrome://gpu says why WebGPU is off.",
    );
  }
  const device = await adapter.requestDevice({
    requiredLimits: {
      maxTextureArrayLayers: adapter.limits.maxTextureArrayLayers,
      maxTextureDimension2D: adapter.limits.maxTextureDimension2D,
    },
  });
  // Held for the page's lifetime: where the adapter was collected, Chrome's WebGPU rejected
  // later queue callbacks ("A valid external Instance reference no longer exists").
  window.btfGpu = { adapter, device };
  return { adapter, device };
}

/** The two shader modules, or an Error naming the first one that does not compile. */
export async function compileShaders(device, shaderText, presentText) {
  const module = device.createShaderModule({ label: "render.wgsl", code: shaderText });
  const presentModule = device.createShaderModule({ label: "present.wgsl", code: presentText });
  for (const [name, mod] of [["render.wgsl", module], ["present.wgsl", presentModule]]) {
    const errors = (await mod.getCompilationInfo()).messages.filter((x) => x.type === "error");
    if (errors.length) throw new Error(`${name} does not compile here: ${errors.map((x) => `${x.lineNum}:${x.linePos} ${x.message}`).join("; ")}`);
  }
  return { module, presentModule };
}

/** The material's bind-group layout, as btf-render lays it out (btf_render::gpu::bind_group_layout_entries). */
export function materialLayout(device) {
  return device.createBindGroupLayout({
    label: "material",
    entries: Rust.BIND_GROUP_ENTRIES.map(({ stages, ...e }) => ({ ...e, visibility: stages.reduce((v, st) => v | GPUShaderStage[st], 0) })),
  });
}

/** A 2D texture of `w x ht` texels of `bytesPerTexel`, filled with `data`. */
export function texture2d(device, label, format, w, ht, data, bytesPerTexel) {
  const t = device.createTexture({ label, size: [w, ht], format, usage: GPUTextureUsage.TEXTURE_BINDING | GPUTextureUsage.COPY_DST });
  device.queue.writeTexture({ texture: t }, data, { bytesPerRow: w * bytesPerTexel }, [w, ht, 1]);
  return t;
}

/** The present pass of `frame` (`size` pixels) onto a canvas of the same size at `exposure`: its pipeline and bind group. */
export function presentPass(device, presentModule, canvasFormat, frame, [W, H], exposure) {
  // The canvas is the frame's size, and its format (bgra8unorm) does not encode sRGB.
  const lanes = { frame_width: W, frame_height: H, window_width: W, window_height: H, exposure, srgb_curve: 1 };
  const values = new Float32Array(Rust.PRESENT_LANES.map((name) => lanes[name] ?? 0));
  const uniform = device.createBuffer({ size: values.byteLength, usage: GPUBufferUsage.UNIFORM | GPUBufferUsage.COPY_DST });
  device.queue.writeBuffer(uniform, 0, values);
  const pipeline = device.createRenderPipeline({
    layout: "auto",
    vertex: { module: presentModule, entryPoint: "vs" },
    fragment: { module: presentModule, entryPoint: "fs", targets: [{ format: canvasFormat }] },
    primitive: { topology: "triangle-list" },
  });
  const bindGroup = device.createBindGroup({
    layout: pipeline.getBindGroupLayout(0),
    entries: [
      { binding: 0, resource: { buffer: uniform } },
      { binding: 1, resource: frame.createView() },
    ],
  });
  return { pipeline, bindGroup };
}
