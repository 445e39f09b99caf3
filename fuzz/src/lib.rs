//! The fuzz entry points: each feeds arbitrary bytes to one of our readers of hostile input.
//! A reader may refuse the input with an error; it must never panic, hang or allocate what
//! the input merely claims. Shared by the cargo-fuzz targets and, over the committed corpus,
//! by a stable regression test (`crates/btf-cli/tests/it/fuzz_corpus.rs` includes this file).

use std::path::{Path, PathBuf};

/// `btf web`'s request-head parser, the very file the binary compiles.
#[path = "../../crates/btf-web/src/http_head.rs"]
#[allow(dead_code)]
mod http_head;

/// A per-process scratch file for readers that take a path.
fn scratch(name: &str, data: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("btf-fuzz-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(name);
    let _ = std::fs::write(&path, data);
    path
}

/// The DFMF (UBO2014 `.btf`) reader.
pub fn dfmf(data: &[u8]) {
    if let Ok(d) = btf_core::dfmf::Dfmf::parse(data) {
        // What parses must decode wherever it is asked, as `btf decode` does: up to 4096
        // texels spread over the texture, at the first, middle and last (view, light).
        let texels = d.width as usize * d.height as usize;
        let (nv, nl) = (d.views.len(), d.lights.len());
        if texels > 0 && nv > 0 && nl > 0 {
            let step = texels.div_ceil(4096);
            for (v, l) in [(0, 0), (nv / 2, nl / 2), (nv - 1, nl - 1)] {
                for t in (0..texels).step_by(step) {
                    let _ = d.decode_rgb(v, l, t);
                }
            }
        }
    }
}

/// The merged material reader and loader.
pub fn material(data: &[u8]) {
    let path = scratch("m.material", data);
    if let Ok(mut f) = btf_merge::MaterialFile::open(&path)
        && let Ok(m) = f.load(&btf_merge::Subset::default())
    {
        // What loads must evaluate, as the CPU renderer does: every loaded state at up to
        // 1024 texels, for a view and a light off the normal.
        let e = btf_render::shade::Evaluator::new(&m);
        let texels = m.header.width as usize * m.header.height as usize;
        let (wo, wi) = (
            glam::Vec3::new(0.3, 0.1, 0.95).normalize(),
            glam::Vec3::new(-0.5, 0.2, 0.84).normalize(),
        );
        for state in 0..m.states.len() {
            for t in (0..texels).step_by(texels.div_ceil(1024).max(1)) {
                let _ = e.rho(state, t, wo, wi);
            }
        }
    }
}

/// The capture manifest parser.
pub fn manifest(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = btf_capture::Manifest::parse(text, Path::new("m.toml"), Path::new("."));
    }
}

/// The material config (synthetic section and description), build settings and scene
/// parsers.
pub fn config(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = btf_synth::MaterialConfig::parse(text, Path::new("c.toml"));
        let _ = btf_merge::MaterialDescription::parse(text, Path::new("c.toml"));
    }
}

/// The scene file: parsed and checked, then its mesh and lights made as `btf render` and
/// `btf web` make them (files it names are looked up beside it, in the scratch folder).
pub fn scene(data: &[u8]) {
    let path = scratch("s.toml", data);
    if let Ok(loaded) = btf_render::scene::Scene::load(&path) {
        let _ = loaded.mesh();
        let _ = loaded.lights();
    }
}

/// A height map, EXR and PNG, read against a manifest entry of 64 x 64 samples: the header
/// is checked before anything is decoded.
pub fn height_map(data: &[u8]) {
    for ext in ["exr", "png"] {
        let name = format!("h.{ext}");
        let path = scratch(&name, data);
        let entry = btf_capture::HeightMapFile {
            path: name,
            extent_mm: [30.0, 20.0],
            resolution: [64, 64],
            png_range_mm: (ext == "png").then_some([-2.0, 2.0]),
        };
        let _ = btf_capture::HeightMap::load(
            &entry,
            path.parent().unwrap_or(Path::new(".")),
            [30.0, 20.0],
        );
    }
}

/// An HTTP request head as `btf web` reads it: parsed, then every field the server uses
/// looked up and the range taken against a material of 1 MB.
pub fn http_head(data: &[u8]) {
    let end = http_head::head_end(data).unwrap_or(data.len());
    if let Ok(head) = http_head::parse_head(&data[..end]) {
        let _ = head.path();
        if let Ok(Some(host)) = head.field("host") {
            let _ = http_head::is_loopback_host(host);
        }
        if let Ok(range) = head.field("range") {
            let _ = http_head::parse_range(range, 1 << 20);
        }
        let _ = head.field("if-range");
    }
}

/// EXR input through our loader.
pub fn exr(data: &[u8]) {
    let path = scratch("i.exr", data);
    let _ = btf_capture::read_rgb(&path);
}

/// Whether `data` parses as a request head (for the seed check).
pub fn parses_as_http(data: &[u8]) -> bool {
    http_head::parse_head(data).is_ok()
}
