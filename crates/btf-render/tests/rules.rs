//! The paper's rules, on the CPU reference (no GPU needed): s = 0 is exactly the initial
//! state, strokes along and against select those states, reversing a perpendicular stroke
//! changes nothing, rotating the stroke rotates the look, and extremes stay finite.

mod common;

use btf_render::shade::{Evaluator, ShadeLight, Surface};
use glam::{Vec2, Vec3};

fn light(dir: Vec3) -> Vec<ShadeLight> {
    vec![ShadeLight {
        vector: dir,
        point: false,
        rgb: Vec3::ONE,
    }]
}

fn rot_z(v: Vec3, a: f32) -> Vec3 {
    let (s, c) = a.sin_cos();
    Vec3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
}

/// The test material with `symmetry` and `brushed` states, loaded whole, prepared for the
/// CPU.
fn evaluator(symmetry: &str, brushed: &[(&str, f32)]) -> Evaluator {
    let dir = tempfile::tempdir().unwrap();
    Evaluator::new(&common::load(&common::material(
        dir.path(),
        symmetry,
        brushed,
    )))
}

/// Shades a flat sample at uv (0, 0): a vertex of the tiling grid, about which the turned
/// lookup turns (`Evaluator::taps_turned`), so the texel read there stays under any rotation.
fn at_centre(e: &Evaluator, camera: Vec3, l: Vec3, direction: [f32; 4]) -> Vec3 {
    let centre = Surface {
        position: Vec3::ZERO,
        normal: Vec3::Z,
        tangent: Vec3::X,
        uv: Vec2::ZERO,
        duv: [Vec2::ZERO; 2],
    };
    e.shade(&centre, camera, direction, &light(l))
}

#[test]
fn strength_zero_is_exactly_the_initial_state() {
    let e = evaluator("none", &[("along", 0.0), ("against", 180.0)]);
    let cam = Vec3::new(0.3, -1.0, 1.2);
    let l = Vec3::new(-0.2, 0.8, 0.6);
    let initial = e.rho(0, e.texel(Vec2::ZERO), cam.normalize(), l.normalize());
    for d in [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.3, -0.7, -2.0, 0.0],
        [1.0, 0.0, f32::NAN, 0.0],
    ] {
        assert_eq!(at_centre(&e, cam, l, d), initial, "{d:?}");
    }
    // And strength 1 is exactly the brushed state (along, unrotated).
    let along = e.rho(1, e.texel(Vec2::ZERO), cam.normalize(), l.normalize());
    assert_eq!(at_centre(&e, cam, l, [1.0, 0.0, 1.0, 0.0]), along);
    // Strength beyond 1 counts as 1; between, a blend.
    assert_eq!(at_centre(&e, cam, l, [1.0, 0.0, 7.0, 0.0]), along);
    let half = at_centre(&e, cam, l, [1.0, 0.0, 0.5, 0.0]);
    assert!((half - 0.5 * (initial + along)).length() < 1e-6 * along.length().max(1.0));
}

#[test]
fn along_selects_along_and_against_selects_against() {
    let dir = tempfile::tempdir().unwrap();
    let m = common::load(&common::material(
        dir.path(),
        "none",
        &[("along", 0.0), ("against", 180.0)],
    ));
    assert_eq!(m.header.select_state(1.0, 0.0).0, "along");
    assert_eq!(m.header.select_state(-1.0, 0.0).0, "against");
    let e = Evaluator::new(&m);
    let cam = Vec3::new(0.5, -0.3, 1.0);
    let l = Vec3::new(-0.7, 0.1, 0.5);
    let t = e.texel(Vec2::ZERO);
    let against = e.rho(2, t, cam.normalize(), l.normalize());
    assert_eq!(at_centre(&e, cam, l, [-1.0, 0.0, 1.0, 0.0]), against);
    assert_ne!(against, e.rho(1, t, cam.normalize(), l.normalize()));
}

