//! The GPU against the CPU reference on the same scenes, and golden images. Runs on Mesa's
//! software Vulkan driver in CI (lavapipe); `BTF_SKIP_GPU=1` skips it where no driver can be
//! installed, and says so.

mod common;

use btf_render::Prepared;
use btf_render::brush::Stroke;
use btf_render::cpu::Image;
use std::path::Path;

use common::{flip, rel_rmse, srgb8};

fn skip() -> bool {
    common::skip_gpu()
}

fn gpu_against_cpu(scene: &Path) -> (f32, f64, Image) {
    let p = Prepared::load(scene, true, true).unwrap();
    let g = p.gpu().unwrap_or_else(|e| {
        panic!("{e}\n(set BTF_SKIP_GPU=1 to skip the GPU tests where no driver can be installed)")
    });
    let gpu = g
        .frame(&p.view, &p.lights, glam::Vec3::ZERO, true)
        .unwrap()
        .unwrap();
    let cpu = p.render_cpu();
    assert!(gpu.pixels.iter().flatten().all(|v| v.is_finite()));
    (flip(&gpu, &cpu, 2.0), rel_rmse(&gpu, &cpu), gpu)
}

// Thresholds set on lavapipe (llvmpipe, LLVM 15, Mesa 22.3): the GPU's RGBA16F target rounds
// to half precision (relative 5e-4), which is what remains.
const MAX_FLIP: f32 = 0.01;
const MAX_REL_RMSE: f64 = 2e-3;

#[test]
fn gpu_matches_the_cpu_reference_idle_mid_stroke_and_with_several_lights() {
    if skip() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let m = common::material(dir.path(), "none", &[("along", 0.0), ("against", 180.0)]);
    for (what, extra) in [
        ("idle", String::new()),
        (
            "mid-stroke with soft edges",
            "[[strokes]]\npoints = [[0.1, 0.4], [0.5, 0.55], [0.9, 0.5]]\nradius = 0.2\nsoftness = 0.9\n"
                .to_string(),
        ),
        (
            "several lights and crossing strokes",
            "[[lights]]\nkind = \"point\"\nposition = [0.5, 0.8, 1.0]\nintensity = [2.0, 1.5, 1.0]\n\
             [[lights]]\nkind = \"directional\"\ndirection = [0.0, 1.0, 0.3]\nirradiance = [0.5, 0.5, 0.8]\n\
             [[strokes]]\npoints = [[0.9, 0.3], [0.1, 0.35]]\nradius = 0.15\n\
             [[strokes]]\npoints = [[0.5, 0.1], [0.5, 0.9]]\nradius = 0.1\nsoftness = 0.3\n"
                .to_string(),
        ),
    ] {
        let scene = common::scene(dir.path(), &m, &extra);
        let (f, r, _) = gpu_against_cpu(&scene);
        eprintln!("{what}: FLIP {f:.5}, relative RMSE {r:.3e}");
        assert!(f < MAX_FLIP && r < MAX_REL_RMSE, "{what}: FLIP {f}, relative RMSE {r}");
    }
    // A sphere: curved frames, grazing rims.
    let scene = common::scene(dir.path(), &m, "");
    let text = std::fs::read_to_string(&scene).unwrap().replace(
        "kind = \"plane\"\nsize = 2.0",
        "kind = \"sphere\"\nradius = 0.8",
    );
    std::fs::write(&scene, text).unwrap();
    let (f, r, _) = gpu_against_cpu(&scene);
    assert!(
        f < MAX_FLIP && r < MAX_REL_RMSE,
        "sphere: FLIP {f}, relative RMSE {r}"
    );
}

