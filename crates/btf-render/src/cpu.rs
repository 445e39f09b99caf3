//! The CPU reference renderer: a small rasterizer (perspective-correct attributes, depth
//! test, pixel centres at half-integers, no culling, as the GPU pipeline is set up) feeding
//! [`Evaluator::shade`]. It exists to check the GPU and to render where no adapter is.
//! Triangles reaching behind the camera are skipped rather than clipped: scenes keep their
//! geometry in front of the near plane. The uv derivatives of a fragment are those of the
//! GPU's `dpdxFine` and `dpdyFine`: differences across its 2 x 2 pixel quad, with the
//! triangle's attributes extrapolated to quad pixels outside it (as helper invocations do).

use crate::brush::DirectionTexture;
use crate::mesh::Mesh;
use crate::shade::{Evaluator, ShadeLight, Surface};
use glam::{Mat4, Vec2, Vec3, Vec4};
use rayon::prelude::*;

/// A linear RGB image, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Pixels across.
    pub width: u32,
    /// Pixels down.
    pub height: u32,
    /// Row-major linear RGB.
    pub pixels: Vec<[f32; 3]>,
}

/// Camera matrices for one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Eye position.
    pub eye: Vec3,
    /// Projection times view (wgpu's clip space: depth 0 to 1).
    pub view_proj: Mat4,
    /// Pixels across.
    pub width: u32,
    /// Pixels down.
    pub height: u32,
}

impl View {
    /// A perspective camera.
    pub fn new(eye: Vec3, target: Vec3, up: Vec3, fov_deg: f32, width: u32, height: u32) -> Self {
        // wgpu's clip space: z in [0, 1], y up (the Direct3D convention).
        let view = glam::camera::rh::view::look_at_mat4(eye, target, up);
        let proj = glam::camera::rh::proj::directx::perspective(
            fov_deg.to_radians(),
            width as f32 / height as f32,
            0.01,
            100.0,
        );
        Self {
            eye,
            view_proj: proj * view,
            width,
            height,
        }
    }

    /// The world-space ray through pixel coordinates (x right, y down), for picking.
    pub fn ray(&self, x: f32, y: f32) -> (Vec3, Vec3) {
        let ndc = Vec2::new(
            2.0 * x / self.width as f32 - 1.0,
            1.0 - 2.0 * y / self.height as f32,
        );
        let inv = self.view_proj.inverse();
        let far = inv.project_point3(Vec3::new(ndc.x, ndc.y, 1.0));
        (self.eye, (far - self.eye).normalize())
    }
}

/// What a pixel sees.
#[derive(Clone, Copy)]
struct Fragment {
    depth: f32,
    surface: Surface,
}

