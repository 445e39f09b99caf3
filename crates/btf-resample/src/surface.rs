//! Where a texel is and what it sees: its surface point, its local frame, and which
//! cameras and LEDs its surface point sees past the sample's own relief.
//!
//! Without a height map (or with `--ignore-height-map`) a texel is its centre on the plane
//! z = 0 in the sample frame, and sees every camera and LED. With one, it is the point
//! (x, y, h(x, y)) of the map; its frame has the map's normal (from the gradient) as +z and
//! the sample's +x projected onto the tangent plane as +x, so the stored ABRDFs are in the
//! texel's tilted local frame; a camera or LED is hidden from it when it lies behind the
//! texel's tangent plane, or when the straight line to it passes below the map (a ray
//! march in steps of half a map cell). Hidden samples are masked and counted, never
//! sampled: a shadow cast by the relief is geometry, not the material's reflectance.

use btf_capture::{HeightMap, Manifest};
use btf_core::dir::Frame;
use glam::DVec3;

/// One texel's surface point and visibility.
#[derive(Clone, Debug, PartialEq)]
pub struct TexelSurface {
    /// The surface point in the sample frame, mm.
    pub point: DVec3,
    /// The texel's local frame (in sample-frame coordinates).
    pub frame: Frame,
    /// Whether each (rotation, camera) sees the point, index `rotation * n_cameras + camera`.
    pub view_visible: Vec<bool>,
    /// Whether each (rotation, LED) lights the point, index `rotation * n_leds + led`.
    pub led_visible: Vec<bool>,
}

impl TexelSurface {
    /// Bytes of one texel's surface with `n_flags` visibility flags (views and LEDs).
    pub fn bytes(n_flags: u64) -> u64 {
        std::mem::size_of::<Self>() as u64 + n_flags * std::mem::size_of::<bool>() as u64
    }
}

/// Occluders shallower than this fraction of a map cell are below what the map resolves
/// (the bilinear surface departs from the smooth tangent plane by about that much within a
/// cell), so they do not hide anything.
const OCCLUSION_TOLERANCE_CELLS: f64 = 0.1;

/// A height map to project through, with its highest sample, where every visibility march
/// can stop (found once per run, not once per texel).
#[derive(Clone, Copy, Debug)]
pub struct Relief<'a> {
    /// The map.
    pub map: &'a HeightMap,
    /// Its highest sample, mm.
    pub top_mm: f64,
}

impl<'a> Relief<'a> {
    /// The map with its highest sample.
    pub fn new(map: &'a HeightMap) -> Self {
        Self {
            map,
            top_mm: map.max_height_mm(),
        }
    }
}

/// The surface of the texel at sample-plane position (x, y) (its centre on z = 0), with
/// `cameras` and `leds` the device positions per rotation in the sample frame; `relief` is
/// the height map to project through, `None` for the flat sample.
pub fn texel_surface(
    centre: DVec3,
    relief: Option<Relief>,
    cameras: &[Vec<DVec3>],
    leds: &[Vec<DVec3>],
) -> TexelSurface {
    let all = |sets: &[Vec<DVec3>]| vec![true; sets.iter().map(Vec::len).sum()];
    let Some(Relief { map, top_mm }) = relief else {
        return TexelSurface {
            point: centre,
            frame: Frame::IDENTITY,
            view_visible: all(cameras),
            led_visible: all(leds),
        };
    };
    let point = DVec3::new(centre.x, centre.y, map.height_mm(centre.x, centre.y));
    let frame = Frame::from_normal_tangent(map.normal(centre.x, centre.y), DVec3::X)
        .expect("a height map's normal has a positive z, so it is never along +x");
    let sees = |target: &DVec3| {
        (*target - point).dot(frame.normal) > 0.0 && !hidden_by_relief(map, point, *target, top_mm)
    };
    TexelSurface {
        point,
        frame,
        view_visible: cameras.iter().flatten().map(sees).collect(),
        led_visible: leds.iter().flatten().map(sees).collect(),
    }
}

