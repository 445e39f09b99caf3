//! One texel's scattered measurements -> its ABRDF on the target grid: the angular
//! interpolation, as a pure function of directions and sample values (no files, no images).
//!
//! # The measurements
//!
//! DOME II measures, per texel, a complete and regular set of light directions (198 LEDs) at
//! few view directions (11 cameras x n turntable steps, which lie on n spokes of the view
//! hemisphere). Every method below first interpolates over lights on each measured view
//! (barycentric weights over the LEDs, triangulated in the parabolic map), then over views
//! (barycentric weights over the measured views). The methods differ in three independent
//! choices, each a setting of [`Interpolation`]:
//!
//! * **Which light a measured view contributes** ([`ViewBlend`]). `Separable` blends the measured
//!   views at the target light direction: the classic separable scheme. A lobe that moves
//!   with the view (specular, sheen, the fibre highlight, all functions of the half vector)
//!   is then smeared into ghosts at the positions it has in each measured view. `Aligned`
//!   keeps the half vector fixed instead: for the target pair (v, l) with
//!   `h = normalize(v + l)`, measured view `v_k` contributes its value at the light
//!   `l_k = 2 (h . v_k) h - v_k`, the mirror of `v_k` about `h`, so that the pair (v_k, l_k)
//!   has the same half vector as (v, l) and every half-vector lobe is sampled at the same
//!   place of its shape. This is the half-vector parameterisation of Rusinkiewicz (1998, "A
//!   New Change of Variables for Efficient BRDF Representation"), used here only to align the
//!   blend across views: the difference angle changes from one measured view to the next,
//!   and the diffuse part, a function of l alone, is blended at slightly wrong lights, which is
//!   why the blend is done on `f_r` (below), where the diffuse part is flat. Where `l_k` falls
//!   below 5 degrees of elevation the fixed light is used for that vertex.
//! * **Reciprocity** (`reciprocity`). Helmholtz reciprocity says `f_r(v, l) = f_r(l, v)`, so
//!   each estimate at (view l, light v) is also one at (v, l), with
//!   `rho(v, l) = rho(l, v) cos(theta_l) / cos(theta_v)` under cosine flag 1. Because the
//!   target grid serves views and lights alike, the reciprocal estimate of target (i, j) is
//!   the forward estimate of target (j, i): the 198 well-sampled LEDs stand in for the
//!   missing views. The two are blended with weights `1 / e^2`, `e` an interpolation-error
//!   proxy of each: `sum_k w_k |p - p_k|^2` over the vertices of the view and the light blend
//!   in the parabolic map (the squared distance a linear interpolant bridges), plus the
//!   weight lost to masked vertices or to the horizon beyond the measured hull. An estimate
//!   with `e = 0` is a measurement and wins outright (the forward one where both are). Real BTFs are only approximately
//!   reciprocal (masking, inter-reflection, calibration), so a target view that the
//!   measured views closely surround ([`RECIPROCAL_VIEW_PROXY`]) keeps its forward
//!   estimate, the blend can be switched off, and [`Residual`] reports how far the two
//!   estimates disagree where both are dense.
//! * **The interpolated quantity** ([`Quantity`]): `rho` as measured (it contains
//!   `cos(theta_l)`), `f_r = rho / cos(theta_l)`, `ln(f_r + 1e-5)` per channel, or the colour
//!   model 11 channels of `f_r`. Linear `f_r` measures best (docs/benchmarks.md, "Resampling: error against run time"): `rho`
//!   carries the cosine, which a barycentric blend of a half-vector-aligned light does not
//!   follow, and the logarithmic quantities bend the blend of a narrow lobe towards its
//!   darker neighbour (a blend in log space is a geometric mean, which under-estimates a
//!   peak between two samples).
//!
//! # Rules shared by every method
//!
//! A blend with masked vertices, or beyond the hull of the measured directions (where the
//! zero-weight horizon ring of the triangulation would fade it), is renormalized over its
//! valid vertices and counted as partial. A target with no valid view vertex takes the
//! nearest measured view's value at the target light (nearest-filled); with none at all it
//! is zero (empty). At a measured (view, light) pair every method returns the measured
//! value: both barycentric blends have one vertex of weight 1, the half-vector mirror of the
//! view itself is the light itself, and the reciprocal estimate has a larger proxy.

use crate::fit::{Fit, FitSample, fit_from};
use btf_core::colour::{decode_model11, encode_model11};
use btf_core::interp::{Barycentric, DirectionTriangulation, TriangulationError, parabolic};
use glam::{DVec2, DVec3};

/// Which light direction a measured view contributes to a target (view, light) pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewBlend {
    /// The target light itself (the separable scheme; `separable` on the command line).
    Separable,
    /// The light that gives the measured view the target's half vector (`aligned`).
    Aligned,
}

/// The quantity the barycentric blends act on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    /// rho = L / E as measured, containing cos(theta_light).
    Rho,
    /// f_r = rho / cos(theta_light).
    Fr,
    /// ln(f_r + 1e-5) per RGB channel.
    LogFr,
    /// The colour model 11 channels of f_r (ln Y, U/Y, V/Y).
    Model11Fr,
}

/// What the blends act on: the measurements themselves, or what a fitted model of the texel
/// leaves of them (the `fit` module).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prior {
    /// No prior: the measurements are blended (`none`).
    None,
    /// The texel's reflectance fit: the residual (measured minus fit) is blended and the fit
    /// added back at every target (`fit`). A fit that explains less than
    /// [`MIN_EXPLAINED`] of the data is not used (the texel is interpolated as with `none`).
    Fit,
}

/// Whether every texel takes the method as given, or the method that predicts its own
/// held-out measurements best (the `select` module).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Selection {
    /// The method as given (`fixed`).
    Fixed,
    /// Per texel, the candidate of `select::CANDIDATES` that predicts a held-back
    /// share of the texel's measured views best (`held-out`); the method as given is the
    /// candidate a texel keeps unless another predicts clearly better.
    HeldOut,
    /// The method as given, with the fit prior taken or left per texel and ring of target
    /// views, by which predicts the texel's measurements at their reciprocal pairs better
    /// (the `rings` module; `view-rings`); the prior as given is kept unless the other
    /// predicts clearly better.
    ViewRings,
}

/// A fit explaining less than this share of a texel's (weighted) data is not used as a prior.
pub const MIN_EXPLAINED: f64 = 0.2;

/// A complete interpolation method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Interpolation {
    /// How measured views are blended.
    pub view_blend: ViewBlend,
    /// Whether the reciprocal estimate is blended in.
    pub reciprocity: bool,
    /// The quantity blended.
    pub quantity: Quantity,
    /// What is blended: the measurements, or their residual against a fit.
    pub prior: Prior,
    /// Whether each texel chooses its method by held-out prediction.
    pub selection: Selection,
}

impl Default for Interpolation {
    /// The best method of the benchmark: half-vector-aligned view blending of f_r with the
    /// reciprocal estimate, on the residual against the texel's fit where the texel's
    /// reciprocal pairs do not say otherwise (per ring of target views). (The held-out
    /// selection is not the default: on the benchmark's noise-free captures it chose the
    /// separable blend for most texels and measured 0.183 where the fit prior measures
    /// 0.151, docs/benchmarks.md.)
    fn default() -> Self {
        Self {
            view_blend: ViewBlend::Aligned,
            reciprocity: true,
            quantity: Quantity::Fr,
            prior: Prior::Fit,
            selection: Selection::ViewRings,
        }
    }
}

