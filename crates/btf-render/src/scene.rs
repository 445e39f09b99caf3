//! Scenes (`configs/scenes/*.toml`): a mesh, a material, a camera, lights and scripted
//! strokes, plus what the scene needs from the material (components per channel).

use crate::brush::Stroke;
use crate::mesh::Mesh;
use crate::shade::{Filter, ShadeLight, Tiling};
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The mesh.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum MeshSpec {
    /// A square in z = 0 of side `size`.
    Plane {
        /// Side length.
        #[serde(default = "one")]
        size: f32,
        /// Material repeats across the mesh.
        #[serde(default = "one")]
        uv_scale: f32,
    },
    /// A sphere at the origin.
    Sphere {
        /// Radius.
        #[serde(default = "one")]
        radius: f32,
        /// Material repeats (twice as many around as from pole to pole).
        #[serde(default = "one")]
        uv_scale: f32,
    },
    /// A cushion: a square of side `size` puffed up to `height`.
    Cushion {
        /// Side length.
        #[serde(default = "one")]
        size: f32,
        /// Height in the middle.
        #[serde(default = "cushion_height")]
        height: f32,
        /// Material repeats across the mesh.
        #[serde(default = "one")]
        uv_scale: f32,
    },
    /// A Wavefront OBJ file with uvs, relative to the scene.
    Obj {
        /// The file.
        path: PathBuf,
        /// Material repeats.
        #[serde(default = "one")]
        uv_scale: f32,
    },
}

impl MeshSpec {
    /// How many times the material repeats across the mesh.
    pub fn uv_scale(&self) -> f32 {
        match self {
            MeshSpec::Plane { uv_scale, .. }
            | MeshSpec::Sphere { uv_scale, .. }
            | MeshSpec::Cushion { uv_scale, .. }
            | MeshSpec::Obj { uv_scale, .. } => *uv_scale,
        }
    }

    /// The range of the mesh's texture coordinates, u and v (a sphere goes twice as far
    /// around as from pole to pole).
    pub fn uv_extent(&self) -> glam::Vec2 {
        match self {
            MeshSpec::Sphere { uv_scale, .. } => glam::Vec2::new(2.0 * uv_scale, *uv_scale),
            _ => glam::Vec2::splat(self.uv_scale()),
        }
    }
}

fn one() -> f32 {
    1.0
}
fn cushion_height() -> f32 {
    0.25
}

/// The camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Eye position.
    pub position: [f32; 3],
    /// Point looked at.
    #[serde(default)]
    pub target: [f32; 3],
    /// Up direction.
    #[serde(default = "z_up")]
    pub up: [f32; 3],
    /// Vertical field of view, degrees.
    #[serde(default = "fov")]
    pub fov_deg: f32,
}

impl Light {
    /// The first field of this light that no renderer can use (non-finite, negative, a zero
    /// direction), with what is expected: a NaN irradiance used to reach the frame and be
    /// reported as a bug.
    fn bad_field(&self) -> Option<(&'static str, String)> {
        let rgb = |name: &'static str, v: &[f32; 3]| {
            (!v.iter().all(|c| c.is_finite() && *c >= 0.0))
                .then(|| (name, format!("{v:?}, expected finite values of 0 or more")))
        };
        match self {
            Light::Directional {
                direction,
                irradiance,
            } => {
                let d = Vec3::from(*direction);
                if !(d.is_finite() && d.length() > 1e-6) {
                    return Some((
                        "direction",
                        format!("{direction:?}, expected a finite, non-zero vector"),
                    ));
                }
                rgb("irradiance", irradiance)
            }
            Light::Point {
                position,
                intensity,
            } => {
                if !position.iter().all(|c| c.is_finite()) {
                    return Some(("position", format!("{position:?}, expected finite values")));
                }
                rgb("intensity", intensity)
            }
            Light::Environment { scale, .. } => {
                (!(scale.is_finite() && *scale >= 0.0)).then(|| {
                    (
                        "scale",
                        format!("{scale}, expected a finite value of 0 or more"),
                    )
                })
            }
        }
    }
}

