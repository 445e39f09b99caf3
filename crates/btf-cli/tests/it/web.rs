//! The browser viewer (`web/`, served by `btf web`) in a real headless Chromium, WebGPU on its
//! SwiftShader adapter, driven by `web/test/drive.mjs` (playwright-core): a stroke painted
//! with synthetic mouse events must look like `btf render` of the same scene on the CPU
//! reference (FLIP), the frame after the first progressive chunk like `btf render` with
//! those components, undo must restore the unbrushed frame, the downloaded direction texture
//! must be the stroke's, and truncated or hostile files and a browser without WebGPU must
//! give a message. The page's logic also runs alone in node (`web/test/unit.test.mjs`).
//!
//! Needs Debian's `chromium`, node and `npm ci` in web/ (`cargo xtask test` installs them);
//! `BTF_SKIP_WEB=1` skips these tests and says so. The material is the default one, built by
//! the pipeline at 16 x 16 texels from one turntable step; `BTF_WEB_MATERIAL=PATH` runs the browser test on another
//! (the main job's 64 x 64 output, say), `BTF_WEB_KEEP=DIR` keeps the frames and reports.

use crate::common;

use crate::common::{btf, root, text};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// Largest mean FLIP between the page's screenshot and the CPU reference (the GPU tests'
/// bound). Measured here (docs/web-viewer.md): 0.0005 to 0.0008 for every frame below;
/// what remains is the RGBA16F frame and the mouse-painted stroke's ends.
const MAX_FLIP: f32 = 0.01;

pub(crate) fn skip() -> bool {
    if std::env::var_os("BTF_SKIP_WEB").is_some() {
        eprintln!("note: BTF_SKIP_WEB is set: the web viewer tests are skipped");
        return true;
    }
    false
}

/// A tool these tests need is missing: under `cargo xtask test` (which installs the tools and
/// sets `BTF_REQUIRE_TOOLS=1`) that fails the test; under a plain `cargo test` the test is
/// skipped with one line saying how to run it.
fn missing(what: String) -> bool {
    if std::env::var_os("BTF_REQUIRE_TOOLS").is_some() {
        panic!("{what}, or set BTF_SKIP_WEB=1");
    }
    eprintln!("note: skipped: {what} (`cargo xtask test` installs it and runs this test)");
    true
}

/// Node.js, where it runs; `None` (the test skips or fails, see [`missing`]) where not.
pub(crate) fn node() -> Option<PathBuf> {
    let node = std::env::var_os("BTF_NODE").map_or_else(|| PathBuf::from("node"), PathBuf::from);
    let ok = Command::new(&node)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok
        && missing(format!(
            "the web viewer tests need Node.js ('{}' does not run): install nodejs",
            node.display()
        ))
    {
        return None;
    }
    Some(node)
}