impl Interpolation {
    /// The default of the second release (before the fit prior): aligned, reciprocal, on f_r.
    pub const SECOND_RELEASE: Self = Self {
        view_blend: ViewBlend::Aligned,
        reciprocity: true,
        quantity: Quantity::Fr,
        prior: Prior::None,
        selection: Selection::Fixed,
    };

    /// The method of the first release, the benchmarks' baseline: the separable view blend,
    /// on rho, no reciprocity.
    pub const FIRST_RELEASE: Self = Self {
        view_blend: ViewBlend::Separable,
        reciprocity: false,
        quantity: Quantity::Rho,
        prior: Prior::None,
        selection: Selection::Fixed,
    };

    /// Refuses the one combination that makes no sense: a half-vector-aligned blend of rho,
    /// which would carry the cosine of each aligned light instead of the target's.
    pub fn check(&self) -> Result<(), String> {
        if self.view_blend == ViewBlend::Aligned && self.quantity == Quantity::Rho {
            return Err(
                "the aligned view blend needs a quantity without the light's cosine \
                        (fr, log or model11): rho at an aligned light carries that light's \
                        cos(theta), not the target's"
                    .into(),
            );
        }
        let linear = matches!(self.quantity, Quantity::Rho | Quantity::Fr);
        if (self.prior == Prior::Fit || self.selection != Selection::Fixed) && !linear {
            return Err(format!(
                "the fit prior and the held-out and view-rings selections need a linear quantity (fr or rho): \
                 the residual against a fit is signed, and '{}' is not defined for negative values",
                self.quantity.name()
            ));
        }
        Ok(())
    }

    /// A short description for stores and reports, e.g. `aligned, f_r, reciprocity on`
    /// (with `, fit prior` and `, chosen per texel by held-out views` where they are on).
    pub fn describe(&self) -> String {
        format!(
            "{}, {}, reciprocity {}{}{}",
            self.view_blend.name(),
            self.quantity.name(),
            if self.reciprocity { "on" } else { "off" },
            match self.prior {
                Prior::None => "",
                Prior::Fit => ", fit prior",
            },
            match self.selection {
                Selection::Fixed => "",
                Selection::HeldOut => ", chosen per texel by held-out views",
                Selection::ViewRings =>
                    ", prior chosen per texel and view ring by reciprocal pairs",
            }
        )
    }
}

impl Prior {
    /// Every value.
    pub const ALL: [Self; 2] = [Self::None, Self::Fit];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Fit => "fit",
        }
    }

    /// Parses a command-line name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }
}

impl Selection {
    /// Every value.
    pub const ALL: [Self; 3] = [Self::Fixed, Self::HeldOut, Self::ViewRings];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Fixed => "fixed",
            Self::HeldOut => "held-out",
            Self::ViewRings => "view-rings",
        }
    }

    /// Parses a command-line name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }
}

impl ViewBlend {
    /// Every value, for help texts and benchmarks.
    pub const ALL: [Self; 2] = [Self::Separable, Self::Aligned];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Separable => "separable",
            Self::Aligned => "aligned",
        }
    }

    /// Parses a command-line name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }
}

impl Quantity {
    /// Every value, for help texts and benchmarks.
    pub const ALL: [Self; 4] = [Self::Rho, Self::Fr, Self::LogFr, Self::Model11Fr];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rho => "rho",
            Self::Fr => "fr",
            Self::LogFr => "log",
            Self::Model11Fr => "model11",
        }
    }

    /// Parses a command-line name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }

    /// A measured rho at a light of elevation cosine `cos_l` in this quantity, or `None`
    /// where the light is at or below the horizon and f_r is undefined.
    fn encode(self, rho: [f64; 3], cos_l: f64) -> Option<[f64; 3]> {
        if self == Self::Rho {
            return Some(rho);
        }
        if cos_l < MIN_COS {
            return None;
        }
        let f = rho.map(|c| c / cos_l);
        Some(match self {
            Self::Rho | Self::Fr => f,
            Self::LogFr => f.map(|c| (c.max(0.0) + LOG_EPS).ln()),
            Self::Model11Fr => encode_model11(f),
        })
    }

    /// A blended value back to rho at a target light of elevation cosine `cos_l`.
    pub(crate) fn decode(self, q: [f64; 3], cos_l: f64) -> [f64; 3] {
        let f = match self {
            Self::Rho => return q,
            Self::Fr => q,
            Self::LogFr => q.map(|c| c.exp() - LOG_EPS),
            Self::Model11Fr => decode_model11(q),
        };
        f.map(|c| c * cos_l)
    }
}

/// The offset of the logarithmic quantity (that of colour model 11).
const LOG_EPS: f64 = 1e-5;
/// Lights below this elevation cosine (about 0.06 degrees) have no f_r.
pub(crate) const MIN_COS: f64 = 1e-3;
/// A half-vector-aligned light below this elevation (5 degrees) is not used.
const MIN_ALIGNED_Z: f64 = 0.0871557427;
/// Both estimates count as dense for the reciprocity residual where the view blend of each
/// bridges at most this squared parabolic distance (about 4 degrees at the pole).
pub const DENSE_VIEW_PROXY: f64 = 0.035 * 0.035;
/// A target view whose view blend bridges at most this squared parabolic distance (0.1 in
/// the map, about 11 degrees at the pole) takes its forward estimate alone: the reciprocal
/// estimate stands in for views that are missing, and where the measured views surround the
/// target closely the forward estimate is better than the data's reciprocity. Measured
/// materials are reciprocal only to 3 to 11 % RMS (the RGL felts, cardboard and satin
/// against their own swapped directions below 70 degrees, docs/resampling.md), more than the
/// forward estimate's error near the measured views (1 to 2 % at the zenith ring): blending
/// the reciprocal estimate there made the cardboard's zenith ring 4.7 times worse than the
/// first release's method at 24 turntable steps, and 0.72 times with this bound. (Any bound
/// from 0.01 to 0.05 measures the same within 2 %: it is not a tuned peak.)
pub const RECIPROCAL_VIEW_PROXY: f64 = 0.01;

/// One texel's measurements, in the texel's own frame.
pub struct TexelCapture<'a> {
    /// Measured view directions (unit, towards the camera), one per (rotation, camera).
    pub views: &'a [DVec3],
    /// For each measured view, the index of its light set in `light_sets`.
    pub light_set_of_view: &'a [usize],
    /// Light directions (unit, towards the LEDs), per light set (one per rotation).
    pub light_sets: &'a [Vec<DVec3>],
    /// The measured rho of (measured view, light of its set), `None` where masked.
    pub sample: &'a (dyn Fn(usize, usize) -> Option<[f64; 3]> + Sync),
}

/// Target counts of one texel, as in the store's coverage.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Complete blends.
    pub measured: u64,
    /// Renormalized blends.
    pub partial: u64,
    /// Filled from the nearest measured view.
    pub filled_nearest: u64,
    /// No measurement at all.
    pub empty: u64,
}

/// How far the forward and the reciprocal estimate disagree where both are dense (both
/// view blends bridge at most [`DENSE_VIEW_PROXY`]): sums over those targets, in rho.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Residual {
    /// Sum of squared differences.
    pub diff2: f64,
    /// Sum of squared forward values.
    pub norm2: f64,
    /// Targets compared.
    pub n: u64,
}

impl Residual {
    /// The relative RMS disagreement, `None` without dense targets.
    pub fn relative(&self) -> Option<f64> {
        (self.n > 0 && self.norm2 > 0.0).then(|| (self.diff2 / self.norm2).sqrt())
    }

