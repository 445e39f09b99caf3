//! The fuzz entry points: each feeds arbitrary bytes to one of our readers of hostile input.
//! A reader may refuse the input with an error; it must never panic, hang or allocate what
//! the input merely claims. Shared by the cargo-fuzz targets and, over the committed corpus,
//! by a stable regression test (`crates/btf-cli/tests/fuzz_corpus.rs` includes this file).

use std::path::{Path, PathBuf};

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
        // What parses must decode to finite values wherever it is asked.
        let texels = (d.width * d.height) as usize;
        if texels > 0 && !d.views.is_empty() && !d.lights.is_empty() {
            let _ = d.decode_rgb(0, 0, texels - 1);
        }
    }
}

/// The merged material reader and loader.
pub fn material(data: &[u8]) {
    let path = scratch("m.material", data);
    if let Ok(mut f) = btf_merge::MaterialFile::open(&path) {
        let _ = f.load(&btf_merge::Subset::default());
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
        let path = scratch("s.toml", data);
        let _ = btf_render::scene::Scene::load(&path);
    }
}

/// EXR input through our loader.
pub fn exr(data: &[u8]) {
    let path = scratch("i.exr", data);
    let _ = btf_capture::read_rgb(&path);
}
