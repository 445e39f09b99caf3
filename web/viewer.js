// The browser viewer: loads a `.material` progressively with HTTP range requests
// (loading.js), uploads its layers as btf-render does (crates/btf-render/src/gpu.rs), draws
// with shaders/render.wgsl itself (served unmodified by `btf web`; device, layout and present
// pass in gpu.js) into an RGBA16F frame, and brushes the painted direction texture with the
// mouse (controls.js). This module holds the page's state and its frame loop.
//
// URL parameters: `scene` (default scene.json), `material` (default: the scene's), `steps`
// (stop after that many progressive steps; the tests use 1), `strokes=0` (leave the scene's
// scripted strokes unpainted), `whole=1` (not progressive: the whole file in one request, then
// every component; the benchmark's baseline).
// `window.btfViewer` reports the state for scripts (phase, step, components, bytes, frames).

import * as Rust from "./generated.js";
import * as M from "./material.js";
import { fetchBytes, LIMIT_SCENE, LIMIT_MESH } from "./fetch.js";
import { Remote, openMaterial, readStep } from "./loading.js";
import { requestDevice, compileShaders, materialLayout, texture2d, presentPass } from "./gpu.js";
import { DirectionTexture } from "./brush.js";
import { Orbit, View } from "./camera.js";
import { directionControls, brushControls, lightControls, componentControls, recolourControls, pointerControls } from "./controls.js";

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

/** The uniform block's layout as `btf web` wrote it into scene.json (gpu.rs's `globals_layout`). */
function globalsLayout(scene) {
  const G = scene.globals;
  const fields = Rust.GLOBALS_FIELDS;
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
  let adapter, device;
  try {
    ({ adapter, device } = await requestDevice());
  } catch (e) {
    return fail(e.message);
  }
  const info = adapter.info ?? {};
  status.adapter = `${info.vendor ?? ""} ${info.architecture ?? ""} ${info.description ?? ""}`.trim();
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
  const remote = new Remote(materialUrl, status, progress);
  let m;
  try {
    m = await openMaterial(remote, params.get("whole") === "1");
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
  if (brushedCount > Rust.MAX_BRUSHED) {
    return fail(`'${materialUrl}' has ${brushedCount} brushed states; the shader holds ${Rust.MAX_BRUSHED} (as btf-render)`);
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
  let module, presentModule;
  try {
    ({ module, presentModule } = await compileShaders(device, shaderText, presentText));
  } catch (e) {
    return fail(e.message);
  }
  const layout = materialLayout(device);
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
    for (const s of scene.strokes) directions.paint(s.points, s.radius, s.softness ?? Rust.DEFAULT_SOFTNESS);
  }
  directions.undoStack.length = 0;
  uploadDirections({ x0: 0, y0: 0, x1: DW, y1: DH });

  const present = presentPass(device, presentModule, canvasFormat, frame, [W, H], scene.exposure);

  const levels = Rust.MIP_FILTERS.has(scene.filter) ? M.mipLevels(h.width, h.height) : 1;
  const table = M.stateTable(m);
  const lights = scene.lights.map((l) => ({ ...l }));
  const values = new Map();
  const layerCache = new Map();
  let gpu = null; // { pipeline, bindGroup, textures, components }
  // The recolour (btf-merge recolour.rs): its layer once fetched, the factors and the mode.
  const recolour = { layer: null, k: [1, 1, 1], mode: Rust.RECOLOUR_MODE.get("off"), loading: null, busy: false };

  const makeTexture2d = (...args) => texture2d(device, ...args);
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
    // A field's lanes by name (gpu.rs GLOBALS_LANES), unnamed and unused lanes 0.
    const lanes = (array, field, values) => array.set(Rust.GLOBALS_LANES[field].map((name) => values[name] ?? 0), at(field));
    f.set(view.viewProj, at("view_proj"));
    lanes(f, "eye", { x: view.eye[0], y: view.eye[1], z: view.eye[2], one: 1 });
    lights.slice(0, G.max_lights).forEach((l, i) => {
      const light = G.offsets.lights + i * G.light_bytes;
      const [x, y, z] = l.vector;
      const [r, g, b] = l.rgb;
      const put = (field, values) => f.set(Rust.GLOBALS_LANES[`light.${field}`].map((name) => values[name] ?? 0), (light + Rust.LIGHT_OFFSETS[field]) / 4);
      put("vector", { x, y, z, point: l.point ? 1 : 0 });
      put("rgb", { r, g, b });
    });
    f.set(table.angles.slice(0, Rust.MAX_BRUSHED), at("angles"));
    gpu.layerBase.forEach((base, s) => u.set([base[0], base[1], base[2], base[3] ?? 0], at("layer_base") + 4 * s));
    lanes(u, "dims", { width: h.width, height: h.height, lights: h.nLights, lookup: h.lut });
    lanes(u, "counts", { scene_lights: Math.min(lights.length, G.max_lights), brushed: table.angles.length, colour_model: h.colourModel, cosine: h.cosine });
    lanes(f, "table", { dominant: table.dominant, has_dominant: table.hasDominant, symmetry: table.symmetry });
    lanes(u, "dir_dims", { width: DW, height: DH });
    lanes(u, "sampling", { filter: scene.filter, tiling: scene.tiling, levels });
    lanes(f, "dir_scale", { u: scene.direction_scale[0], v: scene.direction_scale[1] });
    f.set([...scene.background, 1], at("background"));
    // Recolour (gpu.rs Globals::recolour): factors on the dyed part and the mode.
    const off = Rust.RECOLOUR_MODE.get("off");
    const on = recolour.layer && recolour.mode !== off;
    const [k_r, k_g, k_b] = on ? recolour.k : [1, 1, 1];
    lanes(f, "recolour", { k_r, k_g, k_b, mode: on ? recolour.mode : off });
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
    const presentEncoder = enc.beginRenderPass({
      colorAttachments: [{ view: context.getCurrentTexture().createView(), loadOp: "clear", storeOp: "store", clearValue: { r: 0, g: 0, b: 0, a: 1 } }],
    });
    presentEncoder.setPipeline(present.pipeline);
    presentEncoder.setBindGroup(0, present.bindGroup);
    presentEncoder.draw(3);
    presentEncoder.end();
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

  // Controls (controls.js).
  const undo = directionControls({ directions, uploadDirections, redraw, name: m.header.name });
  const brush = brushControls(scene, undo);
  lightControls(lights, redraw);
  const components = componentControls(m, upload, () => status.components);

  // Recolour: the factors on the dyed part = target / the material's measured dye albedo;
  // the dye chroma (and a stored mask) are fetched the first time a colour is chosen, then
  // only the uniform changes.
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
  recolourControls(h, setRecolour, fail);
  // The page's hook for tests: recolour to linear `target` (mode 1 all, 2 brushed, 0 off).
  status.setRecolour = (target, mode) => setRecolour(target, mode);

  pointerControls({ canvas, size: [W, H], currentView, mesh, scene, orbit, directions, uploadDirections, brush, redraw });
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
      await readStep(remote, m, plans[i], values);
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
      if (components.follows()) upload(c);
      components.offer(c);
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
