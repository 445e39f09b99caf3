//! Every stage's output on a small fixed input is pinned next to the stage's
//! `ALGORITHM_VERSION`, which `build-material` puts in its cache keys: a code change that
//! changes a stage's output fails here until its version is bumped (and the fingerprint
//! updated), so a build never reuses outputs that the new code would not produce.
//!
//! When this fails after an intended change: bump `ALGORITHM_VERSION` in the stage's crate
//! and paste the printed fingerprint into `PINNED` below, in the same commit.

use crate::common::{Edit, btf, root, text};
use std::path::Path;

/// (stage, the version the fingerprint belongs to, fingerprint).
const PINNED: [(&str, u32, &str); 5] = [
    // Version 2: each state's config copy beside its manifest, its noise seeded by its
    // name (this input is noise-free: the same images).
    ("synth", 2, "278610462ae1ba1a"),
    // Version 5: the reciprocal estimate left out at target views the measured views closely
    // surround (`interpolate::RECIPROCAL_VIEW_PROXY`); a footprint at the sample's edge keeps
    // its pixels that see only the sample.
    ("resample", 5, "7fbff8060a57bff0"),
    (
        "compress",
        // Its input is resample's output: resample 2 (area texels, the fit prior), 3 (a
        // shorter fit, small footprints supersampled), 4 (the prior per view ring) and 5
        // (the footprint at the sample's edge) changed it. Version 2: the same factors on
        // any number of threads (last bits, not this figure).
        2,
        "1.7570e6/-3.1643e6,7.5254e2/-6.0991e4,5.9333e4/5.4159e5",
    ),
    ("merge", 2, "e2af7f486cdc2d5f"),
    // Version 2: continuous brushing (the fixed input has no stroke that turns: same image).
    ("render", 2, "6e8e0b203d3ffc02"),
];

fn current(stage: &str) -> u32 {
    match stage {
        "synth" => btf_synth::ALGORITHM_VERSION,
        "resample" => btf_resample::ALGORITHM_VERSION,
        "compress" => btf_compress::ALGORITHM_VERSION,
        "merge" => btf_merge::ALGORITHM_VERSION,
        "render" => btf_render::ALGORITHM_VERSION,
        other => unreachable!("{other}"),
    }
}

/// 64-bit FNV-1a of bytes, as hex.
fn fnv(bytes: impl IntoIterator<Item = u8>) -> String {
    let h = bytes.into_iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    });
    format!("{h:016x}")
}

fn run(args: &[&str]) {
    let out = btf(args);
    assert!(out.status.success(), "{args:?}: {}", text(&out));
}

/// The fingerprint of every pixel of every image of a capture, in image order.
fn capture_fingerprint(manifest: &Path) -> String {
    let m = btf_capture::Manifest::load(manifest).unwrap();
    let mut bytes = Vec::new();
    for r in m.image_refs() {
        let image = btf_capture::read_rgb(&r.path).unwrap();
        bytes.extend(image.pixels.iter().flatten().flat_map(|v| v.to_le_bytes()));
    }
    fnv(bytes)
}

/// Compression runs its products on several threads, so its last bits may differ from one
/// machine to the next: its fingerprint is the reconstruction of each channel (which, unlike
/// the factors, has no sign ambiguity) rounded to 5 significant digits.
fn dfmf_fingerprint(path: &Path) -> String {
    let d = btf_core::dfmf::Dfmf::parse(&std::fs::read(path).unwrap()).unwrap();
    let mut sums = Vec::new();
    for c in &d.channels {
        let (mut sq, mut weighted) = (0.0f64, 0.0f64);
        for r in 0..c.rows {
            for t in 0..c.cols {
                let v: f64 = (0..c.k)
                    .map(|k| c.u[r * c.k + k] as f64 * c.sxv[t * c.k + k] as f64)
                    .sum();
                sq += v * v;
                weighted += v * ((r * 7 + t * 13) % 17) as f64;
            }
        }
        sums.push(format!("{sq:.4e}/{weighted:.4e}"));
    }
    sums.join(",")
}

