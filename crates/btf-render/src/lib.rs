//! The renderer: a merged fibre material on a mesh, brushed through a painted direction
//! texture, on the GPU with wgpu (`shaders/render.wgsl`) and on the CPU as the reference.
//!
//! - [`scene`]: scene files (mesh, material, camera, lights, scripted strokes).
//! - [`mesh`]: plane, sphere, cushion, OBJ.
//! - [`brush`]: the direction texture, strokes with soft edges, undo, changed rectangles.
//! - [`shade`]: the per-fragment evaluation (state selection, rotated frame, 3 x 3 eigen-ABRDF
//!   blend, colour model 11), the CPU twin of the shader.
//! - [`cpu`]: the CPU reference rasterizer and picking.
//! - [`gpu`]: the wgpu renderer (headless; uploads exactly the loaded parts).
//! - [`envmap`]: environment maps as a few directional lights (median cut).
//!
//! Depends on btf-core and btf-merge; knows nothing of captures, the synthetic material or
//! compression.

/// The version of rendering and decoded previews (the image of the same scene): part of
/// `build-material`'s cache key for every stage this crate's code decides, so an upgrade
/// that changes the rendered image never reuses a cached one. Bump it with any change to the output;
/// `crates/btf-cli/tests/it/stage_versions.rs` pins a fingerprint of a small fixed input's
/// output next to it and fails until both are updated together.
pub const ALGORITHM_VERSION: u32 = 2;

pub mod brush;
pub mod continuity;
pub mod cpu;
pub mod envmap;
pub mod gpu;
pub mod mesh;
pub mod scene;
pub mod shade;
pub mod testing;
pub mod viewer;

use brush::DirectionTexture;
use btf_merge::format::{Material, MaterialFile};
use btf_merge::{StateKind, Subset};
use cpu::{Image, View};
use glam::Vec3;
use scene::{LoadedScene, Scene};
use shade::{Evaluator, ShadeLight};
use std::path::Path;

/// Where a frame is rendered (`btf render --backend`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Backend {
    /// The GPU (or the software Vulkan driver); an error without an adapter.
    Gpu,
    /// The CPU reference.
    Cpu,
    /// A hardware GPU when there is one, else the CPU reference (a software driver such as
    /// lavapipe is 2 to 5 times slower than the CPU reference on the same cores: see the
    /// the rendering figures of docs/benchmarks.md). The default.
    #[default]
    Auto,
}

impl Backend {
    /// Every value.
    pub const ALL: [Self; 3] = [Self::Auto, Self::Gpu, Self::Cpu];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Gpu => "gpu",
            Self::Cpu => "cpu",
            Self::Auto => "auto",
        }
    }
}

btf_core::named!(Backend);