#[test]
fn the_page_logic_passes_in_node() {
    if skip() {
        return;
    }
    let Some(node) = node() else { return };
    let out = Command::new(node)
        .args(["--test", "test/unit.test.mjs"])
        .current_dir(root().join("web"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
}

/// One raw HTTP/1.1 request to `url`'s host; returns the status line, headers and body.
fn http(url: &str, request: &str) -> (String, Vec<u8>) {
    use std::io::{Read, Write};
    let host = url.trim_start_matches("http://").trim_end_matches('/');
    let mut s = std::net::TcpStream::connect(host).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let split = all.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    (
        String::from_utf8_lossy(&all[..split]).to_string(),
        all[split + 4..].to_vec(),
    )
}

#[test]
fn btf_web_answers_range_requests() {
    let dir = tempfile::tempdir().unwrap();
    let material = dir.path().join("m.material");
    let bytes: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
    std::fs::write(&material, &bytes).unwrap();
    let scene = dir.path().join("scene.toml");
    std::fs::write(&scene, format!("material = \"m.material\"\n{SCENE}")).unwrap();
    let server = Server::start(&material, &scene);
    let get = |path: &str, extra: &str| {
        http(
            &server.url,
            &format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{extra}\r\n"),
        )
    };
    let (h, body) = get("/m.material", "Range: bytes=10-19\r\n");
    assert!(h.starts_with("HTTP/1.1 206"), "{h}");
    assert!(h.contains("Content-Range: bytes 10-19/1000"), "{h}");
    assert_eq!(body, &bytes[10..20]);
    let (h, body) = get("/m.material", "Range: bytes=-5\r\n");
    assert!(h.contains("Content-Range: bytes 995-999/1000"), "{h}");
    assert_eq!(body, &bytes[995..]);
    let (h, body) = get("/m.material", "");
    assert!(
        h.starts_with("HTTP/1.1 200") && h.contains("Accept-Ranges: bytes"),
        "{h}"
    );
    assert_eq!(body, bytes);
    // Several ranges: the whole file (RFC 9110 allows it); past the end: 416.
    let (h, body) = get("/m.material", "Range: bytes=0-1,5-6\r\n");
    assert!(h.starts_with("HTTP/1.1 200") && body.len() == 1000, "{h}");
    let (h, _) = get("/m.material", "Range: bytes=1000-\r\n");
    assert!(
        h.starts_with("HTTP/1.1 416") && h.contains("bytes */1000"),
        "{h}"
    );
    let (h, body) = http(
        &server.url,
        "HEAD /m.material HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
    );
    assert!(h.contains("Content-Length: 1000") && body.is_empty(), "{h}");
    // The page, both shaders (render.wgsl exactly as in shaders/), the scene and the mesh.
    let (h, body) = get("/", "");
    assert!(h.starts_with("HTTP/1.1 200") && String::from_utf8_lossy(&body).contains("viewer.js"));
    let (_, body) = get("/render.wgsl", "");
    assert_eq!(
        body,
        std::fs::read(root().join("shaders/render.wgsl")).unwrap()
    );
    let (_, body) = get("/scene.json", "");
    let json: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(json["material"], "m.material");
    assert_eq!(json["lights"].as_array().unwrap().len(), 2);
    // The page writes the uniform block with gpu.rs's own layout (tests/shader.rs in
    // btf-render checks that layout against render.wgsl).
    let g = btf_render::gpu::globals_layout();
    assert_eq!(json["globals"]["bytes"], g.bytes);
    assert_eq!(json["globals"]["light_bytes"], g.light_bytes);
    assert_eq!(json["globals"]["max_lights"], g.max_lights);
    assert_eq!(g.offsets.len(), 13);
    for (field, offset) in &g.offsets {
        assert_eq!(json["globals"]["offsets"][field], *offset, "{field}");
    }
    let loaded = btf_render::scene::Scene::load(&scene).unwrap();
    assert_eq!(json["filter"], loaded.scene.filter.code());
    assert_eq!(json["tiling"], loaded.scene.tiling.code());
    let (_, mesh) = get("/mesh.bin", "");
    let n = json["mesh"]["vertices"].as_u64().unwrap() * 44
        + json["mesh"]["indices"].as_u64().unwrap() * 4;
    assert_eq!(mesh.len() as u64, n);
    let (h, _) = get("/../Cargo.toml", "");
    assert!(h.starts_with("HTTP/1.1 404"), "{h}");
    let (h, _) = http(&server.url, "POST / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
    assert!(h.starts_with("HTTP/1.1 405"), "{h}");
    // A material that is not there is named before anything is served.
    let o = btf(&["web", "missing.material", "--port", "0"]);
    assert!(
        !o.status.success() && text(&o).contains("missing.material"),
        "{}",
        text(&o)
    );
}

/// `btf web` on a free port, killed when dropped.
struct Server {
    child: Child,
    url: String,
}

impl Server {
    fn start(material: &Path, scene: &Path) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_btf"));
        command
            .args(["web", material.to_str().unwrap(), "--port", "0", "--scene"])
            .arg(scene)
            .stderr(Stdio::inherit());
        let (child, addr) = common::start_web(command);
        Self {
            child,
            url: format!("http://{addr}/"),
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Python's `http.server` on a folder: a static server that answers every request whole
/// (it ignores `Range`).
struct PlainServer {
    child: Child,
    url: String,
}

impl PlainServer {
    fn start(dir: &Path) -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let child = Command::new("python3")
            .args([
                "-m",
                "http.server",
                &port.to_string(),
                "--bind",
                "127.0.0.1",
            ])
            .current_dir(dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("python3 runs Python's http.server for the static-site check");
        let url = format!("http://127.0.0.1:{port}/");
        for _ in 0..100 {
            if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        Self { child, url }
    }
}

impl Drop for PlainServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn flip(a: &Path, b: &Path) -> f32 {
    let a = image::open(a).unwrap().to_rgb8();
    let b = image::open(b).unwrap().to_rgb8();
    assert_eq!(a.dimensions(), b.dimensions());
    let fa = nv_flip::FlipImageRgb8::with_data(a.width(), a.height(), a.as_raw());
    let fb = nv_flip::FlipImageRgb8::with_data(b.width(), b.height(), b.as_raw());
    let err = nv_flip::flip(fa, fb, nv_flip::DEFAULT_PIXELS_PER_DEGREE);
    nv_flip::FlipPool::from_image(&err).mean()
}

fn render(scene: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "render",
        scene.to_str().unwrap(),
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = btf(&args);
    assert!(o.status.success(), "{}", text(&o));
}

/// Tensor name -> absolute byte range in a safetensors file.
fn tensor_ranges(path: &Path) -> Vec<(String, u64, u64)> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let mut out = Vec::new();
    for (name, t) in header.as_object().unwrap() {
        if name == "__metadata__" {
            continue;
        }
        let o = &t["data_offsets"];
        out.push((
            name.clone(),
            8 + n as u64 + o[0].as_u64().unwrap(),
            8 + n as u64 + o[1].as_u64().unwrap(),
        ));
    }
    out
}

pub(crate) const SCENE: &str = r#"resolution = [320, 240]
exposure = 2.0
background = [0.02, 0.02, 0.025]
direction_resolution = [256, 256]
[mesh]
kind = "plane"
size = 2.0
[camera]
position = [0.0, -2.2, 2.2]
target = [0.0, 0.0, 0.0]
up = [0.0, 0.0, 1.0]
fov_deg = 40.0
[[lights]]
kind = "directional"
direction = [-0.4, -0.6, 1.0]
irradiance = [1.0, 1.0, 1.0]
[[lights]]
kind = "directional"
direction = [0.0, 1.0, 0.5]
irradiance = [0.8, 0.8, 0.8]
[[strokes]]
points = [[0.1, 0.5], [0.9, 0.5]]
radius = 0.15
softness = 0.5
"#;

#[test]
fn the_page_draws_brushes_and_refines_like_btf_render() {
    if skip() {
        return;
    }
    let Some(node) = node() else { return };
    let chromium = std::env::var_os("BTF_CHROMIUM")
        .map_or_else(|| PathBuf::from("/usr/bin/chromium"), PathBuf::from);
    if !chromium.exists()
        && missing(format!(
            "the web viewer test needs Debian's chromium at '{}' (apt-get install chromium)",
            chromium.display()
        ))
    {
        return;
    }
    if !root().join("web/node_modules/playwright-core").exists()
        && missing("the web viewer test needs playwright-core: run `npm ci` in web/".into())
    {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let material = match std::env::var_os("BTF_WEB_MATERIAL") {
        Some(p) => PathBuf::from(p),
        // The run's shared material: the default at 16 x 16 texels from one turntable step
        // (the merge test's). The viewer is compared with `btf render` of the same material,
        // so its fidelity to the sample does not matter here.
        None => common::shared_material().material.clone(),
    };
    let scene_at = |name: &str, extra: &str| {
        let p = d.join(name);
        std::fs::write(
            &p,
            format!("material = \"{}\"\n{extra}{SCENE}", material.display()),
        )
        .unwrap();
        p
    };
    let scene = scene_at("scene.toml", "");
    // The first light moved to azimuth 30, elevation 60 degrees (the page's sliders), then the
    // camera orbited by 60 pixels (0.01 radian of azimuth per pixel, as viewer.rs's orbit).
    let (az, el) = (30f64.to_radians(), 60f64.to_radians());
    let light = format!(
        "direction = [{}, {}, {}]",
        el.cos() * az.cos(),
        el.cos() * az.sin(),
        el.sin()
    );
    let lit_text = SCENE.replacen("direction = [-0.4, -0.6, 1.0]", &light, 1);
    let (distance, elevation) = (2.2f64.hypot(2.2), std::f64::consts::FRAC_PI_4);
    let azimuth = -std::f64::consts::FRAC_PI_2 - 60.0 * 0.01;
    let eye = format!(
        "position = [{}, {}, {}]",
        distance * elevation.cos() * azimuth.cos(),
        distance * elevation.cos() * azimuth.sin(),
        distance * elevation.sin()
    );
    let orbit_text = lit_text.replacen("position = [0.0, -2.2, 2.2]", &eye, 1);
    let write_scene = |name: &str, body: &str| {
        let p = d.join(name);
        std::fs::write(&p, format!("material = \"{}\"\n{body}", material.display())).unwrap();
        p
    };
    let lit = write_scene("lit.toml", &lit_text);
    let orbited = write_scene("orbit.toml", &orbit_text);
    let first_scene = scene_at("first.toml", "components = [4, 1, 1]\n");
    // The page's colour input against a scene's recolour field of the same colour.
    let recoloured = write_scene(
        "recolour.toml",
        &format!("{SCENE}[recolour]\nto = \"#1f2a44\"\n"),
    );
    let p = |n: &str| d.join(n);
    render(&scene, &p("full.png"), &[]);
    render(&scene, &p("bare.png"), &["--no-strokes"]);
    render(&first_scene, &p("first.png"), &["--no-strokes"]);
    render(&lit, &p("lit.png"), &["--no-strokes"]);
    render(&orbited, &p("orbit.png"), &["--no-strokes"]);
    render(&recoloured, &p("recolour.png"), &["--no-strokes"]);
    let header = btf_merge::format::MaterialFile::open(&material)
        .unwrap()
        .header()
        .clone();
    let k: Vec<u32> = (0..3)
        .map(|c| header.states.iter().map(|s| s.components[c]).min().unwrap())
        .collect();
    let all_components = format!("[{},{},{}]", k[0], k[1], k[2]);

    // Hostile copies: cut in the middle of the tensors, and a header length of 2^40.
    let bytes = std::fs::read(&material).unwrap();
    let truncated = p("truncated.material");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let hostile = p("hostile.material");
    let mut h = bytes.clone();
    h[..8].copy_from_slice(&(1u64 << 40).to_le_bytes());
    std::fs::write(&hostile, &h).unwrap();

    if let Some(to) = std::env::var_os("BTF_WEB_KEEP") {
        let _ = std::fs::create_dir_all(&to);
        let _ = std::fs::copy(&material, Path::new(&to).join("test.material"));
        let _ = std::fs::copy(&scene, Path::new(&to).join("scene.toml"));
    }
    // The static site (`btf web --out`) behind a server that ignores ranges (Python's).
    let site = p("site");
    let o = btf(&[
        "web",
        material.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "--out",
        site.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let plain = PlainServer::start(&site);
    let good = Server::start(&material, &scene);
    let cut = Server::start(&truncated, &scene);
    let bad = Server::start(&hostile, &scene);

    // The scene's stroke in canvas pixels (uv -> the plane's point -> the camera).
    let view = btf_render::cpu::View::new(
        glam::Vec3::new(0.0, -2.2, 2.2),
        glam::Vec3::ZERO,
        glam::Vec3::Z,
        40.0,
        320,
        240,
    );
    let pixel = |u: f32, v: f32| {
        let world = glam::Vec3::new((u - 0.5) * 2.0, (v - 0.5) * 2.0, 0.0);
        let ndc = view.view_proj.project_point3(world);
        [(ndc.x + 1.0) * 0.5 * 320.0, (1.0 - ndc.y) * 0.5 * 240.0]
    };
    let s = |n: &str| p(n).to_str().unwrap().to_string();
    let job = serde_json::json!({
        "chromium": chromium,
        "runs": [
            {"name": "brushed", "actions": [
                {"goto": format!("{}?strokes=0", good.url)},
                {"wait": "ready", "ms": 240000},
                {"shot": s("bare-web.png")},
                {"drag": [pixel(0.1, 0.5), pixel(0.9, 0.5)], "steps": 24},
                {"shot": s("full-web.png")},
                {"download": s("directions.exr")},
                {"report": s("brushed.json"), "timeFrames": 5},
                {"key": "z"},
                {"shot": s("undone-web.png")},
                {"report": s("undone.json")},
                {"select": ["#components", "[4,1,1]"]},
                {"shot": s("chosen-web.png")},
                {"select": ["#components", all_components]},
                {"set": ["#light-azimuth", "30"]},
                {"set": ["#light-elevation", "60"]},
                {"shot": s("light-web.png")},
                {"orbit": [60, 0]},
                {"shot": s("orbit-web.png")},
            ]},
            {"name": "first chunk", "actions": [
                {"goto": format!("{}?strokes=0&steps=1", good.url)},
                {"wait": "ready", "ms": 240000},
                {"shot": s("first-web.png")},
                {"report": s("first.json")},
            ]},
            {"name": "static site without ranges", "actions": [
                {"goto": format!("{}?strokes=0", plain.url)},
                {"wait": "ready", "ms": 240000},
                {"shot": s("static-web.png")},
                {"report": s("static.json")},
                // The colour input, on a page already loaded (no second load for it).
                {"set": ["#recolour", "#1f2a44"]},
                {"shot": s("recolour-web.png")},
            ]},
            {"name": "truncated", "actions": [
                {"goto": cut.url.clone()}, {"wait": "error", "ms": 60000}, {"report": s("truncated.json")},
            ]},
            {"name": "hostile", "actions": [
                {"goto": bad.url.clone()}, {"wait": "error", "ms": 60000}, {"report": s("hostile.json")},
            ]},
            {"name": "no WebGPU", "webgpu": false, "actions": [
                {"goto": good.url.clone()}, {"wait": "error", "ms": 60000}, {"report": s("fallback.json")},
            ]},
        ],
    });
    std::fs::write(p("job.json"), serde_json::to_vec_pretty(&job).unwrap()).unwrap();
    let out = Command::new(&node)
        .arg(root().join("web/test/drive.mjs"))
        .arg(p("job.json"))
        .current_dir(root().join("web"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the browser run failed:\n{}",
        text(&out)
    );
    let report = |n: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(p(n)).unwrap()).unwrap()
    };

    // Frames against the CPU reference.
    let keep = |name: &str| {
        if let Some(to) = std::env::var_os("BTF_WEB_KEEP") {
            let _ = std::fs::create_dir_all(&to);
            let _ = std::fs::copy(p(name), Path::new(&to).join(name));
        }
    };
    for n in [
        "full.png",
        "bare.png",
        "first.png",
        "full-web.png",
        "bare-web.png",
        "undone-web.png",
        "first-web.png",
        "chosen-web.png",
        "light-web.png",
        "orbit-web.png",
        "lit.png",
        "orbit.png",
        "recolour.png",
        "recolour-web.png",
    ] {
        keep(n);
    }
    let pairs = [
        ("bare-web.png", "bare.png"),
        ("full-web.png", "full.png"),
        ("undone-web.png", "bare.png"),
        ("first-web.png", "first.png"),
        ("static-web.png", "bare.png"),
        ("chosen-web.png", "first.png"),
        ("light-web.png", "lit.png"),
        ("orbit-web.png", "orbit.png"),
        ("recolour-web.png", "recolour.png"),
    ];
    let mut figures = String::new();
    for (web, reference) in pairs {
        let f = flip(&p(web), &p(reference));
        figures += &format!("{web} vs {reference}: FLIP {f:.5}\n");
        assert!(
            f < MAX_FLIP,
            "{web} against {reference}: FLIP {f} (bound {MAX_FLIP})"
        );
    }
    // The comparisons can tell: the stroke and the missing components both show.
    let stroke = flip(&p("full.png"), &p("bare.png"));
    let components = flip(&p("first.png"), &p("bare.png"));
    figures += &format!("stroke {stroke:.5}, components 4/1/1 vs all {components:.5}\n");
    println!("{figures}");
    assert!(stroke > 3.0 * MAX_FLIP, "the stroke must show: {figures}");
    let recolour = flip(&p("recolour.png"), &p("bare.png"));
    println!("recolouring to navy {recolour:.5}");
    assert!(
        recolour > 3.0 * MAX_FLIP,
        "the recolour must show: {recolour}"
    );
    let moved_light = flip(&p("lit.png"), &p("bare.png"));
    let moved_eye = flip(&p("orbit.png"), &p("lit.png"));
    println!("moving the light {moved_light:.5}, orbiting {moved_eye:.5}");
    assert!(
        moved_light > 3.0 * MAX_FLIP && moved_eye > 3.0 * MAX_FLIP,
        "the light and the orbit must show: {moved_light} {moved_eye}"
    );
    assert!(
        flip(&p("first-web.png"), &p("bare.png")) > flip(&p("first-web.png"), &p("first.png")),
        "the first chunk's frame must be nearer 4/1/1 than everything: {figures}"
    );

    // Progressive loading: after the first chunk exactly 4/1/1 is in use, and the bytes
    // fetched after the header are the lookup tables and layer 0 of every channel.
    let first = report("first.json");
    assert_eq!(first["viewer"]["step"], 0, "{first}");
    assert_eq!(first["viewer"]["components"], serde_json::json!([4, 1, 1]));
    let ranges = tensor_ranges(&material);
    let wanted: Vec<(u64, u64)> = ranges
        .iter()
        .filter_map(|(name, a, b)| {
            if name.starts_with("lookup.") {
                Some((*a, *b))
            } else if name.ends_with(".textures") || name.ends_with(".abrdfs") {
                // Layer 0 of [L, ...]: the first 1 / L of the tensor.
                let (state, rest) = name.split_once(".c")?;
                let c: usize = rest[..1].parse().ok()?;
                let s = header.states.iter().find(|s| s.name == state)?;
                let layers = s.components[c].div_ceil(4) as u64;
                Some((*a, *a + (b - a) / layers))
            } else {
                None
            }
        })
        .collect();
    let requests: Vec<(u64, u64)> = first["viewer"]["requests"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r[0].as_u64().unwrap(), r[1].as_u64().unwrap()))
        .collect();
    let head = requests[0].1;
    let covered = |x: u64| requests.iter().any(|&(a, b)| a <= x && x < b);
    for &(a, b) in &wanted {
        assert!(
            covered(a) && covered(b - 1),
            "the first chunk lacks bytes {a}..{b}"
        );
    }
    for &(a, b) in &requests[1..] {
        let inside = wanted.iter().any(|&(wa, wb)| wa <= a && b <= wb)
            || wanted
                .iter()
                .filter(|&&(wa, wb)| wa < b && a < wb)
                .map(|&(wa, wb)| wb.min(b) - wa.max(a))
                .sum::<u64>()
                == b - a;
        assert!(
            inside,
            "the first chunk fetched bytes {a}..{b}, outside layer 0 and the tables"
        );
    }
    let file_len = std::fs::metadata(&material).unwrap().len();
    let fetched: u64 = requests.iter().map(|(a, b)| b - a).sum();
    println!("first chunk: {fetched} bytes of {file_len} (head {head})");

    let brushed = report("brushed.json");
    let last = brushed["viewer"]["steps"]
        .as_array()
        .unwrap()
        .last()
        .cloned();
    assert_eq!(brushed["viewer"]["components"], last.unwrap(), "{brushed}");
    assert!(brushed["painted"].as_u64().unwrap() > 1000, "{brushed}");
    println!(
        "adapter {}; steps {} done at {} ms; {:.1} ms per frame at 320 x 240",
        brushed["viewer"]["adapter"],
        brushed["viewer"]["steps"],
        brushed["viewer"]["stepMs"],
        brushed["msPerFrame"].as_f64().unwrap_or(f64::NAN)
    );
    assert_eq!(report("undone.json")["painted"], 0);

    // The downloaded direction texture is the viewer's EXR and holds the scene's stroke.
    let got = btf_render::brush::DirectionTexture::load_exr(&p("directions.exr"), 256, 256)
        .unwrap_or_else(|e| panic!("the downloaded texture does not load: {e}"));
    let mut want = btf_render::brush::DirectionTexture::new(256, 256);
    want.paint(&btf_render::brush::Stroke {
        points: vec![[0.1, 0.5], [0.9, 0.5]],
        radius: 0.15,
        softness: 0.5,
    });
    let worst = got
        .texels
        .iter()
        .zip(&want.texels)
        .map(|(a, b)| (a[2] - b[2]).abs())
        .fold(0f32, f32::max);
    assert!(worst < 0.05, "strength differs by up to {worst}");
    let along = got
        .texels
        .iter()
        .filter(|t| t[2] > 0.0)
        .all(|t| t[0] > 0.999 && t[1].abs() < 0.01);
    assert!(along, "every brushed texel points along +u");

    // A server without range support: the whole file in one answer, every step still drawn.
    let st = report("static.json");
    assert_eq!(st["viewer"]["rangeSupport"], false, "{st}");
    assert_eq!(
        st["viewer"]["requests"].as_array().unwrap().len(),
        1,
        "{st}"
    );
    assert!(
        st["progress"]
            .as_str()
            .unwrap()
            .contains("ignores range requests"),
        "{st}"
    );

    // Bad files and no WebGPU: a message on the page, not a blank canvas.
    for (name, words) in [
        ("truncated.json", "is truncated"),
        ("hostile.json", "header length"),
        ("fallback.json", "WebGPU"),
    ] {
        let r = report(name);
        let message = r["message"].as_str().unwrap_or("");
        assert!(
            r["messageShown"] == true && message.contains(words),
            "{name}: expected a message with '{words}', got {r}"
        );
        println!("{name}: {message}");
    }
}