#[test]
fn each_stage_output_on_a_fixed_input_matches_the_fingerprint_pinned_with_its_version() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).display().to_string();
    // The default material, 2 x 2 texels, one turntable step, 8 x 8-pixel images.
    let config = std::fs::read_to_string(root().join("configs/materials/velvet-default.toml"))
        .unwrap()
        .edit("resolution = [64, 64]", "resolution = [2, 2]")
        .edit("turntable_steps = 4", "turntable_steps = 1")
        .edit("image_size = [48, 48]", "image_size = [8, 8]");
    std::fs::write(dir.path().join("m.toml"), config).unwrap();
    run(&[
        "synth",
        &d("m.toml"),
        "--out",
        &d("cap"),
        "--state",
        "along",
    ]);
    let manifest = dir.path().join("cap/along/manifest.toml");
    run(&[
        "resample",
        manifest.to_str().unwrap(),
        "--out",
        &d("along.resampled"),
    ]);
    let store = btf_resample::StoreReader::open(&dir.path().join("along.resampled")).unwrap();
    let mut values = vec![0.0f32; store.header().values_per_texel() * 4];
    store.read_texels(0, &mut values).unwrap();
    run(&[
        "compress",
        &d("along.resampled"),
        "--out",
        &d("along.btf"),
        "--components",
        "3,2,2",
        "--seed",
        "1",
        "--verify",
        "full",
    ]);
    // Merge and render from a fixed DFMF file, so their fingerprints are exact.
    let tiny = root().join("fuzz/corpus/dfmf/tiny.btf");
    run(&[
        "import-ubo",
        tiny.to_str().unwrap(),
        "--out",
        &d("tiny.material"),
    ]);
    let mut material = btf_merge::MaterialFile::open(&dir.path().join("tiny.material")).unwrap();
    let loaded = material
        .load(&btf_merge::Subset {
            dye: true,
            ..btf_merge::Subset::default()
        })
        .unwrap();
    let mut merged = Vec::new();
    for s in &loaded.states {
        for c in &s.channels {
            merged.extend_from_slice(&c.textures);
            merged.extend_from_slice(&c.abrdfs);
            merged.extend(c.singular_values.iter().flat_map(|v| v.to_le_bytes()));
        }
    }
    // The dye split merge writes for recolouring (merge version 2).
    let dye = loaded.dye.as_ref().expect("merge writes the dye split");
    merged.extend(dye.chroma.iter().flatten().flat_map(|v| v.to_le_bytes()));
    merged.extend(dye.albedo.iter().flatten().flat_map(|v| v.to_le_bytes()));
    let scene = std::fs::read_to_string(root().join("configs/scenes/velvet-plane.toml"))
        .unwrap()
        .replace(
            "material = \"../../out/velvet-default/velvet-default.material\"",
            &format!("material = {:?}", d("tiny.material")),
        )
        .edit("resolution = [1024, 768]", "resolution = [32, 24]")
        .replace(
            "direction_resolution = [256, 256]",
            "direction_resolution = [16, 16]",
        );
    std::fs::write(dir.path().join("scene.toml"), scene).unwrap();
    run(&[
        "render",
        &d("scene.toml"),
        "--out",
        &d("render.exr"),
        "--backend",
        "cpu",
    ]);
    let render = btf_capture::read_rgb(&dir.path().join("render.exr")).unwrap();

    let got = [
        ("synth", capture_fingerprint(&manifest)),
        ("resample", fnv(values.iter().flat_map(|v| v.to_le_bytes()))),
        ("compress", dfmf_fingerprint(&dir.path().join("along.btf"))),
        ("merge", fnv(merged)),
        (
            "render",
            fnv(render.pixels.iter().flatten().flat_map(|v| v.to_le_bytes())),
        ),
    ];
    let mut stale = Vec::new();
    for ((stage, version, pinned), (_, fingerprint)) in PINNED.iter().zip(&got) {
        println!(
            "{stage}: version {} fingerprint {fingerprint}",
            current(stage)
        );
        if current(stage) != *version || fingerprint != pinned {
            stale.push(format!(
                "{stage}: the code is version {} and gives {fingerprint}; pinned: version {version}, {pinned}",
                current(stage)
            ));
        }
    }
    assert!(
        stale.is_empty(),
        "a stage's output or version changed without the other (bump the crate's \
         ALGORITHM_VERSION when its output changes, and pin the new fingerprint here):\n{}",
        stale.join("\n")
    );
}
