//! Colour editing end to end: `btf recolour` (measure, write, refuse), the scene's recolour
//! field, materials written before recolouring, and a small re-dyed check
//! (`btf redye` + `btf recolour-check`, what `cargo xtask bench recolour` runs at scale).

use crate::common::*;
use btf_merge::format::{self, MaterialFile};
use btf_merge::{Header, Subset};
use btf_render::Prepared;
use std::path::Path;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The measured dye albedo `btf recolour MATERIAL` prints: (hex, linear).
fn measured(material: &Path) -> (String, [f64; 3]) {
    let out = btf(&["recolour", s(material)]);
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    let line = t
        .lines()
        .find(|l| l.starts_with("measured dye albedo #"))
        .unwrap_or_else(|| panic!("{t}"));
    let hex = line["measured dye albedo ".len()..][..7].to_string();
    let inside = &line[line.find("(linear ").unwrap() + 8..];
    let inside = &inside[..inside.find(')').unwrap()];
    let v: Vec<f64> = inside.split(", ").map(|x| x.parse().unwrap()).collect();
    (hex, [v[0], v[1], v[2]])
}

/// A scene of `material` on a plane with one stroke, plus `extra` at the end.
fn scene(dir: &Path, material: &Path, name: &str, extra: &str) -> std::path::PathBuf {
    let text = format!(
        "material = \"{}\"\nresolution = [96, 72]\ndirection_resolution = [64, 64]\n\
         [mesh]\nkind = \"plane\"\nsize = 2.0\n[camera]\nposition = [0.3, -2.0, 2.0]\n\
         target = [0.0, 0.0, 0.0]\nfov_deg = 45.0\n[[lights]]\nkind = \"directional\"\n\
         direction = [-0.4, -0.6, 1.0]\n[[strokes]]\npoints = [[0.1, 0.4], [0.9, 0.6]]\n\
         radius = 0.2\n{extra}",
        material.display()
    );
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn render(scene: &Path) -> Vec<[f32; 3]> {
    Prepared::load(scene, true, false)
        .unwrap()
        .render_cpu()
        .pixels
}

fn rel_diff(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let (mut e, mut n) = (0.0f64, 0.0f64);
    for (p, q) in a.iter().zip(b) {
        for c in 0..3 {
            e += (p[c] as f64 - q[c] as f64).powi(2);
            n += (q[c] as f64).powi(2);
        }
    }
    (e / n.max(1e-30)).sqrt()
}

#[test]
fn recolour_measures_writes_a_recoloured_material_and_refuses_what_it_cannot_reach() {
    let shared = shared_material();
    let m = &shared.material;
    let dir = tempfile::tempdir().unwrap();
    let info = text(&btf(&["info", s(m)]));
    assert!(
        info.contains("dye (for recolouring): measured albedo #"),
        "{info}"
    );
    let (hex, linear) = measured(m);
    assert!(linear.iter().all(|&c| c > 0.0 && c < 1.0), "{linear:?}");

    // The measured colour gives the material back, byte for byte.
    let same = dir.path().join("same.material");
    let out = btf(&["recolour", s(m), "--to", &hex, "--out", s(&same)]);
    let t = text(&out);
    assert!(
        out.status.success() && t.contains("written unchanged"),
        "{t}"
    );
    assert_eq!(std::fs::read(&same).unwrap(), std::fs::read(m).unwrap());

    // Navy: stored as an edit, applied by the renderer, reported by info.
    let navy = dir.path().join("navy.material");
    let out = btf(&["recolour", s(m), "--to", "#1f2a44", "--out", s(&navy)]);
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(t.contains("dye albedo #1f2a44"), "{t}");
    let info = text(&btf(&["info", s(&navy)]));
    assert!(info.contains("recoloured to #1f2a44"), "{info}");
    let red = render(&scene(dir.path(), m, "red.toml", ""));
    let blue = render(&scene(dir.path(), &navy, "navy.toml", ""));
    assert!(rel_diff(&blue, &red) > 0.05, "the recolour changed nothing");
    // Navy is bluer than red: the mean blue over red rises.
    let ratio = |img: &[[f32; 3]]| {
        img.iter().map(|p| p[2] as f64).sum::<f64>() / img.iter().map(|p| p[0] as f64).sum::<f64>()
    };
    assert!(
        ratio(&blue) > 2.0 * ratio(&red),
        "{} {}",
        ratio(&blue),
        ratio(&red)
    );

    // A scene field does what the file does, without a file.
    let field = render(&scene(
        dir.path(),
        m,
        "field.toml",
        "[recolour]\nto = \"#1f2a44\"\n",
    ));
    assert!(
        rel_diff(&field, &blue) < 1e-6,
        "{}",
        rel_diff(&field, &blue)
    );
    // Only where brushed: the unbrushed corner keeps its colour.
    let brushed = render(&scene(
        dir.path(),
        m,
        "brushed.toml",
        "[recolour]\nto = \"#1f2a44\"\nregion = \"brushed\"\n",
    ));
    assert!(rel_diff(&brushed, &red) > 0.01);
    assert!(
        rel_diff(&brushed[..96], &red[..96]) < 1e-6,
        "the top row is unbrushed"
    );

    // A mask image: the left half recoloured.
    let mask = dir.path().join("mask.png");
    let img = image::GrayImage::from_fn(16, 16, |x, _| image::Luma([if x < 8 { 255 } else { 0 }]));
    img.save(&mask).unwrap();
    let masked = dir.path().join("masked.material");
    let out = btf(&[
        "recolour",
        s(m),
        "--to",
        "#1f2a44",
        "--mask",
        s(&mask),
        "--out",
        s(&masked),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&btf(&["info", s(&masked)])).contains("masked"));
    let half = render(&scene(dir.path(), &masked, "masked.toml", ""));
    assert!(rel_diff(&half, &red) > 0.01 && rel_diff(&half, &blue) > 0.01);

    // `btf decode` shows a material as the renderers do: with the recolour it stores, and
    // only where its mask is (the left half of the texels here).
    let decode = |material: &Path| {
        let exr = dir
            .path()
            .join(material.file_name().unwrap())
            .with_extension("exr");
        let out = btf(&[
            "decode",
            s(material),
            "--view",
            "30,0",
            "--light",
            "40,180",
            "--interpolate",
            "--out",
            s(&exr),
        ]);
        assert!(out.status.success(), "{}", text(&out));
        btf_capture::read_rgb(&exr).unwrap()
    };
    let (red_t, navy_t, half_t) = (decode(m), decode(&navy), decode(&masked));
    assert!(
        ratio(&navy_t.pixels) > 2.0 * ratio(&red_t.pixels),
        "decode shows the measured colour of a recoloured material"
    );
    let w = half_t.width;
    for (t, p) in half_t.pixels.iter().enumerate() {
        let want = if t % w < w / 2 {
            navy_t.pixels[t]
        } else {
            red_t.pixels[t]
        };
        assert_eq!(*p, want, "texel {t}: the mask is not applied");
    }

    // Refused, by name, and nothing written.
    let bad = dir.path().join("bad.material");
    for (to, says) in [
        ("#ffffff", "more than 1"),
        ("1.5,0,0", "an albedo lies in [0, 1]"),
        ("#12", "#rrggbb"),
        ("red", "#rrggbb"),
    ] {
        let out = btf(&["recolour", s(m), "--to", to, "--out", s(&bad)]);
        let t = text(&out);
        assert!(!out.status.success() && t.contains(says), "{to}: {t}");
        assert!(!t.contains("panicked"), "{t}");
        assert!(!bad.exists(), "{to}: a refused recolour wrote a file");
    }
    let bad_scene = scene(dir.path(), m, "bad.toml", "[recolour]\nto = \"#12\"\n");
    let e = Prepared::load(&bad_scene, true, false)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("recolour.to") && e.contains("bad.toml"), "{e}");
}

