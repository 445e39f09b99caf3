//! The Bonn DFMF file (the UBO2014 `.btf` format), read and written byte for byte as
//! specified field by field in `docs/dfmf-format.md`.
//!
//! A DFMF file holds, per colour channel, a truncated SVD of the (angles x texels) matrix:
//! eigen-ABRDFs `U` (rows = `light + view * n_lights`, component index fastest) and
//! eigen-textures already multiplied by the singular values, `SxV` (rows = `x + y * width`).
//! Decoding one value is `sum_k U[row, k] * SxV[texel, k]`.
//!
//! Factors are held in memory as f32 whatever the file's scalar size (a file written in f64
//! loses digits beyond f32 on reading). Writing chooses half precision when every value fits
//! and single precision otherwise, the same size for every channel (btf-extractor requires
//! it), and never clamps; a non-finite value is an error. Reading checks every count against
//! the bytes that remain before allocating, so a corrupt or hostile header is an error that
//! names the field, never an out-of-memory abort or a panic.

use std::io::Write;

/// The signature Bonn writes: a rotation table follows width and height.
pub const SIGNATURE: &[u8; 10] = b"!DFMF08FCR";
/// The signature without the rotation table, which readers also accept.
pub const SIGNATURE_NO_ROTATIONS: &[u8; 9] = b"!DFMF08FC";
/// The most texels (width x height) a DFMF file or a material may have: 2^26, an 8192 x
/// 8192 texture, over 180 times the paper's 900 x 400. A channel with K = 0 needs no data
/// bytes, so without this bound a 520-byte file could claim 60000 x 60000 texels and every
/// reader would allocate for them.
pub const MAX_TEXELS: u64 = 1 << 26;

/// Checks a texture size against [`MAX_TEXELS`]: (field, message) when it is empty or too
/// large. The product is taken in u64, so no size overflows.
pub fn check_texture_size(width: u32, height: u32) -> Result<(), (String, String)> {
    let texels = width as u64 * height as u64;
    if width == 0 || height == 0 || texels > MAX_TEXELS {
        return Err((
            "width x height".into(),
            format!(
                "{width} x {height} texels, expected 1 to {MAX_TEXELS} texels in all (8192 x 8192)"
            ),
        ));
    }
    Ok(())
}

/// Largest meta version this reader knows; Bonn writes 4.
pub const META_VERSION: u32 = 4;

/// Scalar size of the factors in a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scalar {
    /// IEEE half (2 bytes), what Bonn writes.
    F16,
    /// IEEE single (4 bytes).
    F32,
    /// IEEE double (8 bytes).
    F64,
}