#[test]
fn only_the_changed_rectangle_is_uploaded_and_the_frame_follows_it() {
    if skip() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let m = common::material(dir.path(), "none", &[("along", 0.0), ("against", 180.0)]);
    let scene = common::scene(dir.path(), &m, "");
    let mut p = Prepared::load(&scene, true, true).unwrap();
    let g = p.gpu().unwrap();
    let before = g
        .frame(&p.view, &p.lights, glam::Vec3::ZERO, true)
        .unwrap()
        .unwrap();
    let rect = p
        .directions
        .paint(&Stroke {
            points: vec![[0.8, 0.5], [0.2, 0.5]],
            radius: 0.2,
            softness: 0.5,
        })
        .unwrap();
    assert!(rect.area() < (p.directions.width * p.directions.height) as u64 / 2);
    g.update_directions(&p.directions, rect);
    let after = g
        .frame(&p.view, &p.lights, glam::Vec3::ZERO, true)
        .unwrap()
        .unwrap();
    let cpu = p.render_cpu();
    assert!(rel_rmse(&after, &cpu) < MAX_REL_RMSE);
    assert!(rel_rmse(&before, &after) > 0.01, "the stroke must show");
    // Undo uploads the same rectangle back.
    let rect = p.directions.undo().unwrap();
    g.update_directions(&p.directions, rect);
    let undone = g
        .frame(&p.view, &p.lights, glam::Vec3::ZERO, true)
        .unwrap()
        .unwrap();
    assert_eq!(undone.pixels, before.pixels);
}

#[test]
fn golden_image_of_a_brushed_cushion() {
    if skip() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let m = common::material(dir.path(), "none", &[("along", 0.0), ("against", 180.0)]);
    let scene = common::scene(
        dir.path(),
        &m,
        "[[strokes]]\npoints = [[0.15, 0.5], [0.85, 0.5]]\nradius = 0.18\n",
    );
    let text = std::fs::read_to_string(&scene).unwrap().replace(
        "kind = \"plane\"\nsize = 2.0",
        "kind = \"cushion\"\nsize = 2.0\nheight = 0.4",
    );
    std::fs::write(&scene, text).unwrap();
    let (_, _, gpu) = gpu_against_cpu(&scene);
    let golden =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../testdata/golden/cushion-stroke.png");
    let actual = srgb8(&gpu, 2.0);
    let update = std::env::var_os("BTF_UPDATE_GOLDEN").is_some();
    if update {
        image::RgbImage::from_raw(gpu.width, gpu.height, actual.clone())
            .unwrap()
            .save(&golden)
            .unwrap();
    }
    let reference = image::open(&golden)
        .unwrap_or_else(|e| {
            panic!(
                "golden image '{}': {e}; run with BTF_UPDATE_GOLDEN=1 to create it",
                golden.display()
            )
        })
        .to_rgb8();
    let fa = nv_flip::FlipImageRgb8::with_data(gpu.width, gpu.height, reference.as_raw());
    let fb = nv_flip::FlipImageRgb8::with_data(gpu.width, gpu.height, &actual);
    let err = nv_flip::flip(fa, fb, nv_flip::DEFAULT_PIXELS_PER_DEGREE);
    let mean = nv_flip::FlipPool::from_image(&err).mean();
    // Threshold set on lavapipe (llvmpipe, LLVM 15): identical renders give 0; other drivers
    // round transcendental functions differently.
    if mean > 0.02 {
        let target = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target");
        let _ = image::RgbImage::from_raw(gpu.width, gpu.height, actual)
            .unwrap()
            .save(target.join("cushion-stroke-actual.png"));
        let _ = image::RgbImage::from_raw(
            gpu.width,
            gpu.height,
            err.apply_color_lut(&nv_flip::magma_lut()).to_vec(),
        )
        .unwrap()
        .save(target.join("cushion-stroke-difference.png"));
        panic!("golden image differs: mean FLIP {mean}; see target/cushion-stroke-*.png");
    }
}

