//! A measured BRDF of the RGL material database (Dupuy and Jakob 2018, "An Adaptive
//! Parameterization for Efficient Material Acquisition and Rendering"), in its RGB tensor
//! format: the simulator renders a capture of a real, gonio-photometer-measured material.
//!
//! # The format
//!
//! A `tensor_file`: the 12 bytes `tensor_file\0`, a version (two bytes, 1.0), a field count
//! (u32), then per field its name (u16 length, bytes), its rank (u16), its type (u8: 1 u8,
//! 5 u32, 10 f32, among others), the offset of its data (u64) and its shape (u64 per axis),
//! every number little-endian; the data are C-ordered. An RGB material holds `theta_i` and
//! `phi_i` (the incident directions measured), `ndf` and `sigma` (the microfacet normal
//! distribution and the projected area, 2D), `vndf` (the visible normal distribution per
//! incident direction, 4D), `rgb` (the reflectance sampled in the VNDF-warped domain per
//! incident direction and channel, 5D), `luminance` (for importance sampling, unused here),
//! `jacobian` and `description`.
//!
//! # The evaluation
//!
//! As the paper's reference code and Mitsuba 3's `measured` plugin do, for the incident
//! direction `wi` (here the light) and the outgoing `wo` (the viewer), half vector `m`:
//!
//! * angles map to the unit square by `u(theta) = sqrt(2 theta / pi)` and
//!   `u(phi) = (phi + pi) / 2 pi` (for an isotropic material, the half vector's azimuth is
//!   taken relative to the light's);
//! * the half vector's `u` is mapped back through the VNDF warp of `wi` (the inverse of its
//!   marginal-then-conditional sampling of the bilinear interpolant) to a point of the `rgb`
//!   grid, where the channel is interpolated bilinearly, and linearly in `theta_i`;
//! * with the `jacobian` flag that value is scaled by `D(m) / (4 sigma(wi))`, which gives
//!   `f_r cos(theta_o)`; so `f_r = rgb D / (4 sigma(wi) cos(theta_o))`, zero below the
//!   horizon.
//!
//! Everything is read and checked before any of it is used: sizes against the file, shapes
//! against each other, every value finite; a file that fails is refused with the field and
//! what was expected. Only isotropic materials (one `phi_i`) are read.

use glam::DVec3;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// The largest tensor file read (the RGL database's RGB files are 0.7 MB, its spectral
/// ones a few MB).
pub const MAX_FILE_BYTES: u64 = 256 << 20;

/// Why a measured BRDF file was refused.
#[derive(Debug, thiserror::Error)]
pub enum MeasuredError {
    /// The file could not be read.
    #[error("cannot read the measured BRDF '{path}': {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A field is missing or holds what the format does not allow.
    #[error("measured BRDF '{path}': {what}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The field and what was expected.
        what: String,
    },
}

/// One field of a tensor file: its type code, shape and where its data lie.
struct Field {
    dtype: u8,
    shape: Vec<usize>,
    offset: usize,
}

/// The fields of a tensor file, checked against the file's size.
struct TensorFile<'a> {
    bytes: &'a [u8],
    fields: Vec<(String, Field)>,
}

const F32: u8 = 10;
const U8: u8 = 1;

fn dtype_size(dtype: u8) -> Option<usize> {
    Some(match dtype {
        1 | 2 => 1,
        3 | 4 | 9 => 2,
        5 | 6 | 10 => 4,
        7 | 8 | 11 => 8,
        _ => return None,
    })
}