/// Why a scene could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The scene file.
    #[error(transparent)]
    Scene(#[from] scene::SceneError),
    /// The mesh.
    #[error(transparent)]
    Mesh(#[from] mesh::MeshError),
    /// The material file.
    #[error(transparent)]
    Material(#[from] btf_merge::MaterialError),
    /// The GPU.
    #[error(transparent)]
    Gpu(#[from] gpu::GpuError),
    /// A recolour the material cannot take.
    #[error("'{path}': {message}")]
    Recolour {
        /// The scene or material.
        path: std::path::PathBuf,
        /// Why.
        message: String,
    },
}

/// A scene ready to render: material subset loaded, mesh built, strokes painted.
pub struct Prepared {
    /// The scene.
    pub scene: LoadedScene,
    /// The loaded parts of the material.
    pub material: Material,
    /// The evaluator over them (its f32 factors are built when something renders on the
    /// CPU: [`Prepared::render_cpu`]).
    pub eval: Evaluator,
    /// The mesh.
    pub mesh: mesh::Mesh,
    /// The lights.
    pub lights: Vec<ShadeLight>,
    /// The painted direction texture (scene strokes applied unless asked otherwise).
    pub directions: DirectionTexture,
    /// The camera.
    pub view: View,
    /// Bytes read from the material file.
    pub bytes_read: u64,
}

/// The brushed states a painted direction texture reaches (names, in material order): every
/// state that brackets some painted texel's direction with a weight above zero
/// ([`btf_merge::StateTable::bracket`]). A bilinear read between two texels turns along the
/// shorter arc between their directions, whose brackets those of its ends cover, so these are
/// all the states a frame can read.
pub fn states_reached(header: &btf_merge::Header, directions: &DirectionTexture) -> Vec<String> {
    let (table, brushed) = header.state_table();
    let mut reached = vec![false; brushed.len()];
    for t in &directions.texels {
        if !(t[2].is_finite() && t[2] > 0.0) {
            continue;
        }
        if let Some(k) = table.bracket(t[0], t[1]) {
            for (sel, w) in [(k.below, 1.0 - k.weight), (k.above, k.weight)] {
                if w > 0.0
                    && let Some(r) = reached.get_mut(sel.brushed as usize)
                {
                    *r = true;
                }
            }
        }
    }
    brushed
        .iter()
        .zip(reached)
        .filter(|(_, r)| *r)
        .map(|(&i, _)| header.states[i].name.clone())
        .collect()
}

/// Sets the recolour of a scene (its `recolour` field, else the one the material holds) on
/// `eval`; the dye split is estimated now for a material written without one.
fn set_recolour(
    eval: &mut Evaluator,
    material: &mut Material,
    scene: &LoadedScene,
) -> Result<(), RenderError> {
    use btf_merge::recolour::{self, DyeMap, Response};
    let dye = match material.dye.take() {
        Some(d) => d,
        None => DyeMap::estimate(material).map_err(|e| RenderError::Recolour {
            path: scene.material.clone(),
            message: e.to_string(),
        })?,
    };
    let (target, brushed_only, mask) = match (&scene.scene.recolour, &material.header.recolour) {
        (Some(r), _) => (
            recolour::parse_colour(&r.to).map_err(|e| RenderError::Recolour {
                path: scene.path.clone(),
                message: format!("recolour.to: {e}"),
            })?,
            r.region == scene::RecolourRegion::Brushed,
            None,
        ),
        (None, Some(r)) => (r.to, false, material.recolour_mask.clone()),
        (None, None) => return Ok(()),
    };
    dye.factors(target, Response::Linear, mask.as_deref())
        .map_err(|e| RenderError::Recolour {
            path: scene.path.clone(),
            message: e.to_string(),
        })?;
    let k = dye.uniform_factors(target);
    eval.set_recolour(&dye, k, mask.as_deref(), brushed_only);
    material.dye = Some(dye);
    Ok(())
}

impl Prepared {
    /// Loads a scene: only the brushed states its strokes reach (all of them with
    /// `all_states`, for interactive use) and the components it asks for.
    pub fn load(path: &Path, paint_strokes: bool, all_states: bool) -> Result<Self, RenderError> {
        let scene = Scene::load(path)?;
        let mut file = MaterialFile::open(&scene.material)?;
        let header = file.header().clone();
        let [dw, dh] = scene.scene.direction_resolution;
        let mut directions = DirectionTexture::new(dw, dh);
        if paint_strokes {
            for s in &scene.scene.strokes {
                directions.paint(s);
            }
        }
        let states = if all_states {
            None
        } else {
            Some(states_reached(&header, &directions))
        };
        let recolours = scene.scene.recolour.is_some() || header.recolour.is_some();
        let mut material = file.load(&Subset {
            states,
            components: scene.scene.components,
            dye: recolours,
        })?;
        let eval = Evaluator::with_sampling(
            &material,
            shade::Sampling {
                filter: scene.scene.filter,
                tiling: scene.scene.tiling,
            },
        );
        let mut eval = eval;
        eval.direction_scale = glam::Vec2::ONE / scene.scene.mesh.uv_extent();
        if recolours {
            set_recolour(&mut eval, &mut material, &scene)?;
        }
        let mesh = scene.mesh()?;
        let lights = scene.lights()?;
        let c = &scene.scene.camera;
        let [w, h] = scene.scene.resolution;
        let view = View::new(
            Vec3::from(c.position),
            Vec3::from(c.target),
            Vec3::from(c.up),
            c.fov_deg,
            w,
            h,
        );
        debug_assert!(
            material
                .states
                .first()
                .is_none_or(|s| s.header.kind == StateKind::Initial)
        );
        Ok(Self {
            scene,
            bytes_read: file.bytes_read(),
            material,
            eval,
            mesh,
            lights,
            directions,
            view,
        })
    }

    fn background(&self) -> Vec3 {
        Vec3::from(self.scene.scene.background)
    }

    /// The CPU's frames of this scene under changing painted directions (an animation),
    /// each shading only what changed ([`cpu::Frames`]).
    pub fn cpu_frames(&self) -> cpu::Frames<'_> {
        self.eval.prepare_cpu(&self.material);
        cpu::Frames::new(
            &self.eval,
            &self.mesh,
            &self.view,
            &self.lights,
            self.background(),
        )
    }

    /// Renders on the CPU.
    pub fn render_cpu(&self) -> Image {
        self.eval.prepare_cpu(&self.material);
        cpu::render(
            &self.eval,
            shade::Reflectance::Material,
            &self.mesh,
            &self.view,
            &self.lights,
            &self.directions,
            self.background(),
        )
    }

    /// A GPU renderer for this scene, with the shader's loop order for its light count
    /// ([`gpu::reads_once_for`]).
    pub fn gpu(&self) -> Result<gpu::GpuRenderer, RenderError> {
        let [w, h] = self.scene.scene.resolution;
        let mut g = gpu::GpuRenderer::new(
            &self.material,
            &self.eval,
            &self.mesh,
            &self.directions,
            w,
            h,
        )?;
        g.set_reads_once(gpu::reads_once_for(self.lights.len()));
        Ok(g)
    }

    /// The GPU renderer `backend` asks for: `None` for the CPU; with `auto`, a hardware GPU
    /// if there is one and it starts, else `None`.
    pub fn gpu_for(&self, backend: Backend) -> Result<Option<gpu::GpuRenderer>, RenderError> {
        Ok(match backend {
            Backend::Cpu => None,
            Backend::Gpu => Some(self.gpu()?),
            Backend::Auto => gpu::hardware_adapter().then(|| self.gpu().ok()).flatten(),
        })
    }

    /// Renders one frame with `backend`; returns the image and what rendered it.
    pub fn render(&self, backend: Backend) -> Result<(Image, String), RenderError> {
        match self.gpu_for(backend)? {
            Some(g) => {
                let image = g
                    .frame(&self.view, &self.lights, self.background(), true)?
                    .expect("read back");
                Ok((image, g.adapter.clone()))
            }
            None => Ok((self.render_cpu(), "CPU reference".into())),
        }
    }
}
