//! Renders of a scene from the analytic model of a synthetic config, for the error of a
//! rendered frame: the field truth (the model's fibres following the painted direction field
//! itself) and the rule truth (the model's measured states through the renderer's own rule of
//! turning and blending states).

use anyhow::{Context, Result};
use btf_render::Prepared;
use btf_render::shade::TexelTaps;
use std::path::Path;

/// The same scene rendered from the analytic model of a synthetic config, its fibres
/// following the painted direction field itself: at a fragment with strength s and direction
/// at angle beta from the dominant direction, `(1 - s) rho_initial + s rho_beta`, where
/// `rho_beta` is the simulator's brushed pile with its fibres leaning towards beta and its
/// lean and jitters interpolated between the two measured states that bracket beta, by the
/// renderer's own angle weights. Evaluated at the same texels as the frame, in the fragment's
/// own frame, unturned: the truth does not know the renderer's rule of turning and blending
/// measured states, only where the fibres point.
pub fn render_truth(prepared: &Prepared, config: &Path) -> Result<btf_render::cpu::Image> {
    let model = Model::load(prepared, config)?;
    let fm = &model.material;
    let initial = model.state(&prepared.material.states[0].header.name)?;
    // The synthetic state of each brushed state in the table, in table order.
    let header = &prepared.material.header;
    let (table, brushed) = header.state_table();
    let synthetic: Vec<usize> = brushed
        .iter()
        .map(|&i| model.state(&header.states[i].name))
        .collect::<Result<_>>()?;
    // Each texel's noise fields and its fibre in the initial state once (they are most of
    // an evaluation's cost; a frame evaluates each texel many times, in two states), and the
    // part of the model that depends on the directions alone once per fragment and light
    // (the texels of its filter share it).
    let [tw, th] = model.texels;
    let sites: Vec<_> = (0..(tw * th) as usize)
        .map(|t| fm.site(model.position(t)))
        .collect();
    let initial_fibres: Vec<_> = sites
        .iter()
        .map(|site| fm.local_at(&fm.states[initial], site))
        .collect();
    let rho = |direction: [f32; 4], texels: &TexelTaps, wo: glam::Vec3, wi: glam::Vec3| {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return glam::Vec3::ZERO;
        }
        let (wi, wo) = (wi.normalize().as_dvec3(), wo.normalize().as_dvec3());
        let Some(pair) = fm.pair(wi, wo) else {
            return glam::Vec3::ZERO;
        };
        let s = if direction[2].is_finite() {
            direction[2].clamp(0.0, 1.0) as f64
        } else {
            0.0
        };
        let bracket = table
            .bracket(direction[0], direction[1])
            .filter(|_| s > 0.0);
        let keep = 1.0 - if bracket.is_some() { s } else { 0.0 };
        let brushed = bracket.map(|k| {
            let (a, b) = (
                &fm.states[synthetic[k.below.brushed as usize]],
                &fm.states[synthetic[k.above.brushed as usize]],
            );
            let w = k.weight as f64;
            let lerp = |x: f64, y: f64| x + (y - x) * w;
            // A bracket exists, so the stroke has an angle.
            let angle = table.beta(direction[0], direction[1]).unwrap_or(0.0) as f64;
            btf_synth::FibreState {
                brush_angle_deg: angle.to_degrees(),
                lean_deg: lerp(a.lean_deg, b.lean_deg),
                lean_jitter_deg: lerp(a.lean_jitter_deg, b.lean_jitter_deg),
                azimuth_jitter_deg: lerp(a.azimuth_jitter_deg, b.azimuth_jitter_deg),
                ..a.clone()
            }
        });
        texels.weighted(|texel| {
            let (site, initial_fibre) = match (sites.get(texel), initial_fibres.get(texel)) {
                (Some(site), Some(fibre)) => (*site, *fibre),
                _ => {
                    let site = fm.site(model.position(texel));
                    (site, fm.local_at(&fm.states[initial], &site))
                }
            };
            // rho >= 0, so a share of nothing is the zero the product would be.
            let mut r = if keep > 0.0 {
                fm.rho_pair(&initial_fibre, &pair).map(|v| v * keep)
            } else {
                [0.0; 3]
            };
            if let Some(state) = &brushed {
                let brushed = fm.rho_pair(&fm.local_at(state, &site), &pair);
                for c in 0..3 {
                    r[c] += s * brushed[c];
                }
            }
            glam::Vec3::new(r[0] as f32, r[1] as f32, r[2] as f32)
        })
    };
    Ok(btf_render::cpu::render(
        &prepared.eval,
        btf_render::shade::Reflectance::Field(&rho),
        &prepared.mesh,
        &prepared.view,
        &prepared.lights,
        &prepared.directions,
        glam::Vec3::from(prepared.scene.scene.background),
    ))
}