#[test]
fn a_material_written_before_recolouring_loads_renders_and_recolours_as_before() {
    let shared = shared_material();
    let dir = tempfile::tempdir().unwrap();
    // The shared material without its dye split: what merge wrote before.
    let mut file = MaterialFile::open(&shared.material).unwrap();
    let mut header: Header = file.header().clone();
    header.dye = None;
    let mut tensors = file.read_tensors().unwrap();
    tensors.retain(|k, _| !k.starts_with("dye."));
    let old = dir.path().join("old.material");
    format::write(&old, &header, &tensors).unwrap();
    let json = {
        let bytes = std::fs::read(&old).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        String::from_utf8(bytes[8..8 + n].to_vec()).unwrap()
    };
    assert!(
        !json.contains("dye") && !json.contains("recolour"),
        "{json}"
    );
    let loaded = MaterialFile::open(&old)
        .unwrap()
        .load(&Subset {
            dye: true,
            ..Subset::default()
        })
        .unwrap();
    assert!(loaded.dye.is_none());
    // Renders exactly as the new file does.
    let a = render(&scene(dir.path(), &old, "old.toml", ""));
    let b = render(&scene(dir.path(), &shared.material, "new.toml", ""));
    assert_eq!(a, b);
    // The dye estimated now is the stored one.
    let out = btf(&["recolour", s(&old)]);
    assert!(text(&out).contains("estimating them now"), "{}", text(&out));
    assert_eq!(measured(&old), measured(&shared.material));
    let field = "[recolour]\nto = \"#1f2a44\"\n";
    let a = render(&scene(dir.path(), &old, "old-navy.toml", field));
    let b = render(&scene(dir.path(), &shared.material, "new-navy.toml", field));
    assert_eq!(a, b);
}