    /// Adds another texel's sums.
    pub fn add(&mut self, other: &Residual) {
        self.diff2 += other.diff2;
        self.norm2 += other.norm2;
        self.n += other.n;
    }
}

/// What one texel's interpolation found.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TexelResult {
    /// Target counts of the forward estimate.
    pub counts: Counts,
    /// The reciprocity residual (computed whenever reciprocity is on).
    pub residual: Residual,
    /// The texel's reflectance fit, where the method fitted one (whether or not it was used).
    pub fit: Option<Fit>,
    /// With the held-out selection: the index in `select::CANDIDATES` of the
    /// method the texel took (`None`: the method as given, without a selection).
    pub choice: Option<u8>,
    /// With the view-rings selection: the theta rings of the grid (ascending, bit `r` for
    /// ring `r`) whose target views took the fit prior.
    pub prior_rings: Option<u64>,
}

/// A light set triangulated, with its parabolic points and elevation cosines.
pub(crate) struct LightSet {
    tri: DirectionTriangulation,
    points: Vec<DVec2>,
    cos: Vec<f64>,
}

/// Every light set of a capture, triangulated.
pub(crate) fn light_sets(capture: &TexelCapture) -> Result<Vec<LightSet>, TriangulationError> {
    capture
        .light_sets
        .iter()
        .map(|dirs| {
            Ok(LightSet {
                tri: DirectionTriangulation::new(dirs)?,
                points: dirs.iter().map(|d| parabolic(*d)).collect(),
                cos: dirs.iter().map(|d| d.z).collect(),
            })
        })
        .collect()
}

/// One light blend: value in the quantity, whether complete, and its error proxy.
pub(crate) type LightValue = Option<([f64; 3], bool, f64)>;

/// The most bytes one texel's interpolation holds besides its output, for `n_views`
/// measured views with `n_samples` samples in all onto a grid of `n_dirs` directions: per
/// kind of samples (at most two: the residual against the prior and the measurements), the
/// samples in the blended quantity ([`Samples`]) and the light blends of every view at the
/// grid's lights; the error proxies of every target; the grid's parabolic points and each
/// view's proxy.
pub(crate) fn texel_bytes(n_views: u64, n_samples: u64, n_dirs: u64) -> u64 {
    use std::mem::size_of;
    const KINDS: u64 = 2;
    let per_kind = n_samples * size_of::<Option<[f64; 3]>>() as u64
        + n_views * n_dirs * size_of::<LightValue>() as u64;
    KINDS * per_kind
        + n_dirs * n_dirs * size_of::<f64>() as u64
        + n_dirs * (size_of::<DVec2>() + size_of::<f64>()) as u64
}

/// A barycentric blend being summed: the weighted values, their weights and error proxies,
/// and whether every vertex had a value.
struct Blend {
    sum: [f64; 3],
    w_sum: f64,
    proxy: f64,
    complete: bool,
}

impl Default for Blend {
    fn default() -> Self {
        Self {
            sum: [0.0; 3],
            w_sum: 0.0,
            proxy: 0.0,
            complete: true,
        }
    }
}

impl Blend {
    /// A vertex of weight `w` with value `v` and error proxy `e`.
    fn add(&mut self, w: f64, v: [f64; 3], e: f64) {
        (0..3).for_each(|c| self.sum[c] += w * v[c]);
        self.w_sum += w;
        self.proxy += w * e;
    }

    /// The normalised blend with its proxy (`base` plus the blend's own), `None` where no
    /// vertex had a value. Weights short of 1 mean a zero-weight horizon dummy took part:
    /// beyond the hull, so not complete.
    fn finish(self, base: f64) -> LightValue {
        if self.w_sum <= 0.0 {
            return None;
        }
        let w = self.w_sum;
        Some((
            self.sum.map(|s| s / w),
            self.complete && w > 1.0 - 1e-9,
            base + self.proxy / w + (1.0 - w),
        ))
    }
}

/// Every measured sample of one texel in the blended quantity (less the prior, where there
/// is one), with the light sets triangulated: what the light blends read.
pub(crate) struct Samples<'a> {
    capture: &'a TexelCapture<'a>,
    sets: &'a [LightSet],
    /// View-major: view `m`'s samples start at `offsets[m]`.
    values: Vec<Option<[f64; 3]>>,
    offsets: Vec<usize>,
    /// Whether the values are the residual against a prior.
    residual: bool,
}

impl<'a> Samples<'a> {
    /// The samples of the views `keep` accepts (the others read as masked), in quantity `q`,
    /// less `prior` (its f_r times the light's cosine, subtracted from rho).
    pub(crate) fn new(
        capture: &'a TexelCapture<'a>,
        sets: &'a [LightSet],
        q: Quantity,
        prior: Option<&Fit>,
        keep: &dyn Fn(usize) -> bool,
    ) -> Self {
        let n_lights_of = |m: usize| capture.light_sets[capture.light_set_of_view[m]].len();
        let offsets: Vec<usize> = (0..capture.views.len())
            .scan(0, |acc, m| {
                let o = *acc;
                *acc += n_lights_of(m);
                Some(o)
            })
            .collect();
        let n_samples: usize = (0..capture.views.len()).map(n_lights_of).sum();
        let mut values = Vec::with_capacity(n_samples);
        for m in 0..capture.views.len() {
            let set_idx = capture.light_set_of_view[m];
            let set = &sets[set_idx];
            let kept = keep(m);
            for k in 0..n_lights_of(m) {
                let rho = kept.then(|| (capture.sample)(m, k)).flatten();
                let rho = match (rho, prior) {
                    (Some(rho), Some(f)) => {
                        let light = capture.light_sets[set_idx][k];
                        let fit = f.eval(capture.views[m], light);
                        let cos = light.z.max(0.0);
                        Some(std::array::from_fn(|c| rho[c] - fit[c] * cos))
                    }
                    (rho, _) => rho,
                };
                values.push(rho.and_then(|rho| q.encode(rho, set.cos[k])));
            }
        }
        Self {
            capture,
            sets,
            values,
            offsets,
            residual: prior.is_some(),
        }
    }

    fn set_of(&self, m: usize) -> &LightSet {
        &self.sets[self.capture.light_set_of_view[m]]
    }

    /// Whether view `m` has any valid sample.
    pub(crate) fn any_valid(&self, m: usize) -> bool {
        let n = self.set_of(m).points.len();
        self.values[self.offsets[m]..self.offsets[m] + n]
            .iter()
            .any(Option::is_some)
    }

    /// View `m`'s light blend at the barycentric `b` of the point `p`.
    fn light_blend(&self, m: usize, b: &Barycentric, p: DVec2) -> LightValue {
        let set = self.set_of(m);
        let mut blend = Blend::default();
        for k in 0..3 {
            let w = b.weights[k];
            if w <= 0.0 {
                continue;
            }
            let led = b.indices[k] as usize;
            match self.values[self.offsets[m] + led] {
                Some(v) => blend.add(w, v, p.distance_squared(set.points[led])),
                None => blend.complete = false,
            }
        }
        blend.finish(0.0)
    }

    /// View `m`'s light blend at any light direction of the upper hemisphere.
    pub(crate) fn light_at(&self, m: usize, light: DVec3) -> LightValue {
        let b = self
            .set_of(m)
            .tri
            .locate(light)
            .expect("lights are on the upper hemisphere");
        self.light_blend(m, &b, parabolic(light))
    }