/// Whether the straight line from the surface point `p` to `target` passes below the height
/// map before it rises above the map's highest sample `top` or leaves the map.
pub fn hidden_by_relief(map: &HeightMap, p: DVec3, target: DVec3, top: f64) -> bool {
    let d = target - p;
    let dir = d.normalize();
    if dir.z <= 0.0 {
        // Level with or below the point: the relief around it is in the way, unless the
        // map is flat there, and a device is never below its sample.
        return true;
    }
    let [sx, sy] = map.spacing_mm();
    let cell = sx.min(sy);
    let tolerance = OCCLUSION_TOLERANCE_CELLS * cell;
    let t_end = ((top - p.z) / dir.z).min(d.length());
    let step = 0.5 * cell / dir.truncate().length().max(1e-12);
    let mut t = step;
    while t < t_end {
        let q = p + dir * t;
        if !map.covers(q.x, q.y) {
            return false;
        }
        if q.z < map.height_mm(q.x, q.y) - tolerance {
            return true;
        }
        t += step;
    }
    false
}

/// The height map a run projects through: the manifest's, unless `ignore` asks for the flat
/// sample.
pub fn height_map_in_use(m: &Manifest, ignore: bool) -> Option<Relief<'_>> {
    m.height_map
        .as_ref()
        .filter(|_| !ignore)
        .map(|s| Relief::new(&s.map))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ridge(w: usize) -> HeightMap {
        // 2 mm ridge along y at x = 0, 2 mm half-width, over 20 x 20 mm.
        let mut m = HeightMap::flat([20.0, 20.0], [w, w]);
        for j in 0..w {
            for i in 0..w {
                let x = (i as f64 + 0.5) / w as f64 * 20.0 - 10.0;
                m.heights_mm[j * w + i] = (2.0 * (-(x / 2.0) * (x / 2.0)).exp()) as f32;
            }
        }
        m
    }

    #[test]
    fn the_ridge_hides_its_far_foot_from_grazing_devices_on_the_near_side() {
        let map = ridge(200);
        let top = map.max_height_mm();
        let foot = DVec3::new(4.0, 0.0, map.height_mm(4.0, 0.0));
        // 80 degrees from the zenith on the -x side, 500 mm away: behind the ridge.
        let (s, c) = 80f64.to_radians().sin_cos();
        let grazing = DVec3::new(-500.0 * s, 0.0, 500.0 * c);
        assert!(hidden_by_relief(&map, foot, grazing, top));
        // The same device seen from the near foot, and a steep one from the far foot.
        let near = DVec3::new(-4.0, 0.0, map.height_mm(-4.0, 0.0));
        assert!(!hidden_by_relief(&map, near, grazing, top));
        let steep = DVec3::new(-500.0 * 0.3, 0.0, 500.0);
        assert!(!hidden_by_relief(&map, foot, steep, top));
        // Nothing hides anything on a flat map, even at 89 degrees.
        let flat = HeightMap::flat([20.0, 20.0], [50, 50]);
        let (s, c) = 89f64.to_radians().sin_cos();
        let low = DVec3::new(500.0 * s, 0.0, 500.0 * c);
        assert!(!hidden_by_relief(&flat, DVec3::ZERO, low, 0.0));
    }

    #[test]
    fn a_flat_map_gives_the_plane_texel_exactly() {
        let flat = HeightMap::flat([20.0, 20.0], [50, 50]);
        let centre = DVec3::new(1.25, -3.75, 0.0);
        let cams = vec![vec![DVec3::new(100.0, 20.0, 300.0)]];
        let leds = vec![vec![DVec3::new(-300.0, 0.0, 50.0)]];
        let s = texel_surface(centre, Some(Relief::new(&flat)), &cams, &leds);
        assert_eq!(s, texel_surface(centre, None, &cams, &leds));
    }
}
