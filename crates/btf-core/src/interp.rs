//! Barycentric interpolation between the directions of a grid, in the parabolic map.
//!
//! As the Bonn renderers do: each direction on the upper hemisphere is mapped to the unit
//! disk by the parabolic map `p = (x, y) / (1 + z)`, the grid's directions are triangulated
//! there (Delaunay, by the `spade` crate with exact predicates), and a query gets the three
//! vertices of its enclosing triangle with barycentric weights.
//!
//! A ring of dummy directions is added at the horizon, so that every query on the upper
//! hemisphere falls inside a triangle. Dummies carry weight 0: a query between the last
//! real ring and the horizon gets weights that sum to less than one and fade to zero at
//! theta = 90 deg, which is what the Bonn renderers do (and what a cos-weighted quantity such
//! as rho does anyway). The dummies sit on the unit circle itself, so the polygon they span
//! leaves thin slivers between its chords and the horizon; a query there is moved radially
//! (keeping its azimuth) onto the polygon, where the dummies' zero weights make it exactly
//! zero. A grid direction that lies on the horizon takes the place of a coinciding dummy.

use glam::{DVec2, DVec3};

/// Number of dummy directions on the horizon ring (every 10 degrees of azimuth).
pub const N_HORIZON_DUMMIES: usize = 36;

/// The parabolic map of a direction on the upper hemisphere: `(x, y) / (1 + z)`.
///
/// The pole maps to the origin and the horizon to the unit circle; theta maps to radius
/// `tan(theta / 2)`. `dir` must be normalized.
pub fn parabolic(dir: DVec3) -> DVec2 {
    DVec2::new(dir.x, dir.y) / (1.0 + dir.z)
}

/// The inverse of [`parabolic`]: the unit direction whose parabolic image is `p`.
pub fn parabolic_inverse(p: DVec2) -> DVec3 {
    let r2 = p.length_squared();
    DVec3::new(2.0 * p.x, 2.0 * p.y, 1.0 - r2) / (1.0 + r2)
}

/// Three grid directions and their weights; dummy vertices appear with weight 0 and the index
/// of a real vertex, so that every index is valid for the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Barycentric {
    /// Indices into the grid's directions.
    pub indices: [u32; 3],
    /// Weights, non-negative, summing to 1 away from the horizon and to less near it.
    pub weights: [f64; 3],
}

/// Why a triangulation could not be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TriangulationError {
    /// Two directions share a parabolic image (they are the same direction).
    #[error("directions {first} and {second} coincide")]
    Duplicate {
        /// The first direction's index.
        first: usize,
        /// The second direction's index.
        second: usize,
    },
    /// A direction is below the horizon, not finite, or outside the map.
    #[error("direction {index} is not a finite direction on the upper hemisphere")]
    Invalid {
        /// The direction's index.
        index: usize,
    },
}

/// A Delaunay triangulation of directions in the parabolic map, with point location.
#[derive(Clone, Debug)]
pub struct DirectionTriangulation {
    n_real: usize,
    triangles: Vec<[u32; 3]>,
    /// Per triangle, its first vertex, the edges from it and their cross product, for
    /// [`Self::weights_in`] (point location is most of resampling's light blends).
    corners: Vec<Corner>,
    /// The triangles of bucket `b` are `bucket_items[bucket_start[b]..bucket_start[b + 1]]`.
    bucket_start: Vec<u32>,
    bucket_items: Vec<u32>,
    /// Convex hull vertices sorted by azimuth (the horizon ring, in practice).
    hull: Vec<DVec2>,
    /// The azimuth of each hull vertex.
    hull_phi: Vec<f64>,
    /// The radius of the largest origin-centred circle inside the hull: points within it
    /// need no projection onto the hull (almost every query, so point location skips the
    /// hull search).
    hull_inradius: f64,
}

/// A triangle as [`DirectionTriangulation::weights_in`] reads it: vertex `a`, the edges
/// `ab = b - a` and `ac = c - a`, and `1 / (ab x ac)` (multiplied by: a division is
/// several times slower, and point location tries two or three triangles a query).
#[derive(Clone, Copy, Debug)]
struct Corner {
    a: DVec2,
    ab: DVec2,
    ac: DVec2,
    inv_det: f64,
}

/// Buckets per side of the square that holds the disk, for point location.
const N_BUCKETS: usize = 64;

