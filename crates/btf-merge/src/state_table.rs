//! The state table: which measured fibre state a brush stroke selects, and by how much to rotate
//! it. A pure function in f32, written so that `shaders/` can mirror it line for line (the GPU
//! evaluates it per fragment, the CPU reference renderer per pixel).
//!
//! The stroke's direction in uv gives its angle; relative to the material's dominant fibre
//! direction that is beta. Each brushed state was measured after a stroke at its brush angle b
//! (relative to the dominant direction). The nearest state in angle wins, and the renderer
//! rotates it by the remaining difference `beta - b` (the paper's rule: tangent by -alpha,
//! texture coordinate by alpha). Ties go to the state listed first, so the choice is
//! deterministic; the GPU, rounding differently, may pick the other side of an exact tie.
//!
//! Symmetry rules:
//! - `none`: only the measured angles.
//! - `perpendicular-reversal` (the paper's observation on velvet): reversing a stroke
//!   perpendicular to the dominant direction does not change the look, so a state measured at
//!   +90 deg also serves -90 deg unrotated (and -90 serves +90).
//! - `isotropic` (a material without a dominant direction): one brushed state serves every
//!   angle by rotation; beta is the stroke's angle from +u and b the state's.
//!
//! Degenerate input (a stroke shorter than [`MIN_STROKE`], or not finite) keeps the previous
//! selection: a brush that has not moved has no direction.
//!
//! [`StateTable::bracket`] is what the renderers use: instead of the one nearest state it
//! gives the two states whose angles (measured, or mirrored by the symmetry rule) bracket the
//! stroke's angle, each with its own rotation `beta - b`, and the weight of the second,
//! linear in the angle. At a state's own angle its weight is 1, so the blend is continuous as
//! the stroke turns through every angle, where the nearest state jumps half-way between two.

use serde::{Deserialize, Serialize};
use std::f32::consts::PI;

/// Strokes shorter than this (in uv units per step) have no direction.
pub const MIN_STROKE: f32 = 1e-6;

/// How a material's look relates between stroke angles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Symmetry {
    /// Only the measured angles, each serving its neighbourhood by rotation.
    #[default]
    None,
    /// A state brushed at +-90 deg also serves -+90 deg unrotated.
    PerpendicularReversal,
    /// No dominant direction: one brushed state serves every angle by rotation.
    Isotropic,
}

impl Symmetry {
    /// Every rule.
    pub const ALL: [Self; 3] = [Self::None, Self::PerpendicularReversal, Self::Isotropic];

    /// The rule's number in the shader's uniform block (and the web page's).
    pub fn code(self) -> u32 {
        match self {
            Symmetry::None => 0,
            Symmetry::PerpendicularReversal => 1,
            Symmetry::Isotropic => 2,
        }
    }

    /// The name used in configs and headers.
    pub fn name(self) -> &'static str {
        match self {
            Symmetry::None => "none",
            Symmetry::PerpendicularReversal => "perpendicular-reversal",
            Symmetry::Isotropic => "isotropic",
        }
    }
}

/// What the lookup needs to know about a material.
#[derive(Clone, Debug, PartialEq)]
pub struct StateTable {
    /// The dominant fibre direction in uv, radians from +u towards +v; `None` without one.
    pub dominant: Option<f32>,
    /// The symmetry rule.
    pub symmetry: Symmetry,
    /// Brush angle of each brushed state, radians, relative to the dominant direction (or to
    /// +u without one), in the material's state order.
    pub brushed: Vec<f32>,
}

/// The lookup's answer for one stroke direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Selection {
    /// Index into [`StateTable::brushed`].
    pub brushed: u32,
    /// Rotation to apply to the state's look, radians, in (-pi, pi].
    pub rotation: f32,
}

impl Selection {
    /// The selection before any stroke: the first brushed state, unrotated.
    pub const FIRST: Selection = Selection {
        brushed: 0,
        rotation: 0.0,
    };
}

/// The two states bracketing a stroke's angle ([`StateTable::bracket`]): `below` at or
/// clockwise of it, `above` counter-clockwise, blended `(1 - weight) below + weight above`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bracket {
    /// The state at or before the stroke's angle (counter-clockwise order).
    pub below: Selection,
    /// The state after it; equal to `below` when only one angle is measured.
    pub above: Selection,
    /// Weight of `above`, in [0, 1).
    pub weight: f32,
}