#[test]
fn reversing_a_perpendicular_stroke_changes_nothing() {
    let e = evaluator(
        "perpendicular-reversal",
        &[("along", 0.0), ("across", 90.0)],
    );
    let cam = Vec3::new(0.4, -0.9, 1.0);
    for l in [Vec3::new(-0.4, 0.6, 0.7), Vec3::new(0.9, 0.1, 0.3)] {
        let up = at_centre(&e, cam, l, [0.0, 1.0, 1.0, 0.0]);
        let down = at_centre(&e, cam, l, [0.0, -1.0, 1.0, 0.0]);
        assert_eq!(up, down);
        assert!(up.length() > 0.0);
    }
}

#[test]
fn rotating_the_stroke_rotates_the_look() {
    // A stroke at the state's angle plus alpha looks like the state with camera and light
    // turned by -alpha about the normal. Tolerance: the lookup cell may differ where rounding
    // moves a direction across a cell boundary; allow 1 % on average over many directions.
    let e = evaluator("none", &[("along", 0.0)]);
    let (mut err, mut norm) = (0.0f32, 0.0f32);
    for (i, alpha) in [0.3f32, -0.6, 1.1].iter().enumerate() {
        for k in 0..12 {
            let cam = rot_z(Vec3::new(0.8, 0.0, 1.0), k as f32 * 0.5 + i as f32);
            let l = rot_z(Vec3::new(0.6, 0.0, 0.5), k as f32 * 1.3 + 2.0);
            let stroke = [alpha.cos(), alpha.sin(), 1.0, 0.0];
            let turned = at_centre(&e, cam, l, stroke);
            let reference = at_centre(
                &e,
                rot_z(cam, -alpha),
                rot_z(l, -alpha),
                [1.0, 0.0, 1.0, 0.0],
            );
            err += (turned - reference).length();
            norm += reference.length();
        }
    }
    assert!(err < 0.01 * norm, "{err} of {norm}");
    // And the look is anisotropic, so this says something: unrotated it differs.
    let cam = Vec3::new(0.8, 0.0, 1.0);
    let l = Vec3::new(-0.6, 0.0, 0.5);
    let a = at_centre(&e, cam, l, [1.0, 0.0, 1.0, 0.0]);
    let b = at_centre(&e, cam, l, [0.0, 1.0, 1.0, 0.0]);
    assert!((a - b).length() > 0.05 * a.length(), "{a} {b}");
}

#[test]
fn extreme_directions_and_strokes_stay_finite() {
    let e = evaluator("none", &[("along", 0.0), ("against", 180.0)]);
    let dirs = [
        Vec3::Z,                   // zenith
        Vec3::new(1.0, 0.0, 0.0),  // horizon
        Vec3::new(0.0, 1.0, 1e-7), // grazing
        Vec3::new(0.3, 0.2, -0.5), // below
    ];
    for &cam in &dirs {
        for &l in &dirs {
            for d in [
                [0.0, 0.0, 1.0, 0.0], // zero-length stroke
                [0.0, 1.0, 1.0, 0.0], // exactly between along and against
                [1e30, -1e30, 0.5, 0.0],
                [f32::NAN, 0.0, 1.0, 0.0],
                [1.0, 0.0, f32::INFINITY, 0.0],
                [1.0, 0.0, -3.0, 0.0],
            ] {
                let c = at_centre(&e, cam * 2.0, l, d);
                assert!(
                    c.is_finite() && c.min_element() >= -1e-3,
                    "{cam} {l} {d:?}: {c}"
                );
            }
            // At or below the horizon nothing is reflected. (Just above it the lookup cell's
            // weights are those of the cell centre, small but not zero: one cell of the
            // 256 x 256 table is the resolution of the fade.)
            if cam.z <= 0.0 || l.z <= 0.0 {
                let c = at_centre(&e, cam * 2.0, l, [0.0, 0.0, 0.0, 0.0]);
                assert!(c.length() < 1e-3, "{cam} {l}: {c}");
            }
        }
    }
}