#[test]
fn gpu_matches_the_cpu_with_real_component_counts_in_f32_and_half() {
    if skip() {
        return;
    }
    // 50/8/8: 13 Y layers with a partial last one (50 = 12 x 4 + 2), 2 U and 2 V layers;
    // 24 x 20 texels, so the mip chain has odd and unequal sizes (24x20, 12x10, 6x5, 3x2, 1x1).
    for f32 in [true, false] {
        let dir = tempfile::tempdir().unwrap();
        let options = btf_render::testing::Options {
            pattern: btf_render::testing::Pattern::Noise,
            f32,
        };
        let m = btf_render::testing::write_material_with(
            dir.path(),
            "none",
            &[("along", 0.0), ("against", 180.0)],
            24,
            20,
            [50, 8, 8],
            options,
        );
        let loaded = common::load(&m);
        let dtype = loaded.states[0].channels[0].dtype;
        assert_eq!(
            dtype == btf_merge::format::Dtype::F32,
            f32,
            "the test material's precision"
        );
        assert_eq!(loaded.states[0].channels[0].layers, 13);
        for (what, extra) in [
            ("mipmap, plain", "filter = \"mipmap\"\n"),
            (
                "mipmap, seamless",
                "filter = \"mipmap\"\ntiling = \"seamless\"\n",
            ),
            ("nearest", "filter = \"nearest\"\n"),
        ] {
            let scene = common::scene(dir.path(), &m, "");
            // Sampling settings belong before the first table; a tiled plane so that minified
            // levels are read too; a stroke so that both states are evaluated.
            let text = std::fs::read_to_string(&scene).unwrap();
            let text = format!("{extra}{text}").replace("size = 2.0", "size = 2.0\nuv_scale = 6.0")
                + "[[strokes]]\npoints = [[0.1, 0.4], [0.9, 0.6]]\nradius = 0.2\nsoftness = 0.8\n";
            std::fs::write(&scene, text).unwrap();
            let (f, r, gpu) = gpu_against_cpu(&scene);
            eprintln!("50/8/8, f32 {f32}, {what}: FLIP {f:.5}, relative RMSE {r:.3e}");
            assert!(
                f < MAX_FLIP && r < MAX_REL_RMSE,
                "f32 {f32}, {what}: FLIP {f}, relative RMSE {r}"
            );
            // The other loop order of the shader computes the same sums in the same order.
            let p = Prepared::load(&scene, true, true).unwrap();
            let mut g = p.gpu().unwrap();
            g.set_reads_once(false);
            let per_light = g
                .frame(&p.view, &p.lights, glam::Vec3::ZERO, true)
                .unwrap()
                .unwrap();
            let r2 = rel_rmse(&per_light, &gpu);
            assert!(r2 < 1e-3, "{what}: the loop orders differ by {r2}");
        }
    }
}

#[test]
fn a_recoloured_scene_renders_alike_on_the_gpu_and_the_cpu_everywhere_and_where_brushed() {
    if skip() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let m = common::material(dir.path(), "none", &[("along", 0.0), ("against", 180.0)]);
    let stroke = "[[strokes]]\npoints = [[0.1, 0.4], [0.9, 0.6]]\nradius = 0.2\nsoftness = 0.8\n";
    let plain = common::scene(dir.path(), &m, stroke);
    let before = Prepared::load(&plain, true, true).unwrap().render_cpu();
    // The material's own dye, so that any target is measured against it.
    let dye = btf_merge::recolour::DyeMap::estimate(&common::load(&m)).unwrap();
    let measured = dye.measured();
    let target = [measured[2], measured[0], measured[1]].map(|c| 0.8 * c);
    let to = format!("{},{},{}", target[0], target[1], target[2]);
    for (what, region, extra) in [
        ("everywhere", "all", ""),
        (
            "where brushed, seamless",
            "brushed",
            "tiling = \"seamless\"\n",
        ),
    ] {
        let scene = common::scene(dir.path(), &m, stroke);
        let text = std::fs::read_to_string(&scene).unwrap();
        let text = format!("{extra}{text}[recolour]\nto = \"{to}\"\nregion = \"{region}\"\n");
        std::fs::write(&scene, text).unwrap();
        let (f, r, gpu) = gpu_against_cpu(&scene);
        eprintln!("recoloured {what}: FLIP {f:.5}, relative RMSE {r:.3e}");
        assert!(
            f < MAX_FLIP && r < MAX_REL_RMSE,
            "{what}: FLIP {f}, relative RMSE {r}"
        );
        // The edit changed the picture: not a test of nothing.
        assert!(
            rel_rmse(&gpu, &before) > 0.02,
            "{what}: the recolour changed nothing"
        );
    }
}
