//! Directions, spherical coordinates and local frames.
//!
//! Convention (the project's, and the Bonn DFMF files'): the flat sample lies in z = 0 with
//! its normal along +z; theta is the angle from +z and phi the azimuth measured from +x
//! towards +y, in [0, 2 pi). Directions always point away from the surface (towards the
//! camera or the light). All maths is f64: directions are cheap and the grazing ring is
//! where f32 rounding starts to show.

use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// A direction in spherical coordinates, angles in radians.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spherical {
    /// Angle from the normal +z, in [0, pi].
    pub theta_rad: f64,
    /// Azimuth from +x towards +y, in [0, 2 pi).
    pub phi_rad: f64,
}

/// Unit vectors of `(theta, phi)` pairs in radians, as DFMF files and materials list their
/// directions.
pub fn unit_vectors(list: &[[f32; 2]]) -> Vec<DVec3> {
    list.iter()
        .map(|&[t, p]| {
            Spherical {
                theta_rad: t as f64,
                phi_rad: p as f64,
            }
            .to_dir()
        })
        .collect()
}

impl Spherical {
    /// Builds a direction from angles in degrees.
    pub fn from_degrees(theta_deg: f64, phi_deg: f64) -> Self {
        Self {
            theta_rad: theta_deg.to_radians(),
            phi_rad: phi_deg.to_radians(),
        }
    }

    /// The unit vector (sin theta cos phi, sin theta sin phi, cos theta).
    pub fn to_dir(self) -> DVec3 {
        let (sin_t, cos_t) = self.theta_rad.sin_cos();
        let (sin_p, cos_p) = self.phi_rad.sin_cos();
        DVec3::new(sin_t * cos_p, sin_t * sin_p, cos_t)
    }

    /// The spherical coordinates of `dir`, which need not be normalized but must not be zero.
    ///
    /// theta comes from `atan2(|xy|, z)` rather than `acos(z)` so that it stays accurate at
    /// the pole, where `acos` loses half the digits. At the pole phi is undefined and is
    /// returned as 0, so that pole -> spherical -> pole is exact.
    pub fn from_dir(dir: DVec3) -> Self {
        let rho = dir.x.hypot(dir.y);
        let theta_rad = rho.atan2(dir.z);
        let phi_rad = if rho == 0.0 {
            0.0
        } else {
            wrap_angle(dir.y.atan2(dir.x))
        };
        Self { theta_rad, phi_rad }
    }

    /// theta in degrees.
    pub fn theta_deg(self) -> f64 {
        self.theta_rad.to_degrees()
    }

    /// phi in degrees.
    pub fn phi_deg(self) -> f64 {
        self.phi_rad.to_degrees()
    }
}

/// Wraps an angle in radians into [0, 2 pi).
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let wrapped = angle_rad.rem_euclid(TAU);
    // rem_euclid can return exactly TAU for tiny negative inputs.
    if wrapped >= TAU { 0.0 } else { wrapped }
}

/// Rotates `dir` about +z by `angle_rad` (counter-clockwise seen from above, +x towards +y).
pub fn rotate_z(dir: DVec3, angle_rad: f64) -> DVec3 {
    let (s, c) = angle_rad.sin_cos();
    DVec3::new(c * dir.x - s * dir.y, s * dir.x + c * dir.y, dir.z)
}

/// A right-handed orthonormal frame: tangent, bitangent and normal.
///
/// In the sample's own frame the tangent is +x (the texture u axis and the material's
/// dominant fibre direction), the bitangent +y and the normal +z.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// The tangent, the local +x.
    pub tangent: DVec3,
    /// The bitangent `normal x tangent`, the local +y.
    pub bitangent: DVec3,
    /// The normal, the local +z.
    pub normal: DVec3,
}

impl Frame {
    /// The identity frame: world axes.
    pub const IDENTITY: Self = Self {
        tangent: DVec3::X,
        bitangent: DVec3::Y,
        normal: DVec3::Z,
    };

    /// Builds a frame from a normal and an approximate tangent by Gram-Schmidt.
    ///
    /// Returns `None` when the normal is zero or not finite, or when the tangent is parallel
    /// to the normal, since then no tangent direction is defined.
    pub fn from_normal_tangent(normal: DVec3, tangent: DVec3) -> Option<Self> {
        let normal = normal.try_normalize()?;
        let tangent = (tangent - normal * normal.dot(tangent)).try_normalize()?;
        // A tangent that is almost parallel to the normal leaves only rounding noise here.
        if !tangent.is_finite() {
            return None;
        }
        Some(Self {
            tangent,
            bitangent: normal.cross(tangent),
            normal,
        })
    }