    /// The separable step at fixed target lights, for every measured view (`[m * n + j]`
    /// for view `m` and grid light `j`): also the fallback of the aligned blend and of
    /// nearest filling.
    fn at_grid_lights(&self, grid: &[DVec3], grid_points: &[DVec2]) -> Vec<LightValue> {
        let n = grid.len();
        let set_barys: Vec<Vec<Barycentric>> = self
            .sets
            .iter()
            .map(|s| {
                grid.iter()
                    .map(|d| {
                        s.tri
                            .locate(*d)
                            .expect("grid directions are on the upper hemisphere")
                    })
                    .collect()
            })
            .collect();
        (0..self.capture.views.len())
            .flat_map(|m| {
                let barys = &set_barys[self.capture.light_set_of_view[m]];
                (0..n).map(move |j| (m, j, barys))
            })
            .map(|(m, j, barys)| self.light_blend(m, &barys[j], grid_points[j]))
            .collect()
    }
}

/// The measured views as the view blend sees them: views seen from several rotations (the
/// zenith camera) merged into one, with the capture's views that make it up. A camera below
/// the sample plane sees nothing of it, and a view `valid` rejects (every sample masked) is
/// left out, so that its neighbours interpolate across it.
pub(crate) struct Views {
    pub(crate) unique: Vec<DVec3>,
    members: Vec<Vec<usize>>,
}

impl Views {
    pub(crate) fn new(capture: &TexelCapture, valid: &dyn Fn(usize) -> bool) -> Self {
        let mut unique: Vec<DVec3> = Vec::new();
        let mut members: Vec<Vec<usize>> = Vec::new();
        for (m, v) in capture.views.iter().enumerate() {
            if v.z <= 0.0 || !valid(m) {
                continue;
            }
            match unique.iter().position(|u| u.dot(*v) > 1.0 - 1e-12) {
                Some(u) => members[u].push(m),
                None => {
                    unique.push(*v);
                    members.push(vec![m]);
                }
            }
        }
        Self { unique, members }
    }

    /// The mean over merged view `u`'s members of their light blends.
    /// (Generic, not `dyn`: it runs for every vertex of every target's view blend.)
    fn merged(&self, u: usize, value: impl Fn(usize) -> LightValue) -> LightValue {
        let (mut sum, mut proxy, mut n_valid, mut complete) = ([0.0; 3], 0.0, 0.0, true);
        for &m in &self.members[u] {
            match value(m) {
                Some((v, c, e)) => {
                    (0..3).for_each(|k| sum[k] += v[k]);
                    proxy += e;
                    n_valid += 1.0;
                    complete &= c;
                }
                None => complete = false,
            }
        }
        (n_valid > 0.0).then(|| (sum.map(|s| s / n_valid), complete, proxy / n_valid))
    }
}

/// Interpolates one texel onto `grid` with a method that is not chosen per texel
/// (`method.selection` is not read) and the texel's `fit` (used where the method's prior is
/// the fit and it explains enough): what `texel::interpolate_texel` runs once the method is
/// known.
pub(crate) fn interpolate_with(
    capture: &TexelCapture,
    sets: &[LightSet],
    grid: &[DVec3],
    method: Interpolation,
    fit: Option<Fit>,
    out: &mut [[f64; 3]],
) -> Result<TexelResult, TriangulationError> {
    let prior = fit.filter(|f| method.prior == Prior::Fit && f.explained >= MIN_EXPLAINED);
    let samples = Samples::new(capture, sets, method.quantity, prior.as_ref(), &|_| true);
    let every_view = vec![true; grid.len()];
    let mut result = blend_targets(
        capture,
        grid,
        method,
        prior.as_ref(),
        &[(&samples, &every_view)],
        out,
    )?;
    result.fit = fit;
    Ok(result)
}

/// Interpolates one texel onto `grid` from one or two kinds of samples, each for the target
/// views its rows take: the residual against `prior` (the fit is added back at those views)
/// and the measurements themselves. The blends are linear, so target views of one texel can
/// blend different kinds; the reciprocal blend then pairs them as any two estimates.
pub(crate) fn blend_targets(
    capture: &TexelCapture,
    grid: &[DVec3],
    method: Interpolation,
    prior: Option<&Fit>,
    kinds: &[(&Samples, &[bool])],
    out: &mut [[f64; 3]],
) -> Result<TexelResult, TriangulationError> {
    let n = grid.len();
    let mut result = TexelResult::default();
    let grid_points: Vec<DVec2> = grid.iter().map(|d| parabolic(*d)).collect();
    let fixed: Vec<Vec<LightValue>> = kinds
        .iter()
        .map(|(s, _)| s.at_grid_lights(grid, &grid_points))
        .collect();
    // The residual is masked where the measurement is: either kind's light blends say which
    // views have a value.
    let views = Views::new(capture, &|m| (0..n).any(|j| fixed[0][m * n + j].is_some()));
    if views.unique.is_empty() {
        out.fill([0.0; 3]);
        result.counts.empty = (n * n) as u64;
        return Ok(result);
    }
    let mut proxies = vec![f64::INFINITY; n * n];
    let mut view_proxy = vec![0.0; n];
    let mesh = ViewMesh::new(&views)?;
    for ((samples, rows), fixed) in kinds.iter().zip(&fixed) {
        let forward = Forward {
            blender: ViewBlender::new(samples, &views, &mesh, method.view_blend),
            fixed,
            grid,
            method,
            rows,
        };
        forward.estimate(out, &mut proxies, &mut view_proxy, &mut result.counts);
    }
    // The prior is added back before the reciprocal blend: the fit is reciprocal, so the
    // blend is the same either way, and the reciprocity residual is then measured on the
    // values themselves, as without a prior.
    if let Some(f) = prior {
        let with_prior: Vec<bool> = (0..n)
            .map(|i| kinds.iter().any(|(s, rows)| s.residual && rows[i]))
            .collect();
        add_prior(f, grid, &with_prior, &proxies, out);
    }
    if method.reciprocity {
        result.residual = reciprocal_blend(out, &proxies, &view_proxy, grid);
    }
    if prior.is_some() {
        // The blended residual may overshoot below a fit that is brighter than the data.
        out.iter_mut().for_each(|v| *v = v.map(|c| c.max(0.0)));
    }
    Ok(result)
}

/// Adds the prior back at every target of the target views `rows` takes that has an
/// estimate (an empty target stays zero: no view measured anything there).
fn add_prior(f: &Fit, grid: &[DVec3], rows: &[bool], proxies: &[f64], out: &mut [[f64; 3]]) {
    let n = grid.len();
    let wants = |i: usize, j: usize| rows[i] && proxies[j + i * n].is_finite();
    // The fit is reciprocal bit for bit (`fit::tests`), so each pair of targets (i, j) and
    // (j, i) evaluates it once (three exponentials a target, 68 thousand a texel).
    for i in 0..n {
        for j in i..n {
            let (there, back) = (wants(i, j), i != j && wants(j, i));
            if !(there || back) {
                continue;
            }
            let fit = f.eval(grid[i], grid[j]);
            let mut add = |a: usize, light: DVec3| {
                let cos = light.z.max(0.0);
                out[a] = std::array::from_fn(|c| out[a][c] + fit[c] * cos);
            };
            if there {
                add(j + i * n, grid[j]);
            }
            if back {
                add(i + j * n, grid[i]);
            }
        }
    }
}