fn z_up() -> [f32; 3] {
    [0.0, 0.0, 1.0]
}
fn fov() -> f32 {
    35.0
}

/// A light.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Light {
    /// A distant light: `direction` points towards it; `irradiance` on a surface facing it.
    Directional {
        /// Towards the light.
        direction: [f32; 3],
        /// RGB irradiance.
        #[serde(default = "white")]
        irradiance: [f32; 3],
    },
    /// A point light: irradiance `intensity / d^2` on a surface facing it at distance d.
    Point {
        /// Position.
        position: [f32; 3],
        /// RGB intensity.
        #[serde(default = "white")]
        intensity: [f32; 3],
    },
    /// An environment map (equirectangular EXR, +z up, u = 0 at +x), approximated by
    /// `count` directional lights (median cut, 8 by default as in the paper).
    Environment {
        /// The EXR file, relative to the scene.
        path: PathBuf,
        /// Directional lights that stand in for it.
        #[serde(default = "eight")]
        count: u32,
        /// Scale of its radiance.
        #[serde(default = "scale_one")]
        scale: f32,
    },
}

fn white() -> [f32; 3] {
    [1.0; 3]
}
fn eight() -> u32 {
    8
}
fn scale_one() -> f32 {
    1.0
}

/// A whole scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// The `.material` file, relative to the scene.
    pub material: PathBuf,
    /// Components per channel the scene needs (all by default).
    #[serde(default)]
    pub components: Option<[usize; 3]>,
    /// Image size in pixels.
    #[serde(default = "resolution")]
    pub resolution: [u32; 2],
    /// Exposure: PNG values are `radiance * exposure` before the sRGB curve.
    #[serde(default = "scale_one")]
    pub exposure: f32,
    /// Background radiance.
    #[serde(default)]
    pub background: [f32; 3],
    /// Texels of the painted direction texture.
    #[serde(default = "direction_resolution")]
    pub direction_resolution: [u32; 2],
    /// Eigen-texture filter: `nearest`, `linear` or `mipmap` (the default; see `shade`).
    #[serde(default = "mipmap")]
    pub filter: Filter,
    /// `plain` repetition of the patch (the default) or `seamless` (randomly offset copies,
    /// variance-preserving blend: the period is hidden).
    #[serde(default)]
    pub tiling: Tiling,
    /// The mesh.
    pub mesh: MeshSpec,
    /// The camera.
    pub camera: Camera,
    /// The lights (at most 16 after environment maps are expanded).
    pub lights: Vec<Light>,
    /// Strokes painted before rendering, in order; their points are in the direction
    /// texture's coordinates, which span the whole mesh ([0, 1] across it, whatever its
    /// `uv_scale`).
    #[serde(default)]
    pub strokes: Vec<Stroke>,
    /// Recolour the material's dye without writing a new file (`btf_merge::recolour`); a
    /// recolour the material holds (`btf recolour --out`) applies when the scene gives none.
    #[serde(default)]
    pub recolour: Option<SceneRecolour>,
}

/// A scene's recolour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneRecolour {
    /// The dye's target albedo: sRGB `#rrggbb` or linear RGB `r,g,b`.
    pub to: String,
    /// `all` (the default) or `brushed`: only where strokes are painted, weighted by their
    /// strength.
    #[serde(default)]
    pub region: RecolourRegion,
}

/// Where a scene's recolour applies.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RecolourRegion {
    /// Every texel.
    #[default]
    All,
    /// Where the painted direction texture has strength.
    Brushed,
}

fn mipmap() -> Filter {
    Filter::Mipmap
}
fn resolution() -> [u32; 2] {
    [256, 256]
}
fn direction_resolution() -> [u32; 2] {
    [256, 256]
}

/// The most lights a scene may have (the shader's uniform holds this many).
pub use crate::shade::MAX_LIGHTS;

/// Why a scene could not be used.
pub type SceneError = btf_core::toml_file::FileError;