/// Rasterizes the mesh into per-pixel fragments.
fn rasterize(mesh: &Mesh, view: &View) -> Vec<Option<Fragment>> {
    let (w, h) = (view.width as usize, view.height as usize);
    let mut frags: Vec<Option<Fragment>> = vec![None; w * h];
    let clip: Vec<Vec4> = mesh
        .positions
        .iter()
        .map(|p| view.view_proj * p.extend(1.0))
        .collect();
    for tri in mesh.indices.chunks_exact(3) {
        let ids = [tri[0], tri[1], tri[2]].map(|i| i as usize);
        let c = ids.map(|i| clip[i]);
        if c.iter().any(|c| c.w <= 1e-6) {
            continue;
        }
        let s = c.map(|c| {
            Vec3::new(
                (c.x / c.w + 1.0) * 0.5 * w as f32,
                (1.0 - c.y / c.w) * 0.5 * h as f32,
                c.z / c.w,
            )
        });
        let area = (s[1].x - s[0].x) * (s[2].y - s[0].y) - (s[2].x - s[0].x) * (s[1].y - s[0].y);
        if area.abs() < 1e-12 {
            continue;
        }
        let lo = s
            .iter()
            .fold(Vec2::splat(f32::INFINITY), |a, p| a.min(p.truncate()));
        let hi = s
            .iter()
            .fold(Vec2::splat(f32::NEG_INFINITY), |a, p| a.max(p.truncate()));
        let x0 = (lo.x - 0.5).ceil().max(0.0) as usize;
        let y0 = (lo.y - 0.5).ceil().max(0.0) as usize;
        let x1 = ((hi.x - 0.5).floor() as isize).min(w as isize - 1);
        let y1 = ((hi.y - 0.5).floor() as isize).min(h as isize - 1);
        if x1 < 0 || y1 < 0 {
            continue;
        }
        let bary = |p: Vec2| {
            let edge = |a: Vec3, b: Vec3| (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x);
            [
                edge(s[1], s[2]) / area,
                edge(s[2], s[0]) / area,
                edge(s[0], s[1]) / area,
            ]
        };
        // Perspective-correct weights of screen-space barycentrics.
        let correct = |l: [f32; 3]| {
            let pw = [l[0] / c[0].w, l[1] / c[1].w, l[2] / c[2].w];
            let sum = pw[0] + pw[1] + pw[2];
            pw.map(|v| v / sum)
        };
        let uv_at = |x: usize, y: usize| {
            let k = correct(bary(Vec2::new(x as f32 + 0.5, y as f32 + 0.5)));
            ids.iter()
                .zip(k)
                .map(|(&i, k)| mesh.uvs[i] * k)
                .sum::<Vec2>()
        };
        for y in y0..=y1 as usize {
            for x in x0..=x1 as usize {
                let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                let l = bary(p);
                if l.iter().any(|&v| v < 0.0) {
                    continue;
                }
                let depth = l[0] * s[0].z + l[1] * s[1].z + l[2] * s[2].z;
                if !(0.0..=1.0).contains(&depth) {
                    continue;
                }
                let slot = &mut frags[y * w + x];
                if slot.is_some_and(|f| f.depth <= depth) {
                    continue;
                }
                let k = correct(l);
                let mix3 = |a: &[Vec3]| ids.iter().zip(k).map(|(&i, k)| a[i] * k).sum::<Vec3>();
                let uv = ids
                    .iter()
                    .zip(k)
                    .map(|(&i, k)| mesh.uvs[i] * k)
                    .sum::<Vec2>();
                let (xe, ye) = (x & !1, y & !1);
                *slot = Some(Fragment {
                    depth,
                    surface: Surface {
                        position: mix3(&mesh.positions),
                        normal: mix3(&mesh.normals),
                        tangent: mix3(&mesh.tangents),
                        uv,
                        duv: [
                            uv_at(xe + 1, y) - uv_at(xe, y),
                            uv_at(x, ye + 1) - uv_at(x, ye),
                        ],
                    },
                });
            }
        }
    }
    frags
}

/// The direction texture as the shader reads it (nearest with the nearest filter, else
/// bilinear).
fn read_direction(eval: &Evaluator, directions: &DirectionTexture, uv: Vec2) -> [f32; 4] {
    let uv = uv * eval.direction_scale;
    if eval.sampling.filter == crate::shade::Filter::Nearest {
        directions.at(uv)
    } else {
        directions.bilinear(uv)
    }
}

/// Rasterizes `mesh` and shades each fragment by `shade(surface, painted direction)`.
fn shade_fragments(
    eval: &Evaluator,
    mesh: &Mesh,
    view: &View,
    directions: &DirectionTexture,
    background: Vec3,
    shade: &(dyn Fn(&Surface, [f32; 4]) -> Vec3 + Sync),
) -> Image {
    let pixels = rasterize(mesh, view)
        .par_iter()
        .map(|f| match f {
            None => background.to_array(),
            Some(f) => {
                let direction = read_direction(eval, directions, f.surface.uv);
                shade(&f.surface, direction).to_array()
            }
        })
        .collect();
    Image {
        width: view.width,
        height: view.height,
        pixels,
    }
}

/// The frames of one scene whose painted directions change from frame to frame (strokes
/// being painted): the mesh is rasterized once, and each frame shades again only the
/// fragments whose direction value changed since the previous frame. A fragment's colour
/// is a function of the fragment and that value alone, so every frame is the one
/// [`render`] gives, bit for bit (a test compares them), at the cost of the changed part.
pub struct Frames<'a> {
    eval: &'a Evaluator,
    view: &'a View,
    lights: &'a [ShadeLight],
    background: Vec3,
    fragments: Vec<Option<Fragment>>,
    /// The previous frame.
    last: Option<Shown>,
}

/// A frame as [`Frames`] keeps it: each pixel's direction value and colour.
struct Shown {
    directions: Vec<[f32; 4]>,
    colours: Vec<[f32; 3]>,
}

impl<'a> Frames<'a> {
    /// The frames of `mesh` seen through `view` (shaded as [`render`] shades them).
    pub fn new(
        eval: &'a Evaluator,
        mesh: &Mesh,
        view: &'a View,
        lights: &'a [ShadeLight],
        background: Vec3,
    ) -> Self {
        Self {
            eval,
            view,
            lights,
            background,
            fragments: rasterize(mesh, view),
            last: None,
        }
    }