    /// Expresses a world vector in this frame.
    pub fn to_local(&self, world: DVec3) -> DVec3 {
        DVec3::new(
            world.dot(self.tangent),
            world.dot(self.bitangent),
            world.dot(self.normal),
        )
    }

    /// Expresses a local vector in world coordinates.
    pub fn to_world(&self, local: DVec3) -> DVec3 {
        self.tangent * local.x + self.bitangent * local.y + self.normal * local.z
    }

    /// This frame rotated about its normal by `angle_rad` (tangent towards bitangent).
    pub fn rotated_about_normal(&self, angle_rad: f64) -> Self {
        let (s, c) = angle_rad.sin_cos();
        Self {
            tangent: self.tangent * c + self.bitangent * s,
            bitangent: self.bitangent * c - self.tangent * s,
            normal: self.normal,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: DVec3, b: DVec3, tol: f64) -> bool {
        (a - b).length() <= tol
    }

    #[test]
    fn pole_round_trip_is_exact() {
        let s = Spherical::from_dir(DVec3::Z);
        assert_eq!((s.theta_rad, s.phi_rad), (0.0, 0.0));
        assert_eq!(s.to_dir(), DVec3::Z);
        // Near the pole theta keeps full relative precision.
        let tiny = Spherical::from_dir(DVec3::new(1e-12, 0.0, 1.0));
        assert!((tiny.theta_rad - 1e-12).abs() < 1e-24);
    }

    #[test]
    fn horizon_and_azimuth_handedness() {
        // phi runs from +x towards +y: +y is 90 degrees, -y is 270, never negative.
        let y = Spherical::from_dir(DVec3::Y);
        assert!((y.theta_deg() - 90.0).abs() < 1e-12 && (y.phi_deg() - 90.0).abs() < 1e-12);
        let minus_y = Spherical::from_dir(-DVec3::Y);
        assert!((minus_y.phi_deg() - 270.0).abs() < 1e-12);
        for step in 0..360 {
            let s = Spherical::from_degrees(90.0, step as f64);
            let back = Spherical::from_dir(s.to_dir());
            assert!((back.theta_deg() - 90.0).abs() < 1e-12);
            assert!((back.phi_deg() - step as f64).abs() < 1e-9, "phi {step}");
            assert!(s.to_dir().z.abs() < 1e-15);
        }
        assert!(wrap_angle(-1e-300) < TAU);
    }

    #[test]
    fn round_trip_over_the_sphere() {
        for ti in 0..=36 {
            for pi in 0..72 {
                let s = Spherical::from_degrees(ti as f64 * 5.0, pi as f64 * 5.0);
                let d = s.to_dir();
                assert!((d.length() - 1.0).abs() < 1e-15);
                assert!(close(Spherical::from_dir(d).to_dir(), d, 1e-14));
            }
        }
    }

    #[test]
    fn frames_are_right_handed_and_invert() {
        let frame = Frame::from_normal_tangent(DVec3::new(0.2, -0.3, 1.0), DVec3::X).unwrap();
        assert!(close(
            frame.tangent.cross(frame.bitangent),
            frame.normal,
            1e-14
        ));
        let v = DVec3::new(0.3, -0.7, 0.2);
        assert!(close(frame.to_world(frame.to_local(v)), v, 1e-14));
        assert_eq!(Frame::IDENTITY.to_local(v), v);
        assert!(Frame::from_normal_tangent(DVec3::Z, DVec3::Z * 2.0).is_none());
        assert!(Frame::from_normal_tangent(DVec3::ZERO, DVec3::X).is_none());
        // Rotating the frame by +90 degrees turns the tangent into the old bitangent.
        let r = Frame::IDENTITY.rotated_about_normal(std::f64::consts::FRAC_PI_2);
        assert!(close(r.tangent, DVec3::Y, 1e-15) && close(r.bitangent, -DVec3::X, 1e-15));
        assert!(close(
            rotate_z(DVec3::X, std::f64::consts::FRAC_PI_2),
            DVec3::Y,
            1e-15
        ));
    }
}