/// The texel's fit to the samples of the views `keep` accepts, in f_r, from at most
/// `max_samples` of them (started from `start`'s shape where given).
pub fn fit_capture(
    capture: &TexelCapture,
    keep: &dyn Fn(usize) -> bool,
    max_samples: usize,
    start: Option<&Fit>,
) -> Option<Fit> {
    let mut samples = Vec::new();
    for (m, view) in capture.views.iter().enumerate() {
        if !keep(m) {
            continue;
        }
        let lights = &capture.light_sets[capture.light_set_of_view[m]];
        for (k, light) in lights.iter().enumerate() {
            if light.z < MIN_COS || view.z <= 0.0 {
                continue;
            }
            if let Some(rho) = (capture.sample)(m, k) {
                samples.push(FitSample {
                    view: *view,
                    light: *light,
                    fr: rho.map(|c| c / light.z),
                });
            }
        }
    }
    fit_from(&samples, max_samples, start)
}

/// The view blend of one capture's (merged) measured views: the triangulation of their
/// directions and the blend of each vertex's light blends at a target light or, with the
/// half-vector view blend, at the light that keeps the half vector.
pub(crate) struct ViewBlender<'a> {
    samples: &'a Samples<'a>,
    views: &'a Views,
    mesh: &'a ViewMesh,
    view_blend: ViewBlend,
}

/// The triangulation of merged measured views in the parabolic map: built once per set of
/// views and shared by the blends that read them (with and without the prior, say).
pub(crate) struct ViewMesh {
    tri: DirectionTriangulation,
    points: Vec<DVec2>,
}

impl ViewMesh {
    pub(crate) fn new(views: &Views) -> Result<Self, TriangulationError> {
        Ok(Self {
            tri: DirectionTriangulation::new(&views.unique)?,
            points: views.unique.iter().map(|d| parabolic(*d)).collect(),
        })
    }
}

impl<'a> ViewBlender<'a> {
    /// The blend of `samples` over `views`, triangulated as `mesh`.
    pub(crate) fn new(
        samples: &'a Samples<'a>,
        views: &'a Views,
        mesh: &'a ViewMesh,
        view_blend: ViewBlend,
    ) -> Self {
        Self {
            samples,
            views,
            mesh,
            view_blend,
        }
    }

    /// Where `view` falls among the measured views, and the view blend's own error proxy
    /// there (the squared parabolic distance it bridges, plus the weight lost beyond the
    /// hull).
    fn locate(&self, view: DVec3) -> (Barycentric, f64) {
        let b = self
            .mesh
            .tri
            .locate(view)
            .expect("target views are on the upper hemisphere");
        let p = parabolic(view);
        let w_all: f64 = b.weights.iter().sum();
        let proxy = (0..3)
            .map(|k| b.weights[k] * p.distance_squared(self.mesh.points[b.indices[k] as usize]))
            .sum::<f64>()
            / w_all.max(f64::MIN_POSITIVE)
            + (1.0 - w_all);
        (b, proxy)
    }

    /// The view blend of target (`view`, `light`) over the merged views of `b`, in the
    /// blended quantity, whether complete, and its proxy (`view_proxy`, the view's own,
    /// plus the blend's); `fixed(m)` is view `m`'s light blend at `light` itself. `None`
    /// where no view of the triangle has a value.
    fn blend(
        &self,
        b: &Barycentric,
        view: DVec3,
        light: DVec3,
        fixed: impl Fn(usize) -> LightValue,
        view_proxy: f64,
    ) -> LightValue {
        let half = (view + light).try_normalize();
        let unique = &self.views.unique;
        let mut blend = Blend::default();
        for k in 0..3 {
            let w = b.weights[k];
            if w <= 0.0 {
                continue;
            }
            let u = b.indices[k] as usize;
            let aligned = match (self.view_blend, half) {
                (ViewBlend::Aligned, Some(h)) => {
                    let l = 2.0 * h.dot(unique[u]) * h - unique[u];
                    (l.z > MIN_ALIGNED_Z && l.dot(light) < 1.0 - 1e-15).then_some(l)
                }
                _ => None,
            };
            let value = match aligned {
                Some(l) => self.views.merged(u, |m| self.samples.light_at(m, l)),
                None => self.views.merged(u, &fixed),
            };
            match value {
                Some((v, c, e)) => {
                    blend.add(w, v, e);
                    blend.complete &= c;
                }
                None => blend.complete = false,
            }
        }
        blend.finish(view_proxy)
    }

    /// The measured views by closeness to `view`, nearest first.
    fn by_closeness(&self, view: DVec3) -> Vec<usize> {
        let unique = &self.views.unique;
        let mut o: Vec<usize> = (0..unique.len()).collect();
        o.sort_by(|&a, &c| unique[c].dot(view).total_cmp(&unique[a].dot(view)));
        o
    }

    /// The nearest measured view's value at its fixed light, of the views in `order`, with
    /// the proxy of a fill (it bridges at least the whole gap to that view).
    fn nearest(&self, order: &[usize], fixed: impl Fn(usize) -> LightValue) -> LightValue {
        order
            .iter()
            .find_map(|&u| self.views.merged(u, &fixed))
            .map(|(v, _, e)| (v, false, 1.0 + e))
    }

    /// The forward estimate at any pair, in the blended quantity, with its proxy (a nearest
    /// fill where the blend has no value); `None` where no view measured `light` at all.
    pub(crate) fn at(&self, view: DVec3, light: DVec3) -> LightValue {
        let (b, view_proxy) = self.locate(view);
        let fixed = |m: usize| self.samples.light_at(m, light);
        self.blend(&b, view, light, &fixed, view_proxy)
            .or_else(|| self.nearest(&self.by_closeness(view), &fixed))
    }
}

/// The forward estimate on the grid: for each target view `rows` takes, the view blend of
/// each view's light blend, with the light blends at the grid lights computed once (`fixed`).
struct Forward<'a> {
    blender: ViewBlender<'a>,
    fixed: &'a [LightValue],
    grid: &'a [DVec3],
    method: Interpolation,
    rows: &'a [bool],
}

impl Forward<'_> {
    /// Writes the forward estimate in rho of every target of its target views into `out`
    /// and counts them; writes each target's error proxy into `proxies` (`[light + view *
    /// n]`, left infinite where empty) and each target view's into `view_proxy`.
    fn estimate(
        &self,
        out: &mut [[f64; 3]],
        proxies: &mut [f64],
        view_proxy: &mut [f64],
        counts: &mut Counts,
    ) {
        let (grid, n) = (self.grid, self.grid.len());
        for (i, view) in grid.iter().enumerate() {
            if !self.rows[i] {
                continue;
            }
            let (b, vp) = self.blender.locate(*view);
            view_proxy[i] = vp;
            let mut order: Option<Vec<usize>> = None;
            for j in 0..n {
                let fixed = |m: usize| self.fixed[m * n + j];
                let (rho, proxy) = match self.blender.blend(&b, *view, grid[j], &fixed, vp) {
                    Some((v, complete, proxy)) => {
                        if complete {
                            counts.measured += 1;
                        } else {
                            counts.partial += 1;
                        }
                        (v, proxy)
                    }
                    None => {
                        let order = order.get_or_insert_with(|| self.blender.by_closeness(*view));
                        match self.blender.nearest(order, &fixed) {
                            Some((v, _, e)) => {
                                counts.filled_nearest += 1;
                                (v, e)
                            }
                            None => {
                                counts.empty += 1;
                                out[j + i * n] = [0.0; 3];
                                continue;
                            }
                        }
                    }
                };
                proxies[j + i * n] = proxy;
                out[j + i * n] = self.method.quantity.decode(rho, grid[j].z);
            }
        }
    }
}