#[test]
fn the_recoloured_material_comes_close_to_the_same_pile_re_dyed() {
    let shared = shared_material();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("olive.toml");
    let out = btf(&[
        "redye",
        s(&shared.dir.join("velvet.toml")),
        "--fibre-albedo",
        "0.25,0.25,0.04",
        "--out",
        s(&config),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    // The same pile re-dyed through the same stages as the shared material.
    let cap = dir.path().join("capture");
    let run = |args: &[&str]| {
        let out = btf(args);
        assert!(out.status.success(), "btf {args:?}\n{}", text(&out));
        text(&out)
    };
    run(&["synth", s(&config), "--out", s(&cap)]);
    for state in ["upright", "along", "against"] {
        let store = dir.path().join(format!("{state}.resampled"));
        let manifest = cap.join(state).join("manifest.toml");
        // The check measures its own errors: the stages' own against the truth over a few texels.
        let few = ["--error-texels", "16"];
        run(&[&["resample", s(&manifest), "--out", s(&store)], &few[..]].concat());
        let dfmf = dir.path().join(format!("{state}.btf"));
        run(&[&["compress", s(&store), "--out", s(&dfmf)], &few[..]].concat());
    }
    let olive = dir.path().join("olive.material");
    run(&[
        "merge",
        s(&config),
        "--inputs",
        s(dir.path()),
        "--out",
        s(&olive),
    ]);
    let t = run(&[
        "recolour-check",
        s(&shared.material),
        s(&olive),
        "--captures",
        s(&cap),
        "--error-texels",
        "64",
    ]);
    let fields = {
        let line = t
            .lines()
            .find(|l| l.starts_with("bench: stage=recolour-check"))
            .unwrap();
        let map: std::collections::BTreeMap<&str, f64> = line
            .split_whitespace()
            .filter_map(|kv| kv.split_once('='))
            .filter_map(|(k, v)| v.parse().ok().map(|v| (k, v)))
            .collect();
        map
    };
    eprintln!("{t}");
    for state in ["upright", "along", "against"] {
        let get = |what: &str| fields[format!("{state}_{what}").as_str()];
        // Within the aim of the bench (1.5 x the re-dyed material's own error)...
        assert!(get("ratio") <= 1.5, "{state}: ratio {}", get("ratio"));
        // ...and better than the naive recolour.
        assert!(
            get("recoloured") < get("naive"),
            "{state}: recoloured {} naive {}",
            get("recoloured"),
            get("naive")
        );
    }
}
