// The browser viewer: loads a `.material` progressively with HTTP range requests, uploads its
// layers as btf-render does (crates/btf-render/src/gpu.rs), draws with shaders/render.wgsl
// itself (served unmodified by `btf web`) into an RGBA16F frame and shows it with
// shaders/present.wgsl, and brushes the painted direction texture with the mouse.
//
// URL parameters: `scene` (default scene.json), `material` (default: the scene's), `steps`
// (stop after that many progressive steps; the tests use 1), `strokes=0` (leave the scene's
// scripted strokes unpainted), `whole=1` (not progressive: the whole file in one request, then
// every component; the benchmark's baseline).
// `window.btfViewer` reports the state for scripts (phase, step, components, bytes, frames).

import * as Rust from "./generated.js";
import * as M from "./material.js";
import { fetchBytes, LIMIT_SCENE, LIMIT_MESH, LIMIT_MATERIAL } from "./fetch.js";
import { DirectionTexture, Drag } from "./brush.js";
import { Orbit, View, pick, normalize } from "./camera.js";

const params = new URLSearchParams(location.search);
const $ = (id) => document.getElementById(id);
const status = {
  phase: "starting",
  step: -1,
  steps: [],
  components: null,
  bytes: 0,
  totalBytes: 0,
  requests: [],
  frames: 0,
  framesDone: 0,
  error: null,
  adapter: null,
  rangeSupport: null,
  stepMs: [],
  stepBytes: [],
};
window.btfViewer = status;


function fail(text) {
  status.phase = "error";
  status.error = text;
  const m = $("message");
  m.textContent = text;
  m.style.display = "block";
  $("canvas").style.display = "none";
  $("progress-text").textContent = "stopped: see the message";
  console.error(text);
}

window.addEventListener("unhandledrejection", (e) => {
  if (status.phase !== "error") fail(`unexpected error: ${e.reason?.message ?? e.reason}`);
});

/** The material file: its length and ranged reads (the whole file once where the server ignores ranges). */
class Remote {
  constructor(url) {
    this.url = url;
    this.whole = null;
  }

