//! Angular sampling grids: the directions at which views and lights are tabulated.
//!
//! The default is the 151-direction set of the Bonn UBO2014 database (rings of constant
//! theta, `docs/dfmf-format.md`), used for views and lights alike so that every
//! file we write is readable by the Bonn readers. Other grids are built from rings or from
//! an explicit list of directions.

use crate::dir::Spherical;
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// One ring of constant theta: `n_azimuths` directions evenly spaced from `first_phi_deg`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ring {
    /// Polar angle of the ring in degrees, in [0, 90].
    pub theta_deg: f64,
    /// Number of directions in the ring (1 at the pole).
    pub n_azimuths: u32,
    /// Azimuth of the first direction in degrees.
    pub first_phi_deg: f64,
}

impl Ring {
    /// A ring at `theta_deg` of `n_azimuths` directions, the first at `first_phi_deg`.
    pub const fn new(theta_deg: f64, n_azimuths: u32, first_phi_deg: f64) -> Self {
        Self {
            theta_deg,
            n_azimuths,
            first_phi_deg,
        }
    }
}

/// The rings of the UBO2014 sampling, as in the Bonn database.
pub const UBO151_RINGS: [Ring; 10] = [
    Ring {
        theta_deg: 0.0,
        n_azimuths: 1,
        first_phi_deg: 0.0,
    },
    Ring {
        theta_deg: 11.0,
        n_azimuths: 6,
        first_phi_deg: 15.0,
    },
    Ring {
        theta_deg: 23.5,
        n_azimuths: 12,
        first_phi_deg: 0.0,
    },
    Ring {
        theta_deg: 30.0,
        n_azimuths: 12,
        first_phi_deg: 15.0,
    },
    Ring {
        theta_deg: 37.5,
        n_azimuths: 12,
        first_phi_deg: 0.0,
    },
    Ring {
        theta_deg: 45.0,
        n_azimuths: 18,
        first_phi_deg: 0.0,
    },
    Ring {
        theta_deg: 52.5,
        n_azimuths: 18,
        first_phi_deg: 7.5,
    },
    Ring {
        theta_deg: 60.0,
        n_azimuths: 24,
        first_phi_deg: 0.0,
    },
    Ring {
        theta_deg: 67.5,
        n_azimuths: 24,
        first_phi_deg: 7.5,
    },
    Ring {
        theta_deg: 75.0,
        n_azimuths: 24,
        first_phi_deg: 0.0,
    },
];

/// Why a grid could not be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridError {
    /// A direction lies below the horizon or is not finite.
    #[error(
        "direction {index} (theta {theta_deg} deg, phi {phi_deg} deg) is not on the upper hemisphere"
    )]
    BelowHorizon {
        /// Index of the offending direction.
        index: usize,
        /// Its theta in degrees.
        theta_deg: f64,
        /// Its phi in degrees.
        phi_deg: f64,
    },
    /// A ring has no directions.
    #[error("ring {index} at theta {theta_deg} deg has no azimuths")]
    EmptyRing {
        /// Index of the ring.
        index: usize,
        /// Its theta in degrees.
        theta_deg: f64,
    },
    /// The grid has no directions at all.
    #[error("the grid has no directions")]
    Empty,
    /// The grid name is not one we know.
    #[error("unknown angular grid '{0}', expected 'ubo151'")]
    UnknownName(String),
}

/// An ordered set of directions on the upper hemisphere.
#[derive(Clone, Debug, PartialEq)]
pub struct AngularGrid {
    name: String,
    directions: Vec<Spherical>,
}

impl AngularGrid {
    /// The 151-direction UBO2014 grid.
    pub fn ubo151() -> Self {
        Self::from_rings("ubo151", &UBO151_RINGS).expect("the UBO2014 rings are valid")
    }

    /// A grid by name; only `ubo151` is built in, others are built from rings.
    pub fn by_name(name: &str) -> Result<Self, GridError> {
        match name {
            "ubo151" => Ok(Self::ubo151()),
            other => Err(GridError::UnknownName(other.to_owned())),
        }
    }

    /// A grid from rings, in ring order and, within a ring, by increasing azimuth.
    pub fn from_rings(name: &str, rings: &[Ring]) -> Result<Self, GridError> {
        let mut directions = Vec::new();
        for (index, ring) in rings.iter().enumerate() {
            if ring.n_azimuths == 0 {
                return Err(GridError::EmptyRing {
                    index,
                    theta_deg: ring.theta_deg,
                });
            }
            let step = 360.0 / ring.n_azimuths as f64;
            for k in 0..ring.n_azimuths {
                let phi_deg = ring.first_phi_deg + step * k as f64;
                directions.push(Spherical::from_degrees(
                    ring.theta_deg,
                    phi_deg.rem_euclid(360.0),
                ));
            }
        }
        Self::from_directions(name, directions)
    }

