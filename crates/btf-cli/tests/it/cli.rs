//! The `btf` binary end to end: the default synthetic capture as the README's main job
//! writes it, `info` and `check` on good and broken captures, and clear errors for broken
//! configs.

use btf_capture::{Manifest, read_rgb, validate_images};
use btf_synth::{MaterialConfig, Plan};
use std::process::Command;

use crate::common::{Edit, btf, root, synth, text};

/// The default config with its capture shrunk (1 state, 1 rotation, 8 x 8 pixels) so that
/// error tests run in a second.
fn tiny(default: String) -> String {
    default
        .edit("turntable_steps = 4", "turntable_steps = 1")
        .edit("image_size = [48, 48]", "image_size = [8, 8]")
}

#[test]
fn default_capture_is_complete_finite_and_matches_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let config_path = root().join("configs/materials/velvet-default.toml");
    let out = btf(&[
        "synth",
        config_path.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let config = MaterialConfig::load(&config_path).unwrap();
    let plan = Plan::new(&config, &config_path).unwrap();
    let n_rot = plan.angles_deg.len();
    assert_eq!(n_rot, 4);
    let mut expected_lines = String::new();
    for (state_idx, state) in config.synthetic.states.iter().enumerate() {
        let manifest = Manifest::load(&dir.path().join(&state.name).join("manifest.toml")).unwrap();
        assert_eq!(manifest.n_images(), 11 * 198 * n_rot);
        let refs = manifest.image_refs();
        assert!(refs.iter().all(|r| r.path.is_file()));
        let report = validate_images(&manifest, || {});
        assert!(
            report.problems.is_empty() && report.n_negative == 0,
            "{report}"
        );
        assert!(report.max_value > 0.0);
        // Sampled images against the noiseless render, to half precision.
        for r in refs.iter().step_by(997) {
            let image = read_rgb(&r.path).unwrap();
            let want = plan.render_image(
                state_idx,
                r.rotation as usize,
                r.camera as usize,
                r.led as usize,
            );
            for (k, (got, want)) in image.pixels.iter().zip(&want.pixels).enumerate() {
                for c in 0..3 {
                    let tol = 1e-3 * want[c].abs() + 1e-7;
                    assert!(
                        (got[c] - want[c]).abs() <= tol,
                        "{} pixel {k}: {got:?} vs {want:?}",
                        r.path.display()
                    );
                }
                if k % 331 == 0 {
                    let (x, y) = (k % image.width, k / image.width);
                    expected_lines += &format!(
                        "{} {x} {y} {} {} {}\n",
                        r.path.display(),
                        want[0],
                        want[1],
                        want[2]
                    );
                }
            }
        }
    }
    // The reference OpenEXR library reads the same values (see scripts/check_exr.py).
    if std::env::var_os("BTF_CHECK_OPENEXR").is_some() {
        let expected = dir.path().join("expected.txt");
        std::fs::write(&expected, expected_lines).unwrap();
        let script = root().join("scripts/check_exr.py");
        let out = Command::new("python3")
            .arg(&script)
            .arg(&expected)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "independent OpenEXR check failed:\n{}",
            text(&out)
        );
        println!("{}", text(&out));
    }
}

