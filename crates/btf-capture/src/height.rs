//! The sample's surface: a height map, as DOME II's structured-light scan measures it.
//!
//! Pile fabrics are millimetres thick, and at a 75 degree view a height error of 1 mm moves
//! the projected point by 3.7 mm, so a capture may come with a height map and the resampler
//! projects every texel through its surface point. The map is a regular grid of heights in
//! millimetres above the sample plane (z = 0), centred on the turntable axis like the
//! sample: sample (i, j) lies at x = ((i + 0.5) / W - 0.5) * extent_x,
//! y = ((j + 0.5) / H - 0.5) * extent_y, so row 0 is at -y, as texel row 0 is. Between
//! samples the height is bilinear; beyond the outermost sample centres it is held at the
//! edge value. The surface normal comes from central differences of the samples,
//! interpolated bilinearly, so it varies smoothly across cells.
//!
//! A map is an EXR file (one channel, or the first of `Z`, `Y`, `R`; half or float) or a
//! 16-bit greyscale PNG whose 0 and 65535 map to `png_range_mm`.

use crate::exr_io::{ExrError, check_header};
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Heights further than this from the sample plane are refused as a unit mistake: a pile
/// fabric is a few millimetres thick (a map in micrometres would read as metres of relief).
pub const MAX_HEIGHT_MM: f64 = 25.0;

/// The most samples per side a height map may have.
pub const MAX_SIDE: u32 = 8192;

/// The `[height_map]` table of a manifest: where the map is and what it spans.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeightMapFile {
    /// The map file (EXR, or 16-bit greyscale PNG), relative to the manifest's folder.
    pub path: String,
    /// Width (along +x) and height (along +y) the map spans, mm, centred on the turntable
    /// axis; it must cover the material region (`sample.size_mm`).
    pub extent_mm: [f64; 2],
    /// Samples (W, H) of the map; the file must have exactly this size.
    pub resolution: [u32; 2],
    /// For a PNG: the heights, mm, that the values 0 and 65535 stand for. Not allowed for
    /// an EXR, whose values are millimetres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub png_range_mm: Option<[f64; 2]>,
}

/// A loaded height map: heights in mm on a regular grid.
#[derive(Clone, Debug, PartialEq)]
pub struct HeightMap {
    /// The extent, mm, centred on the turntable axis.
    pub extent_mm: [f64; 2],
    /// Samples per side (W, H).
    pub resolution: [usize; 2],
    /// Heights, mm, row-major, row 0 at -y.
    pub heights_mm: Vec<f32>,
}

/// A height map with the manifest entry it was loaded from.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleSurface {
    /// The manifest's `[height_map]` table.
    pub file: HeightMapFile,
    /// The heights.
    pub map: HeightMap,
}

impl SampleSurface {
    /// The map in one line: file, samples, extent and height range.
    pub fn describe(&self) -> String {
        let (lo, hi) = self.map.height_range_mm();
        let ([w, h], [ew, eh]) = (self.map.resolution, self.map.extent_mm);
        format!(
            "'{}', {w} x {h} samples over {ew} x {eh} mm, heights {lo:.3} to {hi:.3} mm",
            self.file.path
        )
    }
}

impl HeightMap {
    /// A map of zeros: the flat sample.
    pub fn flat(extent_mm: [f64; 2], resolution: [usize; 2]) -> Self {
        Self {
            extent_mm,
            resolution,
            heights_mm: vec![0.0; resolution[0] * resolution[1]],
        }
    }

    /// The distance between neighbouring samples along x and y, mm.
    pub fn spacing_mm(&self) -> [f64; 2] {
        [
            self.extent_mm[0] / self.resolution[0] as f64,
            self.extent_mm[1] / self.resolution[1] as f64,
        ]
    }

    /// Whether (x, y) lies within the map's extent.
    pub fn covers(&self, x: f64, y: f64) -> bool {
        x.abs() <= self.extent_mm[0] / 2.0 && y.abs() <= self.extent_mm[1] / 2.0
    }

    /// The highest sample, mm.
    pub fn max_height_mm(&self) -> f64 {
        self.height_range_mm().1
    }