impl Scalar {
    /// Bytes per value.
    pub fn size(self) -> usize {
        match self {
            Scalar::F16 => 2,
            Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

/// The meta block.
#[derive(Clone, Debug, PartialEq)]
pub struct Meta {
    /// Meta version, 1 to 4.
    pub version: u32,
    /// Free text, at most 79 bytes.
    pub measurement_setup: String,
    /// Free text, at most 79 bytes.
    pub image_sensor: String,
    /// Free text, at most 79 bytes.
    pub light_source: String,
    /// Pixels per millimetre of the sample.
    pub ppmm: f32,
    /// RGB scale factor (no public reader applies it).
    pub rgb_scale: [f32; 3],
    /// 1 when cos(theta_light) is already multiplied into the values (version > 1).
    pub cosine_flag: u32,
    /// Free XML measurement description (version > 2).
    pub xml: String,
    /// Channel names (version > 3; R, G, B before).
    pub channel_names: Vec<String>,
}

/// One channel's truncated SVD.
#[derive(Clone, Debug, PartialEq)]
pub struct Channel {
    /// Components kept.
    pub k: usize,
    /// Rows: n_views x n_lights.
    pub rows: usize,
    /// Columns: width x height.
    pub cols: usize,
    /// Singular values, descending (ignored by every decoder).
    pub s: Vec<f32>,
    /// Eigen-ABRDFs, `rows x k`, row-major.
    pub u: Vec<f32>,
    /// Eigen-textures times S, `cols x k`, row-major.
    pub sxv: Vec<f32>,
}

/// A whole DFMF file.
#[derive(Clone, Debug, PartialEq)]
pub struct Dfmf {
    /// The meta block.
    pub meta: Meta,
    /// View directions (theta, phi) in radians.
    pub views: Vec<[f32; 2]>,
    /// Light directions (theta, phi) in radians; the same list after every view.
    pub lights: Vec<[f32; 2]>,
    /// Texels across.
    pub width: u32,
    /// Texels down.
    pub height: u32,
    /// The rotation table, `None` for the signature without it; Bonn writes an empty one.
    pub rotations: Option<Vec<[f32; 9]>>,
    /// Colour model: 0 RGB, 11 (Ylog, U/Y, V/Y).
    pub colour_model: i32,
    /// Colour mean (model 3 only).
    pub colour_mean: [f32; 3],
    /// Colour matrix (model 3 only).
    pub colour_matrix: [f32; 9],
    /// The channels.
    pub channels: Vec<Channel>,
}

/// Why a DFMF file could not be read or written.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("DFMF field `{field}`: {message}")]
pub struct DfmfError {
    /// The offending field.
    pub field: String,
    /// What is wrong and what was expected.
    pub message: String,
}

fn err<T>(field: &str, message: String) -> Result<T, DfmfError> {
    Err(DfmfError {
        field: field.to_owned(),
        message,
    })
}

impl Dfmf {
    /// A DFMF file in colour model 11 (ln Y, U/Y, V/Y: channels Y, U, V) as this project
    /// writes them: meta version 4, the cosine in the values, an empty rotation table and no
    /// colour matrix; `setup` is the measurement setup (at most 79 characters are kept).
    pub fn model11(
        setup: &str,
        ppmm: f32,
        (views, lights): (Vec<[f32; 2]>, Vec<[f32; 2]>),
        (width, height): (u32, u32),
        channels: Vec<Channel>,
    ) -> Self {
        Self {
            meta: Meta {
                version: 4,
                measurement_setup: setup.chars().take(79).collect(),
                image_sensor: "see provenance".into(),
                light_source: "see provenance".into(),
                ppmm,
                rgb_scale: [1.0; 3],
                cosine_flag: 1,
                xml: String::new(),
                channel_names: vec!["Y".into(), "U".into(), "V".into()],
            },
            views,
            lights,
            width,
            height,
            rotations: Some(Vec::new()),
            colour_model: 11,
            colour_mean: [0.0; 3],
            colour_matrix: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            channels,
        }
    }
}

impl Channel {
    /// Decodes one value: `sum_k U[row, k] SxV[col, k]`, accumulated in f64.
    pub fn decode(&self, row: usize, col: usize) -> f64 {
        let u = &self.u[row * self.k..(row + 1) * self.k];
        let v = &self.sxv[col * self.k..(col + 1) * self.k];
        u.iter().zip(v).map(|(a, b)| *a as f64 * *b as f64).sum()
    }
}

/// A (view, light) pair among a file's directions, as weighted grid indices: the nearest
/// direction, or the barycentric blend of the triangle of directions around it.
#[derive(Clone, Debug, PartialEq)]
pub struct Blend {
    /// (view index, weight) pairs.
    pub views: Vec<(usize, f64)>,
    /// (light index, weight) pairs.
    pub lights: Vec<(usize, f64)>,
}

impl Blend {
    /// The grid directions `view` and `light` themselves.
    pub fn grid(view: usize, light: usize) -> Self {
        Self {
            views: vec![(view, 1.0)],
            lights: vec![(light, 1.0)],
        }
    }

    /// `view` among `views` and `light` among `lights` (theta, phi in radians): the nearest
    /// directions, or (`interpolate`) their barycentric blends.
    pub fn at(
        views: &[[f32; 2]],
        lights: &[[f32; 2]],
        view: glam::DVec3,
        light: glam::DVec3,
        interpolate: bool,
    ) -> Result<Self, String> {
        Ok(Self {
            views: weights(&crate::dir::unit_vectors(views), view, interpolate)?,
            lights: weights(&crate::dir::unit_vectors(lights), light, interpolate)?,
        })
    }

    /// Linear RGB blended over the pairs, the one decoding every reader of a DFMF-layout
    /// file uses (a DFMF file, a material's state): the channels are blended (linear in U),
    /// then the colour model (0 or 11; `None` for another) is decoded once. `channel(ch,
    /// row)` is channel `ch` at row `light + view * n_lights`.
    pub fn rgb(
        &self,
        colour_model: i32,
        n_lights: usize,
        channel: impl Fn(usize, usize) -> f64,
    ) -> Option<[f64; 3]> {
        let mut c = [0.0f64; 3];
        for &(vi, vw) in &self.views {
            for &(li, lw) in &self.lights {
                let row = li + vi * n_lights;
                for (ch, x) in c.iter_mut().enumerate() {
                    *x += vw * lw * channel(ch, row);
                }
            }
        }
        match colour_model {
            0 => Some(c),
            11 => Some(crate::colour::decode_model11(c)),
            _ => None,
        }
    }
}

/// `q` among `list` as (index, weight) pairs (see [`Blend::at`]).
fn weights(
    list: &[glam::DVec3],
    q: glam::DVec3,
    interpolate: bool,
) -> Result<Vec<(usize, f64)>, String> {
    if interpolate {
        let tri = crate::interp::DirectionTriangulation::new(list)
            .map_err(|e| format!("directions: {e}"))?;
        let b = tri.locate(q).ok_or("direction below the horizon")?;
        Ok((0..3)
            .map(|k| (b.indices[k] as usize, b.weights[k]))
            .filter(|(_, w)| *w > 0.0)
            .collect())
    } else {
        let best = (0..list.len())
            .max_by(|&a, &b| list[a].dot(q).total_cmp(&list[b].dot(q)))
            .ok_or("no directions")?;
        Ok(vec![(best, 1.0)])
    }
}

impl Dfmf {
    /// Decodes linear RGB at (view, light, texel) for colour models 0 and 11.
    pub fn decode_rgb(&self, view: usize, light: usize, texel: usize) -> Option<[f64; 3]> {
        self.rgb_at(&Blend::grid(view, light), texel)
    }

    /// Linear RGB of `texel` blended by `blend` ([`Blend::rgb`]).
    pub fn rgb_at(&self, blend: &Blend, texel: usize) -> Option<[f64; 3]> {
        blend.rgb(self.colour_model, self.lights.len(), |ch, row| {
            self.channels.get(ch).map_or(0.0, |c| c.decode(row, texel))
        })
    }

    /// The scalar size [`Dfmf::write`] will use: half when every value fits, else single.
    pub fn scalar_needed(&self) -> Scalar {
        let limit = half::f16::MAX.to_f32();
        let fits = self.channels.iter().all(|c| {
            c.s.iter()
                .chain(&c.u)
                .chain(&c.sxv)
                .all(|v| v.abs() <= limit)
        });
        if fits { Scalar::F16 } else { Scalar::F32 }
    }

    fn check(&self) -> Result<(), DfmfError> {
        let rows = self.views.len() * self.lights.len();
        let cols = self.width as usize * self.height as usize;
        if self.channels.len() != self.meta.channel_names.len() && self.meta.version > 3 {
            return err(
                "channel names",
                format!(
                    "{} names for {} channels",
                    self.meta.channel_names.len(),
                    self.channels.len()
                ),
            );
        }
        for (i, c) in self.channels.iter().enumerate() {
            let f = |n: &str| format!("channel {i} {n}");
            if c.rows != rows || c.cols != cols {
                return err(
                    &f("shape"),
                    format!("{}x{}, the header says {rows}x{cols}", c.rows, c.cols),
                );
            }
            if c.s.len() != c.k || c.u.len() != c.rows * c.k || c.sxv.len() != c.cols * c.k {
                return err(
                    &f("sizes"),
                    format!(
                        "S {}, U {}, SxV {} for K = {}",
                        c.s.len(),
                        c.u.len(),
                        c.sxv.len(),
                        c.k
                    ),
                );
            }
            if let Some(v) =
                c.s.iter()
                    .chain(&c.u)
                    .chain(&c.sxv)
                    .find(|v| !v.is_finite())
            {
                return err(
                    &f("values"),
                    format!("{v} is not finite; nothing non-finite is ever written"),
                );
            }
        }
        for (name, text) in [
            ("measurement setup", &self.meta.measurement_setup),
            ("image sensor", &self.meta.image_sensor),
            ("light source", &self.meta.light_source),
        ] {
            if text.len() > 79 {
                return err(name, format!("{} bytes, at most 79 fit", text.len()));
            }
        }
        Ok(())
    }

    /// Writes the file in `scalar` size (see [`Dfmf::scalar_needed`]).
    pub fn write(&self, out: &mut impl Write, scalar: Scalar) -> Result<(), DfmfError> {
        self.check()?;
        let io = |e: std::io::Error| DfmfError {
            field: "file".into(),
            message: e.to_string(),
        };
        let m = &self.meta;
        let mut meta = Vec::new();
        meta.extend_from_slice(&m.version.to_le_bytes());
        for text in [&m.measurement_setup, &m.image_sensor, &m.light_source] {
            let mut field = [0u8; 80];
            field[..text.len()].copy_from_slice(text.as_bytes());
            meta.extend_from_slice(&field);
        }
        meta.extend_from_slice(&m.ppmm.to_le_bytes());
        m.rgb_scale
            .iter()
            .for_each(|v| meta.extend_from_slice(&v.to_le_bytes()));
        if m.version > 1 {
            meta.extend_from_slice(&m.cosine_flag.to_le_bytes());
        }
        if m.version > 2 {
            meta.extend_from_slice(&(m.xml.len() as u32).to_le_bytes());
            meta.extend_from_slice(m.xml.as_bytes());
        }
        if m.version > 3 {
            meta.extend_from_slice(&(m.channel_names.len() as u32).to_le_bytes());
            for name in &m.channel_names {
                meta.extend_from_slice(&(name.len() as u32).to_le_bytes());
                meta.extend_from_slice(name.as_bytes());
            }
        }
        let mut head = Vec::new();
        head.extend_from_slice(if self.rotations.is_some() {
            SIGNATURE
        } else {
            &SIGNATURE[..9]
        });
        // The meta size counts itself.
        head.extend_from_slice(&((meta.len() + 4) as u32).to_le_bytes());
        head.extend_from_slice(&meta);
        head.extend_from_slice(&(self.views.len() as u32).to_le_bytes());
        for v in &self.views {
            v.iter()
                .for_each(|x| head.extend_from_slice(&x.to_le_bytes()));
            head.extend_from_slice(&(self.lights.len() as u32).to_le_bytes());
            self.lights
                .iter()
                .flatten()
                .for_each(|x| head.extend_from_slice(&x.to_le_bytes()));
        }
        head.extend_from_slice(&self.width.to_le_bytes());
        head.extend_from_slice(&self.height.to_le_bytes());
        if let Some(rot) = &self.rotations {
            head.extend_from_slice(&(rot.len() as u32).to_le_bytes());
            rot.iter()
                .flatten()
                .for_each(|x| head.extend_from_slice(&x.to_le_bytes()));
        }
        let k_max = self.channels.iter().map(|c| c.k).max().unwrap_or(0) as u32;
        head.extend_from_slice(&k_max.to_le_bytes());
        head.extend_from_slice(&self.colour_model.to_le_bytes());
        self.colour_mean
            .iter()
            .for_each(|x| head.extend_from_slice(&x.to_le_bytes()));
        self.colour_matrix
            .iter()
            .for_each(|x| head.extend_from_slice(&x.to_le_bytes()));
        out.write_all(&head).map_err(io)?;
        let mut buf = Vec::with_capacity(1 << 16);
        for c in &self.channels {
            buf.clear();
            buf.push(scalar.size() as u8);
            for n in [c.k, c.rows, c.cols] {
                buf.extend_from_slice(&(n as u32).to_le_bytes());
            }
            out.write_all(&buf).map_err(io)?;
            for block in [&c.s, &c.u, &c.sxv] {
                for chunk in block.chunks(8192) {
                    buf.clear();
                    for &v in chunk {
                        match scalar {
                            Scalar::F16 => {
                                let h = half::f16::from_f32(v);
                                if !h.is_finite() {
                                    return err(
                                        "values",
                                        format!("{v} does not fit in half precision; write F32"),
                                    );
                                }
                                buf.extend_from_slice(&h.to_le_bytes());
                            }
                            Scalar::F32 => buf.extend_from_slice(&v.to_le_bytes()),
                            Scalar::F64 => buf.extend_from_slice(&(v as f64).to_le_bytes()),
                        }
                    }
                    out.write_all(&buf).map_err(io)?;
                }
            }
        }
        Ok(())
    }

    /// Parses a whole file.
    pub fn parse(bytes: &[u8]) -> Result<Self, DfmfError> {
        let mut r = Reader { bytes, pos: 0 };
        let rotations_follow = if bytes.starts_with(SIGNATURE) {
            r.pos = 10;
            true
        } else if bytes.starts_with(SIGNATURE_NO_ROTATIONS) {
            r.pos = 9;
            false
        } else {
            return err("signature", "expected '!DFMF08FCR' or '!DFMF08FC'".into());
        };
        let meta = r.meta()?;
        let (views, lights) = r.directions()?;
        let width = r.u32("width")?;
        let height = r.u32("height")?;
        check_texture_size(width, height)
            .map_err(|(field, message)| DfmfError { field, message })?;
        let rotations = if rotations_follow {
            let n = r.count("rotation count", 36)?;
            Some(
                (0..n)
                    .map(|_| {
                        Ok(std::array::from_fn(|_| 0.0)).and_then(|mut m: [f32; 9]| {
                            for x in &mut m {
                                *x = r.f32("rotation")?;
                            }
                            Ok(m)
                        })
                    })
                    .collect::<Result<Vec<_>, DfmfError>>()?,
            )
        } else {
            None
        };
        let k_max = r.u32("k_max")? as usize;
        let colour_model = r.u32("colour model")? as i32;
        let colour_mean = [
            r.f32("colour mean")?,
            r.f32("colour mean")?,
            r.f32("colour mean")?,
        ];
        let mut colour_matrix = [0.0; 9];
        for x in &mut colour_matrix {
            *x = r.f32("colour matrix")?;
        }
        let (rows, cols) = (views.len() * lights.len(), width as usize * height as usize);
        let mut channels = Vec::with_capacity(meta.channel_names.len());
        for i in 0..meta.channel_names.len() {
            channels.push(r.channel(i, (rows, cols), k_max)?);
        }
        if r.remaining() != 0 {
            return err("end of file", format!("{} trailing bytes", r.remaining()));
        }
        Ok(Self {
            meta,
            views,
            lights,
            width,
            height,
            rotations,
            colour_model,
            colour_mean,
            colour_matrix,
            channels,
        })
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// The meta block (its size checked against what it holds).
    fn meta(&mut self) -> Result<Meta, DfmfError> {
        let r = self;
        let meta_start = r.pos;
        let meta_size = r.u32("meta size")? as usize;
        let version = r.u32("meta version")?;
        if !(1..=META_VERSION).contains(&version) {
            return err(
                "meta version",
                format!("{version}, expected 1 to {META_VERSION}"),
            );
        }
        let mut text = |name: &str| -> Result<String, DfmfError> {
            let raw = r.take(name, 80)?;
            let end = raw.iter().position(|&b| b == 0).unwrap_or(80);
            Ok(String::from_utf8_lossy(&raw[..end]).into_owned())
        };
        let measurement_setup = text("measurement setup")?;
        let image_sensor = text("image sensor")?;
        let light_source = text("light source")?;
        let ppmm = r.f32("ppmm")?;
        let rgb_scale = [
            r.f32("rgb scale")?,
            r.f32("rgb scale")?,
            r.f32("rgb scale")?,
        ];
        let cosine_flag = if version > 1 {
            r.u32("cosine flag")?
        } else {
            0
        };
        let xml = if version > 2 {
            let n = r.u32("xml length")? as usize;
            String::from_utf8_lossy(r.take("xml", n)?).into_owned()
        } else {
            String::new()
        };
        let channel_names = if version > 3 {
            let n = r.count("channel count", 4)?;
            (0..n)
                .map(|_| {
                    let len = r.u32("channel name length")? as usize;
                    Ok(String::from_utf8_lossy(r.take("channel name", len)?).into_owned())
                })
                .collect::<Result<Vec<_>, DfmfError>>()?
        } else {
            vec!["R".into(), "G".into(), "B".into()]
        };
        if r.pos - meta_start != meta_size {
            return err(
                "meta size",
                format!(
                    "{meta_size}, but the meta block is {} bytes",
                    r.pos - meta_start
                ),
            );
        }
        Ok(Meta {
            version,
            measurement_setup,
            image_sensor,
            light_source,
            ppmm,
            rgb_scale,
            cosine_flag,
            xml,
            channel_names,
        })
    }

    /// The view list, each view with its light list (which must be the same for every
    /// view), every direction finite.
    fn directions(&mut self) -> Result<(Vec<[f32; 2]>, Vec<[f32; 2]>), DfmfError> {
        let r = self;
        let n_views = r.count("view count", 12)?;
        let mut views = Vec::with_capacity(n_views);
        let mut lights: Vec<[f32; 2]> = Vec::new();
        for v in 0..n_views {
            views.push([r.f32("view theta")?, r.f32("view phi")?]);
            let n_lights = r.count("light count", 8)?;
            let these: Vec<[f32; 2]> = (0..n_lights)
                .map(|_| Ok([r.f32("light theta")?, r.f32("light phi")?]))
                .collect::<Result<_, DfmfError>>()?;
            if v == 0 {
                lights = these;
            } else if these != lights {
                return err(
                    "light list",
                    format!("the light list after view {v} differs from the first"),
                );
            }
        }
        if let Some(d) = views
            .iter()
            .chain(&lights)
            .find(|d| !(d[0].is_finite() && d[1].is_finite()))
        {
            return err("directions", format!("{d:?} is not a finite (theta, phi)"));
        }
        Ok((views, lights))
    }

    /// Channel `i`'s block: its scalar, K and shape, checked against the header and against
    /// the bytes that remain before anything is allocated.
    fn channel(
        &mut self,
        i: usize,
        (rows, cols): (usize, usize),
        k_max: usize,
    ) -> Result<Channel, DfmfError> {
        let r = self;
        let f = |n: &str| format!("channel {i} {n}");
        let size = r.take(&f("scalar size"), 1)?[0];
        let scalar = match size {
            2 => Scalar::F16,
            4 => Scalar::F32,
            8 => Scalar::F64,
            other => return err(&f("scalar size"), format!("{other}, expected 2, 4 or 8")),
        };
        let k = r.u32(&f("K"))? as usize;
        let c_rows = r.u32(&f("rows"))? as usize;
        let c_cols = r.u32(&f("cols"))? as usize;
        if c_rows != rows || c_cols != cols {
            return err(
                &f("shape"),
                format!("{c_rows}x{c_cols}, the header says {rows}x{cols}"),
            );
        }
        if k > k_max {
            return err(&f("K"), format!("{k} exceeds k_max {k_max}"));
        }
        let n_values = (k as u128) * (1 + rows as u128 + cols as u128);
        if n_values * scalar.size() as u128 > r.remaining() as u128 {
            return err(
                &f("K"),
                format!(
                    "{k} components of {rows} + {cols} rows need {} bytes, {} remain",
                    n_values * scalar.size() as u128,
                    r.remaining()
                ),
            );
        }
        let s = r.values(scalar, k);
        let u = r.values(scalar, rows * k);
        let sxv = r.values(scalar, cols * k);
        if let Some(v) = s.iter().chain(&u).chain(&sxv).find(|v| !v.is_finite()) {
            return err(&f("values"), format!("{v} is not finite"));
        }
        Ok(Channel {
            k,
            rows,
            cols,
            s,
            u,
            sxv,
        })
    }

    fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn take(&mut self, field: &str, n: usize) -> Result<&'a [u8], DfmfError> {
        if n > self.remaining() {
            return err(
                field,
                format!(
                    "needs {n} bytes at offset {}, the file ends after {}",
                    self.pos,
                    self.remaining()
                ),
            );
        }
        let out = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn u32(&mut self, field: &str) -> Result<u32, DfmfError> {
        Ok(u32::from_le_bytes(self.take(field, 4)?.try_into().unwrap()))
    }

    fn f32(&mut self, field: &str) -> Result<f32, DfmfError> {
        Ok(f32::from_le_bytes(self.take(field, 4)?.try_into().unwrap()))
    }

    /// A count whose items take at least `min_item_bytes` each, checked against the rest.
    fn count(&mut self, field: &str, min_item_bytes: usize) -> Result<usize, DfmfError> {
        let n = self.u32(field)? as usize;
        if n.saturating_mul(min_item_bytes) > self.remaining() {
            return err(
                field,
                format!(
                    "{n} items cannot fit in the {} bytes that remain",
                    self.remaining()
                ),
            );
        }
        Ok(n)
    }

    /// `n` values (their size was checked by the caller).
    fn values(&mut self, scalar: Scalar, n: usize) -> Vec<f32> {
        let raw = &self.bytes[self.pos..self.pos + n * scalar.size()];
        self.pos += n * scalar.size();
        match scalar {
            Scalar::F16 => raw
                .chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            Scalar::F32 => raw
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect(),
            Scalar::F64 => raw
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()) as f32)
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(version: u32, k: [usize; 3]) -> Dfmf {
        let views = vec![[0.0, 0.0], [0.5, 1.0]];
        let lights = vec![[0.0, 0.0], [0.3, 2.0], [0.7, 4.0]];
        let (rows, cols) = (6, 4 * 2);
        let channels = k
            .iter()
            .enumerate()
            .map(|(c, &k)| Channel {
                k,
                rows,
                cols,
                s: (0..k).map(|i| 16.0 / (1 << i) as f32).collect(),
                u: (0..rows * k)
                    .map(|i| ((i * 7 + c) % 11) as f32 * 0.125 - 0.5)
                    .collect(),
                sxv: (0..cols * k)
                    .map(|i| ((i * 5 + c) % 13) as f32 * 0.25 - 1.5)
                    .collect(),
            })
            .collect();
        Dfmf {
            meta: Meta {
                version,
                measurement_setup: "synthetic".into(),
                image_sensor: "none".into(),
                light_source: "analytic".into(),
                ppmm: 0.8,
                rgb_scale: [1.0; 3],
                cosine_flag: if version > 1 { 1 } else { 0 },
                xml: if version > 2 {
                    "<m/>".into()
                } else {
                    String::new()
                },
                channel_names: if version > 3 {
                    vec!["Y".into(), "U".into(), "V".into()]
                } else {
                    vec!["R".into(), "G".into(), "B".into()]
                },
            },
            views,
            lights,
            width: 4,
            height: 2,
            rotations: Some(vec![]),
            colour_model: 11,
            colour_mean: [0.0; 3],
            colour_matrix: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            channels,
        }
    }

    fn bytes(d: &Dfmf, scalar: Scalar) -> Vec<u8> {
        let mut out = Vec::new();
        d.write(&mut out, scalar).unwrap();
        out
    }

    #[test]
    fn round_trips_in_every_scalar_size_and_meta_version() {
        for version in 1..=4 {
            let d = sample(version, [3, 2, 2]);
            for scalar in [Scalar::F16, Scalar::F32, Scalar::F64] {
                // Values are multiples of 1/8 and small: exact even in half precision.
                assert_eq!(
                    Dfmf::parse(&bytes(&d, scalar)).unwrap(),
                    d,
                    "v{version} {scalar:?}"
                );
            }
        }
        let mut no_rot = sample(4, [1, 1, 1]);
        no_rot.rotations = None;
        let b = bytes(&no_rot, Scalar::F16);
        assert!(b.starts_with(b"!DFMF08FC") && &b[9..10] != b"R");
        assert_eq!(Dfmf::parse(&b).unwrap(), no_rot);
    }

    #[test]
    fn layout_is_byte_exact() {
        let d = sample(4, [3, 2, 2]);
        let b = bytes(&d, Scalar::F16);
        assert_eq!(&b[..10], b"!DFMF08FCR");
        // Meta size counts from its own first byte to the end of the last channel name:
        // 4 + 4 + 240 + 4 + 12 + 4 + (4 + 4) + 4 + 3 x (4 + 1) = 295.
        assert_eq!(u32::from_le_bytes(b[10..14].try_into().unwrap()), 295);
        assert_eq!(u32::from_le_bytes(b[14..18].try_into().unwrap()), 4);
        assert_eq!(&b[18..27], b"synthetic");
        assert!(b[27..98].iter().all(|&x| x == 0));
        // Views and lights follow the meta block; each view repeats the light list.
        let views_at = 10 + 295;
        assert_eq!(
            u32::from_le_bytes(b[views_at..views_at + 4].try_into().unwrap()),
            2
        );
        let per_view = 8 + 4 + 3 * 8;
        let after_views = views_at + 4 + 2 * per_view;
        assert_eq!(
            u32::from_le_bytes(b[after_views..after_views + 4].try_into().unwrap()),
            4,
            "width"
        );
        // Header: width, height, 0 rotations, k_max, colour model, mean, matrix; then the
        // channels with a 1-byte scalar size and K, rows, cols.
        let channels_at = after_views + 4 * 5 + 12 + 36;
        assert_eq!(b[channels_at], 2);
        let total: usize = d
            .channels
            .iter()
            .map(|c| 13 + 2 * c.k * (1 + c.rows + c.cols))
            .sum();
        assert_eq!(b.len(), channels_at + total, "no trailing bytes");
    }

    #[test]
    fn decode_sums_components_and_inverts_model11() {
        let mut d = sample(4, [1, 1, 1]);
        // A one-component file that encodes a constant colour exactly.
        let rgb = [0.2f64, 0.05, 0.1];
        let enc = crate::colour::encode_model11(rgb);
        for (c, ch) in d.channels.iter_mut().enumerate() {
            ch.u = vec![1.0; ch.rows];
            ch.sxv = vec![enc[c] as f32; ch.cols];
        }
        let got = d.decode_rgb(1, 2, 5).unwrap();
        // f32 factors, then the YUV -> RGB cancellation in G: 1e-4 relative.
        assert!(
            (0..3).all(|c| (got[c] - rgb[c]).abs() < 1e-4 * rgb[c]),
            "{got:?}"
        );
    }

    #[test]
    fn half_overflow_is_an_error_and_f32_is_chosen() {
        let mut d = sample(4, [1, 1, 1]);
        d.channels[1].sxv[3] = 1e6;
        assert_eq!(d.scalar_needed(), Scalar::F32);
        let e = d.write(&mut Vec::new(), Scalar::F16).unwrap_err();
        assert!(e.message.contains("half precision"), "{e}");
        assert_eq!(Dfmf::parse(&bytes(&d, Scalar::F32)).unwrap(), d);
        d.channels[0].u[0] = f32::NAN;
        assert_eq!(
            d.write(&mut Vec::new(), Scalar::F32).unwrap_err().field,
            "channel 0 values"
        );
    }

    #[test]
    fn every_truncation_and_corruption_is_an_error_never_a_panic() {
        let good = bytes(&sample(4, [3, 2, 2]), Scalar::F16);
        for len in 0..good.len() {
            assert!(
                Dfmf::parse(&good[..len]).is_err(),
                "a {len}-byte prefix parsed"
            );
        }
        let mut trailing = good.clone();
        trailing.push(0);
        assert_eq!(Dfmf::parse(&trailing).unwrap_err().field, "end of file");
        // Hostile counts: a huge view count, K, or meta size never allocate.
        let mut huge_views = good.clone();
        huge_views[305..309].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(Dfmf::parse(&huge_views).unwrap_err().field, "view count");
        let mut bad_meta = good.clone();
        bad_meta[10..14].copy_from_slice(&12345u32.to_le_bytes());
        assert_eq!(Dfmf::parse(&bad_meta).unwrap_err().field, "meta size");
        // Flip every byte of the header in turn: errors or a valid file, never a panic.
        for i in 0..400.min(good.len()) {
            let mut b = good.clone();
            b[i] ^= 0xff;
            let _ = Dfmf::parse(&b);
        }
        assert_eq!(Dfmf::parse(b"BTF").unwrap_err().field, "signature");
    }

    /// K = 0 needs no data bytes, so only the size bound stops a tiny file from claiming
    /// billions of texels (found by a new user's `btf decode` aborting on allocation).
    #[test]
    fn a_file_with_no_components_and_a_huge_texture_is_refused() {
        let mut d = sample(4, [0, 0, 0]);
        (d.width, d.height) = (60000, 60000);
        for c in &mut d.channels {
            c.cols = 60000 * 60000;
        }
        let b = bytes(&d, Scalar::F16);
        assert!(b.len() < 600, "{} bytes", b.len());
        let e = Dfmf::parse(&b).unwrap_err();
        assert_eq!(e.field, "width x height");
        assert!(e.message.contains("60000 x 60000"), "{e}");
        (d.width, d.height) = (0, 5);
        for c in &mut d.channels {
            c.cols = 0;
        }
        assert_eq!(
            Dfmf::parse(&bytes(&d, Scalar::F16)).unwrap_err().field,
            "width x height"
        );
        // The largest accepted size parses (no components, so no data).
        (d.width, d.height) = (8192, 8192);
        for c in &mut d.channels {
            c.cols = 8192 * 8192;
        }
        assert!(Dfmf::parse(&bytes(&d, Scalar::F16)).is_ok());
    }
}
