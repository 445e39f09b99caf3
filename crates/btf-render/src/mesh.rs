//! Meshes with positions, normals, tangents (dP/du) and texture coordinates: a plane, a
//! sphere, a cushion (a puffy square), and OBJ files with uvs.

use glam::{Vec2, Vec3};
use std::path::Path;

/// A triangle mesh in world space (z up).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Unit normals.
    pub normals: Vec<Vec3>,
    /// Tangents along +u of the texture (not necessarily unit or orthogonal to the normal).
    pub tangents: Vec<Vec3>,
    /// Texture coordinates; the material repeats every 1 in u and v.
    pub uvs: Vec<Vec2>,
    /// Triangles, counter-clockwise seen from the side the normal points to.
    pub indices: Vec<u32>,
}

/// Why a mesh could not be built or read.
#[derive(Debug, thiserror::Error)]
#[error("mesh '{path}': {message}")]
pub struct MeshError {
    /// The file (or the mesh kind).
    pub path: String,
    /// What is wrong.
    pub message: String,
}

/// The longest OBJ file read: a mesh of a few million triangles.
pub const MAX_OBJ_BYTES: u64 = 512 << 20;

impl Mesh {
    /// A grid of `n x n` quads over parameters (s, t) in [0, 1]^2, placed by `place`
    /// (position and normal), with texture coordinates `uv_scale * (s, t)`.
    fn grid(n: u32, uv_scale: f32, place: impl Fn(f32, f32) -> (Vec3, Vec3)) -> Self {
        let mut m = Mesh::default();
        let eps = 1e-3;
        for j in 0..=n {
            for i in 0..=n {
                let (s, t) = (i as f32 / n as f32, j as f32 / n as f32);
                let (p, normal) = place(s, t);
                // dP/du by central differences in s (u = uv_scale s).
                let (pa, _) = place((s - eps).max(0.0), t);
                let (pb, _) = place((s + eps).min(1.0), t);
                m.positions.push(p);
                m.normals.push(normal.normalize_or(Vec3::Z));
                m.tangents.push((pb - pa).normalize_or(Vec3::X));
                m.uvs.push(Vec2::new(s, t) * uv_scale);
            }
        }
        let row = n + 1;
        for j in 0..n {
            for i in 0..n {
                let a = j * row + i;
                m.indices
                    .extend_from_slice(&[a, a + 1, a + row + 1, a, a + row + 1, a + row]);
            }
        }
        m
    }

    /// A square of side `size` in the z = 0 plane, centred at the origin, normal +z, +u along
    /// +x and +v along +y: the sample as it lay in the dome.
    pub fn plane(size: f32, uv_scale: f32) -> Self {
        Self::grid(8, uv_scale, |s, t| {
            (Vec3::new((s - 0.5) * size, (t - 0.5) * size, 0.0), Vec3::Z)
        })
    }