/// Wraps an angle into (-pi, pi].
pub fn wrap_pi(a: f32) -> f32 {
    let t = a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor();
    // t lies in [-pi, pi) up to rounding; move the lower end to the upper one.
    if t <= -PI { t + 2.0 * PI } else { t }
}

/// Tolerance, radians, within which a state counts as perpendicular (0.5 deg).
const PERPENDICULAR_TOLERANCE: f32 = 0.5 * PI / 180.0;

impl StateTable {
    /// The stroke's angle beta relative to the dominant direction (to +u without one, or
    /// `isotropic`); `None` when the stroke has no direction or the material no brushed state.
    pub fn beta(&self, du: f32, dv: f32) -> Option<f32> {
        let length = (du * du + dv * dv).sqrt();
        if !(length >= MIN_STROKE && length.is_finite()) || self.brushed.is_empty() {
            return None;
        }
        let angle = dv.atan2(du);
        Some(match (self.symmetry, self.dominant) {
            (Symmetry::Isotropic, _) | (_, None) => angle,
            (_, Some(d)) => angle - d,
        })
    }

    /// Every angle a state serves unrotated, in order: (index into `brushed`, angle). Under
    /// `perpendicular-reversal` a perpendicular state also sits at its angle plus pi (the
    /// reversed stroke looks the same; it shows its own look, turned by what is left).
    fn candidates(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        self.brushed.iter().enumerate().flat_map(move |(i, &b)| {
            let mirrored = self.symmetry == Symmetry::PerpendicularReversal
                && (wrap_pi(b).abs() - 0.5 * PI).abs() <= PERPENDICULAR_TOLERANCE;
            [Some(b), mirrored.then_some(b + PI)]
                .into_iter()
                .flatten()
                .map(move |c| (i as u32, c))
        })
    }

    /// The state and rotation for a stroke moving by `(du, dv)` in uv; `previous` when the
    /// stroke has no direction or the material has no brushed state.
    pub fn select(&self, du: f32, dv: f32, previous: Selection) -> Selection {
        let Some(beta) = self.beta(du, dv) else {
            return previous;
        };
        let mut best = Selection::FIRST;
        let mut best_distance = f32::INFINITY;
        for (i, c) in self.candidates() {
            let d = wrap_pi(beta - c);
            // Strictly smaller: ties keep the state listed first.
            if d.abs() < best_distance {
                best_distance = d.abs();
                best = Selection {
                    brushed: i,
                    rotation: d,
                };
            }
        }
        best
    }