    /// The lowest and the highest sample, mm.
    pub fn height_range_mm(&self) -> (f64, f64) {
        self.heights_mm
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &h| {
                (lo.min(h as f64), hi.max(h as f64))
            })
    }

    fn at(&self, i: usize, j: usize) -> f64 {
        self.heights_mm[j * self.resolution[0] + i] as f64
    }

    /// The four samples around (x, y) and the bilinear weights: (i0, i1, j0, j1, fx, fy),
    /// with indices clamped to the map.
    fn cell(&self, x: f64, y: f64) -> (usize, usize, usize, usize, f64, f64) {
        let [w, h] = self.resolution;
        let [sx, sy] = self.spacing_mm();
        let gx = ((x + self.extent_mm[0] / 2.0) / sx - 0.5).clamp(0.0, (w - 1) as f64);
        let gy = ((y + self.extent_mm[1] / 2.0) / sy - 0.5).clamp(0.0, (h - 1) as f64);
        let (i0, j0) = (gx.floor() as usize, gy.floor() as usize);
        let (i1, j1) = ((i0 + 1).min(w - 1), (j0 + 1).min(h - 1));
        (i0, i1, j0, j1, gx - i0 as f64, gy - j0 as f64)
    }

    fn bilinear(&self, x: f64, y: f64, value: impl Fn(usize, usize) -> f64) -> f64 {
        let (i0, i1, j0, j1, fx, fy) = self.cell(x, y);
        (1.0 - fy) * ((1.0 - fx) * value(i0, j0) + fx * value(i1, j0))
            + fy * ((1.0 - fx) * value(i0, j1) + fx * value(i1, j1))
    }

    /// The height at (x, y), mm.
    pub fn height_mm(&self, x: f64, y: f64) -> f64 {
        self.bilinear(x, y, |i, j| self.at(i, j))
    }

    /// The gradient (dh/dx, dh/dy) at (x, y): central differences at the samples (one-sided
    /// at the border), interpolated bilinearly.
    pub fn gradient(&self, x: f64, y: f64) -> DVec2 {
        let [w, h] = self.resolution;
        let [sx, sy] = self.spacing_mm();
        let diff = |lo: usize, hi: usize, step: f64, v: &dyn Fn(usize) -> f64| {
            if hi == lo {
                0.0
            } else {
                (v(hi) - v(lo)) / ((hi - lo) as f64 * step)
            }
        };
        let dx = |i: usize, j: usize| {
            diff(i.saturating_sub(1), (i + 1).min(w - 1), sx, &|k| {
                self.at(k, j)
            })
        };
        let dy = |i: usize, j: usize| {
            diff(j.saturating_sub(1), (j + 1).min(h - 1), sy, &|k| {
                self.at(i, k)
            })
        };
        DVec2::new(self.bilinear(x, y, dx), self.bilinear(x, y, dy))
    }

    /// The unit surface normal at (x, y).
    pub fn normal(&self, x: f64, y: f64) -> DVec3 {
        let g = self.gradient(x, y);
        DVec3::new(-g.x, -g.y, 1.0).normalize()
    }

    /// Loads and checks the map that `file` describes; relative paths are resolved against
    /// `base_dir`. Errors are (field, message), with the field as a TOML path.
    pub fn load(
        file: &HeightMapFile,
        base_dir: &Path,
        size_mm: [f64; 2],
    ) -> Result<Self, (String, String)> {
        let err = |field: &str, message: String| Err((format!("height_map.{field}"), message));
        let ext = file.extent_mm;
        if !ext.iter().all(|e| e.is_finite() && *e > 0.0) {
            return err(
                "extent_mm",
                format!("{ext:?} must be a positive width and height in mm"),
            );
        }
        if ext[0] < size_mm[0] || ext[1] < size_mm[1] {
            return err(
                "extent_mm",
                format!(
                    "{ext:?} does not cover the material region sample.size_mm = {size_mm:?}: every \
                     texel needs a height"
                ),
            );
        }
        let res = file.resolution;
        if res.iter().any(|&r| !(2..=MAX_SIDE).contains(&r)) {
            return err(
                "resolution",
                format!("{res:?} must be between 2 and {MAX_SIDE} samples per side"),
            );
        }
        let path = base_dir.join(&file.path);
        let kind = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        // Each reader compares the file's header (size, channels, sample type) with this
        // entry before it decodes anything, so a hostile map is refused in bounded memory.
        let size = [res[0] as usize, res[1] as usize];
        let heights = match kind.as_deref() {
            Some("exr") => {
                if file.png_range_mm.is_some() {
                    return err(
                        "png_range_mm",
                        "is for 16-bit PNG maps only; an EXR map holds millimetres".into(),
                    );
                }
                read_exr_heights(&path, res)?
            }
            Some("png") => {
                let Some([lo, hi]) = file.png_range_mm else {
                    return err(
                        "png_range_mm",
                        "is missing: a PNG map needs the heights in mm that 0 and 65535 stand for, \
                         for example [-2.0, 2.0]"
                            .into(),
                    );
                };
                if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                    return err(
                        "png_range_mm",
                        format!("[{lo}, {hi}] must be two finite heights in mm, low < high"),
                    );
                }
                read_png_heights(&path, res, lo, hi)?
            }
            _ => {
                return err(
                    "path",
                    format!(
                        "'{}' is neither .exr nor .png: expected an EXR height map or a 16-bit \
                         greyscale PNG",
                        file.path
                    ),
                );
            }
        };
        if let Some((k, h)) = heights
            .iter()
            .enumerate()
            .find(|(_, h)| !(h.is_finite() && (**h as f64).abs() <= MAX_HEIGHT_MM))
        {
            let (x, y) = (k % size[0], k / size[0]);
            let what = if h.is_finite() {
                format!(
                    "{h} mm is further than {MAX_HEIGHT_MM} mm from the sample plane (heights are \
                     in mm; is the map in micrometres?)"
                )
            } else {
                format!("{h} is not a finite height")
            };
            return err(
                "path",
                format!("'{}' at sample ({x}, {y}): {what}", path.display()),
            );
        }
        Ok(Self {
            extent_mm: ext,
            resolution: size,
            heights_mm: heights,
        })
    }

    /// Writes the map as a one-channel (`Z`) float EXR, atomically.
    pub fn write_exr(&self, path: &Path) -> Result<(), ExrError> {
        use exr::prelude::*;
        let [w, _] = self.resolution;
        let channels = SpecificChannels::build()
            .with_channel("Z")
            .with_pixel_fn(|pos: Vec2<usize>| (self.heights_mm[pos.y() * w + pos.x()],));
        let layer = Layer::new(
            (self.resolution[0], self.resolution[1]),
            LayerAttributes::default(),
            Encoding::SMALL_LOSSLESS,
            channels,
        );
        let result: std::result::Result<(), exr::error::Error> =
            btf_core::io::write_atomically(path, |out| {
                Image::from_layer(layer)
                    .write()
                    .non_parallel()
                    .to_buffered(out)
            });
        result.map_err(|e| ExrError::Write {
            path: path.to_owned(),
            message: e.to_string(),
        })
    }
}