    /// A grid from an explicit list of directions, which must lie on the upper hemisphere.
    pub fn from_directions(name: &str, directions: Vec<Spherical>) -> Result<Self, GridError> {
        if directions.is_empty() {
            return Err(GridError::Empty);
        }
        for (index, d) in directions.iter().enumerate() {
            let ok = d.theta_rad.is_finite()
                && d.phi_rad.is_finite()
                && (0.0..=std::f64::consts::FRAC_PI_2 + 1e-12).contains(&d.theta_rad);
            if !ok {
                return Err(GridError::BelowHorizon {
                    index,
                    theta_deg: d.theta_deg(),
                    phi_deg: d.phi_deg(),
                });
            }
        }
        Ok(Self {
            name: name.to_owned(),
            directions,
        })
    }

    /// The grid's name, as written into file headers.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of directions.
    pub fn len(&self) -> usize {
        self.directions.len()
    }

    /// Always false: a grid has at least one direction.
    pub fn is_empty(&self) -> bool {
        self.directions.is_empty()
    }

    /// The directions in spherical coordinates.
    pub fn directions(&self) -> &[Spherical] {
        &self.directions
    }

    /// The directions as unit vectors.
    pub fn unit_vectors(&self) -> Vec<DVec3> {
        self.directions.iter().map(|d| d.to_dir()).collect()
    }

    /// The distinct theta values of the grid in degrees, ascending, and for each direction
    /// the index of its ring in that list (rings are matched to 1e-6 degrees).
    pub fn theta_rings(&self) -> (Vec<f64>, Vec<usize>) {
        theta_rings_of(
            &self
                .directions
                .iter()
                .map(|d| d.theta_deg())
                .collect::<Vec<_>>(),
        )
    }
}

/// The distinct values of `thetas_deg` (the elevations of a set of directions, degrees),
/// ascending and rounded to 1e-9 degrees, and for each direction the index of its ring in
/// that list (rings are matched to 1e-6 degrees): [`AngularGrid::theta_rings`] of any set
/// of directions.
pub fn theta_rings_of(thetas_deg: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut thetas: Vec<f64> = Vec::new();
    for &t in thetas_deg {
        // Rounded so that rings read as written (30, not 29.999999999999996).
        let t = (t * 1e9).round() / 1e9;
        if !thetas.iter().any(|&x| (x - t).abs() < 1e-6) {
            thetas.push(t);
        }
    }
    thetas.sort_by(f64::total_cmp);
    let ring_of = thetas_deg
        .iter()
        .map(|&t| {
            thetas
                .iter()
                .position(|&x| (x - t).abs() < 1e-6)
                .expect("every theta is listed")
        })
        .collect();
    (thetas, ring_of)
}

/// The name of a built-in angular grid in configs and flags.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GridName {
    /// The 151 directions of the UBO2014 files, the default.
    #[default]
    Ubo151,
}

impl GridName {
    /// Every built-in grid.
    pub const ALL: [Self; 1] = [Self::Ubo151];

    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ubo151 => "ubo151",
        }
    }

    /// The grid.
    pub fn grid(self) -> AngularGrid {
        match self {
            Self::Ubo151 => AngularGrid::ubo151(),
        }
    }
}

crate::named!(GridName);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ubo151_matches_the_reference_table() {
        let grid = AngularGrid::ubo151();
        assert_eq!(grid.len(), 151);
        let (thetas, ring_of) = grid.theta_rings();
        assert_eq!(
            thetas,
            vec![0.0, 11.0, 23.5, 30.0, 37.5, 45.0, 52.5, 60.0, 67.5, 75.0]
        );
        let counts: Vec<usize> = (0..thetas.len())
            .map(|r| ring_of.iter().filter(|&&x| x == r).count())
            .collect();
        assert_eq!(counts, vec![1, 6, 12, 12, 12, 18, 18, 24, 24, 24]);
        // First azimuths of a few rings, and even spacing.
        let d = grid.directions();
        assert!((d[1].phi_deg() - 15.0).abs() < 1e-12);
        assert!(
            (d[2].phi_deg() - 75.0).abs() < 1e-12,
            "second of ring 11 deg: 15 + 60"
        );
        assert!((d[151 - 24 - 24].phi_deg() - 7.5).abs() < 1e-12);
    }

    #[test]
    fn invalid_grids_are_errors() {
        assert_eq!(
            AngularGrid::from_directions("x", vec![]),
            Err(GridError::Empty)
        );
        let below = AngularGrid::from_directions("x", vec![Spherical::from_degrees(91.0, 0.0)]);
        assert!(matches!(
            below,
            Err(GridError::BelowHorizon { index: 0, .. })
        ));
        let empty_ring = Ring {
            theta_deg: 10.0,
            n_azimuths: 0,
            first_phi_deg: 0.0,
        };
        assert!(matches!(
            AngularGrid::from_rings("x", &[empty_ring]),
            Err(GridError::EmptyRing { index: 0, .. })
        ));
        assert!(AngularGrid::by_name("ubo81").is_err());
    }
}