impl<'a> TensorFile<'a> {
    fn parse(bytes: &'a [u8]) -> Result<Self, String> {
        let mut at = 0usize;
        let mut take = |n: usize| -> Result<&'a [u8], String> {
            let end = at
                .checked_add(n)
                .filter(|&e| e <= bytes.len())
                .ok_or_else(|| format!("the header ends early at byte {at} of {}", bytes.len()))?;
            let s = &bytes[at..end];
            at = end;
            Ok(s)
        };
        if take(12)? != b"tensor_file\0" {
            return Err("not a tensor file (expected the bytes `tensor_file\\0` first)".into());
        }
        let version = take(2)?;
        if version[0] != 1 {
            return Err(format!(
                "version {}.{}, expected 1.x",
                version[0], version[1]
            ));
        }
        let u16_at = |s: &[u8]| u16::from_le_bytes([s[0], s[1]]) as usize;
        let u64_at = |s: &[u8]| u64::from_le_bytes(s.try_into().expect("8 bytes"));
        let count = u32::from_le_bytes(take(4)?.try_into().expect("4 bytes")) as usize;
        if count > 256 {
            return Err(format!("{count} fields, expected at most 256"));
        }
        let mut fields = Vec::with_capacity(count);
        for _ in 0..count {
            let len = u16_at(take(2)?);
            let name = String::from_utf8(take(len)?.to_vec())
                .map_err(|_| "a field name that is not UTF-8".to_string())?;
            let rank = u16_at(take(2)?);
            if rank > 8 {
                return Err(format!("field `{name}`: rank {rank}, expected at most 8"));
            }
            let dtype = take(1)?[0];
            let offset = u64_at(take(8)?);
            let mut shape = Vec::with_capacity(rank);
            for _ in 0..rank {
                shape.push(u64_at(take(8)?));
            }
            let size = dtype_size(dtype)
                .ok_or_else(|| format!("field `{name}`: unknown type code {dtype}"))?;
            let bytes_needed = shape
                .iter()
                .try_fold(size as u64, |n, &d| n.checked_mul(d))
                .and_then(|n| n.checked_add(offset))
                .filter(|&end| end <= bytes.len() as u64)
                .ok_or_else(|| {
                    format!(
                        "field `{name}`: shape {shape:?} at offset {offset} reaches past the \
                         file's {} bytes",
                        bytes.len()
                    )
                })?;
            let _ = bytes_needed;
            fields.push((
                name,
                Field {
                    dtype,
                    shape: shape.iter().map(|&d| d as usize).collect(),
                    offset: offset as usize,
                },
            ));
        }
        Ok(Self { bytes, fields })
    }

    fn field(&self, name: &str) -> Result<&Field, String> {
        self.fields
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, f)| f)
            .ok_or_else(|| format!("no field `{name}` (an RGB file of the RGL database has it)"))
    }

    /// The f32 values of field `name` of rank `rank`, every one finite.
    fn floats(&self, name: &str, rank: usize) -> Result<(Vec<usize>, Vec<f64>), String> {
        let f = self.field(name)?;
        if f.dtype != F32 || f.shape.len() != rank {
            return Err(format!(
                "field `{name}`: type {} of rank {}, expected f32 (10) of rank {rank}",
                f.dtype,
                f.shape.len()
            ));
        }
        let n: usize = f.shape.iter().product();
        let values: Vec<f64> = self.bytes[f.offset..f.offset + 4 * n]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
            .collect();
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "field `{name}`: value {i} is {}, expected finite values",
                values[i]
            ));
        }
        Ok((f.shape.clone(), values))
    }

    fn bytes_of(&self, name: &str) -> Result<&'a [u8], String> {
        let f = self.field(name)?;
        if f.dtype != U8 || f.shape.len() != 1 {
            return Err(format!(
                "field `{name}`: type {} of rank {}, expected u8 (1) of rank 1",
                f.dtype,
                f.shape.len()
            ));
        }
        Ok(&self.bytes[f.offset..f.offset + f.shape[0]])
    }
}

/// A piecewise-bilinear function on the unit square, sampled on a grid of `nx` x `ny`
/// points (`u = k / (n - 1)`), one grid per value of an optional parameter (the light's
/// elevation), interpolated linearly between those; with the marginal and conditional
/// integrals that invert its sampling where asked for. The structure of Mitsuba's
/// `Marginal2D` (continuous), written for what the evaluation needs (`eval`, `invert`) and
/// for one parameter: an isotropic material's grids depend on the light's elevation alone
/// (its one azimuth is no parameter).
#[derive(Debug)]
struct Warp2D {
    nx: usize,
    ny: usize,
    /// The parameter's values, increasing (empty: no parameter).
    param: Vec<f64>,
    data: Vec<f64>,
    /// Per slice: the integral over each row up to each column, and over the rows up to
    /// each row, normalized to 1 (empty when not asked for).
    conditional: Vec<f64>,
    marginal: Vec<f64>,
}