  async open(whole) {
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

/** The uniform block's layout as `btf web` wrote it into scene.json (gpu.rs's `globals_layout`). */
function globalsLayout(scene) {
  const G = scene.globals;
  const fields = ["view_proj", "eye", "lights", "angles", "layer_base", "dims", "counts", "table", "dir_dims", "sampling", "dir_scale", "background", "recolour"];
  const ok = G && Number.isInteger(G.bytes) && G.bytes > 0 && G.bytes <= 65536 && Number.isInteger(G.light_bytes) && Number.isInteger(G.max_lights)
    && G.offsets && fields.every((k) => Object.hasOwn(G.offsets, k) && Number.isInteger(G.offsets[k]) && G.offsets[k] % 16 === 0 && G.offsets[k] < G.bytes);
  if (!ok) throw new M.MaterialError("scene.json has no valid `globals` layout: write it with this version of btf web");
  return G;
}

function progress(text) {
  if (text) status.progressText = text;
  const total = Math.max(status.totalBytes, 1);
  $("progress").value = Math.min(status.bytes / total, 1);
  $("progress-text").textContent = `${status.progressText ?? ""}\n${(status.bytes / 1e6).toFixed(2)} of ${(status.totalBytes / 1e6).toFixed(2)} MB`;
}

async function main() {
  if (!("gpu" in navigator)) {
    return fail(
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
    return fail(
      "WebGPU is present but no adapter is available (requestAdapter gave none), so the material cannot be drawn.\n\n" +
        "Switch on hardware acceleration in the browser's settings, or start Chrome with --enable-unsafe-webgpu " +
        "(with --use-webgpu-adapter=swiftshader it draws on the CPU, slowly). chrome://gpu says why WebGPU is off.",
    );
  }
  const info = adapter.info ?? {};
  status.adapter = `${info.vendor ?? ""} ${info.architecture ?? ""} ${info.description ?? ""}`.trim();
  const device = await adapter.requestDevice({
    requiredLimits: {
      maxTextureArrayLayers: adapter.limits.maxTextureArrayLayers,
      maxTextureDimension2D: adapter.limits.maxTextureDimension2D,
    },
  });
  // Held for the page's lifetime: where the adapter was collected, Chrome's WebGPU rejected
  // later queue callbacks ("A valid external Instance reference no longer exists").
  window.btfGpu = { adapter, device };
  // The page never destroys its device, so any loss is an error (a browser that cannot
  // present a WebGPU canvas destroys the device at the first frame).
  device.lost.then((i) => {
    if (status.phase !== "error") fail(`the GPU device was lost (${i.reason}): ${i.message}`);
  });
  device.onuncapturederror = (e) => fail(`WebGPU error: ${e.error.message}`);

  const sceneUrl = params.get("scene") ?? "scene.json";
  const text = async (url) => new TextDecoder().decode((await fetchBytes(url, null, null, LIMIT_SCENE)).body);
  let scene;
  try {
    scene = JSON.parse(await text(sceneUrl));
  } catch (e) {
    return fail(`the scene '${sceneUrl}' cannot be read: ${e.message}`);
  }
  const meshBytes = (await fetchBytes(params.get("mesh") ?? "mesh.bin", null, null, LIMIT_MESH)).body;
  const nv = scene.mesh.vertices;
  const ni = scene.mesh.indices;
  if (meshBytes.length !== nv * Rust.VERTEX_STRIDE + ni * 4) return fail(`mesh.bin is ${meshBytes.length} bytes, the scene says ${nv} vertices and ${ni} indices`);
  const mesh = {
    vertices: new Float32Array(meshBytes.buffer.slice(0, nv * Rust.VERTEX_STRIDE)),
    indices: new Uint32Array(meshBytes.buffer.slice(nv * Rust.VERTEX_STRIDE)),
  };
  const [shaderText, presentText] = await Promise.all([text("render.wgsl"), text("present.wgsl")]);

  const materialUrl = params.get("material") ?? scene.material;
  const remote = new Remote(materialUrl);
  let m;
  try {
    const first = await remote.open(params.get("whole") === "1");
    const n = M.headerLength(first.subarray(0, 8), remote.length, materialUrl);
    const json = 8 + n <= first.length ? first.subarray(8, 8 + n) : await remote.read(8, 8 + n);
    m = M.parseHeader(json, n, remote.length, materialUrl);
  } catch (e) {
    return fail(e.message);
  }
  const limits = device.limits;
  const h = m.header;
  for (const [what, w, ht] of [
    ["eigen-textures", h.width, h.height],
    ["eigen-ABRDFs (lights x views)", h.nLights, h.nViews],
    ["direction lookup tables", h.lut, h.lut],
    ["painted direction texture", ...scene.direction_resolution],
  ]) {
    if (w > limits.maxTextureDimension2D || ht > limits.maxTextureDimension2D) {
      return fail(`the ${what} are ${w} x ${ht} texels; this browser's WebGPU adapter holds at most ${limits.maxTextureDimension2D} x ${limits.maxTextureDimension2D}`);
    }
  }
  const brushedCount = h.states.filter((x) => x.kind === "brushed").length;
  if (brushedCount > 8) {
    return fail(`'${materialUrl}' has ${brushedCount} brushed states; the shader holds 8 (as btf-render)`);
  }
  const states = M.loadedStates(m);
  const progressive = M.progressiveSteps(m, scene.components);
  const steps = params.get("whole") === "1" ? progressive.slice(-1) : progressive;
  const layerTotal = (c) => states.length * M.layersOf(c).reduce((a, b) => a + b, 0);
  if (layerTotal(steps[steps.length - 1]) > limits.maxTextureArrayLayers) {
    return fail(`the material needs ${layerTotal(steps[steps.length - 1])} texture layers; this adapter holds ${limits.maxTextureArrayLayers}`);
  }
  const stepCount = Math.min(steps.length, Number(params.get("steps") ?? steps.length) || steps.length);
  status.steps = steps.slice(0, stepCount);
  const plans = status.steps.map((s, i) => M.coalesce(M.stepRanges(m, s, i ? steps[i - 1] : null)));
  status.totalBytes = remote.whole ? remote.length : status.bytes + plans.flat().reduce((a, r) => a + r.end - r.start, 0);

  // GPU objects that do not depend on the components.
  const module = device.createShaderModule({ label: "render.wgsl", code: shaderText });
  const presentModule = device.createShaderModule({ label: "present.wgsl", code: presentText });
  for (const [name, mod] of [["render.wgsl", module], ["present.wgsl", presentModule]]) {
    const errors = (await mod.getCompilationInfo()).messages.filter((x) => x.type === "error");
    if (errors.length) return fail(`${name} does not compile here: ${errors.map((x) => `${x.lineNum}:${x.linePos} ${x.message}`).join("; ")}`);
  }
  const tex = (t) => ({ sampleType: t, viewDimension: "2d" });
  const F = "unfilterable-float";
  const layout = device.createBindGroupLayout({
    label: "material",
    entries: [
      { binding: 0, visibility: GPUShaderStage.VERTEX | GPUShaderStage.FRAGMENT, buffer: { type: "uniform" } },
      { binding: 1, visibility: GPUShaderStage.FRAGMENT, texture: { sampleType: F, viewDimension: "2d-array" } },
      { binding: 2, visibility: GPUShaderStage.FRAGMENT, texture: { sampleType: F, viewDimension: "2d-array" } },
      { binding: 3, visibility: GPUShaderStage.FRAGMENT, texture: tex("uint") },
      { binding: 4, visibility: GPUShaderStage.FRAGMENT, texture: tex(F) },
      { binding: 5, visibility: GPUShaderStage.FRAGMENT, texture: tex("uint") },
      { binding: 6, visibility: GPUShaderStage.FRAGMENT, texture: tex(F) },
      { binding: 7, visibility: GPUShaderStage.FRAGMENT, texture: tex(F) },
      { binding: 8, visibility: GPUShaderStage.FRAGMENT, texture: tex(F) },
    ],
  });
  const pipelineLayout = device.createPipelineLayout({ bindGroupLayouts: [layout] });
  const [W, H] = scene.resolution;
  const canvas = $("canvas");
  canvas.width = W;
  canvas.height = H;
  const context = canvas.getContext("webgpu");
  const canvasFormat = navigator.gpu.getPreferredCanvasFormat();
  context.configure({ device, format: canvasFormat, alphaMode: "opaque" });
  const frame = device.createTexture({ size: [W, H], format: "rgba16float", usage: GPUTextureUsage.RENDER_ATTACHMENT | GPUTextureUsage.TEXTURE_BINDING });
  const depth = device.createTexture({ size: [W, H], format: "depth32float", usage: GPUTextureUsage.RENDER_ATTACHMENT });
  const G = globalsLayout(scene);
  const globals = device.createBuffer({ size: G.bytes, usage: GPUBufferUsage.UNIFORM | GPUBufferUsage.COPY_DST });
  const vertexBuffer = device.createBuffer({ size: mesh.vertices.byteLength, usage: GPUBufferUsage.VERTEX | GPUBufferUsage.COPY_DST });
  device.queue.writeBuffer(vertexBuffer, 0, mesh.vertices);
  const indexBuffer = device.createBuffer({ size: Math.max(mesh.indices.byteLength, 4), usage: GPUBufferUsage.INDEX | GPUBufferUsage.COPY_DST });
  device.queue.writeBuffer(indexBuffer, 0, mesh.indices);
  const [DW, DH] = scene.direction_resolution;
  const directions = new DirectionTexture(DW, DH);
  const directionTexture = device.createTexture({ size: [DW, DH], format: "rgba32float", usage: GPUTextureUsage.TEXTURE_BINDING | GPUTextureUsage.COPY_DST });
  const uploadDirections = (rect) => {
    if (!rect) return;
    device.queue.writeTexture(
      { texture: directionTexture, origin: [rect.x0, rect.y0, 0] },
      directions.region(rect),
      { bytesPerRow: (rect.x1 - rect.x0) * 16 },
      [rect.x1 - rect.x0, rect.y1 - rect.y0, 1],
    );
  };
  if (params.get("strokes") !== "0") {
    for (const s of scene.strokes) directions.paint(s.points, s.radius, s.softness ?? 0.5);
  }
  directions.undoStack.length = 0;
  uploadDirections({ x0: 0, y0: 0, x1: DW, y1: DH });

  const presentUniform = device.createBuffer({ size: 32, usage: GPUBufferUsage.UNIFORM | GPUBufferUsage.COPY_DST });
  device.queue.writeBuffer(presentUniform, 0, new Float32Array([W, H, W, H, scene.exposure, 1, 0, 0]));
  const presentPipeline = device.createRenderPipeline({
    layout: "auto",
    vertex: { module: presentModule, entryPoint: "vs" },
    fragment: { module: presentModule, entryPoint: "fs", targets: [{ format: canvasFormat }] },
    primitive: { topology: "triangle-list" },
  });
  const presentBind = device.createBindGroup({
    layout: presentPipeline.getBindGroupLayout(0),
    entries: [
      { binding: 0, resource: { buffer: presentUniform } },
      { binding: 1, resource: frame.createView() },
    ],
  });

  const levels = Rust.MIP_FILTERS.has(scene.filter) ? M.mipLevels(h.width, h.height) : 1;
  const table = M.stateTable(m);
  const lights = scene.lights.map((l) => ({ ...l }));
  const values = new Map();
  const layerCache = new Map();
  let gpu = null; // { pipeline, bindGroup, textures, components }
  // The recolour (btf-merge recolour.rs): its layer once fetched, the factors and the mode.
  const recolour = { layer: null, k: [1, 1, 1], mode: Rust.RECOLOUR_MODE.get("off"), loading: null, busy: false };

  function makeTexture2d(label, format, w, ht, data, bytesPerTexel) {
    const t = device.createTexture({ label, size: [w, ht], format, usage: GPUTextureUsage.TEXTURE_BINDING | GPUTextureUsage.COPY_DST });
    device.queue.writeTexture({ texture: t }, data, { bytesPerRow: w * bytesPerTexel }, [w, ht, 1]);
    return t;
  }
  let luts = null;

  /** Builds the textures, bind group and pipeline for `components` from the fetched layers. */
  function upload(components) {
    const plan = M.uploadPlan(m, values, components, levels, layerCache, recolour.layer);
    const format = plan.half ? "rgba16float" : "rgba32float";
    const texelBytes = plan.half ? 8 : 16;
    const n = plan.entries.length;
    const textures = device.createTexture({ label: "eigen-textures", size: [h.width, h.height, n], mipLevelCount: levels, format, usage: GPUTextureUsage.TEXTURE_BINDING | GPUTextureUsage.COPY_DST });
    const abrdfs = device.createTexture({ label: "eigen-abrdfs", size: [h.nLights, h.nViews, n], format, usage: GPUTextureUsage.TEXTURE_BINDING | GPUTextureUsage.COPY_DST });
    plan.entries.forEach((e, layer) => {
      e.levels.forEach((lv, l) => {
        const [lw, lh] = M.levelSize(h.width, h.height, l);
        device.queue.writeTexture({ texture: textures, mipLevel: l, origin: [0, 0, layer] }, lv, { bytesPerRow: lw * texelBytes, rowsPerImage: lh }, [lw, lh, 1]);
      });
      device.queue.writeTexture({ texture: abrdfs, origin: [0, 0, layer] }, e.abrdf, { bytesPerRow: h.nLights * texelBytes, rowsPerImage: h.nViews }, [h.nLights, h.nViews, 1]);
    });
    const means = makeTexture2d("layer means", "rgba32float", n, 1, new Float32Array(plan.entries.flatMap((e) => e.mean)), 16);
    const bindGroup = device.createBindGroup({
      layout,
      entries: [
        { binding: 0, resource: { buffer: globals } },
        { binding: 1, resource: textures.createView({ dimension: "2d-array" }) },
        { binding: 2, resource: abrdfs.createView({ dimension: "2d-array" }) },
        { binding: 3, resource: luts.views[0].createView() },
        { binding: 4, resource: luts.views[1].createView() },
        { binding: 5, resource: luts.lights[0].createView() },
        { binding: 6, resource: luts.lights[1].createView() },
        { binding: 7, resource: directionTexture.createView() },
        { binding: 8, resource: means.createView() },
      ],
    });
    const constants = { LAYERS_Y: plan.layers[0], LAYERS_U: plan.layers[1], LAYERS_V: plan.layers[2], READS_ONCE: lights.length >= Rust.READS_ONCE_FROM_LIGHTS ? 1 : 0 };
    const pipeline = device.createRenderPipeline({
      layout: pipelineLayout,
      vertex: {
        module,
        entryPoint: "vs",
        constants,
        buffers: [{ arrayStride: Rust.VERTEX_STRIDE, attributes: Rust.VERTEX_ATTRIBUTES }],
      },
      fragment: { module, entryPoint: "fs", constants, targets: [{ format: "rgba16float" }] },
      primitive: { topology: "triangle-list", cullMode: "none" },
      depthStencil: { format: "depth32float", depthWriteEnabled: true, depthCompare: "less" },
    });
    if (gpu) for (const t of gpu.textures) t.destroy();
    gpu = { pipeline, bindGroup, textures: [textures, abrdfs, means], components, layerBase: plan.layerBase };
    status.components = components;
    redraw();
  }

  // The uniform block (Globals in render.wgsl; offsets as gpu.rs lays them out).
  const orbit = new Orbit(scene.camera.position, scene.camera.target);
  function writeGlobals(view) {
    const b = new ArrayBuffer(G.bytes);
    const f = new Float32Array(b);
    const u = new Uint32Array(b);
    // Offsets in 4-byte words, from gpu.rs's struct (scene.json's `globals`).
    const at = (field) => G.offsets[field] / 4;
    f.set(view.viewProj, at("view_proj"));
    f.set([...view.eye, 1], at("eye"));
    lights.slice(0, G.max_lights).forEach((l, i) => {
      const light = at("lights") + (i * G.light_bytes) / 4;
      f.set([...l.vector, l.point ? 1 : 0], light);
      f.set([...l.rgb, 0], light + 4);
    });
    f.set(table.angles.slice(0, Rust.MAX_BRUSHED), at("angles"));
    gpu.layerBase.forEach((base, s) => u.set([base[0], base[1], base[2], base[3] ?? 0], at("layer_base") + 4 * s));
    u.set([h.width, h.height, h.nLights, h.lut], at("dims"));
    u.set([Math.min(lights.length, G.max_lights), table.angles.length, h.colourModel, h.cosine], at("counts"));
    f.set([table.dominant, table.hasDominant, table.symmetry, 0], at("table"));
    u.set([DW, DH, 0, 0], at("dir_dims"));
    u.set([scene.filter, scene.tiling, levels, 0], at("sampling"));
    f.set([scene.direction_scale[0], scene.direction_scale[1], 0, 0], at("dir_scale"));
    f.set([...scene.background, 1], at("background"));
    // Recolour (gpu.rs Globals::recolour): factors on the dyed part and the mode.
    const off = Rust.RECOLOUR_MODE.get("off");
    const on = recolour.layer && recolour.mode !== off;
    f.set(on ? [...recolour.k, recolour.mode] : [1, 1, 1, off], at("recolour"));
    device.queue.writeBuffer(globals, 0, b);
  }

  /** Records the frame (material pass, present pass) and submits it. */
  function drawFrame() {
    writeGlobals(currentView());
    const enc = device.createCommandEncoder();
    const bg = scene.background;
    const pass = enc.beginRenderPass({
      colorAttachments: [{ view: frame.createView(), loadOp: "clear", storeOp: "store", clearValue: { r: bg[0], g: bg[1], b: bg[2], a: 1 } }],
      depthStencilAttachment: { view: depth.createView(), depthLoadOp: "clear", depthClearValue: 1, depthStoreOp: "store" },
    });
    pass.setPipeline(gpu.pipeline);
    pass.setBindGroup(0, gpu.bindGroup);
    pass.setVertexBuffer(0, vertexBuffer);
    pass.setIndexBuffer(indexBuffer, "uint32");
    pass.drawIndexed(mesh.indices.length);
    pass.end();
    const present = enc.beginRenderPass({
      colorAttachments: [{ view: context.getCurrentTexture().createView(), loadOp: "clear", storeOp: "store", clearValue: { r: 0, g: 0, b: 0, a: 1 } }],
    });
    present.setPipeline(presentPipeline);
    present.setBindGroup(0, presentBind);
    present.draw(3);
    present.end();
    device.queue.submit([enc.finish()]);
  }

  const currentView = () => new View(orbit.eye(), scene.camera.target, scene.camera.up, scene.camera.fov_deg, W, H);
  let pending = false;
  function redraw() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => {
      pending = false;
      if (!gpu || status.phase === "error") return;
      drawFrame();
      const n = ++status.frames;
      const step = status.step;
      device.queue.onSubmittedWorkDone().then(
        () => {
          status.framesDone = Math.max(status.framesDone, n);
          // When each progressive step's first frame was done, in ms since the page opened.
          if (step >= 0 && status.stepMs[step] === undefined) status.stepMs[step] = Math.round(performance.now());
        },
        (e) => fail(`the GPU did not finish a frame: ${e.message}`),
      );
    });
  }

  // Controls.
  const radius = $("radius");
  const softness = $("softness");
  const first = scene.strokes[0];
  radius.value = first ? first.radius : 0.08;
  softness.value = first ? (first.softness ?? 0.5) : 0.5;
  const brush = { radius: Number(radius.value), softness: Number(softness.value) };
  const showBrush = () => {
    $("radius-value").textContent = brush.radius.toFixed(3);
    $("softness-value").textContent = brush.softness.toFixed(2);
  };
  radius.oninput = () => ((brush.radius = Number(radius.value)), showBrush());
  softness.oninput = () => ((brush.softness = Number(softness.value)), showBrush());
  showBrush();
  const light0 = lights[0];
  const az = $("light-azimuth");
  const el = $("light-elevation");
  if (light0 && !light0.point) {
    const v = normalize(light0.vector);
    az.value = ((Math.atan2(v[1], v[0]) * 180) / Math.PI).toFixed(0);
    el.value = ((Math.asin(v[2]) * 180) / Math.PI).toFixed(0);
  } else {
    az.disabled = el.disabled = true;
  }
  const showLight = () => {
    $("light-azimuth-value").textContent = `${az.value} deg`;
    $("light-elevation-value").textContent = `${el.value} deg`;
  };
  showLight();
  az.oninput = el.oninput = () => {
    const a = (Number(az.value) * Math.PI) / 180;
    const e = (Number(el.value) * Math.PI) / 180;
    light0.vector = [Math.cos(e) * Math.cos(a), Math.cos(e) * Math.sin(a), Math.sin(e)];
    showLight();
    redraw();
  };
  const select = $("components");
  let follow = true;
  select.onchange = () => {
    follow = false;
    upload(JSON.parse(select.value));
  };
  const offerComponents = (upTo) => {
    const k = M.sharedComponents(m);
    const choices = [];
    for (const c of [upTo, [16, 4, 4], [8, 2, 2], [4, 1, 1]]) {
      const s = c.map((x, i) => Math.min(x, upTo[i], k[i]));
      if (!choices.some((x) => x.join() === s.join())) choices.push(s);
    }
    select.innerHTML = "";
    for (const c of choices) {
      const o = document.createElement("option");
      o.value = JSON.stringify(c);
      o.textContent = `${c.join(" / ")}${c.join() === k.join() ? " (all)" : ""}`;
      select.appendChild(o);
    }
    select.disabled = false;
    select.value = JSON.stringify(follow ? upTo : status.components);
  };
  const undo = () => {
    const rect = directions.undo();
    uploadDirections(rect);
    redraw();
  };
  $("undo").onclick = undo;
  $("download").onclick = () => {
    const a = document.createElement("a");
    a.href = URL.createObjectURL(directions.toExr());
    a.download = `${(m.header.name || "material").replace(/[^A-Za-z0-9_-]/g, "_")}.directions.exr`;
    document.body.appendChild(a);
    a.click();
    a.remove();
  };
  window.addEventListener("keydown", (e) => {
    if (e.key === "z" || e.key === "Z") undo();
    else if (e.key === "[") brush.radius = Math.max(brush.radius / 1.25, 0.002);
    else if (e.key === "]") brush.radius = Math.min(brush.radius * 1.25, 1);
    else if (e.key === "-") brush.softness = Math.max(brush.softness - 0.1, 0);
    else if (e.key === "=") brush.softness = Math.min(brush.softness + 0.1, 1);
    else return;
    radius.value = brush.radius;
    softness.value = brush.softness;
    showBrush();
  });

  // Recolour: the dye's target albedo from the colour input (sRGB), the factors on the dyed
  // part = target / the material's measured dye albedo; the dye chroma (and a stored mask)
  // are fetched the first time a colour is chosen, then only the uniform changes.
  const srgbToLinear = (x) => (x <= 0.04045 ? x / 12.92 : ((x + 0.055) / 1.055) ** 2.4);
  const linearToHex = (c) => "#" + c.map((x) => {
    const v = Math.min(Math.max(x, 0), 1);
    const s = v <= 0.0031308 ? 12.92 * v : 1.055 * v ** (1 / 2.4) - 0.055;
    return Math.round(s * 255).toString(16).padStart(2, "0");
  }).join("");
  const colour = $("recolour");
  const region = $("recolour-region");
  async function loadRecolourLayer() {
    if (recolour.layer) return;
    recolour.loading ??= (async () => {
      const get = async (name) => {
        const t = m.tensors.get(name);
        const bytes = await remote.read(t.start, t.end);
        M.checkFinite(bytes, "F32", name, materialUrl);
        return M.decodeValues(bytes, "F32");
      };
      const chroma = await get("dye.chroma");
      const mask = h.recolour?.masked ? await get("recolour.mask") : null;
      recolour.layer = M.recolourLayer(m, chroma, mask, levels);
      // Before the first step is drawn the next upload picks the layer up.
      if (gpu) upload(status.components);
    })();
    await recolour.loading;
  }
  async function setRecolour(target, mode) {
    if (!h.dye) return;
    const measured = h.dye.measured;
    recolour.k = target.map((t, c) => (measured[c] > 0 ? t / measured[c] : 1));
    recolour.mode = mode;
    status.recolour = { target, k: recolour.k, mode };
    recolour.busy = true;
    try {
      await loadRecolourLayer();
    } finally {
      recolour.busy = false;
    }
    redraw();
  }
  if (h.dye) {
    colour.disabled = false;
    region.disabled = false;
    colour.value = linearToHex(h.dye.measured);
    $("recolour-measured").textContent = `measured dye ${linearToHex(h.dye.measured)}`;
    const chosen = () => {
      const hex = colour.value;
      const target = [1, 3, 5].map((i) => srgbToLinear(parseInt(hex.slice(i, i + 2), 16) / 255));
      return setRecolour(target, Rust.RECOLOUR_MODE.get(region.value === "brushed" ? "brushed" : "all"));
    };
    colour.oninput = () => chosen().catch((e) => fail(e.message));
    region.onchange = colour.oninput;
    $("recolour-reset").onclick = () => {
      colour.value = linearToHex(h.dye.measured);
      setRecolour(h.dye.measured, Rust.RECOLOUR_MODE.get("off")).catch((e) => fail(e.message));
    };
  }
  // The page's hook for tests: recolour to linear `target` (mode 1 all, 2 brushed, 0 off).
  status.setRecolour = (target, mode) => setRecolour(target, mode);

  // Mouse: the left button brushes (a ray picked against the mesh gives the uv; successive
  // uvs make stroke segments), the right button or Shift + left orbits, the wheel zooms.
  let drag = null;
  const pixel = (e) => {
    const r = canvas.getBoundingClientRect();
    return [((e.clientX - r.left) * W) / r.width, ((e.clientY - r.top) * H) / r.height];
  };
  const uvAt = (e) => {
    const [x, y] = pixel(e);
    const [o, d] = currentView().ray(x, y);
    const uv = pick(mesh, o, d);
    return uv ? [uv[0] * scene.direction_scale[0], uv[1] * scene.direction_scale[1]] : null;
  };
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    if (e.button === 2 || (e.button === 0 && e.shiftKey)) {
      drag = { orbit: pixel(e) };
    } else if (e.button === 0) {
      drag = { brush: new Drag() };
      uploadDirections(drag.brush.extend(directions, uvAt(e), brush.radius, brush.softness));
    }
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    if (drag.orbit) {
      const p = pixel(e);
      orbit.rotate(p[0] - drag.orbit[0], p[1] - drag.orbit[1]);
      drag.orbit = p;
      redraw();
      return;
    }
    if (drag.brush) {
      uploadDirections(drag.brush.extend(directions, uvAt(e), brush.radius, brush.softness));
      redraw();
    }
  });
  const end = () => (drag = null);
  canvas.addEventListener("pointerup", end);
  canvas.addEventListener("pointercancel", end);
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    orbit.zoom(Math.exp(e.deltaY * 0.001));
    redraw();
  }, { passive: false });
  status.painted = () => directions.painted();
  // Milliseconds per frame over `n` frames drawn back to back, each waited for on the GPU.
  status.timeFrames = async (n) => {
    const t0 = performance.now();
    for (let i = 0; i < n; i++) {
      drawFrame();
      await device.queue.onSubmittedWorkDone();
    }
    return (performance.now() - t0) / n;
  };
  // No frame waiting to be drawn and every submitted one finished on the GPU.
  status.idle = () => !pending && !recolour.busy && status.framesDone >= status.frames && status.frames > 0;

  // Progressive loading: each step's layers, then a frame with exactly its components.
  status.phase = "loading";
  const total = M.sharedComponents(m);
  try {
    for (let i = 0; i < plans.length; i++) {
      const c = status.steps[i];
      progress(`step ${i + 1} of ${steps.length}: components ${c.join(" / ")} of ${total.join(" / ")}`);
      const queue = [...plans[i]];
      const worker = async () => {
        for (let r = queue.shift(); r; r = queue.shift()) {
          const bytes = await remote.read(r.start, r.end);
          for (const p of r.parts) {
            const part = bytes.subarray(p.start - r.start, p.end - r.start);
            if (!p.key.startsWith("lookup.")) {
              const tensor = p.key.replace(/\.\d+$/, "");
              M.checkFinite(part, m.tensors.get(tensor).dtype, `${tensor} layer ${p.key.split(".").pop()}`, materialUrl);
            }
            values.set(p.key, part);
          }
        }
      };
      await Promise.all([worker(), worker(), worker(), worker()]);
      if (i === 0) {
        const l = M.decodeLookups(m, values);
        const R = h.lut;
        luts = {
          views: [makeTexture2d("view lookup", "rgba32uint", R, R, l.views.indices, 16), makeTexture2d("view lookup", "rgba32float", R, R, l.views.weights, 16)],
          lights: [makeTexture2d("light lookup", "rgba32uint", R, R, l.lights.indices, 16), makeTexture2d("light lookup", "rgba32float", R, R, l.lights.weights, 16)],
        };
      }
      status.step = i;
      status.stepBytes[i] = status.bytes;
      if (follow) upload(c);
      offerComponents(c);
      progress(`step ${i + 1} of ${steps.length}: drawing components ${c.join(" / ")} of ${total.join(" / ")}`);
    }
  } catch (e) {
    return fail(e.message);
  }
  // The scene's recolour, else the one the material holds.
  try {
    if (scene.recolour && h.dye) await setRecolour(scene.recolour.to, Rust.RECOLOUR_MODE.get(scene.recolour.region === "brushed" ? "brushed" : "all"));
    else if (h.recolour) await setRecolour(h.recolour.to, Rust.RECOLOUR_MODE.get("all"));
  } catch (e) {
    return fail(e.message);
  }
  status.phase = "ready";
  const last = status.steps[status.steps.length - 1];
  progress(
    last.join() === total.join()
      ? `complete: components ${total.join(" / ")}${status.rangeSupport === false ? " (the server ignores range requests: the whole file came at once)" : ""}`
      : `stopped after step ${status.steps.length}: components ${last.join(" / ")} of ${total.join(" / ")}`,
  );
}

main().catch((e) => fail(`unexpected error: ${e.message}`));