#[test]
fn output_into_a_closed_pipe_ends_quietly_as_sigpipe_would() {
    // `btf info ... | head -1`: the reader goes away after its first line.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_btf"))
        .args([
            "info",
            root()
                .join("configs/materials/velvet-default.toml")
                .to_str()
                .unwrap(),
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("panicked"),
        "a closed pipe is not a bug: {stderr}"
    );
    // Either it wrote everything before the pipe closed, or it ended as SIGPIPE would.
    assert!(
        out.status.success() || out.status.code() == Some(141),
        "{:?}: {stderr}",
        out.status
    );
}

#[test]
fn info_describes_manifests_configs_devices_and_images() {
    let out = btf(&[
        "info",
        root()
            .join("testdata/lab-example/manifest.toml")
            .to_str()
            .unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert!(
        t.contains("state 'brushed-along'")
            && t.contains("images:      12")
            && t.contains("lab-mini"),
        "{t}"
    );
    let out = btf(&[
        "info",
        root()
            .join("configs/materials/velvet-default.toml")
            .to_str()
            .unwrap(),
    ]);
    assert!(text(&out).contains("state 'against'"), "{}", text(&out));
    let out = btf(&[
        "info",
        root().join("configs/devices/dome2.toml").to_str().unwrap(),
    ]);
    assert!(
        text(&out).contains("11 cameras, 198 LEDs"),
        "{}",
        text(&out)
    );
}

#[test]
fn check_reports_every_broken_image_in_one_pass() {
    let out = btf(&[
        "check",
        root()
            .join("testdata/lab-example/manifest.toml")
            .to_str()
            .unwrap(),
    ]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("missing:      12") && t.contains("r1_side_led2.exr"),
        "{t}"
    );

    let dir = tempfile::tempdir().unwrap();
    let manifest = synth(dir.path(), "along", tiny);
    let cap = manifest.parent().unwrap().parent().unwrap().to_owned();
    let img = |cam: u32, led: u32| cap.join(format!("along/rot00/cam{cam:02}/led{led:03}.exr"));
    std::fs::remove_file(img(0, 5)).unwrap();
    std::fs::write(img(1, 6), b"not an exr").unwrap();
    let mut wrong = btf_capture::RgbImage::new(9, 8);
    wrong.pixels[0] = [1.0; 3];
    btf_capture::write_rgb(
        &img(2, 7),
        &wrong,
        btf_capture::PixelType::Half,
        btf_capture::ExrCompression::Zip,
    )
    .unwrap();
    let mut dead = btf_capture::RgbImage::new(8, 8);
    dead.pixels[3] = [f32::NAN, 0.0, f32::INFINITY];
    btf_capture::write_rgb(
        &img(3, 8),
        &dead,
        btf_capture::PixelType::Float,
        btf_capture::ExrCompression::Piz,
    )
    .unwrap();
    let out = btf(&["check", cap.join("along/manifest.toml").to_str().unwrap()]);
    assert!(!out.status.success());
    let t = text(&out);
    for needle in [
        "missing:      1",
        "unreadable:   1",
        "wrong size:   1",
        "non-finite:   2 values in 1 images",
        "cam00/led005.exr' (rotation 0, camera 0, led 5): missing",
        "cam01/led006.exr",
        "is 9x8, the manifest says 8x8",
    ] {
        assert!(t.contains(needle), "expected {needle:?} in:\n{t}");
    }
}

#[test]
fn broken_configs_give_one_clear_error_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let good = tiny(
        std::fs::read_to_string(root().join("configs/materials/velvet-default.toml")).unwrap(),
    );
    let cases = [
        (
            good.edit("fibre_roughness = 0.3", "fibre_roughness = 0.0"),
            "synthetic.material.fibre_roughness",
        ),
        (
            good.edit("lean_deg = 60.0", "lean_deg = 95.0"),
            "synthetic.states[1].lean_deg",
        ),
        (
            good.edit("device = \"dome2\"", "device = \"dome9\""),
            "unknown device 'dome9'",
        ),
        (good.edit("supersampling = 2\n", ""), "supersampling"),
        (
            good.edit("[synthetic.sample]", "[synthetic.sample]\ncolour = 1"),
            "colour",
        ),
    ];
    for (i, (text_in, needle)) in cases.iter().enumerate() {
        let path = dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&path, text_in).unwrap();
        let out = btf(&[
            "synth",
            path.to_str().unwrap(),
            "--out",
            dir.path().join("o").to_str().unwrap(),
        ]);
        assert!(!out.status.success());
        let t = text(&out);
        assert!(
            t.contains(needle) && t.contains(&format!("bad{i}.toml")),
            "case {i}: expected {needle:?} in:\n{t}"
        );
        assert!(!t.contains("panicked"), "{t}");
    }
    let out = btf(&["synth", "/nonexistent.toml", "--out", "/tmp/x"]);
    assert!(!out.status.success() && text(&out).contains("/nonexistent.toml"));
}