impl Warp2D {
    fn new(data: Vec<f64>, [nx, ny]: [usize; 2], param: Vec<f64>, cdf: bool) -> Self {
        let slices = param.len().max(1);
        let mut w = Self {
            nx,
            ny,
            param,
            data,
            conditional: Vec::new(),
            marginal: Vec::new(),
        };
        if cdf {
            let n = nx * ny;
            w.conditional = vec![0.0; slices * n];
            w.marginal = vec![0.0; slices * ny];
            for s in 0..slices {
                let d = &mut w.data[s * n..(s + 1) * n];
                let c = &mut w.conditional[s * n..(s + 1) * n];
                for y in 0..ny {
                    let mut sum = 0.0;
                    for x in 0..nx - 1 {
                        sum += 0.5 * (d[y * nx + x] + d[y * nx + x + 1]);
                        c[y * nx + x + 1] = sum;
                    }
                }
                let m = &mut w.marginal[s * ny..(s + 1) * ny];
                let mut sum = 0.0;
                for y in 0..ny - 1 {
                    sum += 0.5 * (c[(y + 1) * nx - 1] + c[(y + 2) * nx - 1]);
                    m[y + 1] = sum;
                }
                let norm = if sum > 0.0 { 1.0 / sum } else { 0.0 };
                c.iter_mut().for_each(|v| *v *= norm);
                m.iter_mut().for_each(|v| *v *= norm);
                d.iter_mut().for_each(|v| *v *= norm);
            }
        }
        w
    }

    /// The slice below `param` and the weight of the one above (0 without a parameter).
    fn weight(&self, param: f64) -> (usize, f64) {
        if self.param.len() < 2 {
            return (0, 0.0);
        }
        // The last interval whose lower end lies below the parameter.
        let below = self.param.partition_point(|&v| v < param);
        let i = below.saturating_sub(1).min(self.param.len() - 2);
        let (p0, p1) = (self.param[i], self.param[i + 1]);
        (i, ((param - p0) / (p1 - p0)).clamp(0.0, 1.0))
    }

    /// `array[i]` of slice `k`, interpolated towards slice `k + 1` by `t` (a slice being
    /// `size` values).
    fn at(array: &[f64], i: usize, size: usize, (k, t): (usize, f64)) -> f64 {
        let v0 = array[k * size + i];
        if t == 0.0 {
            return v0;
        }
        (1.0 - t) * v0 + t * array[(k + 1) * size + i]
    }

    /// The grid cell holding `pos` (in [0, 1]^2) and `pos` within it.
    fn cell(&self, pos: [f64; 2]) -> ([usize; 2], [f64; 2]) {
        let scaled = [
            pos[0].clamp(0.0, 1.0) * (self.nx - 1) as f64,
            pos[1].clamp(0.0, 1.0) * (self.ny - 1) as f64,
        ];
        let cell = [
            (scaled[0] as usize).min(self.nx - 2),
            (scaled[1] as usize).min(self.ny - 2),
        ];
        (
            cell,
            [scaled[0] - cell[0] as f64, scaled[1] - cell[1] as f64],
        )
    }

    /// The function at `pos`, interpolated bilinearly and in the parameter.
    fn eval(&self, pos: [f64; 2], param: f64) -> f64 {
        let w = self.weight(param);
        let ([x, y], [tx, ty]) = self.cell(pos);
        let (nx, size) = (self.nx, self.nx * self.ny);
        let i = y * nx + x;
        let v = |k: usize| Self::at(&self.data, i + k, size, w);
        let (v00, v10, v01, v11) = (v(0), v(1), v(nx), v(nx + 1));
        (1.0 - ty) * ((1.0 - tx) * v00 + tx * v10) + ty * ((1.0 - tx) * v01 + tx * v11)
    }

