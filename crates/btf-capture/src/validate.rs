//! One pass over every image of a capture that reports all problems at once: missing
//! files, unreadable files, wrong sizes and non-finite pixels, plus saturation counts.
//!
//! A lab wants the whole list after a capture, not the first error after an hour of
//! resampling; so nothing here stops at the first problem.

use crate::exr_io::{ExrError, read_rgb};
use crate::manifest::{ImageRef, Manifest};
use rayon::prelude::*;
use std::fmt;
use std::path::PathBuf;

/// What is wrong with one image.
#[derive(Clone, Debug, PartialEq)]
pub enum Problem {
    /// The file does not exist.
    Missing,
    /// The file cannot be decoded.
    Unreadable(String),
    /// The image size differs from the camera's.
    WrongSize {
        /// Width and height found in the file.
        found: [usize; 2],
        /// Width and height the manifest's camera has.
        expected: [u32; 2],
    },
    /// The image has NaN or infinite pixel values (dead pixels); they will be masked.
    NonFinite {
        /// Number of non-finite channel values.
        count: usize,
    },
}

/// One image's problem.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageProblem {
    /// The image.
    pub path: PathBuf,
    /// Rotation, camera and LED indices.
    pub indices: [u32; 3],
    /// What is wrong.
    pub problem: Problem,
}

/// The result of checking every image of a capture.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ValidationReport {
    /// Number of images the manifest lists.
    pub n_images: usize,
    /// Every problem found, in image order.
    pub problems: Vec<ImageProblem>,
    /// Channel values at or above the sensor's saturation level.
    pub n_saturated: u64,
    /// Negative channel values (noise around black; kept, but worth knowing).
    pub n_negative: u64,
    /// Largest finite channel value over the capture.
    pub max_value: f32,
}

impl ValidationReport {
    /// True when no image is missing, unreadable or of the wrong size (non-finite pixels
    /// are masked later and do not make a capture unusable).
    pub fn is_usable(&self) -> bool {
        self.problems
            .iter()
            .all(|p| matches!(p.problem, Problem::NonFinite { .. }))
    }

    fn count(&self, pred: impl Fn(&Problem) -> bool) -> usize {
        self.problems.iter().filter(|p| pred(&p.problem)).count()
    }
}

impl fmt::Display for ValidationReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let missing = self.count(|p| matches!(p, Problem::Missing));
        let unreadable = self.count(|p| matches!(p, Problem::Unreadable(_)));
        let wrong_size = self.count(|p| matches!(p, Problem::WrongSize { .. }));
        let non_finite_images = self.count(|p| matches!(p, Problem::NonFinite { .. }));
        let non_finite_values: usize = self
            .problems
            .iter()
            .map(|p| {
                if let Problem::NonFinite { count } = p.problem {
                    count
                } else {
                    0
                }
            })
            .sum();
        writeln!(f, "{} images checked", self.n_images)?;
        writeln!(f, "  missing:      {missing}")?;
        writeln!(f, "  unreadable:   {unreadable}")?;
        writeln!(f, "  wrong size:   {wrong_size}")?;
        writeln!(
            f,
            "  non-finite:   {non_finite_values} values in {non_finite_images} images"
        )?;
        writeln!(f, "  saturated:    {} values", self.n_saturated)?;
        writeln!(f, "  negative:     {} values", self.n_negative)?;
        writeln!(f, "  max value:    {}", self.max_value)?;
        const SHOWN: usize = 20;
        for p in self.problems.iter().take(SHOWN) {
            let [r, c, l] = p.indices;
            let what = match &p.problem {
                Problem::Missing => "missing".to_owned(),
                Problem::Unreadable(m) => format!("unreadable: {m}"),
                Problem::WrongSize { found, expected } => format!(
                    "is {}x{}, the manifest says {}x{}",
                    found[0], found[1], expected[0], expected[1]
                ),
                Problem::NonFinite { count } => format!("{count} non-finite values"),
            };
            writeln!(
                f,
                "  '{}' (rotation {r}, camera {c}, led {l}): {what}",
                p.path.display()
            )?;
        }
        if self.problems.len() > SHOWN {
            writeln!(f, "  ... and {} more", self.problems.len() - SHOWN)?;
        }
        Ok(())
    }
}

/// Checks every image of `manifest`, in parallel; `on_image` is called once per image
/// (for a progress bar).
pub fn validate_images(manifest: &Manifest, on_image: impl Fn() + Sync) -> ValidationReport {
    let saturation = manifest
        .sensor
        .saturation
        .map(|s| s as f32)
        .unwrap_or(f32::INFINITY);
    let refs = manifest.image_refs();
    let results: Vec<(Option<ImageProblem>, u64, u64, f32)> = refs
        .par_iter()
        .map(|r| {
            let out = check_one(manifest, r, saturation);
            on_image();
            out
        })
        .collect();
    let mut report = ValidationReport {
        n_images: refs.len(),
        ..Default::default()
    };
    for (problem, saturated, negative, max) in results {
        report.problems.extend(problem);
        report.n_saturated += saturated;
        report.n_negative += negative;
        report.max_value = report.max_value.max(max);
    }
    report
}

fn check_one(m: &Manifest, r: &ImageRef, saturation: f32) -> (Option<ImageProblem>, u64, u64, f32) {
    let problem = |problem| ImageProblem {
        path: r.path.clone(),
        indices: [r.rotation, r.camera, r.led],
        problem,
    };
    let image = match read_rgb(&r.path) {
        Ok(image) => image,
        Err(ExrError::Missing { .. }) => return (Some(problem(Problem::Missing)), 0, 0, 0.0),
        Err(e) => return (Some(problem(Problem::Unreadable(e.to_string()))), 0, 0, 0.0),
    };
    let expected = m.device.cameras[r.camera as usize].image_size;
    if [image.width as u32, image.height as u32] != expected {
        let found = [image.width, image.height];
        return (
            Some(problem(Problem::WrongSize { found, expected })),
            0,
            0,
            0.0,
        );
    }
    let (mut non_finite, mut saturated, mut negative, mut max) = (0usize, 0u64, 0u64, 0.0f32);
    for &v in image.pixels.iter().flatten() {
        if !v.is_finite() {
            non_finite += 1;
        } else {
            saturated += (v >= saturation) as u64;
            negative += (v < 0.0) as u64;
            max = max.max(v);
        }
    }
    let p = (non_finite > 0).then(|| problem(Problem::NonFinite { count: non_finite }));
    (p, saturated, negative, max)
}