/// The weights of a forward and a reciprocal estimate with error proxies `e_fwd`, `e_rec`
/// (zero for a measurement): `1 / e^2` each. A measurement wins outright; the forward one
/// first, so that a measured pair returns its own value even on data that is not
/// reciprocal.
pub(crate) fn reciprocal_weights(e_fwd: f64, e_rec: f64) -> (f64, f64) {
    if e_fwd == 0.0 {
        (1.0, 0.0)
    } else if e_rec == 0.0 {
        (0.0, 1.0)
    } else {
        (1.0 / (e_fwd * e_fwd), 1.0 / (e_rec * e_rec))
    }
}

/// Blends each forward estimate with its reciprocal, weighted by their error proxies, in
/// place, at the target views the measured views do not closely surround
/// ([`RECIPROCAL_VIEW_PROXY`]); returns the residual between the two where both are dense. The reciprocal
/// estimate of (i, j) is the forward estimate of (j, i), rescaled from cos(theta_i) to
/// cos(theta_j).
fn reciprocal_blend(
    out: &mut [[f64; 3]],
    proxies: &[f64],
    view_proxy: &[f64],
    grid: &[DVec3],
) -> Residual {
    let n = grid.len();
    let mut residual = Residual::default();
    // Proxies at rounding level (a weight of 1 - 1e-16 on a measured vertex) are
    // measurements.
    let exact = |e: f64| if e < 1e-12 { 0.0 } else { e };
    let has_reciprocal = |i: usize, j: usize| {
        i != j && grid[i].z >= MIN_COS && exact(proxies[i + j * n]).is_finite()
    };
    // The reciprocal estimate of (i, j): the forward one of (j, i), rescaled.
    let reciprocal = |f_r: [f64; 3], i: usize, j: usize| f_r.map(|c| c * grid[j].z / grid[i].z);
    for i in 0..n {
        for j in 0..n {
            if !has_reciprocal(i, j)
                || view_proxy[i] > DENSE_VIEW_PROXY
                || view_proxy[j] > DENSE_VIEW_PROXY
            {
                continue;
            }
            let (f, rec) = (out[j + i * n], reciprocal(out[i + j * n], i, j));
            residual.diff2 += (0..3).map(|c| (f[c] - rec[c]).powi(2)).sum::<f64>();
            residual.norm2 += (0..3).map(|c| f[c].powi(2)).sum::<f64>();
            residual.n += 1;
        }
    }
    // Each pair of targets (i, j) and (j, i) blended from their two forward estimates, in
    // place (no copy of the forward estimates is needed: each pair reads only its own two).
    let blended = |f: [f64; 3], rec: [f64; 3], a: usize, r: usize| -> [f64; 3] {
        if view_proxy[a / n] <= RECIPROCAL_VIEW_PROXY && proxies[a].is_finite() {
            return f;
        }
        let (w_fwd, w_rec) = reciprocal_weights(exact(proxies[a]), exact(proxies[r]));
        std::array::from_fn(|c| (w_fwd * f[c] + w_rec * rec[c]) / (w_fwd + w_rec))
    };
    for i in 0..n {
        for j in i + 1..n {
            let (a, r) = (j + i * n, i + j * n);
            let (fwd_a, fwd_r) = (out[a], out[r]);
            if has_reciprocal(i, j) {
                out[a] = blended(fwd_a, reciprocal(fwd_r, i, j), a, r);
            }
            if has_reciprocal(j, i) {
                out[r] = blended(fwd_r, reciprocal(fwd_a, j, i), r, a);
            }
        }
    }
    residual
}

