// The page's controls: the brush's sliders and keys, the light's sliders, the components
// offered, the painted directions' undo and download, the recolour inputs, and the mouse on
// the canvas (brush, orbit, zoom). Each takes what it drives and calls `redraw` after.

import * as Rust from "./generated.js";
import * as M from "./material.js";
import { Drag } from "./brush.js";
import { pick, normalize } from "./camera.js";

const $ = (id) => document.getElementById(id);

/** Undo and download of the painted directions; returns the undo. */
export function directionControls({ directions, uploadDirections, redraw, name }) {
  const undo = () => {
    const rect = directions.undo();
    uploadDirections(rect);
    redraw();
  };
  $("undo").onclick = undo;
  $("download").onclick = () => {
    const a = document.createElement("a");
    a.href = URL.createObjectURL(directions.toExr());
    a.download = `${(name || "material").replace(/[^A-Za-z0-9_-]/g, "_")}.directions.exr`;
    document.body.appendChild(a);
    a.click();
    a.remove();
  };
  return undo;
}

/** The brush (radius, softness) from its sliders, starting at the scene's first stroke, and the keys: z undo, [ ] radius, - = softness. */
export function brushControls(scene, undo) {
  const radius = $("radius");
  const softness = $("softness");
  const first = scene.strokes[0];
  radius.value = first ? first.radius : Rust.DEFAULT_RADIUS;
  softness.value = first ? (first.softness ?? Rust.DEFAULT_SOFTNESS) : Rust.DEFAULT_SOFTNESS;
  const brush = { radius: Number(radius.value), softness: Number(softness.value) };
  const showBrush = () => {
    $("radius-value").textContent = brush.radius.toFixed(3);
    $("softness-value").textContent = brush.softness.toFixed(2);
  };
  radius.oninput = () => ((brush.radius = Number(radius.value)), showBrush());
  softness.oninput = () => ((brush.softness = Number(softness.value)), showBrush());
  showBrush();
  window.addEventListener("keydown", (e) => {
    if (e.key === "z" || e.key === "Z") undo();
    else if (e.key === "[") brush.radius = Math.max(brush.radius / Rust.RADIUS_STEP, Rust.RADIUS_RANGE[0]);
    else if (e.key === "]") brush.radius = Math.min(brush.radius * Rust.RADIUS_STEP, Rust.RADIUS_RANGE[1]);
    else if (e.key === "-") brush.softness = Math.max(brush.softness - Rust.SOFTNESS_STEP, 0);
    else if (e.key === "=") brush.softness = Math.min(brush.softness + Rust.SOFTNESS_STEP, 1);
    else return;
    radius.value = brush.radius;
    softness.value = brush.softness;
    showBrush();
  });
  return brush;
}

/** The first light's azimuth and elevation sliders (a directional light only). */
export function lightControls(lights, redraw) {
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
}

/**
 * The components menu: `offer(upTo)` lists the counts loaded so far; choosing one uploads it
 * and stops following the progressive steps (`follows()`); `current()` is what is drawn.
 */
export function componentControls(m, upload, current) {
  const select = $("components");
  let follow = true;
  select.onchange = () => {
    follow = false;
    upload(JSON.parse(select.value));
  };
  const offer = (upTo) => {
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
    select.value = JSON.stringify(follow ? upTo : current());
  };
  return { offer, follows: () => follow };
}

const srgbToLinear = (x) => (x <= 0.04045 ? x / 12.92 : ((x + 0.055) / 1.055) ** 2.4);
const linearToHex = (c) => "#" + c.map((x) => {
  const v = Math.min(Math.max(x, 0), 1);
  const s = v <= 0.0031308 ? 12.92 * v : 1.055 * v ** (1 / 2.4) - 0.055;
  return Math.round(s * 255).toString(16).padStart(2, "0");
}).join("");

/**
 * The recolour inputs: the dye's target albedo from the colour input (sRGB, to linear), the
 * region (everywhere or where brushed) and reset, each calling `setRecolour(target, mode)`.
 * Only for a material with a dye split (`h.dye`).
 */
export function recolourControls(h, setRecolour, fail) {
  const colour = $("recolour");
  const region = $("recolour-region");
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
}

/** The mouse on the canvas: the left button brushes (a ray picked against the mesh gives the uv; successive uvs make stroke segments), the right button or Shift + left orbits, the wheel zooms. */
export function pointerControls({ canvas, size: [W, H], currentView, mesh, scene, orbit, directions, uploadDirections, brush, redraw }) {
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
}