/// A scene with its paths resolved.
#[derive(Clone, Debug)]
pub struct LoadedScene {
    /// The scene as written.
    pub scene: Scene,
    /// The scene file.
    pub path: PathBuf,
    /// The material file, resolved.
    pub material: PathBuf,
}

/// The longest scene file read (a scene with a thousand strokes is well under 1 MiB).
pub const MAX_SCENE_BYTES: u64 = 4 << 20;

impl Scene {
    /// Reads and checks a scene.
    pub fn load(path: &Path) -> Result<LoadedScene, SceneError> {
        let text = btf_core::io::read_text_capped(path, MAX_SCENE_BYTES).map_err(|source| {
            SceneError::Io {
                path: path.to_owned(),
                source,
            }
        })?;
        Self::parse(&text, path)
    }

    /// Parses and checks the text of a scene; `path` names it in errors, and its folder is
    /// where the material, meshes and environment maps are looked up (an embedded scene
    /// passes a path in the folder it stands for).
    pub fn parse(text: &str, path: &Path) -> Result<LoadedScene, SceneError> {
        let scene: Scene = btf_core::toml_file::parse(text, path, "scene")?;
        let field = |f: &str, m: String| SceneError::Field {
            path: path.to_owned(),
            field: f.into(),
            message: m,
        };
        let [w, h] = scene.resolution;
        if w == 0 || h == 0 || w > 8192 || h > 8192 {
            return Err(field(
                "resolution",
                format!("{w}x{h}, expected 1..=8192 each"),
            ));
        }
        let [dw, dh] = scene.direction_resolution;
        let max = crate::brush::MAX_DIRECTION_TEXELS;
        if dw == 0 || dh == 0 || dw > 8192 || dh > 8192 || dw as u64 * dh as u64 > max {
            return Err(field(
                "direction_resolution",
                format!(
                    "{dw}x{dh}, expected 1..=8192 each and at most {max} texels in all \
                     (4096 x 4096)"
                ),
            ));
        }
        let c = &scene.camera;
        let (eye, target, up) = (
            Vec3::from(c.position),
            Vec3::from(c.target),
            Vec3::from(c.up),
        );
        if !(eye.is_finite() && target.is_finite() && up.is_finite())
            || (target - eye).length() < 1e-6
            || (target - eye).cross(up).length() < 1e-6
        {
            return Err(field(
                "camera",
                "position and target must differ, and up must not be along the view".into(),
            ));
        }
        if !(c.fov_deg > 1.0 && c.fov_deg < 170.0) {
            return Err(field(
                "camera.fov_deg",
                format!("{} must lie in (1, 170)", c.fov_deg),
            ));
        }
        let k = scene.mesh.uv_scale();
        if !(k.is_finite() && k > 0.0 && k <= 1000.0) {
            return Err(field("mesh.uv_scale", format!("{k}, expected (0, 1000]")));
        }
        // The mesh's own sizes: positive and finite (a NaN size draws nothing and says
        // nothing; a negative one turns the mesh inside out).
        let sizes: &[(&str, f32)] = match &scene.mesh {
            MeshSpec::Plane { size, .. } => &[("mesh.size", *size)],
            MeshSpec::Sphere { radius, .. } => &[("mesh.radius", *radius)],
            MeshSpec::Cushion { size, height, .. } => {
                if !(height.is_finite() && *height >= 0.0) {
                    return Err(field(
                        "mesh.height",
                        format!("{height}, expected 0 or a positive number"),
                    ));
                }
                &[("mesh.size", *size)]
            }
            _ => &[],
        };
        for &(name, v) in sizes {
            if !(v.is_finite() && v > 0.0) {
                return Err(field(name, format!("{v}, expected a positive number")));
            }
        }
        if !(scene.exposure.is_finite() && scene.exposure > 0.0) {
            return Err(field(
                "exposure",
                format!("{}, expected a positive number", scene.exposure),
            ));
        }
        if scene.lights.is_empty() {
            return Err(field("lights", "a scene needs at least one light".into()));
        }
        for (i, light) in scene.lights.iter().enumerate() {
            if let Some((name, message)) = light.bad_field() {
                return Err(field(&format!("lights[{i}].{name}"), message));
            }
        }
        if !scene.background.iter().all(|v| v.is_finite() && *v >= 0.0) {
            return Err(field(
                "background",
                format!(
                    "{:?}, expected finite values of 0 or more",
                    scene.background
                ),
            ));
        }
        for (i, s) in scene.strokes.iter().enumerate() {
            if !(s.radius.is_finite() && s.radius > 0.0) {
                return Err(field(
                    &format!("strokes[{i}].radius"),
                    format!("{} must be positive", s.radius),
                ));
            }
        }
        if let Some(r) = &scene.recolour
            && let Err(e) = btf_merge::recolour::parse_colour(&r.to)
        {
            return Err(field("recolour.to", e.to_string()));
        }
        let dir = path.parent().unwrap_or(Path::new("."));
        Ok(LoadedScene {
            material: dir.join(&scene.material),
            path: path.to_owned(),
            scene,
        })
    }
}