    /// The two states whose angles bracket the stroke's and the weight between them (see the
    /// module docs); `None` when the stroke has no direction or the material no brushed state.
    /// Written without sorting so that `shaders/render.wgsl` mirrors it: each candidate angle
    /// c gives `l = wrap_pi(beta - c)` moved into [0, 2 pi) (how far counter-clockwise the
    /// stroke lies past c); `below` has the smallest l, `above` the largest (the nearest
    /// counter-clockwise of the stroke), and the weight is `l_below / (l_below + 2 pi -
    /// l_above)`. Ties keep the candidate listed first.
    pub fn bracket(&self, du: f32, dv: f32) -> Option<Bracket> {
        let beta = self.beta(du, dv)?;
        let (mut below, mut above) = (Selection::FIRST, Selection::FIRST);
        let (mut l_below, mut l_above) = (f32::INFINITY, f32::NEG_INFINITY);
        let mut count = 0;
        for (i, c) in self.candidates() {
            count += 1;
            let d = wrap_pi(beta - c);
            let l = if d < 0.0 { d + 2.0 * PI } else { d };
            let sel = Selection {
                brushed: i,
                rotation: d,
            };
            if l < l_below {
                (l_below, below) = (l, sel);
            }
            if l > l_above {
                (l_above, above) = (l, sel);
            }
        }
        let gap = l_below + 2.0 * PI - l_above;
        let weight = if count < 2 || !(gap > 0.0) {
            above = below;
            0.0
        } else {
            (l_below / gap).clamp(0.0, 1.0)
        };
        Some(Bracket {
            below,
            above,
            weight,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deg(x: f32) -> f32 {
        x.to_radians()
    }

    fn dir(angle_deg: f32) -> (f32, f32) {
        (deg(angle_deg).cos(), deg(angle_deg).sin())
    }

    fn velvet(symmetry: Symmetry, dominant_deg: f32) -> StateTable {
        StateTable {
            dominant: Some(deg(dominant_deg)),
            symmetry,
            brushed: vec![deg(0.0), deg(180.0), deg(90.0)],
        }
    }

    #[test]
    fn wrap_pi_lands_in_half_open_interval() {
        for k in -5..=5 {
            for a in [-PI, -1.0, 0.0, 1.0, PI] {
                let w = wrap_pi(a + 2.0 * PI * k as f32);
                assert!(w > -PI && w <= PI, "{a} {k} -> {w}");
                assert!((w.cos() - a.cos()).abs() < 1e-4 && (w.sin() - a.sin()).abs() < 1e-4);
            }
        }
        assert_eq!(wrap_pi(-PI), PI);
    }

    #[test]
    fn full_circle_picks_nearest_state_and_rotation_reaches_the_stroke() {
        // Tolerance 1e-4 rad: f32 atan2 and subtractions near pi.
        for dominant in [0.0, 37.0, -120.0] {
            let table = velvet(Symmetry::None, dominant);
            for step in 0..720 {
                let relative = -180.0 + step as f32 * 0.5 + 0.25;
                let (du, dv) = dir(relative + dominant);
                let s = table.select(du, dv, Selection::FIRST);
                let b = table.brushed[s.brushed as usize];
                // The selected state is the nearest one in angle...
                let own = wrap_pi(deg(relative) - b).abs();
                for &other in &table.brushed {
                    assert!(own <= wrap_pi(deg(relative) - other).abs() + 1e-5);
                }
                // ...and state angle plus rotation is the stroke's angle.
                assert!(
                    wrap_pi(b + s.rotation - deg(relative)).abs() < 1e-4,
                    "{relative}"
                );
                // States at 0, 90 and 180 leave at most 45 deg to turn on the upper half and
                // 90 deg on the lower one (no state at -90).
                let most = if relative >= 0.0 { 45.0 } else { 90.0 };
                assert!(s.rotation.abs() <= deg(most) + 1e-4, "{relative} {s:?}");
            }
        }
    }

    #[test]
    fn the_bracket_blends_the_two_neighbouring_states_and_is_continuous() {
        for symmetry in [Symmetry::None, Symmetry::PerpendicularReversal] {
            let table = velvet(symmetry, 25.0);
            let mut previous: Option<(f32, [f32; 3])> = None;
            for step in 0..=3600 {
                let relative = -180.0 + step as f32 * 0.1;
                let (du, dv) = dir(relative + 25.0);
                let k = table.bracket(du, dv).unwrap();
                // Each side's angle plus its rotation is the stroke's angle.
                for s in [k.below, k.above] {
                    let b = table.brushed[s.brushed as usize];
                    let b = if (wrap_pi(b + s.rotation - deg(relative))).abs() < 1e-3 {
                        b
                    } else {
                        b + PI
                    };
                    assert!(wrap_pi(b + s.rotation - deg(relative)).abs() < 1e-3);
                }
                assert!((0.0..1.0).contains(&k.weight), "{k:?}");
                // The weight each state gets, summed over its candidates.
                let mut w = [0f32; 3];
                w[k.below.brushed as usize] += 1.0 - k.weight;
                w[k.above.brushed as usize] += k.weight;
                // Continuous: a tenth of a degree moves no weight by more than 0.1 deg over
                // the smallest gap (90 deg) and a bit.
                if let Some((_, p)) = previous {
                    for j in 0..3 {
                        assert!(
                            (w[j] - p[j]).abs() < 0.1 / 90.0 + 1e-4,
                            "{relative} {w:?} {p:?}"
                        );
                    }
                }
                previous = Some((relative, w));
            }
        }
        // At a state's own angle it has all the weight, unrotated.
        let k = velvet(Symmetry::None, 0.0).bracket(0.0, 1.0).unwrap();
        assert_eq!((k.below.brushed, k.weight), (2, 0.0));
        assert!(k.below.rotation.abs() < 1e-6);
        // Half-way between along (0) and across (90): half each, turned by -45 and +45.
        let (du, dv) = dir(45.0);
        let k = velvet(Symmetry::None, 0.0).bracket(du, dv).unwrap();
        assert_eq!((k.below.brushed, k.above.brushed), (0, 2));
        assert!((k.weight - 0.5).abs() < 1e-4, "{k:?}");
        assert!((k.below.rotation - deg(45.0)).abs() < 1e-4);
        assert!((k.above.rotation + deg(45.0)).abs() < 1e-4);
        // One state: all of it, rotated the whole way.
        let one = StateTable {
            dominant: None,
            symmetry: Symmetry::Isotropic,
            brushed: vec![deg(30.0)],
        };
        let (du, dv) = dir(100.0);
        let k = one.bracket(du, dv).unwrap();
        assert_eq!((k.below, k.weight), (k.above, 0.0));
        assert!((k.below.rotation - deg(70.0)).abs() < 1e-4);
        // No direction, or no state: none.
        assert!(velvet(Symmetry::None, 0.0).bracket(0.0, f32::NAN).is_none());
        assert!(velvet(Symmetry::None, 0.0).bracket(1e-9, 0.0).is_none());
        let none = StateTable {
            dominant: None,
            symmetry: Symmetry::None,
            brushed: vec![],
        };
        assert!(none.bracket(1.0, 0.0).is_none());
    }

    #[test]
    fn along_selects_along_and_against_selects_against() {
        let table = velvet(Symmetry::None, 20.0);
        let (du, dv) = dir(20.0);
        assert_eq!(table.select(du, dv, Selection::FIRST).brushed, 0);
        assert_eq!(table.select(-du, -dv, Selection::FIRST).brushed, 1);
        let s = table.select(-du, -dv, Selection::FIRST);
        assert!(s.rotation.abs() < 1e-5, "{s:?}");
    }

    #[test]
    fn perpendicular_reversal_serves_minus_ninety_unrotated() {
        let (du, dv) = dir(-90.0);
        // Without the rule, -90 is a tie between along (+90 rotation... -90) and against; with
        // it, the perpendicular state serves it exactly.
        let plain = velvet(Symmetry::None, 0.0).select(du, dv, Selection::FIRST);
        assert_eq!(plain.brushed, 0, "tie goes to the state listed first");
        assert!((plain.rotation + deg(90.0)).abs() < 1e-5);
        let sym = velvet(Symmetry::PerpendicularReversal, 0.0).select(du, dv, Selection::FIRST);
        assert_eq!(sym.brushed, 2);
        assert!(sym.rotation.abs() < 1e-5, "{sym:?}");
        // Reversing a perpendicular stroke changes nothing.
        let up = velvet(Symmetry::PerpendicularReversal, 0.0).select(-du, -dv, Selection::FIRST);
        assert_eq!(
            up,
            Selection {
                brushed: 2,
                rotation: up.rotation
            }
        );
        assert!((up.rotation - sym.rotation).abs() < 1e-5);
        // A state that is not perpendicular gets no mirror: -60 is nearer along (0) than
        // +90 reversed would make it only through the rule.
        let (du, dv) = dir(-30.0);
        let s = velvet(Symmetry::PerpendicularReversal, 0.0).select(du, dv, Selection::FIRST);
        assert_eq!(s.brushed, 0);
    }

    #[test]
    fn isotropic_serves_every_angle_by_rotation() {
        let table = StateTable {
            dominant: None,
            symmetry: Symmetry::Isotropic,
            brushed: vec![deg(30.0)],
        };
        for a in [-179.0f32, -90.0, 0.0, 30.0, 91.0, 180.0] {
            let (du, dv) = dir(a);
            let s = table.select(du, dv, Selection::FIRST);
            assert_eq!(s.brushed, 0);
            assert!(
                wrap_pi(deg(30.0) + s.rotation - deg(a)).abs() < 1e-4,
                "{a} {s:?}"
            );
        }
    }

    #[test]
    fn degenerate_strokes_keep_the_previous_selection() {
        let table = velvet(Symmetry::None, 0.0);
        let previous = Selection {
            brushed: 1,
            rotation: 0.3,
        };
        for (du, dv) in [
            (0.0, 0.0),
            (1e-9, -1e-9),
            (f32::NAN, 1.0),
            (f32::INFINITY, 0.0),
            (0.0, f32::NEG_INFINITY),
        ] {
            assert_eq!(table.select(du, dv, previous), previous, "{du} {dv}");
        }
        let none = StateTable {
            dominant: None,
            symmetry: Symmetry::Isotropic,
            brushed: vec![],
        };
        assert_eq!(none.select(1.0, 0.0, previous), previous);
    }

    #[test]
    fn exactly_between_two_states_goes_to_the_first_listed() {
        let table = StateTable {
            dominant: Some(0.0),
            symmetry: Symmetry::None,
            brushed: vec![0.0, PI],
        };
        // +90 is exactly between along and against.
        let s = table.select(0.0, 1.0, Selection::FIRST);
        assert_eq!(s.brushed, 0);
        assert!((s.rotation - 0.5 * PI).abs() < 1e-6);
    }
}
