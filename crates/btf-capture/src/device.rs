//! Device geometry: pinhole cameras, point-light LEDs and the turntable.
//!
//! World frame: the origin is the turntable centre on the sample surface, +z points up out
//! of the sample, lengths are millimetres. At turntable angle 0 the sample frame is the
//! world frame; at angle `a` the sample is rotated by `a` counter-clockwise (seen from
//! above) about the turntable axis, so a sample point `p` lies at `R(a) p` in the world.
//!
//! Cameras follow the OpenCV pinhole convention: `p_cam = R (p_world - C)` with the rows of
//! `R` being the camera's right, down and forward axes; pixel `(i, j)` covers
//! `[i, i + 1) x [j, j + 1)`, so its centre is at `(i + 0.5, j + 0.5)`, and
//! `u = fx x / z + cx`, `v = fy y / z + cy`. Lens distortion is not modelled: undistort
//! images before they enter the pipeline.

use glam::{DMat3, DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// A calibrated pinhole camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// A name for messages (for example "cam03").
    pub name: String,
    /// Image width and height in pixels.
    pub image_size: [u32; 2],
    /// Focal lengths (fx, fy) in pixels.
    pub focal_px: [f64; 2],
    /// Principal point (cx, cy) in pixels, measured from the top-left image corner.
    pub principal_px: [f64; 2],
    /// Centre of projection in the world, mm.
    pub position_mm: [f64; 3],
    /// World-to-camera rotation, row-major: rows are the camera's right, down and forward
    /// axes in world coordinates.
    pub world_to_camera: [[f64; 3]; 3],
}

/// A LED, modelled as an isotropic point light.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Led {
    /// Position in the world, mm.
    pub position_mm: [f64; 3],
    /// Radiant intensity per colour channel, in pixel units times mm^2: a surface facing the
    /// LED at distance `d` mm receives irradiance `intensity_rgb / d^2`.
    pub intensity_rgb: [f64; 3],
}

/// The turntable that rotates the sample between exposures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Turntable {
    /// Rotation axis in the world through the origin (normally +z).
    pub axis: [f64; 3],
    /// The device's usual number of evenly spaced steps per revolution.
    pub steps: u32,
}

/// A whole acquisition device.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Device {
    /// Device name (for example "dome2").
    pub name: String,
    /// Free text: where the geometry comes from (nominal, a calibration run...).
    #[serde(default)]
    pub description: String,
    /// The turntable.
    pub turntable: Turntable,
    /// The cameras, in index order.
    pub cameras: Vec<Camera>,
    /// The LEDs, in index order.
    pub leds: Vec<Led>,
}

impl Camera {
    /// The centre of projection in the world.
    pub fn centre(&self) -> DVec3 {
        DVec3::from_array(self.position_mm)
    }

    /// The world-to-camera rotation as a matrix.
    pub fn rotation(&self) -> DMat3 {
        // glam matrices are column-major; the stored rows become the columns of R^T.
        DMat3::from_cols_array_2d(&self.world_to_camera).transpose()
    }

    /// Projects a world point to continuous pixel coordinates, or `None` behind the camera.
    pub fn project(&self, p_world: DVec3) -> Option<DVec2> {
        let p = self.rotation() * (p_world - self.centre());
        if p.z <= 0.0 {
            return None;
        }
        Some(DVec2::new(
            self.focal_px[0] * p.x / p.z + self.principal_px[0],
            self.focal_px[1] * p.y / p.z + self.principal_px[1],
        ))
    }

    /// The unit world direction of the ray through continuous pixel coordinates `pixel`.
    pub fn pixel_ray(&self, pixel: DVec2) -> DVec3 {
        let cam = DVec3::new(
            (pixel.x - self.principal_px[0]) / self.focal_px[0],
            (pixel.y - self.principal_px[1]) / self.focal_px[1],
            1.0,
        );
        (self.rotation().transpose() * cam).normalize()
    }

    /// A camera at `position` looking at `target`, with the image's right axis along the
    /// projection of `right` onto the image plane.
    pub fn look_at(
        name: &str,
        position: DVec3,
        target: DVec3,
        right: DVec3,
        image_size: [u32; 2],
        focal_px: f64,
    ) -> Self {
        let forward = (target - position).normalize();
        let right = (right - forward * forward.dot(right)).normalize();
        let down = forward.cross(right);
        Self {
            name: name.to_owned(),
            image_size,
            focal_px: [focal_px, focal_px],
            principal_px: [image_size[0] as f64 / 2.0, image_size[1] as f64 / 2.0],
            position_mm: position.to_array(),
            world_to_camera: [right.to_array(), down.to_array(), forward.to_array()],
        }
    }
}

impl Led {
    /// Position in the world.
    pub fn position(&self) -> DVec3 {
        DVec3::from_array(self.position_mm)
    }
}

impl Turntable {
    /// The sample-to-world rotation at turntable angle `angle_deg`.
    pub fn sample_to_world(&self, angle_deg: f64) -> DMat3 {
        DMat3::from_axis_angle(
            DVec3::from_array(self.axis).normalize(),
            angle_deg.to_radians(),
        )
    }

    /// `steps` evenly spaced angles in degrees from 0.
    pub fn even_angles_deg(steps: u32) -> Vec<f64> {
        (0..steps)
            .map(|k| 360.0 * k as f64 / steps as f64)
            .collect()
    }
}

/// Nominal DOME II geometry, from which `configs/devices/dome2.toml` is generated.
pub mod dome2 {
    use super::*;

