//! `btf view` opens a window (under Xvfb here), runs its event loop, presents frames and
//! writes the last one; it must match `btf render` of the same scene on the same device.
//! `BTF_SKIP_VIEWER=1` (or `BTF_SKIP_GPU=1`) skips it where no X server or driver exists.

use crate::common::{btf, text};
use std::process::Command;

#[test]
fn the_viewer_presents_frames_that_match_the_headless_render() {
    let xvfb = || {
        Command::new("xvfb-run")
            .arg("--help")
            .output()
            .map(|_| ())
            .map_err(|e| format!("xvfb-run does not run: {e}"))
    };
    if btf_render::gpu::skip_gpu_test()
        || btf_core::gate::skip_unless(
            "an X server (apt-get install xvfb xauth)",
            "BTF_SKIP_VIEWER",
            xvfb,
        )
    {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let material = btf_render::testing::write_material_with(
        dir.path(),
        "none",
        &[("along", 0.0), ("against", 180.0)],
        8,
        8,
        [3, 1, 1],
        btf_render::testing::Options::default(),
    );
    let scene = dir.path().join("scene.toml");
    std::fs::write(
        &scene,
        format!(
            "material = \"{}\"\nresolution = [128, 96]\nexposure = 2.0\n[mesh]\nkind = \"plane\"\n\
             [camera]\nposition = [0.0, -1.5, 1.5]\n[[lights]]\nkind = \"directional\"\n\
             direction = [0.2, -0.5, 1.0]\n[[strokes]]\npoints = [[0.2, 0.5], [0.8, 0.5]]\nradius = 0.15\n",
            material.display()
        ),
    )
    .unwrap();
    let shot = dir.path().join("shot.png");
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 320x240x24"])
        .arg(env!("CARGO_BIN_EXE_btf"))
        .args([
            "view",
            scene.to_str().unwrap(),
            "--frames",
            "3",
            "--screenshot",
        ])
        .arg(&shot)
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run xvfb-run ({e}): install xvfb, or set BTF_SKIP_VIEWER=1")
        });
    assert!(out.status.success(), "{}", text(&out));
    let headless = dir.path().join("headless.png");
    let o = btf(&[
        "render",
        scene.to_str().unwrap(),
        "--backend",
        "gpu",
        "--out",
        headless.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let a = image::open(&shot).unwrap().to_rgb8();
    let b = image::open(&headless).unwrap().to_rgb8();
    assert_eq!(a.dimensions(), b.dimensions());
    let max = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap();
    assert!(max <= 1, "largest difference {max} of 255");
}