/// The error for a map whose size is not the manifest's `resolution`.
fn wrong_size(path: &Path, res: [u32; 2], w: usize, h: usize) -> (String, String) {
    (
        "height_map.resolution".into(),
        format!("{res:?}, but '{}' is {w} x {h} samples", path.display()),
    )
}

/// The error for a map file that cannot be used, naming it.
fn bad_file(message: String) -> (String, String) {
    ("height_map.path".into(), message)
}

/// The most channels a height-map EXR may have: a map has one, an RGB(A) image a few.
pub const MAX_EXR_CHANNELS: usize = 16;

/// The heights of an EXR height map of `res` samples: its only channel, or the first of Z,
/// Y, R, half or float. The header is checked against `res` and the chosen channel before
/// any pixel is decoded, and only that channel is kept.
fn read_exr_heights(path: &Path, res: [u32; 2]) -> Result<Vec<f32>, (String, String)> {
    use exr::prelude::*;
    if !path.is_file() {
        return Err(bad_file(format!("'{}' does not exist", path.display())));
    }
    // The headers, read once and checked for sizes no camera writes.
    let meta = check_header(path).map_err(|e| bad_file(e.to_string()))?;
    let Some(header) = meta.headers.first() else {
        return Err(bad_file(format!("'{}' has no image in it", path.display())));
    };
    let (w, h) = (header.layer_size.width(), header.layer_size.height());
    if [w, h] != [res[0] as usize, res[1] as usize] {
        return Err(wrong_size(path, res, w, h));
    }
    let list = &header.channels.list;
    if list.len() > MAX_EXR_CHANNELS {
        return Err(bad_file(format!(
            "'{}' has {} channels: expected one channel, or one named Z, Y or R among at most \
             {MAX_EXR_CHANNELS}",
            path.display(),
            list.len()
        )));
    }
    let channel = if list.len() == 1 {
        &list[0]
    } else {
        ["Z", "Y", "R"]
            .iter()
            .find_map(|name| list.iter().find(|c| c.name.to_string() == *name))
            .ok_or_else(|| {
                let names: Vec<String> = list.iter().map(|c| c.name.to_string()).collect();
                bad_file(format!(
                    "'{}' has channels {names:?}: expected one channel, or one named Z, Y or R",
                    path.display()
                ))
            })?
    };
    if !matches!(channel.sample_type, SampleType::F16 | SampleType::F32)
        || channel.sampling != Vec2(1, 1)
    {
        return Err(bad_file(format!(
            "'{}': channel {} is {:?} sampled every {:?}: expected half or float heights at \
             every pixel",
            path.display(),
            channel.name,
            channel.sample_type,
            channel.sampling
        )));
    }
    let name = channel.name.clone();
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .specific_channels()
        .required(name)
        .collect_pixels(
            move |size: Vec2<usize>, _| (size.width(), vec![0f32; size.area()]),
            |(w, px): &mut (usize, Vec<f32>), pos: Vec2<usize>, (z,): (f32,)| {
                px[pos.y() * *w + pos.x()] = z;
            },
        )
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_file(path)
        .map_err(|e| {
            bad_file(format!(
                "'{}' is not a readable EXR image: {e}",
                path.display()
            ))
        })?;
    let layer = image.layer_data;
    if [layer.size.width(), layer.size.height()] != [w, h] {
        return Err(wrong_size(
            path,
            res,
            layer.size.width(),
            layer.size.height(),
        ));
    }
    Ok(layer.channel_data.pixels.1)
}