    /// The point of the unit square whose marginal-then-conditional sampling gives `pos`
    /// (the inverse of sampling the normalized function).
    fn invert(&self, pos: [f64; 2], param: f64) -> [f64; 2] {
        let w = self.weight(param);
        let ([x, y], [mut sx, mut sy]) = self.cell(pos);
        let (nx, size) = (self.nx, self.nx * self.ny);
        let i = y * nx + x;
        let data = |k: usize| Self::at(&self.data, i + k, size, w);
        let cond = |k: usize| Self::at(&self.conditional, k, size, w);
        let (v00, v10, v01, v11) = (data(0), data(1), data(nx), data(nx + 1));
        let c0 = (1.0 - sy) * v00 + sy * v01;
        let c1 = (1.0 - sy) * v10 + sy * v11;
        sx *= c0 + 0.5 * sx * (c1 - c0);
        sx += (1.0 - sy) * cond(i) + sy * cond(i + nx);
        let row = y * nx;
        let (r0, r1) = (cond(row + nx - 1), cond(row + 2 * nx - 1));
        let across = (1.0 - sy) * r0 + sy * r1;
        if across > 0.0 {
            sx /= across;
        }
        sy *= r0 + 0.5 * sy * (r1 - r0);
        sy += Self::at(&self.marginal, y, self.ny, w);
        [sx, sy]
    }
}

/// A measured isotropic BRDF, read from an RGB tensor file of the RGL database.
#[derive(Debug)]
pub struct MeasuredBrdf {
    /// What the file says it is.
    pub description: String,
    ndf: Warp2D,
    sigma: Warp2D,
    vndf: Warp2D,
    /// One grid per channel (the file interleaves them per light elevation).
    rgb: [Warp2D; 3],
    jacobian: bool,
}

impl MeasuredBrdf {
    /// Reads and checks the file at `path`.
    pub fn load(path: &Path) -> Result<Self, MeasuredError> {
        let read = |source| MeasuredError::Read {
            path: path.to_owned(),
            source,
        };
        let meta = btf_core::io::check_regular(path).map_err(read)?;
        if meta.len() > MAX_FILE_BYTES {
            return Err(MeasuredError::Format {
                path: path.to_owned(),
                what: format!("{} bytes, expected at most {MAX_FILE_BYTES}", meta.len()),
            });
        }
        let bytes = std::fs::read(path).map_err(read)?;
        Self::parse(&bytes).map_err(|what| MeasuredError::Format {
            path: path.to_owned(),
            what,
        })
    }

    /// Parses the bytes of a tensor file; the error names the field.
    pub fn parse(bytes: &[u8]) -> Result<Self, String> {
        let t = TensorFile::parse(bytes)?;
        let (_, theta_i) = t.floats("theta_i", 1)?;
        let (phi_shape, _) = t.floats("phi_i", 1)?;
        if phi_shape[0] != 1 {
            return Err(format!(
                "field `phi_i`: {} values, expected 1 (an isotropic material; anisotropic \
                 ones are not read)",
                phi_shape[0]
            ));
        }
        if theta_i.is_empty() || theta_i.windows(2).any(|w| w[1] <= w[0]) {
            return Err(format!(
                "field `theta_i`: {theta_i:?}, expected increasing angles"
            ));
        }
        let grid2 = |name: &str| -> Result<Warp2D, String> {
            let (shape, values) = t.floats(name, 2)?;
            if shape[0] < 2 || shape[1] < 2 {
                return Err(format!(
                    "field `{name}`: shape {shape:?}, expected at least 2 x 2"
                ));
            }
            Ok(Warp2D::new(values, [shape[1], shape[0]], Vec::new(), false))
        };
        let (ndf, sigma) = (grid2("ndf")?, grid2("sigma")?);
        if sigma.data.iter().any(|&v| v <= 0.0) {
            return Err("field `sigma`: a projected area of 0 or less, expected positive".into());
        }
        let (vshape, vndf) = t.floats("vndf", 4)?;
        if vshape[..2] != [1, theta_i.len()] || vshape[2] < 2 || vshape[3] < 2 {
            return Err(format!(
                "field `vndf`: shape {vshape:?}, expected [1, {}, >= 2, >= 2]",
                theta_i.len()
            ));
        }
        let (rshape, rgb) = t.floats("rgb", 5)?;
        if rshape[..3] != [1, theta_i.len(), 3] || rshape[3] < 2 || rshape[4] < 2 {
            return Err(format!(
                "field `rgb`: shape {rshape:?}, expected [1, {}, 3, >= 2, >= 2]",
                theta_i.len()
            ));
        }
        let jacobian = t.bytes_of("jacobian")?;
        if jacobian.len() != 1 {
            return Err(format!(
                "field `jacobian`: {} values, expected 1",
                jacobian.len()
            ));
        }
        let description = String::from_utf8_lossy(t.bytes_of("description")?).into_owned();
        let [n_theta, ny, nx] = [theta_i.len(), rshape[3], rshape[4]];
        let channel = |c: usize| -> Vec<f64> {
            (0..n_theta)
                .flat_map(|t| {
                    let at = (t * 3 + c) * ny * nx;
                    rgb[at..at + ny * nx].iter().copied()
                })
                .collect()
        };
        Ok(Self {
            description,
            ndf,
            sigma,
            vndf: Warp2D::new(vndf, [vshape[3], vshape[2]], theta_i.clone(), true),
            rgb: [0, 1, 2].map(|c| Warp2D::new(channel(c), [nx, ny], theta_i.clone(), false)),
            jacobian: jacobian[0] != 0,
        })
    }

