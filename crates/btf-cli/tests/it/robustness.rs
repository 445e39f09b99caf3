//! The extreme-case materials through the whole build (docs/robustness.md): dead pixels
//! (NaN, +Inf), saturation, noise, near-black regions and fine variation
//! (`velvet-extreme`), and a nearly rank-1 material (`velvet-constant`) asked for far more
//! components than it has (exact rank deficiency is tested on the SVD itself, in
//! crates/btf-compress/tests/stability.rs). No output may hold a non-finite value; the report counts what was masked.

use crate::common;

use crate::common::{Edit, btf, root, text};
use std::path::Path;

/// Builds a config at one turntable step without the sweep; returns the output folder.
fn build(dir: &Path, config: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(root().join("configs/materials").join(config))
        .unwrap()
        .edit("turntable_steps = 4", "turntable_steps = 1")
        + "\n[build]\nsweep = []\n";
    let cfg = dir.join(config);
    std::fs::write(&cfg, text).unwrap();
    let out = dir.join("out");
    let o = btf(&[
        "build",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", common::text(&o));
    out
}

fn stores_are_finite(out: &Path, states: &[&str]) {
    for s in states {
        let store = btf_resample::StoreReader::open(&out.join(format!("{s}.resampled"))).unwrap();
        let n = store.header().values_per_texel();
        let mut buf = vec![0f32; n];
        for t in 0..store.header().n_texels() {
            store.read_texels(t, &mut buf).unwrap();
            assert!(buf.iter().all(|v| v.is_finite()), "{s}: texel {t}");
        }
        // The DFMF file parses (its reader refuses any non-finite value).
        let bytes = std::fs::read(out.join(format!("{s}.btf"))).unwrap();
        btf_core::dfmf::Dfmf::parse(&bytes).unwrap();
    }
}

#[test]
fn the_extreme_material_builds_with_nothing_non_finite_and_counts_what_it_masked() {
    let dir = tempfile::tempdir().unwrap();
    let out = build(dir.path(), "velvet-extreme.toml");
    let states = ["upright", "along", "against"];
    stores_are_finite(&out, &states);
    // The material loads (its loader scans every factor for NaN and infinity).
    btf_merge::MaterialFile::open(&out.join("velvet-extreme.material"))
        .unwrap()
        .load(&btf_merge::Subset::default())
        .unwrap();
    // The renders succeeded (btf render refuses a non-finite frame) and exist.
    for p in ["render-initial", "render-along", "render-across"] {
        assert!(out.join(format!("previews/{p}.png")).is_file(), "{p}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for s in json["states"].as_array().unwrap() {
        let c = &s["coverage"];
        assert!(c["masked_non_finite"].as_u64().unwrap() > 0, "{c}");
        assert!(c["masked_saturated"].as_u64().unwrap() > 0, "{c}");
        for e in [
            "resample_rel_rmse_vs_truth",
            "dfmf_rel_rmse_vs_resampled",
            "dfmf_rel_rmse_vs_truth",
        ] {
            assert!(s[e].as_f64().unwrap().is_finite(), "{e}: {s}");
        }
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("NaN/Inf") && report.contains("saturated"));
}

#[test]
fn a_nearly_rank_one_material_compresses_finitely_with_a_steep_decay() {
    let dir = tempfile::tempdir().unwrap();
    let out = build(dir.path(), "velvet-constant.toml");
    stores_are_finite(&out, &["upright", "along", "against"]);
    let bytes = std::fs::read(out.join("along.btf")).unwrap();
    let d = btf_core::dfmf::Dfmf::parse(&bytes).unwrap();
    // Every texel alike in the model; the sparse capture and the sample's edge make the
    // resampled texels differ a little, so the singular values fall by orders of magnitude
    // after the first few (measured: 11736, 320, 56, 20, 16, 8.3, ...).
    let s = &d.channels[0].s;
    eprintln!("Y singular values: {:?}", &s[..8.min(s.len())]);
    assert!(s[5] < 1e-2 * s[0], "{s:?}");
    let o = btf(&[
        "info",
        out.join("velvet-constant.material").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

/// Untrusted sizes: files from the regression corpus that claim 60000 x 60000 texels with no
/// components (so no data bytes betray them) are refused by every command that reads them,
/// with the field named, instead of aborting on the allocation; nothing is written.
#[test]
fn files_claiming_huge_textures_without_data_are_refused_by_every_reader() {
    let dir = tempfile::tempdir().unwrap();
    let reg = root().join("fuzz/regressions");
    let dfmfs = [
        reg.join("dfmf/k0-60000x60000.btf"),
        reg.join("dfmf/k0-65536x65536-overflows-u32.btf"),
    ];
    let material = reg.join("material/k0-60000x60000.material");
    let exr = dir.path().join("decoded.exr");
    let imported = dir.path().join("imported.material");
    for file in dfmfs.iter().chain([&material]) {
        let f = file.to_str().unwrap();
        let runs: Vec<Vec<&str>> = vec![
            vec!["info", f],
            vec![
                "decode",
                f,
                "--view",
                "0,0",
                "--light",
                "0,0",
                "--out",
                exr.to_str().unwrap(),
            ],
            vec!["import-ubo", f, "--out", imported.to_str().unwrap()],
        ];
        for args in runs {
            if args[0] == "import-ubo" && file == &material {
                continue;
            }
            let out = btf(&args);
            let t = text(&out);
            assert_eq!(out.status.code(), Some(1), "{args:?}: {t}");
            assert!(
                t.contains("width x height") && t.contains("texels"),
                "{args:?}: {t}"
            );
        }
    }
    assert!(!exr.exists() && !imported.exists());
}
