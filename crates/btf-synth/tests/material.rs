//! Properties the analytic material must have, whatever its parameters: finite and
//! non-negative everywhere (the horizon included), reciprocal, zero below the horizon,
//! rotating with the brush, and different along, against and across the fibres.

use btf_core::dir::{Spherical, rotate_z};
use btf_synth::{FibreMaterial, MaterialConfig};
use glam::DVec3;
use std::path::Path;

fn default_material() -> FibreMaterial {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/materials/velvet-default.toml");
    MaterialConfig::load(&path).unwrap().material()
}

fn dirs(step_deg: f64) -> Vec<DVec3> {
    let mut out = Vec::new();
    let mut t = 0.0;
    while t <= 90.0 + 1e-9 {
        let mut p = 0.0;
        while p < 360.0 {
            out.push(Spherical::from_degrees(t, p).to_dir());
            p += step_deg * 2.0;
        }
        t += step_deg;
    }
    out
}

#[test]
fn finite_and_non_negative_everywhere_including_the_horizon() {
    let m = default_material();
    let ds = dirs(7.5);
    for state in 0..m.states.len() {
        for pos in [[0.0, 0.0], [-9.9, 3.3], [7.1, -8.8]] {
            for &wi in &ds {
                for &wo in &ds {
                    let rho = m.rho(state, pos, wi, wo);
                    assert!(
                        rho.iter().all(|v| v.is_finite() && *v >= 0.0),
                        "{rho:?} at {wi} {wo}"
                    );
                }
            }
        }
    }
    // Both directions a hair above the horizon: still finite and bounded.
    let eps = [1e-6, 1e-12, 1e-300];
    for e in eps {
        let wi = DVec3::new(1.0, 0.0, e).normalize();
        let wo = DVec3::new(-1.0, 0.1, e).normalize();
        let rho = m.rho(1, [0.0, 0.0], wi, wo);
        assert!(
            rho.iter().all(|v| v.is_finite() && *v >= 0.0 && *v < 10.0),
            "{rho:?}"
        );
    }
}

#[test]
fn zero_at_and_below_the_horizon() {
    let m = default_material();
    let up = DVec3::new(0.2, 0.1, 0.9);
    for below in [
        DVec3::new(1.0, 0.0, 0.0),
        DVec3::new(0.3, 0.2, -0.5),
        DVec3::ZERO,
    ] {
        assert_eq!(m.rho(0, [1.0, 1.0], below, up), [0.0; 3]);
        assert_eq!(m.rho(0, [1.0, 1.0], up, below), [0.0; 3]);
    }
}

#[test]
fn brdf_is_reciprocal() {
    let m = default_material();
    let ds = dirs(15.0);
    for state in 0..m.states.len() {
        for &wi in ds.iter().filter(|d| d.z > 1e-9) {
            for &wo in ds.iter().filter(|d| d.z > 1e-9) {
                let f = m.rho(state, [2.0, -3.0], wi, wo).map(|r| r / wi.z);
                let g = m.rho(state, [2.0, -3.0], wo, wi).map(|r| r / wo.z);
                for c in 0..3 {
                    assert!(
                        (f[c] - g[c]).abs() <= 1e-12 * f[c].abs().max(1.0),
                        "{f:?} vs {g:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn rotating_the_brush_rotates_the_look() {
    let mut m = default_material();
    let along = m.states.iter().position(|s| s.name == "along").unwrap();
    let mut rotated = m.states[along].clone();
    rotated.name = "rotated".into();
    rotated.brush_angle_deg += 37.0;
    m.states.push(rotated);
    let gamma = 37f64.to_radians();
    for &wi in &dirs(15.0) {
        for &wo in &dirs(22.5) {
            let a = m.rho(along, [4.0, 1.0], wi, wo);
            let b = m.rho(
                m.states.len() - 1,
                [4.0, 1.0],
                rotate_z(wi, gamma),
                rotate_z(wo, gamma),
            );
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() <= 1e-10 * a[c].max(1e-3),
                    "{a:?} vs {b:?} at {wi} {wo}"
                );
            }
        }
    }
}

#[test]
fn along_against_and_across_look_different() {
    let m = default_material();
    let idx = |name: &str| m.states.iter().position(|s| s.name == name).unwrap();
    // Mean luminance seen from a camera at 60 deg on the +x side, light at 45 deg on -x,
    // averaged over the sample; an "across" view puts the camera on +y instead.
    let mean = |state: usize, view_phi: f64| {
        let wo = Spherical::from_degrees(60.0, view_phi).to_dir();
        let wi = Spherical::from_degrees(45.0, view_phi + 180.0).to_dir();
        let mut sum = 0.0;
        for i in 0..20 {
            for j in 0..20 {
                let pos = [i as f64 - 9.5, j as f64 - 9.5];
                let rho = m.rho(state, pos, wi, wo);
                sum += 0.299 * rho[0] + 0.587 * rho[1] + 0.114 * rho[2];
            }
        }
        sum / 400.0
    };
    let along = mean(idx("along"), 0.0);
    let against = mean(idx("against"), 0.0);
    let upright = mean(idx("upright"), 0.0);
    let across = mean(idx("along"), 90.0);
    println!("upright {upright:.5} along {along:.5} against {against:.5} across {across:.5}");
    for (a, b) in [
        (along, against),
        (along, upright),
        (against, upright),
        (along, across),
    ] {
        assert!(
            (a - b).abs() > 0.05 * a.max(b),
            "{a} vs {b} should differ by more than 5 %"
        );
    }
}