impl DirectionTriangulation {
    /// Triangulates `dirs` (unit vectors with z >= 0) plus the zero-weight horizon ring.
    pub fn new(dirs: &[DVec3]) -> Result<Self, TriangulationError> {
        use spade::{DelaunayTriangulation, Point2, Triangulation};
        let mut points: Vec<DVec2> = Vec::with_capacity(dirs.len() + N_HORIZON_DUMMIES);
        for (index, d) in dirs.iter().enumerate() {
            if !d.is_finite() || d.z < -1e-12 || (d.length() - 1.0).abs() > 1e-6 {
                return Err(TriangulationError::Invalid { index });
            }
            points.push(parabolic(DVec3::new(d.x, d.y, d.z.max(0.0))));
        }
        let n_real = points.len();
        for k in 0..N_HORIZON_DUMMIES {
            let phi = std::f64::consts::TAU * k as f64 / N_HORIZON_DUMMIES as f64;
            let dummy = DVec2::new(phi.cos(), phi.sin());
            if points[..n_real].iter().all(|p| p.distance(dummy) > 1e-9) {
                points.push(dummy);
            }
        }
        let mut tri: DelaunayTriangulation<Point2<f64>> = DelaunayTriangulation::new();
        for (index, p) in points.iter().enumerate() {
            let handle =
                tri.insert(Point2::new(p.x, p.y))
                    .map_err(|_| TriangulationError::Invalid {
                        index: index.min(n_real),
                    })?;
            if handle.index() != index {
                return Err(TriangulationError::Duplicate {
                    first: handle.index(),
                    second: index,
                });
            }
        }
        let mut hull: Vec<DVec2> = tri
            .convex_hull()
            .map(|edge| {
                let p = edge.from().position();
                DVec2::new(p.x, p.y)
            })
            .collect();
        hull.sort_by(|a, b| a.y.atan2(a.x).total_cmp(&b.y.atan2(b.x)));
        let hull_phi: Vec<f64> = hull.iter().map(|h| h.y.atan2(h.x)).collect();
        // The distance from the origin to the nearest hull edge, less a rounding margin.
        let hull_inradius = (0..hull.len())
            .map(|k| {
                let (a, b) = (hull[k], hull[(k + 1) % hull.len()]);
                let edge = b - a;
                (a.perp_dot(edge) / edge.length()).abs()
            })
            .fold(f64::INFINITY, f64::min)
            * (1.0 - 1e-12);
        let triangles: Vec<[u32; 3]> = tri
            .inner_faces()
            .map(|f| f.vertices().map(|v| v.fix().index() as u32))
            .collect();
        // The triangles of each bucket, in triangle order: counted, then placed (one
        // allocation, where a list per bucket took a third of the construction's time; a
        // resampled texel builds several triangulations).
        let bucket_range = |t: &[u32; 3]| {
            let (lo, hi) = t
                .iter()
                .fold((DVec2::INFINITY, DVec2::NEG_INFINITY), |(lo, hi), &v| {
                    (lo.min(points[v as usize]), hi.max(points[v as usize]))
                });
            // A margin so that points on a shared edge find both triangles despite rounding.
            (bucket_of(lo - 1e-9, 1.0), bucket_of(hi + 1e-9, 1.0))
        };
        let mut bucket_start = vec![0u32; N_BUCKETS * N_BUCKETS + 1];
        for t in &triangles {
            let ((x0, y0), (x1, y1)) = bucket_range(t);
            for by in y0..=y1 {
                for bx in x0..=x1 {
                    bucket_start[by * N_BUCKETS + bx + 1] += 1;
                }
            }
        }
        for b in 0..N_BUCKETS * N_BUCKETS {
            bucket_start[b + 1] += bucket_start[b];
        }
        let mut next = bucket_start.clone();
        let mut bucket_items = vec![0u32; bucket_start[N_BUCKETS * N_BUCKETS] as usize];
        for (t_idx, t) in triangles.iter().enumerate() {
            let ((x0, y0), (x1, y1)) = bucket_range(t);
            for by in y0..=y1 {
                for bx in x0..=x1 {
                    let b = by * N_BUCKETS + bx;
                    bucket_items[next[b] as usize] = t_idx as u32;
                    next[b] += 1;
                }
            }
        }
        let corners = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| points[v as usize]);
                let (ab, ac) = (b - a, c - a);
                Corner {
                    a,
                    ab,
                    ac,
                    inv_det: 1.0 / ab.perp_dot(ac),
                }
            })
            .collect();
        Ok(Self {
            n_real,
            triangles,
            corners,
            bucket_start,
            bucket_items,
            hull,
            hull_phi,
            hull_inradius,
        })
    }

    /// Number of real (non-dummy) directions.
    pub fn n_directions(&self) -> usize {
        self.n_real
    }

    /// The triangles, as vertex indices; indices at or above [`Self::n_directions`] are dummies.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The enclosing triangle of `dir` and its weights, or `None` below the horizon.
    ///
    /// `dir` need not be normalized. Directions within 1e-9 below the horizon are treated
    /// as on it, so that rounding at theta = 90 deg does not lose a query.
    pub fn locate(&self, dir: DVec3) -> Option<Barycentric> {
        let d = dir.try_normalize()?;
        if d.z < -1e-9 {
            return None;
        }
        let mut p = parabolic(DVec3::new(d.x, d.y, d.z.max(0.0)));
        if p.length_squared() > 1.0 {
            p = p.normalize();
        }
        Some(self.locate_point(p))
    }

    /// Point location for a point of the closed unit disk in the parabolic map.
    pub fn locate_point(&self, p: DVec2) -> Barycentric {
        let p = self.onto_hull(p);
        let (bx, by) = bucket_of(p, 1.0);
        let mut best: Option<(f64, u32, [f64; 3])> = None;
        let b = by * N_BUCKETS + bx;
        let range = self.bucket_start[b] as usize..self.bucket_start[b + 1] as usize;
        for &t_idx in &self.bucket_items[range] {
            let w = self.weights_in(t_idx as usize, p);
            let min_w = w[0].min(w[1]).min(w[2]);
            // Strictly inside: no other (non-overlapping) triangle can contain p, so stop
            // (a point on a shared edge has weight 0 on it in both and is not strictly
            // inside either, so it still takes the best of all).
            if min_w > 1e-12 {
                return self.finish(t_idx as usize, w);
            }
            if best.is_none_or(|(m, _, _)| min_w > m) {
                best = Some((min_w, t_idx, w));
            }
        }
        let (_, t_idx, w) = best.expect("every bucket of the disk meets a triangle");
        self.finish(t_idx as usize, w)
    }

    /// Moves a point outside the convex hull radially onto it, keeping its azimuth.
    fn onto_hull(&self, p: DVec2) -> DVec2 {
        // Compared squared, without the root (a point at rounding distance of the inradius
        // is inside the hull either way, and the projection below leaves it where it is).
        if p.length_squared() <= self.hull_inradius * self.hull_inradius {
            return p;
        }
        let r = p.length();
        let dir = p / r;
        let phi = p.y.atan2(p.x);
        let n = self.hull.len();
        let next = self.hull_phi.iter().position(|&h| h > phi).unwrap_or(0);
        let (a, b) = (self.hull[(next + n - 1) % n], self.hull[next]);
        // The ray t * dir meets the line a + s (b - a) at t = (a x (b - a)) / (dir x (b - a)).
        let edge = b - a;
        let t = a.perp_dot(edge) / dir.perp_dot(edge);
        if t > 0.0 && r > t { dir * t } else { p }
    }

    /// Barycentric weights of `p` in triangle `t_idx` (may be negative outside it).
    fn weights_in(&self, t_idx: usize, p: DVec2) -> [f64; 3] {
        let Corner { a, ab, ac, inv_det } = self.corners[t_idx];
        let wb = (p - a).perp_dot(ac) * inv_det;
        let wc = ab.perp_dot(p - a) * inv_det;
        [1.0 - wb - wc, wb, wc]
    }

    /// Clamps rounding-level negative weights, renormalizes, and zeroes the dummies.
    fn finish(&self, t_idx: usize, w: [f64; 3]) -> Barycentric {
        let tri = self.triangles[t_idx];
        let clamped = w.map(|x| x.max(0.0));
        let inv_sum = 1.0 / (clamped[0] + clamped[1] + clamped[2]);
        let mut weights = clamped.map(|x| x * inv_sum);
        let real = tri
            .iter()
            .copied()
            .find(|&v| (v as usize) < self.n_real)
            .unwrap_or(0);
        let mut indices = tri;
        for k in 0..3 {
            if tri[k] as usize >= self.n_real {
                weights[k] = 0.0;
                indices[k] = real;
            }
        }
        Barycentric { indices, weights }
    }

    /// A precomputed lookup table over the parabolic disk: `resolution x resolution` cells
    /// covering [-1, 1]^2, row-major with +y of the map along rows, each holding the
    /// barycentric coordinates of its cell centre (cells outside the disk use the nearest
    /// point of the unit circle). This is what a renderer samples instead of locating.
    pub fn lookup_table(&self, resolution: usize) -> Vec<Barycentric> {
        let mut table = Vec::with_capacity(resolution * resolution);
        for row in 0..resolution {
            for col in 0..resolution {
                let p = DVec2::new(
                    (col as f64 + 0.5) / resolution as f64 * 2.0 - 1.0,
                    (row as f64 + 0.5) / resolution as f64 * 2.0 - 1.0,
                );
                let p = if p.length_squared() > 1.0 {
                    p.normalize()
                } else {
                    p
                };
                table.push(self.locate_point(p));
            }
        }
        table
    }
}