    /// `f_r(wi, wo) cos(theta_o)` in linear RGB, `wi` the incident direction (the light),
    /// `wo` the outgoing one (the viewer), unit vectors in the sample frame; zero where
    /// either lies at or below the horizon. What Mitsuba's `measured` plugin returns for
    /// `si.wi = wi`.
    pub fn eval_cos(&self, wi: DVec3, wo: DVec3) -> [f64; 3] {
        if wi.z <= 0.0 || wo.z <= 0.0 {
            return [0.0; 3];
        }
        let Some(m) = (wi + wo).try_normalize() else {
            return [0.0; 3];
        };
        // The elevation as the reference computes it: stable near the pole.
        let elevation = |d: DVec3| {
            2.0 * (0.5 * (d.x * d.x + d.y * d.y + (d.z - 1.0).powi(2)).sqrt())
                .min(1.0)
                .asin()
        };
        let theta2u = |t: f64| (t * 2.0 / PI).sqrt();
        let phi2u = |p: f64| (p + PI) / (2.0 * PI);
        let (theta_i, phi_i) = (elevation(wi), wi.y.atan2(wi.x));
        let (theta_m, phi_m) = (elevation(m), m.y.atan2(m.x));
        let u_wi = [theta2u(theta_i), phi2u(phi_i)];
        let v = phi2u(phi_m - phi_i);
        let u_m = [theta2u(theta_m), v - v.floor()];
        let sample = self.vndf.invert(u_m, theta_i);
        let scale = if self.jacobian {
            self.ndf.eval(u_m, 0.0) / (4.0 * self.sigma.eval(u_wi, 0.0))
        } else {
            1.0
        };
        self.rgb
            .each_ref()
            .map(|g| (g.eval(sample, theta_i) * scale).max(0.0))
    }

