//! Replays the fuzz corpus (`fuzz/corpus/<target>/`, seeds and every input the fuzzer kept,
//! and `fuzz/regressions/<target>/`, every crash ever found) through the same entry points
//! the cargo-fuzz targets use, on stable: none may panic. The seeds must also be valid
//! inputs, so the fuzzer starts from files that reach deep into each reader.

#[path = "../../../../fuzz/src/lib.rs"]
mod entry;

use std::path::Path;

fn inputs(target: &str) -> Vec<Vec<u8>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    let mut out = Vec::new();
    for dir in ["corpus", "regressions"] {
        if let Ok(entries) = std::fs::read_dir(root.join(dir).join(target)) {
            for e in entries.flatten() {
                out.push(std::fs::read(e.path()).unwrap());
            }
        }
    }
    out
}

#[test]
fn every_corpus_input_is_refused_or_read_never_a_panic() {
    for (target, run) in [
        ("dfmf", entry::dfmf as fn(&[u8])),
        ("material", entry::material),
        ("manifest", entry::manifest),
        ("config", entry::config),
        ("exr", entry::exr),
        ("scene", entry::scene),
        ("height_map", entry::height_map),
        ("http_head", entry::http_head),
    ] {
        let inputs = inputs(target);
        assert!(!inputs.is_empty(), "no corpus for {target}");
        for data in inputs {
            run(&data);
            // Every prefix of a seed, too: truncation is the commonest corruption.
            for n in [
                0,
                1,
                7,
                8,
                9,
                data.len() / 3,
                data.len() / 2,
                data.len().saturating_sub(1),
            ] {
                run(&data[..n.min(data.len())]);
            }
        }
    }
}

#[test]
fn the_seeds_are_valid_inputs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus");
    let d = std::fs::read(root.join("dfmf/tiny.btf")).unwrap();
    btf_core::dfmf::Dfmf::parse(&d).unwrap();
    btf_merge::MaterialFile::open(&root.join("material/tiny.material"))
        .unwrap()
        .load(&btf_merge::Subset::default())
        .unwrap();
    btf_capture::read_rgb(&root.join("exr/tiny.exr")).unwrap();
    btf_render::scene::Scene::load(&root.join("scene/velvet-plane.toml")).unwrap();
    let map = btf_capture::HeightMapFile {
        path: "tiny.exr".into(),
        extent_mm: [30.0, 20.0],
        resolution: [64, 64],
        png_range_mm: None,
    };
    let exr = btf_capture::HeightMap::load(&map, &root.join("height_map"), [30.0, 20.0]).unwrap();
    let png = btf_capture::HeightMapFile {
        path: "tiny.png".into(),
        png_range_mm: Some([-2.0, 2.0]),
        ..map
    };
    let png = btf_capture::HeightMap::load(&png, &root.join("height_map"), [30.0, 20.0]).unwrap();
    // The same heights, to the PNG's 16 bits.
    assert!(
        exr.heights_mm
            .iter()
            .zip(&png.heights_mm)
            .all(|(a, b)| (a - b).abs() < 1e-4)
    );
    let head = std::fs::read(root.join("http_head/range.txt")).unwrap();
    assert!(entry::parses_as_http(&head));
}