    /// Distance of the cameras from the turntable centre, mm.
    pub const CAMERA_DISTANCE_MM: f64 = 1000.0;
    /// Radius of the LED hemisphere, mm.
    pub const LED_RADIUS_MM: f64 = 950.0;
    /// Nominal image size of the cameras.
    pub const IMAGE_SIZE: [u32; 2] = [2048, 2048];
    /// Width of the square that a nominal image spans at the turntable centre, mm.
    pub const FIELD_OF_VIEW_MM: f64 = 120.0;
    /// LED rings: (theta in degrees, number of LEDs); 198 in all.
    pub const LED_RINGS: [(f64, u32); 9] = [
        (5.0, 3),
        (15.0, 9),
        (25.0, 15),
        (35.0, 20),
        (45.0, 24),
        (55.0, 28),
        (65.0, 31),
        (75.0, 33),
        (85.0, 35),
    ];

    /// The 11 cameras on one arc (azimuth 0, the +x side) at 7.5 degree steps from the
    /// zenith to 75 degrees, all looking at the turntable centre, image right along +y.
    pub fn cameras(image_size: [u32; 2], field_of_view_mm: f64) -> Vec<Camera> {
        let focal_px = image_size[0] as f64 * CAMERA_DISTANCE_MM / field_of_view_mm;
        (0..11)
            .map(|k| {
                let theta = (7.5 * k as f64).to_radians();
                let position = DVec3::new(theta.sin(), 0.0, theta.cos()) * CAMERA_DISTANCE_MM;
                Camera::look_at(
                    &format!("cam{k:02}"),
                    position,
                    DVec3::ZERO,
                    DVec3::Y,
                    image_size,
                    focal_px,
                )
            })
            .collect()
    }

    /// The 198 LEDs in rings over the upper hemisphere, odd rings offset by half a step.
    ///
    /// Intensities carry a deliberate deterministic spread of a few percent per channel, as
    /// real LEDs do: code that ignores the per-LED calibration then shows up in tests.
    pub fn leds() -> Vec<Led> {
        let base = LED_RADIUS_MM * LED_RADIUS_MM; // irradiance 1 at the centre
        let mut leds = Vec::new();
        for (ring_idx, &(theta_deg, n)) in LED_RINGS.iter().enumerate() {
            let offset = if ring_idx % 2 == 1 { 0.5 } else { 0.0 };
            for k in 0..n {
                let phi = (360.0 * (k as f64 + offset) / n as f64).to_radians();
                let dir = btf_core::Spherical {
                    theta_rad: theta_deg.to_radians(),
                    phi_rad: phi,
                }
                .to_dir();
                let led_idx = leds.len() as f64;
                let spread = |c: f64| 1.0 + 0.03 * (led_idx * 0.7 + c * 2.1).sin();
                leds.push(Led {
                    position_mm: round_mm(dir * LED_RADIUS_MM),
                    intensity_rgb: [base * spread(0.0), base * spread(1.0), base * spread(2.0)]
                        .map(|x| (x * 10.0).round() / 10.0),
                });
            }
        }
        leds
    }

    /// The nominal DOME II device with `steps` turntable steps.
    pub fn device(steps: u32) -> Device {
        Device {
            name: "dome2".to_owned(),
            description: "Nominal DOME II geometry (11 cameras on an arc, 198 LEDs, turntable). \
                          Replace positions and intensities with your calibration."
                .to_owned(),
            turntable: Turntable {
                axis: [0.0, 0.0, 1.0],
                steps,
            },
            cameras: cameras(IMAGE_SIZE, FIELD_OF_VIEW_MM),
            leds: leds(),
        }
    }

    fn round_mm(p: DVec3) -> [f64; 3] {
        // Written to 1e-6 mm so that the TOML file reads cleanly and round-trips exactly.
        p.to_array().map(|x| (x * 1e6).round() / 1e6)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dome2_has_11_cameras_and_198_leds_on_the_upper_hemisphere() {
        let d = dome2::device(24);
        assert_eq!(d.cameras.len(), 11);
        assert_eq!(d.leds.len(), 198);
        assert!(d.leds.iter().all(|l| l.position().z > 0.0));
        for (k, cam) in d.cameras.iter().enumerate() {
            let theta = cam.centre().normalize().z.acos().to_degrees();
            assert!((theta - 7.5 * k as f64).abs() < 1e-9);
            // The turntable centre projects to the principal point.
            let c = cam.project(DVec3::ZERO).unwrap();
            assert!((c - DVec2::from_array(cam.principal_px)).length() < 1e-6);
        }
    }

    #[test]
    fn projection_and_pixel_rays_invert() {
        let cam = &dome2::cameras([64, 48], 30.0)[6];
        for p in [DVec3::new(3.0, -2.0, 0.0), DVec3::new(-7.0, 5.0, 0.0)] {
            let px = cam.project(p).unwrap();
            let ray = cam.pixel_ray(px);
            let to_p = (p - cam.centre()).normalize();
            assert!((ray - to_p).length() < 1e-12);
        }
        // Image right is world +y and image down points away from the zenith.
        let zenith = &dome2::cameras([64, 64], 30.0)[0];
        let right = zenith.project(DVec3::new(0.0, 5.0, 0.0)).unwrap();
        assert!(right.x > 32.0 && (right.y - 32.0).abs() < 1e-9);
        assert!(
            cam.project(cam.centre() - cam.rotation().row(2) * 10.0)
                .is_none()
        );
    }

    #[test]
    fn turntable_rotates_counter_clockwise_seen_from_above() {
        let t = Turntable {
            axis: [0.0, 0.0, 1.0],
            steps: 4,
        };
        let r = t.sample_to_world(90.0);
        assert!((r * DVec3::X - DVec3::Y).length() < 1e-15);
        assert_eq!(Turntable::even_angles_deg(4), vec![0.0, 90.0, 180.0, 270.0]);
    }
}