/// A synthetic config's analytic model, placed on a prepared material's texels.
struct Model {
    material: btf_synth::FibreMaterial,
    /// Texels across and down.
    texels: [u32; 2],
    /// The sample's size, mm.
    size_mm: [f64; 2],
}

impl Model {
    fn load(prepared: &Prepared, config: &Path) -> Result<Self> {
        let config = btf_synth::MaterialConfig::load(config)?;
        Ok(Self {
            material: config.material(),
            texels: prepared.eval.size,
            size_mm: config.synthetic.sample.size_mm,
        })
    }

    /// The model's state of a material state's name.
    fn state(&self, name: &str) -> Result<usize> {
        self.material
            .states
            .iter()
            .position(|x| x.name == name)
            .with_context(|| format!("the synthetic config has no state '{name}'"))
    }

    /// A level-0 texel's centre in the sample frame, mm from the centre.
    fn position(&self, texel: usize) -> [f64; 2] {
        let [tw, th] = self.texels;
        let (x, y) = ((texel as u32 % tw) as f64, (texel as u32 / tw) as f64);
        [
            ((x + 0.5) / tw as f64 - 0.5) * self.size_mm[0],
            ((y + 0.5) / th as f64 - 0.5) * self.size_mm[1],
        ]
    }
}

/// The same scene with the analytic model's measured states in place of the material's,
/// through the renderer's own rule (the bracketing states turned and blended, their texture
/// turned with them): what a material without any resampling or compression error would
/// render. Against the field truth it is the floor of the rule itself.
pub fn render_rule_truth(prepared: &Prepared, config: &Path) -> Result<btf_render::cpu::Image> {
    let model = Model::load(prepared, config)?;
    let index: Vec<usize> = prepared
        .material
        .states
        .iter()
        .map(|s| model.state(&s.header.name))
        .collect::<Result<_>>()?;
    // Each state's fibre at each texel once; the part of the model that depends on the
    // directions alone once per fragment and light.
    let fm = &model.material;
    let [tw, th] = model.texels;
    let fibres: Vec<Vec<_>> = index
        .iter()
        .map(|&i| {
            (0..(tw * th) as usize)
                .map(|t| fm.local(i, model.position(t)))
                .collect()
        })
        .collect();
    let rho = |state: usize, texels: &TexelTaps, wo: glam::Vec3, wi: glam::Vec3| {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return glam::Vec3::ZERO;
        }
        let Some(pair) = fm.pair(wi.normalize().as_dvec3(), wo.normalize().as_dvec3()) else {
            return glam::Vec3::ZERO;
        };
        texels.weighted(|texel| {
            let fibre = match fibres[state].get(texel) {
                Some(fibre) => *fibre,
                None => fm.local(index[state], model.position(texel)),
            };
            let r = fm.rho_pair(&fibre, &pair);
            glam::Vec3::new(r[0] as f32, r[1] as f32, r[2] as f32)
        })
    };
    Ok(btf_render::cpu::render(
        &prepared.eval,
        btf_render::shade::Reflectance::PerState(&rho),
        &prepared.mesh,
        &prepared.view,
        &prepared.lights,
        &prepared.directions,
        glam::Vec3::from(prepared.scene.scene.background),
    ))
}