btf_core::named!(Prior);
btf_core::named!(Selection);
btf_core::named!(ViewBlend);
btf_core::named!(Quantity);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::texel::interpolate_texel;
    use btf_capture::device::dome2;
    use btf_core::grid::AngularGrid;
    use btf_core::interp::parabolic_inverse;

    /// Every method the benchmark compares.
    fn methods() -> Vec<Interpolation> {
        let mut all = Vec::new();
        for view_blend in ViewBlend::ALL {
            for reciprocity in [false, true] {
                for quantity in Quantity::ALL {
                    if view_blend == ViewBlend::Aligned && quantity == Quantity::Rho {
                        continue; // refused by `Interpolation::check`
                    }
                    all.push(Interpolation {
                        view_blend,
                        reciprocity,
                        quantity,
                        prior: Prior::None,
                        selection: Selection::Fixed,
                    });
                    if quantity == Quantity::Fr {
                        for (prior, selection) in [
                            (Prior::Fit, Selection::Fixed),
                            (Prior::None, Selection::HeldOut),
                            (Prior::Fit, Selection::ViewRings),
                        ] {
                            all.push(Interpolation {
                                view_blend,
                                reciprocity,
                                quantity,
                                prior,
                                selection,
                            });
                        }
                    }
                }
            }
        }
        all
    }

    /// The nominal DOME II seen from the turntable centre with `steps` rotations: views per
    /// (rotation, camera), LED directions per rotation, in the sample frame.
    fn dome(steps: usize) -> (Vec<DVec3>, Vec<usize>, Vec<Vec<DVec3>>) {
        let device = dome2::device(steps as u32);
        let (mut views, mut set_of_view, mut sets) = (Vec::new(), Vec::new(), Vec::new());
        for r in 0..steps {
            let to_sample = device
                .turntable
                .sample_to_world(360.0 * r as f64 / steps as f64)
                .transpose();
            for c in &device.cameras {
                views.push((to_sample * c.centre()).normalize());
                set_of_view.push(r);
            }
            sets.push(
                device
                    .leds
                    .iter()
                    .map(|l| (to_sample * l.position()).normalize())
                    .collect(),
            );
        }
        (views, set_of_view, sets)
    }

    /// Interpolates `rho(view, light)` sampled at the measured directions onto UBO151; returns
    /// the output, the truth on the grid and the result.
    fn run(
        views: &[DVec3],
        set_of_view: &[usize],
        sets: &[Vec<DVec3>],
        rho: &(dyn Fn(DVec3, DVec3) -> [f64; 3] + Sync),
        method: Interpolation,
    ) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, TexelResult) {
        let grid = AngularGrid::ubo151().unit_vectors();
        let sample = |m: usize, k: usize| Some(rho(views[m], sets[set_of_view[m]][k]));
        let capture = TexelCapture {
            views,
            light_set_of_view: set_of_view,
            light_sets: sets,
            sample: &sample,
        };
        let mut out = vec![[0.0; 3]; grid.len() * grid.len()];
        let result = interpolate_texel(&capture, &grid, method, &mut out).unwrap();
        let truth = grid
            .iter()
            .flat_map(|v| grid.iter().map(move |l| (*v, *l)))
            .map(|(v, l)| rho(v, l))
            .collect();
        (out, truth, result)
    }

    fn rel_rmse(got: &[[f64; 3]], want: &[[f64; 3]]) -> f64 {
        btf_core::metrics::rel_l2_pairs(
            got.iter()
                .flatten()
                .copied()
                .zip(want.iter().flatten().copied()),
        )
    }

    fn lambert(_view: DVec3, light: DVec3) -> [f64; 3] {
        [0.5, 0.3, 0.1].map(|a| a * light.z.max(0.0))
    }

    /// A narrow, reciprocal fibre highlight: a band of half vectors across a fibre tangent
    /// leaning towards +x (as the brushed pile does), over a dim diffuse base.
    fn fibre_lobe(view: DVec3, light: DVec3) -> [f64; 3] {
        let t = DVec3::new(1.0, 0.0, 0.6).normalize();
        let h = (view + light).normalize();
        let band = (-(h.dot(t)).powi(2) / (2.0 * 0.12f64.powi(2))).exp();
        let f = [0.6, 0.1, 0.1].map(|a| 0.05 * a + 1.5 * a * band);
        f.map(|x| x * light.z.max(0.0))
    }

    #[test]
    fn every_method_reproduces_a_lambertian_material_at_every_density() {
        for steps in [4, 12, 24] {
            let (views, set_of_view, sets) = dome(steps);
            for method in methods() {
                let (got, want, result) = run(&views, &set_of_view, &sets, &lambert, method);
                let worst = got
                    .iter()
                    .zip(&want)
                    .flat_map(|(g, w)| (0..3).map(move |c| (g[c] - w[c]).abs()))
                    .fold(0.0, f64::max);
                // Every quantity with the cosine divided out is exact to rounding (the
                // model-11 one to the precision of the Bonn decoding coefficients). On rho the
                // blend follows cos(theta_light) linearly between LEDs 10 degrees apart:
                // 3.2e-3 at worst on an albedo of 0.5 and 5.1e-3 in relative RMSE (7.1e-3 and
                // 5.9e-3 with reciprocity, whose rescaling by cos ratios amplifies it), one
                // reason why the default blends f_r.
                let rel = rel_rmse(&got, &want);
                let (bound, rel_bound) = if method.quantity == Quantity::Rho {
                    (8e-3, 7e-3)
                } else {
                    (1e-3, 1e-3)
                };
                assert!(
                    worst < bound && rel < rel_bound,
                    "{} at {steps} steps: worst error {worst:e}, relative RMSE {rel:e}",
                    method.describe()
                );
                assert_eq!(result.counts.empty + result.counts.filled_nearest, 0);
            }
        }
    }

    #[test]
    fn a_measured_pair_returns_its_measured_value() {
        // Measured views and lights on grid directions, values with no structure at all (and
        // not reciprocal): wherever a target is a measured pair, it is that measurement.
        let grid = AngularGrid::ubo151().unit_vectors();
        let views: Vec<DVec3> = grid.iter().step_by(7).copied().collect();
        let sets = vec![grid.clone()];
        let set_of_view = vec![0; views.len()];
        let noise = |v: DVec3, l: DVec3| {
            let x = (v.x * 12.9898 + v.y * 78.233 + l.x * 37.719 + l.y * 4.581 + l.z).sin();
            let r = (x * 43758.5453).fract().abs();
            [r, 0.5 * r + 0.1, 1.0 - r]
        };
        for method in methods() {
            let (got, _, _) = run(&views, &set_of_view, &sets, &noise, method);
            for (i, v) in grid.iter().enumerate() {
                if !views.contains(v) {
                    continue;
                }
                for (j, l) in grid.iter().enumerate() {
                    let (g, w) = (got[j + i * grid.len()], noise(*v, *l));
                    // Colour model 11 decodes with the Bonn coefficients, which invert the
                    // BT.601 encoding to about 1e-5.
                    let tol = if method.quantity == Quantity::Model11Fr {
                        5e-5
                    } else {
                        1e-12
                    };
                    for c in 0..3 {
                        assert!(
                            (g[c] - w[c]).abs() <= tol * w[c].abs().max(1.0),
                            "{}: ({i}, {j}) {g:?} vs measured {w:?}",
                            method.describe()
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn the_default_beats_the_separable_baseline_on_a_narrow_lobe() {
        let (views, set_of_view, sets) = dome(4);
        let err = |method| {
            let (got, want, _) = run(&views, &set_of_view, &sets, &fibre_lobe, method);
            rel_rmse(&got, &want)
        };
        let (base, new) = (
            err(Interpolation::FIRST_RELEASE),
            err(Interpolation::default()),
        );
        println!("narrow fibre lobe at 4 steps: baseline {base:.4}, default {new:.4}");
        // The benchmark shows 1.7x on the default velvet at 4 steps (0.377 -> 0.218) and
        // more on this analytic lobe; 1.5x guards against regressions with a margin.
        assert!(base / new > 1.5, "baseline {base:.4}, default {new:.4}");
    }

    #[test]
    fn reciprocity_residual_is_small_on_a_reciprocal_material_and_flags_a_non_reciprocal_one() {
        let (views, set_of_view, sets) = dome(24);
        let method = Interpolation::SECOND_RELEASE;
        let (_, _, reciprocal) = run(&views, &set_of_view, &sets, &fibre_lobe, method);
        // A camera response that grows towards grazing views breaks f(v, l) = f(l, v).
        let skewed = |v: DVec3, l: DVec3| fibre_lobe(v, l).map(|x| x * (1.0 + 0.5 * (1.0 - v.z)));
        let (_, _, non_reciprocal) = run(&views, &set_of_view, &sets, &skewed, method);
        let (r, n) = (
            reciprocal.residual.relative().unwrap(),
            non_reciprocal.residual.relative().unwrap(),
        );
        println!(
            "reciprocity residual: reciprocal {r:.4} over {} targets, non-reciprocal {n:.4}",
            reciprocal.residual.n
        );
        assert!(reciprocal.residual.n > 1000);
        assert!(r < 0.05, "reciprocal material: residual {r:.4}");
        assert!(
            n > 3.0 * r,
            "non-reciprocal {n:.4} against reciprocal {r:.4}"
        );
        // Without reciprocity there is no residual to report.
        let off = Interpolation {
            reciprocity: false,
            ..method
        };
        let (_, _, result) = run(&views, &set_of_view, &sets, &fibre_lobe, off);
        assert_eq!(result.residual.n, 0);
    }

    #[test]
    fn a_target_view_among_the_measured_views_keeps_its_forward_estimate() {
        // On data that is not reciprocal, the reciprocal estimate carries the mismatch; at the
        // zenith, which the zenith camera measures from every rotation, the forward estimate
        // alone is kept, while between the cameras' arcs the reciprocal estimate still counts.
        let (views, set_of_view, sets) = dome(4);
        let skewed = |v: DVec3, l: DVec3| fibre_lobe(v, l).map(|x| x * (1.0 + 0.5 * (1.0 - v.z)));
        let on = Interpolation::SECOND_RELEASE;
        let off = Interpolation {
            reciprocity: false,
            ..on
        };
        let (with, truth, _) = run(&views, &set_of_view, &sets, &skewed, on);
        let (without, _, _) = run(&views, &set_of_view, &sets, &skewed, off);
        let grid = AngularGrid::ubo151().unit_vectors();
        let n = grid.len();
        let zenith = grid.iter().position(|d| d.z > 1.0 - 1e-9).unwrap();
        let row = |v: &[[f64; 3]], i: usize| v[i * n..(i + 1) * n].to_vec();
        assert_eq!(row(&with, zenith), row(&without, zenith));
        // The target view farthest from every measured view, between the arcs, still blends
        // the reciprocal estimate in.
        let nearest = |d: DVec3| views.iter().map(|v| v.dot(d)).fold(f64::MIN, f64::max);
        let between = (0..n)
            .filter(|&i| grid[i].z > 0.5)
            .min_by(|&a, &b| nearest(grid[a]).total_cmp(&nearest(grid[b])))
            .unwrap();
        assert_ne!(row(&with, between), row(&without, between));
        let err = |v: &[[f64; 3]]| rel_rmse(&row(v, between), &row(&truth, between));
        println!(
            "between the arcs: with {:.4}, without {:.4}",
            err(&with),
            err(&without)
        );
    }

    /// A glossy lobe narrower than the LED spacing (a Phong lobe of exponent 400 about a
    /// tilted axis: about 3 degrees wide, where the LEDs are about 10 degrees apart) over a
    /// dim diffuse base. Not of the fit's own family (a Gaussian in slopes).
    fn narrow_gloss(view: DVec3, light: DVec3) -> [f64; 3] {
        let axis = DVec3::new(0.35, 0.2, 1.0).normalize();
        let h = (view + light).normalize();
        let lobe = h.dot(axis).max(0.0).powi(400);
        [0.5, 0.3, 0.2].map(|a| (0.05 * a + 2.0 * a * lobe) * light.z.max(0.0))
    }

    #[test]
    fn the_fit_prior_recovers_a_lobe_between_the_leds() {
        let (views, set_of_view, sets) = dome(24);
        let err = |method| {
            let (got, want, _) = run(&views, &set_of_view, &sets, &narrow_gloss, method);
            rel_rmse(&got, &want)
        };
        let held_out = Interpolation {
            selection: Selection::HeldOut,
            ..Interpolation::default()
        };
        let (before, fit, default) = (
            err(Interpolation::SECOND_RELEASE),
            err(Interpolation::default()),
            err(held_out),
        );
        println!(
            "a lobe between the LEDs at 24 steps: without the prior {before:.4}, with it (the \
             default) {fit:.4}, chosen per texel {default:.4}"
        );
        // Measured: 0.314 without, 0.111 with the prior, 0.112 chosen per texel.
        assert!(
            fit < 0.14 && fit < 0.5 * before,
            "without {before:.4}, with the prior {fit:.4}"
        );
        assert!(default < 0.14, "without {before:.4}, default {default:.4}");
    }

    /// Runs `interpolate` on one texel of `rho` sampled at the measured directions of
    /// `steps` turntable steps onto UBO151: the error against the truth and the result.
    fn texel_run(
        steps: usize,
        rho: &(dyn Fn(DVec3, DVec3) -> [f64; 3] + Sync),
        interpolate: &dyn Fn(
            &TexelCapture,
            &[LightSet],
            &[DVec3],
            &mut [[f64; 3]],
        ) -> Result<TexelResult, TriangulationError>,
    ) -> (f64, TexelResult) {
        let (views, set_of_view, sets) = dome(steps);
        let grid = AngularGrid::ubo151().unit_vectors();
        let sample = |m: usize, k: usize| Some(rho(views[m], sets[set_of_view[m]][k]));
        let capture = TexelCapture {
            views: &views,
            light_set_of_view: &set_of_view,
            light_sets: &sets,
            sample: &sample,
        };
        let light_sets = light_sets(&capture).unwrap();
        let mut out = vec![[0.0; 3]; grid.len() * grid.len()];
        let result = interpolate(&capture, &light_sets, &grid, &mut out).unwrap();
        let truth: Vec<[f64; 3]> = grid
            .iter()
            .flat_map(|v| grid.iter().map(move |l| rho(*v, *l)))
            .collect();
        (rel_rmse(&out, &truth), result)
    }

    /// The view-ring choice with a given fit: the error and the rings that took the prior.
    fn by_rings_with(
        steps: usize,
        rho: &(dyn Fn(DVec3, DVec3) -> [f64; 3] + Sync),
        fit: Fit,
    ) -> (f64, u64) {
        let method = Interpolation {
            selection: Selection::ViewRings,
            ..Interpolation::default()
        };
        let (err, result) = texel_run(steps, rho, &|capture, sets, grid, out| {
            crate::texel::by_view_rings(capture, sets, grid, method, Some(fit), out)
        });
        (err, result.prior_rings.unwrap())
    }

    #[test]
    fn the_view_ring_choice_leaves_out_a_misleading_prior_and_keeps_a_helpful_one() {
        // A Lambertian texel, which the plain blends reproduce exactly, with a fit that adds
        // a lobe the data does not have: blending the residual cannot follow the lobe
        // between the samples, and adding the fit back puts it where nothing was measured.
        let misleading = Fit {
            diffuse: [0.5, 0.3, 0.1],
            lobe: [3.0, 3.0, 3.0],
            retro: [0.0; 3],
            grazing: [0.0; 3],
            wide: [0.0; 3],
            axis: DVec3::Z,
            tangent: DVec3::X,
            widths: [0.15, 0.15],
            retro_width: 0.2,
            explained: 0.9,
        };
        let (everywhere, _) = texel_run(4, &lambert, &|capture, sets, grid, out| {
            let method = Interpolation::default();
            interpolate_with(capture, sets, grid, method, Some(misleading), out)
        });
        let (chosen, rings) = by_rings_with(4, &lambert, misleading);
        println!(
            "a misleading fit at 4 steps: taken everywhere {everywhere:.4}, chosen per view \
             ring {chosen:.4} (rings with the prior: {rings:#b})"
        );
        assert!(everywhere > 0.05, "the fit misleads: {everywhere:.4}");
        assert!(
            chosen < 0.2 * everywhere,
            "everywhere {everywhere:.4}, chosen {chosen:.4}"
        );
        assert!(rings.count_ones() <= 3, "rings with the prior: {rings:#b}");

        // A lobe between the LEDs, which the texel's own fit follows (the default: the
        // view-ring choice with the texel's fit): the prior stays.
        let (gloss, result) = texel_run(24, &narrow_gloss, &|capture, _, grid, out| {
            interpolate_texel(capture, grid, Interpolation::default(), out)
        });
        let rings = result.prior_rings.unwrap();
        println!("a lobe between the LEDs, chosen per view ring: {gloss:.4} ({rings:#b})");
        assert!(gloss < 0.14, "{gloss:.4}");
        assert_eq!(
            rings.count_ones(),
            10,
            "every ring keeps the prior: {rings:#b}"
        );
    }

    #[test]
    fn a_fit_that_explains_nothing_falls_back_to_the_plain_interpolation() {
        // Values with no structure at all: no model explains them better than their mean.
        let noise = |v: DVec3, l: DVec3| {
            let x = (v.x * 12.9898 + v.y * 78.233 + l.x * 37.719 + l.y * 4.581 + l.z).sin();
            let r = (x * 43758.5453).fract().abs();
            [r, r, r].map(|c| c * l.z.max(0.0))
        };
        let (views, set_of_view, sets) = dome(4);
        let with_prior = Interpolation {
            selection: Selection::Fixed,
            ..Interpolation::default()
        };
        let (got, _, result) = run(&views, &set_of_view, &sets, &noise, with_prior);
        let explained = result.fit.expect("a fit is made").explained;
        println!("noise: the fit explains {explained:.4}");
        assert!(explained < MIN_EXPLAINED, "explained {explained}");
        let (plain, _, _) = run(
            &views,
            &set_of_view,
            &sets,
            &noise,
            Interpolation::SECOND_RELEASE,
        );
        assert_eq!(got, plain, "the prior is left out, bit for bit");
    }

    #[test]
    fn the_half_vector_mirror_keeps_the_half_vector() {
        let v = parabolic_inverse(DVec2::new(0.3, -0.2));
        let l = parabolic_inverse(DVec2::new(-0.4, 0.1));
        let vk = parabolic_inverse(DVec2::new(0.25, 0.05));
        let h = (v + l).normalize();
        let lk = 2.0 * h.dot(vk) * h - vk;
        assert!(((vk + lk).normalize() - h).length() < 1e-12);
        assert!((lk.length() - 1.0).abs() < 1e-12);
    }
}
