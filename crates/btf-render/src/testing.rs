//! A synthetic, smooth, anisotropic material built in memory without the pipeline, for the
//! renderer's tests and benchmarks: states on a 61-direction grid (rings at 0 to 80 deg),
//! a lobe of ln Y towards each state's brush azimuth (so rotations show), texture variation
//! across texels, small chroma, and any number of further small components (so that 50/8/8
//! costs what it would). Written as a real `.material` file through btf-merge. Options pick
//! the texture pattern (smooth, a checkerboard for filtering, white noise for tiling) and
//! half floats or f32 (values that are not halves make the merge store F32).

use btf_core::AngularGrid;
use btf_core::dfmf::{Channel, Dfmf};
use btf_core::grid::Ring;
use btf_merge::MaterialDescription;
use btf_merge::format;
use btf_merge::merge::{self, StateInput};
use std::path::{Path, PathBuf};

fn grid() -> Vec<[f32; 2]> {
    let rings = [
        (0.0, 1, 0.0),
        (20.0, 6, 0.0),
        (40.0, 12, 15.0),
        (60.0, 18, 0.0),
        (80.0, 24, 7.5),
    ];
    let rings: Vec<Ring> = rings
        .iter()
        .map(|&(t, n, p)| Ring {
            theta_deg: t,
            n_azimuths: n,
            first_phi_deg: p,
        })
        .collect();
    AngularGrid::from_rings("test", &rings)
        .unwrap()
        .directions()
        .iter()
        .map(|d| [d.theta_rad as f32, d.phi_rad as f32])
        .collect()
}

/// The texture pattern of the test material.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Pattern {
    /// Slow sines across texels.
    #[default]
    Smooth,
    /// ln Y alternates by 0.8 between neighbouring texels.
    Checker,
    /// ln Y alternates by 0.8 between squares of this many texels.
    Squares(u32),
    /// ln Y and one lobe weight are white noise per texel (no structure at the period).
    Noise,
}

/// How the test material is built.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Options {
    /// The texture pattern.
    pub pattern: Pattern,
    /// Keep f32 values (the file stores F32) instead of rounding to halves (F16).
    pub f32: bool,
}

/// A number in [0, 1) from a texel index and a salt.
fn noise(t: u32, salt: u32) -> f32 {
    let v = crate::shade::hash2(t as i32, salt as i32);
    v.x
}

/// A state whose ln Y has a lobe towards azimuth `lobe_deg` (anisotropic, so rotations
/// show), a texture that varies across texels, and small chroma.
fn state(
    lobe_deg: f32,
    strength: f32,
    width: u32,
    height: u32,
    k: [usize; 3],
    options: Options,
) -> Dfmf {
    let h = |x: f32| {
        if options.f32 {
            // A value no half float holds, so that the file stores F32.
            x + 1e-7
        } else {
            half::f16::from_f32(x).to_f32()
        }
    };
    let views = grid();
    let lights = grid();
    let rows = views.len() * lights.len();
    let cols = width as usize * height as usize;
    let lobe = lobe_deg.to_radians();
    // Y: component 0 is the mean level, 1 and 2 the lobe and a texel pattern.
    let ky = k[0].max(3);
    let mut uy = Vec::with_capacity(rows * ky);
    for v in &views {
        for l in &lights {
            let dir = |t: f32, p: f32| [t.sin() * p.cos(), t.sin() * p.sin(), t.cos()];
            let (a, b) = (dir(v[0], v[1]), dir(l[0], l[1]));
            // Along the lobe azimuth, views and lights on opposite sides: a sheen-like rim.
            let along = (a[0] - b[0]) * lobe.cos() + (a[1] - b[1]) * lobe.sin();
            uy.extend_from_slice(&[h(1.0), h(strength * along), h(0.1 * (a[2] + b[2]))]);
            // Further components: small smooth detail, so that large counts cost what they
            // would and change little.
            for j in 3..ky {
                uy.push(h(0.01 * ((j as f32) * (a[0] + 2.0 * b[1])).sin()));
            }
        }
    }
    let mut sy = Vec::with_capacity(cols * ky);
    for t in 0..cols {
        let (x, y) = ((t as u32 % width) as f32, (t as u32 / width) as f32);
        let (level, lobe) = match options.pattern {
            Pattern::Smooth => (-1.6 + 0.05 * (x * 0.9).sin(), 0.3 + 0.2 * (y * 0.7).cos()),
            Pattern::Checker | Pattern::Squares(_) => (
                if {
                    let n = match options.pattern {
                        Pattern::Squares(n) => n.max(1),
                        _ => 1,
                    };
                    (x as u32 / n + y as u32 / n).is_multiple_of(2)
                } {
                    -1.2
                } else {
                    -2.0
                },
                0.3,
            ),
            Pattern::Noise => (
                -1.6 + 0.6 * (noise(t as u32, 1) - 0.5),
                0.3 + 0.3 * (noise(t as u32, 2) - 0.5),
            ),
        };
        sy.extend_from_slice(&[h(level), h(0.5), h(lobe)]);
    }
    let chroma = |level: f32, k: usize| {
        let k = k.max(1);
        Channel {
            k,
            rows,
            cols,
            s: (0..k).map(|j| 1.0 / (1 + j) as f32).collect(),
            u: (0..rows * k)
                .map(|i| {
                    h(if i % k == 0 {
                        1.0
                    } else {
                        0.01 * (i as f32 * 0.1).sin()
                    })
                })
                .collect(),
            sxv: (0..cols * k)
                .map(|i| h(if i % k == 0 { level } else { 0.01 }))
                .collect(),
        }
    };
    let channels = vec![
        Channel {
            k: ky,
            rows,
            cols,
            s: (0..ky).map(|j| 3.0 / (1 + j) as f32).collect(),
            u: uy,
            sxv: sy,
        },
        chroma(-0.05, k[1]),
        chroma(0.25, k[2]),
    ];
    Dfmf::model11("", 1.0, (views, lights), (width, height), channels)
}

/// Writes the test material (`symmetry` and states as given: `(name, brush angle)` after
/// the initial state), `width x height` texels with `k` components per channel, with a
/// pattern and a precision (`Options::default()`: the plain one), into `dir` and returns
/// its path.
pub fn write_material_with(
    dir: &Path,
    symmetry: &str,
    brushed: &[(&str, f32)],
    width: u32,
    height: u32,
    k: [usize; 3],
    options: Options,
) -> PathBuf {
    let mut text = format!(
        "name = \"test\"\ndominant_direction_deg = 0.0\nsymmetry = \"{symmetry}\"\n\
         [[states]]\nname = \"initial\"\nkind = \"initial\"\n"
    );
    let mut inputs = vec![StateInput {
        path: dir.join("initial.btf"),
        dfmf: state(0.0, 0.05, width, height, k, options),
    }];
    for (name, angle) in brushed {
        text += &format!(
            "[[states]]\nname = \"{name}\"\nkind = \"brushed\"\nbrush_angle_deg = {angle}\n"
        );
        inputs.push(StateInput {
            path: dir.join(format!("{name}.btf")),
            dfmf: state(*angle, 0.8, width, height, k, options),
        });
    }
    let d = MaterialDescription::parse(&text, Path::new("test.toml")).unwrap();
    let (header, tensors) = merge::merge(&d, &inputs).unwrap();
    let out = dir.join("test.material");
    format::write(&out, &header, &tensors).unwrap();
    out
}