impl LoadedScene {
    /// Builds the mesh.
    pub fn mesh(&self) -> Result<Mesh, crate::mesh::MeshError> {
        Ok(match &self.scene.mesh {
            MeshSpec::Plane { size, uv_scale } => Mesh::plane(*size, *uv_scale),
            MeshSpec::Sphere { radius, uv_scale } => Mesh::sphere(*radius, *uv_scale),
            MeshSpec::Cushion {
                size,
                height,
                uv_scale,
            } => Mesh::cushion(*size, *height, *uv_scale),
            MeshSpec::Obj { path, uv_scale } => Mesh::obj(
                &self.path.parent().unwrap_or(Path::new(".")).join(path),
                *uv_scale,
            )?,
        })
    }

    /// The lights as the shader sees them (environment maps expanded).
    pub fn lights(&self) -> Result<Vec<ShadeLight>, SceneError> {
        let mut out = Vec::new();
        for (i, l) in self.scene.lights.iter().enumerate() {
            match l {
                Light::Directional {
                    direction,
                    irradiance,
                } => out.push(ShadeLight {
                    vector: Vec3::from(*direction).normalize_or(Vec3::Z),
                    point: false,
                    rgb: Vec3::from(*irradiance),
                }),
                Light::Point {
                    position,
                    intensity,
                } => out.push(ShadeLight {
                    vector: Vec3::from(*position),
                    point: true,
                    rgb: Vec3::from(*intensity),
                }),
                Light::Environment { path, count, scale } => {
                    let file = self.path.parent().unwrap_or(Path::new(".")).join(path);
                    let lights =
                        crate::envmap::median_cut(&file, *count as usize).map_err(|message| {
                            SceneError::Field {
                                path: self.path.clone(),
                                field: format!("lights[{i}].path"),
                                message,
                            }
                        })?;
                    out.extend(lights.into_iter().map(|mut l| {
                        l.rgb *= *scale;
                        l
                    }));
                }
            }
        }
        if out.len() > MAX_LIGHTS {
            return Err(SceneError::Field {
                path: self.path.clone(),
                field: "lights".into(),
                message: format!("{} lights, at most {MAX_LIGHTS}", out.len()),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene_with(dir: &Path, extra_top: &str, mesh: &str) -> Result<LoadedScene, SceneError> {
        let path = dir.join("scene.toml");
        std::fs::write(
            &path,
            format!(
                "material = \"m.material\"\n{extra_top}\n[mesh]\n{mesh}\n[camera]\n\
                 position = [0.0, -2.0, 2.0]\n[[lights]]\nkind = \"directional\"\n\
                 direction = [0.0, 0.0, 1.0]\n"
            ),
        )
        .unwrap();
        Scene::load(&path)
    }

    /// A light no renderer can use is refused by its field (a NaN irradiance used to reach
    /// the frame, and `btf render` called it a bug).
    #[test]
    fn bad_light_fields_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.toml");
        for (light, needle) in [
            (
                "kind = \"directional\"\ndirection = [0.0, 0.0, 1.0]\nirradiance = [nan, 1.0, 1.0]",
                "lights[1].irradiance",
            ),
            (
                "kind = \"directional\"\ndirection = [0.0, 0.0, 1.0]\nirradiance = [1.0, -1.0, 1.0]",
                "lights[1].irradiance",
            ),
            (
                "kind = \"directional\"\ndirection = [0.0, 0.0, 0.0]",
                "lights[1].direction",
            ),
            (
                "kind = \"point\"\nposition = [0.0, inf, 1.0]",
                "lights[1].position",
            ),
            (
                "kind = \"point\"\nposition = [0.0, 0.0, 1.0]\nintensity = [1.0, 1.0, nan]",
                "lights[1].intensity",
            ),
            (
                "kind = \"environment\"\npath = \"sky.exr\"\nscale = nan",
                "lights[1].scale",
            ),
        ] {
            std::fs::write(
                &path,
                format!(
                    "material = \"m.material\"\n[mesh]\nkind = \"plane\"\n[camera]\n\
                     position = [0.0, -2.0, 2.0]\n[[lights]]\nkind = \"directional\"\n\
                     direction = [0.0, 0.0, 1.0]\n[[lights]]\n{light}\n"
                ),
            )
            .unwrap();
            let e = Scene::load(&path).unwrap_err().to_string();
            assert!(
                e.contains(needle) && e.contains("scene.toml"),
                "{needle}: {e}"
            );
        }
    }

    #[test]
    fn sampling_fields_parse_and_bad_values_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let s = scene_with(dir.path(), "", "kind = \"plane\"").unwrap();
        assert_eq!(s.scene.filter, Filter::Mipmap);
        let big = "direction_resolution = [8192, 2048]";
        let s = scene_with(dir.path(), big, "kind = \"plane\"").unwrap();
        assert_eq!(s.scene.direction_resolution, [8192, 2048]);
        assert_eq!(s.scene.tiling, Tiling::Plain);
        let s = scene_with(
            dir.path(),
            "filter = \"anisotropic\"\ntiling = \"seamless\"",
            "kind = \"sphere\"\nuv_scale = 2.0",
        )
        .unwrap();
        assert_eq!(s.scene.filter, Filter::Anisotropic);
        assert_eq!(s.scene.tiling, Tiling::Seamless);
        assert_eq!(s.scene.mesh.uv_extent(), glam::Vec2::new(4.0, 2.0));
        for (top, mesh, needle) in [
            ("filter = \"cubic\"", "kind = \"plane\"", "filter"),
            ("tiling = \"wang\"", "kind = \"plane\"", "tiling"),
            ("", "kind = \"plane\"\nuv_scale = 0.0", "mesh.uv_scale"),
            ("", "kind = \"cushion\"\nuv_scale = -3.0", "mesh.uv_scale"),
            ("", "kind = \"plane\"\nuv_scale = nan", "mesh.uv_scale"),
            ("", "kind = \"plane\"\nsize = nan", "mesh.size"),
            ("", "kind = \"plane\"\nsize = -1.0", "mesh.size"),
            ("", "kind = \"sphere\"\nradius = 0.0", "mesh.radius"),
            ("", "kind = \"cushion\"\nheight = nan", "mesh.height"),
            ("exposure = nan", "kind = \"plane\"", "exposure"),
            ("exposure = -1.0", "kind = \"plane\"", "exposure"),
            (
                "background = [0.0, nan, 0.0]",
                "kind = \"plane\"",
                "background",
            ),
            // 1 GiB of directions (and its undo copies): past the 2^24-texel limit.
            (
                "direction_resolution = [8192, 8192]",
                "kind = \"plane\"",
                "direction_resolution",
            ),
            (
                "direction_resolution = [8192, 0]",
                "kind = \"plane\"",
                "direction_resolution",
            ),
        ] {
            let e = scene_with(dir.path(), top, mesh).unwrap_err().to_string();
            assert!(
                e.contains(needle) && e.contains("scene.toml"),
                "{needle}: {e}"
            );
        }
    }
}
