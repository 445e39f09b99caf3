//! Brushing is continuous (`btf render --continuity`) and follows the truth (`--truth`): the
//! cushion and the circle, zigzag and crossing strokes of `velvet-strokes.toml` on the shared
//! 16 x 16 material at 320 x 240, their lights made directional (the studio map is the
//! build's; the sphere is left out: lit from two directions its unlit side's terminator is a
//! step of its own). The bounds lie between the figures measured here before (polyline
//! strokes, the nearest state, the turn about uv (0.5, 0.5)) and after (in the comments); the
//! figures at the build's size are in the README.

use crate::common::{bench_value, btf, root, shared_material, text};
use std::path::Path;

/// A default scene pointed at the shared material, at 320 x 240, lit by two directional
/// lights where it had the studio map.
fn scene(dir: &Path, name: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(root().join("configs/scenes").join(format!("{name}.toml")))
        .unwrap();
    let mut out = String::new();
    let mut skip = false;
    for line in text.lines() {
        if line.starts_with("material =") {
            out += &format!("material = {:?}\n", shared_material().material);
        } else if line.starts_with("resolution =") {
            out += "resolution = [320, 240]\n";
        } else if line == "kind = \"environment\"" {
            // The `[[lights]]` line is already out: a directional light instead, and a second.
            out += "kind = \"directional\"\ndirection = [-0.4, -0.6, 1.0]\nirradiance = [1.0, 1.0, 1.0]\n\n\
                    [[lights]]\nkind = \"directional\"\ndirection = [0.0, 1.0, 0.5]\nirradiance = [0.8, 0.8, 0.8]\n";
            skip = true;
        } else if skip && (line.starts_with("path =") || line.starts_with("count =")) {
            continue;
        } else {
            skip = false;
            out += line;
            out.push('\n');
        }
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, out).unwrap();
    path
}

fn value(out: &std::process::Output, key: &str) -> f64 {
    bench_value(out, key).parse().unwrap()
}

#[test]
fn brushed_renders_are_continuous_and_follow_the_field_truth() {
    let dir = tempfile::tempdir().unwrap();
    let config = shared_material().dir.join("velvet.toml");
    // (scene, largest 99.9th-percentile ratio, largest max ratio). Measured before and after:
    // cushion 3.36 -> 2.68 and 2.50 -> 2.37; strokes 8.57 -> 4.87 and 5.94 -> 2.90.
    for (name, p999, max) in [("velvet-cushion", 3.0, 2.45), ("velvet-strokes", 6.0, 4.0)] {
        let s = scene(dir.path(), name);
        let png = dir.path().join(format!("{name}.png"));
        let mut args = vec![
            "render",
            s.to_str().unwrap(),
            "--backend",
            "cpu",
            "--continuity",
            "--out",
            png.to_str().unwrap(),
        ];
        if name == "velvet-strokes" {
            args.extend(["--truth", config.to_str().unwrap()]);
        }
        let out = btf(&args);
        assert!(out.status.success(), "{name}: {}", text(&out));
        let (a, b) = (
            value(&out, "continuity_p999_ratio"),
            value(&out, "continuity_max_ratio"),
        );
        let (fa, fb) = (
            value(&out, "continuity_floor_p999_ratio"),
            value(&out, "continuity_floor_max_ratio"),
        );
        eprintln!(
            "{name}: continuity 99.9th percentile {a:.3}x, largest {b:.3}x; floor {fa:.3}x, {fb:.3}x"
        );
        assert!(a < p999 && b < max, "{name}: {}", text(&out));
        if name == "velvet-strokes" {
            let (on, off) = (
                value(&out, "rel_rmse_vs_truth_on"),
                value(&out, "rel_rmse_vs_truth_off"),
            );
            eprintln!("{name}: against the field truth on the strokes {on:.4}, off {off:.4}");
            // Measured 0.183 on, 0.233 off (0.78x); the aim is 1.25x.
            assert!(on < 1.25 * off, "{name}: {}", text(&out));
            assert!(dir.path().join(format!("{name}-truth.png")).exists());
        }
    }
}