    /// The next frame, painted as `directions` says.
    pub fn frame(&mut self, directions: &DirectionTexture) -> Image {
        let eval = self.eval;
        let values: Vec<[f32; 4]> = self
            .fragments
            .par_iter()
            .map(|f| match f {
                Some(f) => read_direction(eval, directions, f.surface.uv),
                None => [0.0; 4],
            })
            .collect();
        let same =
            |a: &[f32; 4], b: &[f32; 4]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        let (view, lights, background) = (self.view, self.lights, self.background);
        let last = self.last.as_ref();
        let pixels: Vec<[f32; 3]> = self
            .fragments
            .par_iter()
            .zip(&values)
            .enumerate()
            .map(|(i, (f, d))| match (f, last) {
                (None, _) => background.to_array(),
                (Some(_), Some(last)) if same(&last.directions[i], d) => last.colours[i],
                (Some(f), _) => eval.shade(&f.surface, view.eye, *d, lights).to_array(),
            })
            .collect();
        self.last = Some(Shown {
            directions: values,
            colours: pixels.clone(),
        });
        Image {
            width: view.width,
            height: view.height,
            pixels,
        }
    }
}

/// Renders a frame on the CPU, with the material's reflectance
/// ([`Reflectance::Material`](crate::shade::Reflectance::Material)) or another in its
/// place (see [`Evaluator::shade_as`]).
pub fn render(
    eval: &Evaluator,
    rho: crate::shade::Reflectance<'_>,
    mesh: &Mesh,
    view: &View,
    lights: &[ShadeLight],
    directions: &DirectionTexture,
    background: Vec3,
) -> Image {
    shade_fragments(eval, mesh, view, directions, background, &|s, d| {
        eval.shade_as(rho, s, view.eye, d, lights)
    })
}

/// Per pixel, the brush strength the frame reads there (clamped to [0, 1], non-finite as 0),
/// `None` off the mesh.
pub fn strength_map(
    eval: &Evaluator,
    mesh: &Mesh,
    view: &View,
    directions: &DirectionTexture,
) -> Vec<Option<f32>> {
    rasterize(mesh, view)
        .par_iter()
        .map(|f| {
            f.as_ref().map(|f| {
                let s = read_direction(eval, directions, f.surface.uv)[2];
                if s.is_finite() {
                    s.clamp(0.0, 1.0)
                } else {
                    0.0
                }
            })
        })
        .collect()
}

/// The uv a ray hits on the mesh first, if any (Moller-Trumbore, every triangle).
pub fn pick(mesh: &Mesh, origin: Vec3, dir: Vec3) -> Option<Vec2> {
    let mut best: Option<(f32, Vec2)> = None;
    for tri in mesh.indices.chunks_exact(3) {
        let [a, b, c] = [tri[0], tri[1], tri[2]].map(|i| i as usize);
        let (p0, e1, e2) = (
            mesh.positions[a],
            mesh.positions[b] - mesh.positions[a],
            mesh.positions[c] - mesh.positions[a],
        );
        let pv = dir.cross(e2);
        let det = e1.dot(pv);
        if det.abs() < 1e-12 {
            continue;
        }
        let tv = origin - p0;
        let u = tv.dot(pv) / det;
        let qv = tv.cross(e1);
        let v = dir.dot(qv) / det;
        let t = e2.dot(qv) / det;
        if u < 0.0 || v < 0.0 || u + v > 1.0 || t <= 0.0 {
            continue;
        }
        if best.is_none_or(|(bt, _)| t < bt) {
            let uv = mesh.uvs[a] * (1.0 - u - v) + mesh.uvs[b] * u + mesh.uvs[c] * v;
            best = Some((t, uv));
        }
    }
    best.map(|(_, uv)| uv)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_through_the_centre_picks_the_middle_of_the_plane() {
        let mesh = Mesh::plane(2.0, 1.0);
        let view = View::new(Vec3::new(0.0, -1.0, 2.0), Vec3::ZERO, Vec3::Z, 40.0, 64, 48);
        let (o, d) = view.ray(32.0, 24.0);
        let uv = pick(&mesh, o, d).unwrap();
        assert!((uv - Vec2::splat(0.5)).length() < 1e-4, "{uv}");
        // Towards the top of the image: farther along +y, so larger v.
        let (o, d) = view.ray(32.0, 5.0);
        assert!(pick(&mesh, o, d).unwrap().y > 0.5);
        // Into the sky: nothing.
        assert!(pick(&mesh, Vec3::new(0.0, 0.0, 1.0), Vec3::Z).is_none());
    }
}