    /// A sphere of `radius` at the origin; u runs around the z axis (eastwards), v from the
    /// south pole to the north pole.
    pub fn sphere(radius: f32, uv_scale: f32) -> Self {
        let mut m = Self::grid(48, 1.0, |s, t| {
            let phi = s * std::f32::consts::TAU;
            let theta = (1.0 - t) * std::f32::consts::PI;
            let n = Vec3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            );
            (n * radius, n)
        });
        for (i, uv) in m.uvs.iter_mut().enumerate() {
            *uv *= Vec2::new(2.0 * uv_scale, uv_scale);
            // The east direction is exact and never degenerate (even at the poles).
            let n = m.normals[i];
            let phi = n.y.atan2(n.x);
            let east = Vec3::new(-phi.sin(), phi.cos(), 0.0);
            m.tangents[i] = if n.x.abs() + n.y.abs() < 1e-6 {
                Vec3::X
            } else {
                east
            };
        }
        m
    }

    /// A cushion: a square of side `size` puffed up to `height` in the middle (a draped,
    /// curved sample with grazing regions near its rim).
    pub fn cushion(size: f32, height: f32, uv_scale: f32) -> Self {
        Self::grid(32, uv_scale, |s, t| {
            let (x, y) = (2.0 * s - 1.0, 2.0 * t - 1.0);
            let f = (1.0 - x * x) * (1.0 - y * y);
            let z = height * f;
            // Gradient of z over the world coordinates (x, y scaled by size / 2).
            let dzdx = height * (-2.0 * x) * (1.0 - y * y) / (0.5 * size);
            let dzdy = height * (-2.0 * y) * (1.0 - x * x) / (0.5 * size);
            (
                Vec3::new(x * 0.5 * size, y * 0.5 * size, z),
                Vec3::new(-dzdx, -dzdy, 1.0),
            )
        })
    }

    /// Reads a Wavefront OBJ file (a regular file of at most [`MAX_OBJ_BYTES`]) with positions, texture coordinates and (optionally)
    /// normals; polygons are fanned into triangles, tangents come from the uvs.
    pub fn obj(path: &Path, uv_scale: f32) -> Result<Self, MeshError> {
        let err = |message: String| MeshError {
            path: path.display().to_string(),
            message,
        };
        let text =
            btf_core::io::read_text_capped(path, MAX_OBJ_BYTES).map_err(|e| err(e.to_string()))?;
        let (mut v, mut vt, mut vn) = (Vec::new(), Vec::new(), Vec::new());
        let mut m = Mesh::default();
        let mut keys = std::collections::HashMap::new();
        for (line_no, line) in text.lines().enumerate() {
            let at = |what: &str| err(format!("line {}: {what}", line_no + 1));
            let mut parts = line.split_whitespace();
            let nums = |parts: std::str::SplitWhitespace, n: usize| -> Option<Vec<f32>> {
                let v: Vec<f32> = parts
                    .take(n)
                    .map(|x| x.parse().ok())
                    .collect::<Option<_>>()?;
                (v.len() == n && v.iter().all(|x| x.is_finite())).then_some(v)
            };
            match parts.next() {
                Some("v") => {
                    let p = nums(parts, 3).ok_or_else(|| at("a vertex needs 3 numbers"))?;
                    v.push(Vec3::new(p[0], p[1], p[2]));
                }
                Some("vt") => {
                    let p = nums(parts, 2).ok_or_else(|| at("a uv needs 2 numbers"))?;
                    vt.push(Vec2::new(p[0], p[1]));
                }
                Some("vn") => {
                    let p = nums(parts, 3).ok_or_else(|| at("a normal needs 3 numbers"))?;
                    vn.push(Vec3::new(p[0], p[1], p[2]));
                }
                Some("f") => {
                    let mut corners = Vec::new();
                    for c in parts {
                        let mut ix = c.split('/');
                        let mut idx = |n: usize| -> Result<Option<usize>, MeshError> {
                            match ix.next() {
                                None | Some("") => Ok(None),
                                Some(s) => {
                                    let i: i64 =
                                        s.parse().map_err(|_| at(&format!("bad index '{s}'")))?;
                                    let i = if i < 0 { n as i64 + i } else { i - 1 };
                                    if i < 0 || i as usize >= n {
                                        return Err(at(&format!("index {s} out of range")));
                                    }
                                    Ok(Some(i as usize))
                                }
                            }
                        };
                        let p = idx(v.len())?.ok_or_else(|| at("a face corner needs a vertex"))?;
                        let t = idx(vt.len())?
                            .ok_or_else(|| at("a face corner needs a texture coordinate (v/vt)"))?;
                        let n = idx(vn.len())?;
                        let key = (p, t, n);
                        let id = *keys.entry(key).or_insert_with(|| {
                            m.positions.push(v[p]);
                            m.uvs.push(vt[t] * uv_scale);
                            m.normals.push(n.map_or(Vec3::ZERO, |n| vn[n]));
                            m.tangents.push(Vec3::ZERO);
                            (m.positions.len() - 1) as u32
                        });
                        corners.push(id);
                    }
                    if corners.len() < 3 {
                        return Err(at("a face needs 3 corners"));
                    }
                    for k in 1..corners.len() - 1 {
                        m.indices
                            .extend_from_slice(&[corners[0], corners[k], corners[k + 1]]);
                    }
                }
                _ => {}
            }
        }
        if m.indices.is_empty() {
            return Err(err("no faces".into()));
        }
        // Face normals where the file has none, and tangents from the uv gradients.
        let mut face_n = vec![Vec3::ZERO; m.positions.len()];
        let mut tan = vec![Vec3::ZERO; m.positions.len()];
        for t in m.indices.chunks_exact(3) {
            let [a, b, c] = [t[0], t[1], t[2]].map(|i| i as usize);
            let (e1, e2) = (
                m.positions[b] - m.positions[a],
                m.positions[c] - m.positions[a],
            );
            let (d1, d2) = (m.uvs[b] - m.uvs[a], m.uvs[c] - m.uvs[a]);
            let n = e1.cross(e2);
            let det = d1.x * d2.y - d2.x * d1.y;
            let dpdu = if det.abs() > 1e-12 {
                (e1 * d2.y - e2 * d1.y) / det
            } else {
                Vec3::ZERO
            };
            for i in [a, b, c] {
                face_n[i] += n;
                tan[i] += dpdu;
            }
        }
        for i in 0..m.positions.len() {
            if m.normals[i] == Vec3::ZERO {
                m.normals[i] = face_n[i];
            }
            m.normals[i] = m.normals[i].normalize_or(Vec3::Z);
            m.tangents[i] = tan[i].normalize_or(m.normals[i].any_orthonormal_vector());
        }
        Ok(m)
    }

    /// Interleaved vertex data for the GPU: position, normal, tangent (vec3 each), uv.
    pub fn vertices(&self) -> Vec<[f32; 11]> {
        (0..self.positions.len())
            .map(|i| {
                let (p, n, t, uv) = (
                    self.positions[i],
                    self.normals[i],
                    self.tangents[i],
                    self.uvs[i],
                );
                [p.x, p.y, p.z, n.x, n.y, n.z, t.x, t.y, t.z, uv.x, uv.y]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_frame_is_the_samples() {
        let m = Mesh::plane(2.0, 1.0);
        for i in 0..m.positions.len() {
            assert_eq!(m.normals[i], Vec3::Z);
            assert!((m.tangents[i] - Vec3::X).length() < 1e-5);
        }
        // Counter-clockwise seen from +z.
        let t = &m.indices[..3];
        let [a, b, c] = [t[0], t[1], t[2]].map(|i| m.positions[i as usize]);
        assert!((b - a).cross(c - a).z > 0.0);
    }

    #[test]
    fn sphere_and_cushion_have_unit_normals_and_outward_faces() {
        for m in [Mesh::sphere(1.0, 1.0), Mesh::cushion(2.0, 0.3, 1.0)] {
            for (i, n) in m.normals.iter().enumerate() {
                assert!((n.length() - 1.0).abs() < 1e-4, "{i}");
                assert!(n.dot(m.tangents[i]).abs() < 0.05, "{i}");
            }
            let mut outward = 0;
            for t in m.indices.chunks_exact(3) {
                let [a, b, c] = [t[0], t[1], t[2]].map(|i| i as usize);
                let face = (m.positions[b] - m.positions[a]).cross(m.positions[c] - m.positions[a]);
                // Degenerate triangles at the sphere's poles have no orientation.
                let degenerate = face.length() < 1e-6;
                outward += usize::from(
                    degenerate || face.dot(m.normals[a] + m.normals[b] + m.normals[c]) >= 0.0,
                );
            }
            assert!(
                outward == m.indices.len() / 3,
                "{outward} of {} faces outward",
                m.indices.len() / 3
            );
        }
    }

    #[test]
    fn obj_files_read_and_bad_ones_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("quad.obj");
        std::fs::write(
            &p,
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n",
        )
        .unwrap();
        let m = Mesh::obj(&p, 1.0).unwrap();
        assert_eq!(m.indices.len(), 6);
        assert!((m.normals[0] - Vec3::Z).length() < 1e-6);
        assert!((m.tangents[0] - Vec3::X).length() < 1e-6);
        for (text, needle) in [
            ("v 0 0\n", "line 1"),
            ("v 0 0 0\nf 1 1 1\n", "texture coordinate"),
            ("v 0 0 0\nvt 0 0\nf 1/1 2/1 1/1\n", "out of range"),
            ("", "no faces"),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = Mesh::obj(&p, 1.0).unwrap_err().to_string();
            assert!(e.contains(needle) && e.contains("quad.obj"), "{e}");
        }
    }
}
