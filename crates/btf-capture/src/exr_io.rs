//! EXR input and output through the `exr` crate: RGB images in half or float, with the
//! common lossless compressions (NONE, RLE, ZIPS, ZIP, PIZ) and the lossy ones exr reads
//! (PXR24, B44, B44A, DWAA, DWAB). HTJ2K and ZSTD files are not readable by `exr` and come
//! back as an "unreadable" error that names the file.

use btf_core::io::Durability;
use exr::prelude::{
    Blocks, Compression, Encoding, Image, IntoSample, Layer, LayerAttributes, LineOrder,
    ReadChannels, ReadLayers, RgbaChannels, SpecificChannels, Vec2, WritableImage, f16, read,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A linear RGB image, row-major from the top row, as stored in the file.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height` pixels.
    pub pixels: Vec<[f32; 3]>,
}

impl RgbImage {
    /// Bytes of the pixels of a `width x height` image.
    pub fn bytes(width: usize, height: usize) -> u64 {
        (width * height * std::mem::size_of::<[f32; 3]>()) as u64
    }

    /// A black image.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            pixels: vec![[0.0; 3]; width * height],
        }
    }

    /// The pixel at column `x`, row `y`.
    pub fn at(&self, x: usize, y: usize) -> [f32; 3] {
        self.pixels[y * self.width + x]
    }
}

/// Sample type of the written file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelType {
    /// IEEE half (what capture devices usually write); values above 65504 do not fit.
    #[default]
    Half,
    /// IEEE single precision.
    Float,
}

/// Compression of the written file (all lossless).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExrCompression {
    /// No compression.
    None,
    /// Run-length encoding.
    Rle,
    /// Deflate, one scan line per block.
    Zips,
    /// Deflate, 16 scan lines per block.
    #[default]
    Zip,
    /// Wavelet and Huffman.
    Piz,
}

/// Why an EXR file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ExrError {
    /// The file does not exist.
    #[error("image '{path}' does not exist")]
    Missing {
        /// The file.
        path: PathBuf,
    },
    /// The file exists but is not a readable RGB EXR image.
    #[error("image '{path}' is unreadable: {message}")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// Writing failed.
    #[error("cannot write image '{path}': {message}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A value does not fit in half precision.
    #[error(
        "image '{path}': value {value} at pixel ({x}, {y}) exceeds the half-float range (65504); write it as float"
    )]
    HalfOverflow {
        /// The file.
        path: PathBuf,
        /// The offending value.
        value: f32,
        /// Its column.
        x: usize,
        /// Its row.
        y: usize,
    },
}

/// The most pixels an input image may have (64 Mpixel: 768 MB as f32 RGB); DOME II cameras
/// have a few.
pub const MAX_PIXELS: usize = 1 << 26;

/// Reads the headers first and refuses sizes no camera writes before anything is allocated
/// for the pixels: a hostile or corrupt header (found by fuzzing: a data window whose maximum
/// lies below its minimum) would otherwise ask for petabytes. Compression can shrink a flat
/// image a thousandfold, so the size is bounded absolutely and against 4096 pixels per byte.
/// Returns the headers, for a caller that checks more of them.
pub(crate) fn check_header(path: &Path) -> Result<exr::meta::MetaData, ExrError> {
    let unreadable = |message: String| ExrError::Unreadable {
        path: path.to_owned(),
        message,
    };
    let bytes = std::fs::metadata(path)
        .map_err(|e| unreadable(e.to_string()))?
        .len() as usize;
    let meta =
        exr::meta::MetaData::read_from_file(path, false).map_err(|e| unreadable(e.to_string()))?;
    for h in meta.headers.iter() {
        let (w, ht) = (h.layer_size.width(), h.layer_size.height());
        let pixels = w.checked_mul(ht);
        match pixels {
            Some(n) if n > 0 && n <= MAX_PIXELS && n / 4096 <= bytes => {}
            _ => {
                return Err(unreadable(format!(
                    "header: data window of {w} x {ht} pixels in a file of {bytes} bytes; at most \
                     {MAX_PIXELS} pixels (and 4096 per byte of file) are read"
                )));
            }
        }
    }
    Ok(meta)
}

/// Reads the R, G and B channels of the first RGB layer of an EXR file as f32.
pub fn read_rgb(path: &Path) -> Result<RgbImage, ExrError> {
    if !path.is_file() {
        return Err(ExrError::Missing {
            path: path.to_owned(),
        });
    }
    check_header(path)?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgba_channels(
            |size: Vec2<usize>, _: &RgbaChannels| RgbImage::new(size.width(), size.height()),
            |img: &mut RgbImage, pos: Vec2<usize>, (r, g, b, _a): (f32, f32, f32, f32)| {
                let w = img.width;
                img.pixels[pos.y() * w + pos.x()] = [r, g, b];
            },
        )
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_file(path)
        .map_err(|e| ExrError::Unreadable {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
    Ok(image.layer_data.channel_data.pixels)
}

/// Writes an RGB image atomically (temporary file, then rename).
pub fn write_rgb(
    path: &Path,
    image: &RgbImage,
    pixel_type: PixelType,
    compression: ExrCompression,
) -> Result<(), ExrError> {
    write_rgb_as(path, image, pixel_type, compression, Durability::Synced)
}

/// [`write_rgb`] with the data synced as `durability` says (one of many images whose
/// writer syncs them all at once: [`btf_core::io::sync_file_system`]).
pub fn write_rgb_as(
    path: &Path,
    image: &RgbImage,
    pixel_type: PixelType,
    compression: ExrCompression,
    durability: Durability,
) -> Result<(), ExrError> {
    let write_err = |message: String| ExrError::Write {
        path: path.to_owned(),
        message,
    };
    if pixel_type == PixelType::Half {
        let limit = f16::MAX.to_f32();
        if let Some((i, v)) = image
            .pixels
            .iter()
            .enumerate()
            .flat_map(|(i, p)| p.iter().map(move |v| (i, *v)))
            .find(|(_, v)| v.is_finite() && v.abs() > limit)
        {
            return Err(ExrError::HalfOverflow {
                path: path.to_owned(),
                value: v,
                x: i % image.width,
                y: i / image.width,
            });
        }
    }
    let encoding = Encoding {
        compression: match compression {
            ExrCompression::None => Compression::Uncompressed,
            ExrCompression::Rle => Compression::RLE,
            ExrCompression::Zips => Compression::ZIP1,
            ExrCompression::Zip => Compression::ZIP16,
            ExrCompression::Piz => Compression::PIZ,
        },
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let result: Result<(), exr::error::Error> =
        btf_core::io::write_atomically_as(path, durability, |out| match pixel_type {
            PixelType::Half => write_layer(out, image, encoding, f16::from_f32),
            PixelType::Float => write_layer(out, image, encoding, |v| v),
        });
    result.map_err(|e| write_err(e.to_string()))
}

/// Encodes `image` as one RGB layer with samples converted by `convert` (f16 or f32).
fn write_layer<T: IntoSample>(
    out: &mut (impl std::io::Write + std::io::Seek),
    image: &RgbImage,
    encoding: Encoding,
    convert: impl Fn(f32) -> T + Sync,
) -> Result<(), exr::error::Error> {
    let channels = SpecificChannels::rgb(|pos: Vec2<usize>| {
        let [r, g, b] = image.pixels[pos.y() * image.width + pos.x()].map(&convert);
        (r, g, b)
    });
    let layer = Layer::new(
        (image.width, image.height),
        LayerAttributes::default(),
        encoding,
        channels,
    );
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_image() -> RgbImage {
        let mut img = RgbImage::new(5, 3);
        for (i, p) in img.pixels.iter_mut().enumerate() {
            *p = [i as f32 * 0.25, 1000.0 - i as f32, (i as f32).sqrt()];
        }
        img.pixels[7] = [f32::NAN, f32::INFINITY, -2.0];
        img
    }

    #[test]
    fn round_trips_in_every_compression_and_type() {
        let dir = tempfile::tempdir().unwrap();
        let img = sample_image();
        for pixel_type in [PixelType::Half, PixelType::Float] {
            for c in [
                ExrCompression::None,
                ExrCompression::Rle,
                ExrCompression::Zips,
                ExrCompression::Zip,
                ExrCompression::Piz,
            ] {
                let path = dir.path().join(format!("{pixel_type:?}-{c:?}.exr"));
                write_rgb(&path, &img, pixel_type, c).unwrap();
                let back = read_rgb(&path).unwrap();
                assert_eq!((back.width, back.height), (5, 3));
                for (a, b) in back
                    .pixels
                    .iter()
                    .flatten()
                    .zip(img.pixels.iter().flatten())
                {
                    let tol = if pixel_type == PixelType::Half {
                        1e-3 * b.abs()
                    } else {
                        0.0
                    };
                    assert!(
                        (a.is_nan() && b.is_nan()) || a == b || (a - b).abs() <= tol,
                        "{pixel_type:?} {c:?}: {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn bad_files_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.exr");
        assert!(matches!(read_rgb(&missing), Err(ExrError::Missing { .. })));
        let garbage = dir.path().join("garbage.exr");
        std::fs::write(&garbage, b"this is not an exr file").unwrap();
        let e = read_rgb(&garbage).unwrap_err();
        assert!(e.to_string().contains("garbage.exr"), "{e}");
        let mut hot = RgbImage::new(2, 2);
        hot.pixels[3] = [1e5, 0.0, 0.0];
        let e = write_rgb(
            &dir.path().join("hot.exr"),
            &hot,
            PixelType::Half,
            ExrCompression::Zip,
        );
        assert!(matches!(e, Err(ExrError::HalfOverflow { x: 1, y: 1, .. })));
        assert!(!dir.path().join("hot.exr").exists());
    }
}