/// The heights of a 16-bit greyscale PNG height map of `res` samples, 0..65535 mapped to
/// lo..hi. The header's size and colour type are checked before the pixels are decoded.
fn read_png_heights(
    path: &Path,
    res: [u32; 2],
    lo: f64,
    hi: f64,
) -> Result<Vec<f32>, (String, String)> {
    use image::ImageDecoder;
    if !path.is_file() {
        return Err(bad_file(format!("'{}' does not exist", path.display())));
    }
    let decoder = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| bad_file(format!("cannot read '{}': {e}", path.display())))?
        .into_decoder()
        .map_err(|e| {
            bad_file(format!(
                "'{}' is not a readable PNG image: {e}",
                path.display()
            ))
        })?;
    let (w, h) = decoder.dimensions();
    if [w, h] != res {
        return Err(wrong_size(path, res, w as usize, h as usize));
    }
    if decoder.color_type() != image::ColorType::L16 {
        return Err(bad_file(format!(
            "'{}' is {:?}: expected a 16-bit greyscale PNG",
            path.display(),
            decoder.color_type()
        )));
    }
    let image = image::DynamicImage::from_decoder(decoder).map_err(|e| {
        bad_file(format!(
            "'{}' is not a readable PNG image: {e}",
            path.display()
        ))
    })?;
    let image::DynamicImage::ImageLuma16(grey) = image else {
        return Err(bad_file(format!(
            "'{}' is {:?}: expected a 16-bit greyscale PNG",
            path.display(),
            image.color()
        )));
    };
    let scale = (hi - lo) / 65535.0;
    Ok(grey
        .pixels()
        .map(|p| (lo + p.0[0] as f64 * scale) as f32)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> HeightMap {
        let mut m = HeightMap::flat([20.0, 10.0], [w, h]);
        let [sx, sy] = m.spacing_mm();
        for j in 0..h {
            for i in 0..w {
                let (x, y) = ((i as f64 + 0.5) * sx - 10.0, (j as f64 + 0.5) * sy - 5.0);
                m.heights_mm[j * w + i] = f(x, y) as f32;
            }
        }
        m
    }

    #[test]
    fn a_plane_is_reproduced_exactly_with_its_normal() {
        let m = map(40, 20, |x, y| 0.25 * x - 0.5 * y + 1.0);
        for (x, y) in [(0.0, 0.0), (3.3, -2.1), (-9.0, 4.0)] {
            assert!((m.height_mm(x, y) - (0.25 * x - 0.5 * y + 1.0)).abs() < 1e-5);
            let g = m.gradient(x, y);
            assert!((g - DVec2::new(0.25, -0.5)).length() < 1e-5, "{g}");
        }
        let n = m.normal(1.0, 1.0);
        assert!((n - DVec3::new(-0.25, 0.5, 1.0).normalize()).length() < 1e-5);
        // Held at the edge value beyond the outermost sample centres.
        assert_eq!(m.height_mm(-10.0, 0.0), m.height_mm(-9.75, 0.0));
    }

    #[test]
    fn a_flat_map_has_zero_height_and_the_plane_normal_exactly() {
        let m = HeightMap::flat([20.0, 20.0], [8, 8]);
        assert_eq!(m.height_mm(1.234, -5.0), 0.0);
        assert_eq!(m.normal(1.234, -5.0), DVec3::Z);
    }

    fn entry(path: &str) -> HeightMapFile {
        HeightMapFile {
            path: path.into(),
            extent_mm: [20.0, 10.0],
            resolution: [40, 20],
            png_range_mm: None,
        }
    }

    #[test]
    fn exr_and_png_maps_load_and_bad_ones_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let m = map(40, 20, |x, y| (x * 0.3).sin() + 0.1 * y);
        m.write_exr(&dir.path().join("h.exr")).unwrap();
        let loaded = HeightMap::load(&entry("h.exr"), dir.path(), [20.0, 10.0]).unwrap();
        assert_eq!(loaded, m);

        // 16-bit PNG over [-2, 2] mm.
        let png = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(40, 20, |i, _| {
            image::Luma([(i * 1000) as u16])
        });
        png.save(dir.path().join("h.png")).unwrap();
        let mut e = entry("h.png");
        e.png_range_mm = Some([-2.0, 2.0]);
        let loaded = HeightMap::load(&e, dir.path(), [20.0, 10.0]).unwrap();
        assert!((loaded.heights_mm[1] as f64 - (-2.0 + 4.0 * 1000.0 / 65535.0)).abs() < 1e-6);

        let field = |e: &HeightMapFile| {
            HeightMap::load(e, dir.path(), [20.0, 10.0])
                .map(|_| ())
                .unwrap_err()
        };
        let mut wrong = entry("h.exr");
        wrong.resolution = [41, 20];
        let (f, msg) = field(&wrong);
        assert!(
            f == "height_map.resolution" && msg.contains("40 x 20"),
            "{f}: {msg}"
        );
        let mut wrong = entry("h.exr");
        wrong.extent_mm = [-20.0, 10.0];
        assert_eq!(field(&wrong).0, "height_map.extent_mm");
        let mut wrong = entry("h.exr");
        wrong.extent_mm = [10.0, 10.0];
        let (f, msg) = field(&wrong);
        assert!(
            f == "height_map.extent_mm" && msg.contains("cover"),
            "{msg}"
        );
        assert_eq!(field(&entry("h.png")).0, "height_map.png_range_mm");
        let mut wrong = entry("h.exr");
        wrong.png_range_mm = Some([0.0, 1.0]);
        assert_eq!(field(&wrong).0, "height_map.png_range_mm");
        std::fs::write(dir.path().join("text.exr"), "not an image").unwrap();
        let (f, msg) = field(&entry("text.exr"));
        assert!(f == "height_map.path" && msg.contains("text.exr"), "{msg}");
        assert_eq!(field(&entry("h.tiff")).0, "height_map.path");
        assert!(field(&entry("missing.exr")).1.contains("does not exist"));
        // 8-bit PNG.
        image::GrayImage::new(40, 20)
            .save(dir.path().join("h8.png"))
            .unwrap();
        let mut e8 = entry("h8.png");
        e8.png_range_mm = Some([0.0, 1.0]);
        assert!(field(&e8).1.contains("16-bit"), "{}", field(&e8).1);

        let mut bad = m.clone();
        bad.heights_mm[45] = f32::NAN;
        bad.write_exr(&dir.path().join("nan.exr")).unwrap();
        let (f, msg) = field(&entry("nan.exr"));
        assert!(
            f == "height_map.path" && msg.contains("(5, 1)") && msg.contains("NaN"),
            "{msg}"
        );
        let mut microns = m.clone();
        microns.heights_mm[3] = 1500.0;
        microns.write_exr(&dir.path().join("um.exr")).unwrap();
        assert!(field(&entry("um.exr")).1.contains("micrometres"));
    }
}