    /// `rho = mu_i f_r(wi, wo)` (the simulator's quantity: radiance over the irradiance
    /// of a surface facing the light); `wi` towards the light, `wo` towards the viewer.
    pub fn rho(&self, wi: DVec3, wo: DVec3) -> [f64; 3] {
        let (Some(wi), Some(wo)) = (wi.try_normalize(), wo.try_normalize()) else {
            return [0.0; 3];
        };
        if wo.z <= 0.0 {
            return [0.0; 3];
        }
        self.eval_cos(wi, wo).map(|v| v * wi.z / wo.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The repository's copy of a file of the RGL database.
    fn file(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../testdata/measured-brdf")
            .join(name)
    }

    #[test]
    fn the_four_materials_load_and_are_finite_reciprocal_enough_and_zero_below() {
        for name in [
            "acrylic_felt_green_rgb.bsdf",
            "acrylic_felt_white_rgb.bsdf",
            "cardboard_rgb.bsdf",
            "satin_rosaline_rgb.bsdf",
        ] {
            let b = MeasuredBrdf::load(&file(name)).unwrap();
            assert!(!b.description.is_empty());
            let dir = |t: f64, p: f64| {
                let (t, p) = (t.to_radians(), p.to_radians());
                DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
            };
            let mut finite = 0;
            for ti in [0.0, 20.0, 45.0, 70.0, 85.0, 89.5] {
                for to in [0.0, 30.0, 60.0, 88.0] {
                    for po in [0.0, 90.0, 180.0, 270.0] {
                        let v = b.rho(dir(ti, 0.0), dir(to, po));
                        assert!(v.iter().all(|x| x.is_finite() && *x >= 0.0), "{v:?}");
                        finite += 1;
                    }
                }
            }
            assert_eq!(finite, 96);
            // Below the horizon: nothing.
            assert_eq!(b.rho(dir(100.0, 0.0), dir(30.0, 0.0)), [0.0; 3]);
            assert_eq!(b.rho(dir(30.0, 0.0), dir(95.0, 0.0)), [0.0; 3]);
            // An isotropic material: turning both directions about the normal changes
            // nothing (the azimuth is taken relative to the light's).
            let (a, r) = (
                b.eval_cos(dir(40.0, 0.0), dir(30.0, 100.0)),
                b.eval_cos(dir(40.0, 70.0), dir(30.0, 170.0)),
            );
            for c in 0..3 {
                assert!((a[c] - r[c]).abs() <= 1e-9 * a[c].max(1e-12), "{a:?} {r:?}");
            }
            // A plausible albedo: the hemispherical reflectance at normal incidence lies in
            // (0, 1.2) in every channel (a midpoint sum over the outgoing hemisphere).
            let n = 64;
            let mut albedo = [0.0; 3];
            for i in 0..n {
                for j in 0..2 * n {
                    let mu = (i as f64 + 0.5) / n as f64;
                    let phi = (j as f64 + 0.5) / (2 * n) as f64 * 2.0 * PI;
                    let s = (1.0 - mu * mu).sqrt();
                    let wo = DVec3::new(s * phi.cos(), s * phi.sin(), mu);
                    let f = b.eval_cos(DVec3::Z, wo);
                    for c in 0..3 {
                        albedo[c] += f[c] * (1.0 / n as f64) * (PI / n as f64);
                    }
                }
            }
            assert!(
                albedo.iter().all(|&a| a > 0.0 && a < 1.2),
                "{name}: albedo {albedo:?}"
            );
        }
    }

    #[test]
    fn hostile_files_are_refused_naming_the_field() {
        let good = std::fs::read(file("cardboard_rgb.bsdf")).unwrap();
        assert!(MeasuredBrdf::parse(&good).is_ok());
        let refused = |bytes: &[u8], needle: &str| {
            let e = MeasuredBrdf::parse(bytes).unwrap_err();
            assert!(e.contains(needle), "{needle}: {e}");
        };
        refused(b"", "header ends early");
        refused(b"not a tensor file at all", "not a tensor file");
        refused(&good[..200], "reaches past the file's 200 bytes");
        refused(&good[..40], "the header ends early");
        // The last field's data cut off.
        refused(&good[..good.len() - 2000], "reaches past the file");
        // A shape that claims 2^40 values of `theta_i` (the first shape word of the field).
        let mut huge = good.clone();
        let at = find(&good, b"theta_i") + 7 + 2 + 1 + 8;
        huge[at..at + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        refused(&huge, "field `theta_i`");
        // A NaN among the reflectance values.
        let mut nan = good.clone();
        let rgb_at = offset_of(&good, b"rgb");
        nan[rgb_at + 400..rgb_at + 404].copy_from_slice(&f32::NAN.to_le_bytes());
        refused(&nan, "field `rgb`: value 100 is NaN");
        // A field renamed away.
        let mut renamed = good.clone();
        let at = find(&good, b"sigma");
        renamed[at..at + 5].copy_from_slice(b"sigmb");
        refused(&renamed, "no field `sigma`");
        // A wrong type code for `ndf`.
        let mut typed = good.clone();
        let at = find(&good, b"ndf") + 3 + 2;
        typed[at] = 1;
        refused(&typed, "field `ndf`: type 1");
        // The version.
        let mut version = good.clone();
        version[12] = 2;
        refused(&version, "version 2");
    }

    fn find(bytes: &[u8], name: &[u8]) -> usize {
        bytes
            .windows(name.len() + 1)
            .position(|w| &w[1..] == name && w[0] == 0)
            .map(|p| p + 1)
            .unwrap_or_else(|| panic!("no {name:?}"))
    }

    /// The data offset of field `name` (after its name, rank and type code).
    fn offset_of(bytes: &[u8], name: &[u8]) -> usize {
        let at = find(bytes, name) + name.len() + 2 + 1;
        u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize
    }
}