fn bucket_of(p: DVec2, r_h: f64) -> (usize, usize) {
    let cell = |x: f64| {
        // The saturating cast floors what is not negative and takes the rest (and NaN,
        // which callers never pass) to bucket 0, without the call `floor` is on x86-64.
        (((x + r_h) / (2.0 * r_h) * N_BUCKETS as f64) as usize).min(N_BUCKETS - 1)
    };
    (cell(p.x), cell(p.y))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dir::Spherical;
    use crate::grid::AngularGrid;

    fn ubo() -> (Vec<DVec3>, DirectionTriangulation) {
        let dirs = AngularGrid::ubo151().unit_vectors();
        let tri = DirectionTriangulation::new(&dirs).unwrap();
        (dirs, tri)
    }

    #[test]
    fn parabolic_map_round_trips_and_maps_theta_to_tan_half() {
        for (t, p) in [(0.0, 0.0), (45.0, 30.0), (89.999, 200.0), (90.0, 359.0)] {
            let d = Spherical::from_degrees(t, p).to_dir();
            let m = parabolic(d);
            assert!((m.length() - (t.to_radians() / 2.0).tan()).abs() < 1e-12);
            assert!((parabolic_inverse(m) - d).length() < 1e-12);
        }
    }

    #[test]
    fn grid_vertices_interpolate_to_themselves() {
        let (dirs, tri) = ubo();
        for (i, d) in dirs.iter().enumerate() {
            let b = tri.locate(*d).unwrap();
            let w: f64 = (0..3)
                .filter(|&k| b.indices[k] as usize == i)
                .map(|k| b.weights[k])
                .sum();
            assert!((w - 1.0).abs() < 1e-9, "direction {i}: weight {w}");
        }
    }

    #[test]
    fn every_upper_hemisphere_query_is_covered_and_reproduces_linear_functions() {
        let (dirs, tri) = ubo();
        // Inside the outermost ring, barycentric weights reproduce any affine function of
        // the parabolic coordinates exactly; outside it, they fade to zero at the horizon.
        let f = |p: DVec2| 0.3 + 2.0 * p.x - 0.7 * p.y;
        let outer_r = (75.0f64.to_radians() / 2.0).tan() * (std::f64::consts::PI / 24.0).cos();
        for ti in 0..=900 {
            for pi in 0..72 {
                let d = Spherical::from_degrees(ti as f64 * 0.1, pi as f64 * 5.0 + 0.3).to_dir();
                let b = tri.locate(d).expect("covered");
                let sum: f64 = b.weights.iter().sum();
                assert!(b.weights.iter().all(|&w| (0.0..=1.0 + 1e-12).contains(&w)));
                assert!(b.indices.iter().all(|&i| (i as usize) < dirs.len()));
                assert!(sum <= 1.0 + 1e-12);
                let p = parabolic(d);
                if p.length() < outer_r - 1e-9 {
                    assert!((sum - 1.0).abs() < 1e-12);
                    let interp: f64 = (0..3)
                        .map(|k| b.weights[k] * f(parabolic(dirs[b.indices[k] as usize])))
                        .sum();
                    assert!((interp - f(p)).abs() < 1e-9);
                }
            }
        }
        // At the horizon every weight is zero, and below it there is no answer.
        let at_horizon = tri
            .locate(Spherical::from_degrees(90.0, 33.0).to_dir())
            .unwrap();
        assert!(at_horizon.weights.iter().sum::<f64>() < 1e-12);
        assert!(tri.locate(DVec3::new(0.0, 0.3, -0.5)).is_none());
        assert!(tri.locate(DVec3::ZERO).is_none());
    }

    #[test]
    fn lookup_table_matches_point_location() {
        let (_, tri) = ubo();
        let table = tri.lookup_table(16);
        assert_eq!(table.len(), 256);
        let centre = table[8 * 16 + 8];
        assert_eq!(centre, tri.locate_point(DVec2::new(1.0 / 16.0, 1.0 / 16.0)));
    }

    #[test]
    fn duplicates_and_invalid_directions_are_errors() {
        let e = DirectionTriangulation::new(&[DVec3::Z, DVec3::X, DVec3::Z]).unwrap_err();
        assert_eq!(
            e,
            TriangulationError::Duplicate {
                first: 0,
                second: 2
            }
        );
        let e = DirectionTriangulation::new(&[DVec3::new(0.0, 0.0, -1.0)]).unwrap_err();
        assert_eq!(e, TriangulationError::Invalid { index: 0 });
        // A grid with the pole only is still covered everywhere.
        let pole = DirectionTriangulation::new(&[DVec3::Z]).unwrap();
        let b = pole.locate(DVec3::Z).unwrap();
        assert_eq!(b.indices, [0, 0, 0]);
        assert!((b.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
