//! Captures as a lab hands them over: the capture manifest (TOML), the device geometry
//! (pinhole cameras, point-light LEDs, the turntable; nominal DOME II in [`device::dome2`]),
//! EXR input and output, the sample's height map (`height`), and a one-pass validation of every image.
//!
//! It depends only on btf-core. It knows nothing of resampling, compression or rendering,
//! and nothing of the synthetic material: a real capture and a simulated one go through
//! exactly the same code.

pub mod device;
pub mod exr_io;
pub mod height;
pub mod manifest;
pub mod validate;

pub use device::{Camera, Device, Led, Turntable};
pub use exr_io::{
    ExrCompression, ExrError, PixelType, RgbImage, read_rgb, write_rgb, write_rgb_as,
};
pub use height::{HeightMap, HeightMapFile, SampleSurface};
pub use manifest::{ImageRef, ImageTable, Manifest, ManifestError, SamplePlane, Sensor};
pub use validate::{ValidationReport, validate_images};
