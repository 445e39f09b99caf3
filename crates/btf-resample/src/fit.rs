//! A compact analytic reflectance fitted to one texel's measurements: the prior under the
//! angular interpolation (the `interpolate` module, `--prior fit`).
//!
//! No interpolation of one view's light samples can put back a lobe narrower than the LED
//! spacing: the peak falls between two LEDs and a barycentric blend cuts it off. A model
//! fitted to all of a texel's samples at once (thousands, from every view) can place it
//! there, and the interpolation then only has to bridge what the model misses (the
//! residual, measured minus fit), which is smaller and smoother.
//!
//! # The model
//!
//! In the texel's local frame (z the normal), per RGB channel,
//!
//! ```text
//! f_r(v, l) = d + (s S(h) + w S(h)^(1/9) + g) A(v, l) + r R(v, l),   h = normalize(v + l)
//! S(h)    = exp(-(x^2 / a1^2 + y^2 / a2^2)),  x = h.e1 / h.n_s, y = h.e2 / h.n_s   (h.n_s > 0)
//! A(v, l) = 1 / sqrt(max(cos_i cos_o, 0.0025))
//! R(v, l) = exp((v.l - 1) / b)
//! ```
//!
//! a diffuse term, an anisotropic lobe about an axis `n_s` that need not be the normal (the
//! slopes of `h` in the lobe's frame `e1, e2, n_s`, Gaussian with widths `a1`, `a2`: the
//! anisotropic Ward lobe of Ward 1992, "Measuring and Modeling Anisotropic Reflection",
//! without its normalisation, about a tilted axis as a leaning fibre pile's highlight is),
//! the same lobe three times wider, a grazing term, and a retro-reflection lobe about
//! `v = l` (the back-scattering of a pile and of felts). It is deliberately not the synthetic material's model (SGGX fibres with a Charlie
//! sheen): a prior from the truth's own family would measure nothing.
//!
//! # The fit
//!
//! The diffuse and the two lobes are one texel's reflectance at the scale of a few LED
//! spacings; the wide lobe (the same lobe three times wider) gives the highlight the heavier
//! tails a fibre band has, and the lobes and the grazing term carry Ward's normalisation
//! `1 / sqrt(cos_i cos_o)` (bounded at 20), which lets the pile brighten towards grazing as
//! measured velvet does. (The sheen of the synthetic material divides by
//! `cos_i + cos_o - cos_i cos_o` instead, Ashikhmin's velvet term; using that here would put
//! part of the truth's own model into the prior. With it the angular floor on `velvet-shiny`
//! at 4 steps was 0.200, with Ward's 0.174.)
//!
//! Colours enter linearly, shape (`n_s` by two angles, the frame's rotation about it, `a1`,
//! `a2`, `b`) non-linearly; so for a shape, the nine colours are the non-negative weighted
//! least-squares solution (three 3 x 3 problems, solved exactly by trying every active set),
//! and Levenberg-Marquardt runs over the six shape parameters alone (variable projection,
//! forward-difference Jacobian). Bounds are enforced by clamping every step. The loss is
//! log-like for HDR peaks, so that one does not outweigh the rest of the texel: each residual
//! is divided by the sample's luminance plus a floor ([`LOSS_FLOOR`] times the texel's mean:
//! linear below it, relative above), and one round of Cauchy re-weighting then bounds the
//! pull of outliers. The lobe axis starts at the mean
//! half vector of the brightest tenth of the samples. Masked samples never reach the fit;
//! at most [`MAX_FIT_SAMPLES`] are used, a fixed stride through them, so that a texel's fit
//! is deterministic and its cost bounded.

use glam::DVec3;

/// What one texel's fit found: the model's parameters and how much of the data it explains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fit {
    /// The diffuse term `d` (f_r, linear RGB).
    pub diffuse: [f64; 3],
    /// The lobe's colour `s`.
    pub lobe: [f64; 3],
    /// The retro-reflection lobe's colour `r`.
    pub retro: [f64; 3],
    /// The grazing term's colour `g`.
    pub grazing: [f64; 3],
    /// The wide lobe's colour `w`.
    pub wide: [f64; 3],
    /// The lobe's axis `n_s` (unit, upper hemisphere).
    pub axis: DVec3,
    /// The lobe frame's first tangent `e1` (unit, orthogonal to the axis).
    pub tangent: DVec3,
    /// The lobe's widths `a1`, `a2` (slopes).
    pub widths: [f64; 2],
    /// The retro lobe's width `b`.
    pub retro_width: f64,
    /// The share of the data's weighted variance about its mean that the model explains
    /// (R^2: 1 exact, 0 no better than the mean).
    pub explained: f64,
}

/// Values per texel in the store's fit table ([`Fit::to_params`]): diffuse RGB, lobe RGB,
/// retro RGB, grazing RGB, wide lobe RGB, axis xyz, tangent xyz, widths, retro width, explained share.
pub const N_PARAMS: usize = 25;

/// The names of the stored parameters, in order (documented in `docs/resampled-format.md`).
pub const PARAM_NAMES: [&str; N_PARAMS] = [
    "diffuse_r",
    "diffuse_g",
    "diffuse_b",
    "lobe_r",
    "lobe_g",
    "lobe_b",
    "retro_r",
    "retro_g",
    "retro_b",
    "grazing_r",
    "grazing_g",
    "grazing_b",
    "wide_r",
    "wide_g",
    "wide_b",
    "axis_x",
    "axis_y",
    "axis_z",
    "tangent_x",
    "tangent_y",
    "tangent_z",
    "width_1",
    "width_2",
    "retro_width",
    "explained",
];

/// At most this many samples enter the fit a texel's interpolation uses (a fixed stride
/// through its valid samples; more cost time and gained little on the benchmark's captures).
pub const MAX_FIT_SAMPLES: usize = 400;
/// Fewer valid samples than this and there is no fit.
const MIN_FIT_SAMPLES: usize = 24;
/// Bounds of the widths (slopes; 0.02 is about 1 degree).
const WIDTH_RANGE: [f64; 2] = [0.02, 2.0];
/// Bounds of the retro width.
const RETRO_RANGE: [f64; 2] = [0.02, 2.0];
/// The lobe axis stays within this polar angle (radians, 80 degrees).
const MAX_AXIS_THETA: f64 = 1.396;
/// The loss divides each residual by the sample's luminance plus this many times the
/// texel's mean: linear for ordinary values, relative (log-like) for HDR peaks far above the
/// mean. (A floor of 0.1 makes the loss nearly relative everywhere: the fit then follows
/// the dim samples and errs most where the light is, 0.61 against 0.47 with 2, fit alone,
/// on `velvet-shiny` at 4 steps, `btf resample-floor`.)
const LOSS_FLOOR: f64 = 2.0;
/// Levenberg-Marquardt iterations of the first round. (10 measured, on the benchmark's
/// captures, noise-free, area truth: default 0.1514 either way at 4 steps, 0.0449 against
/// 0.0448 at 24; felt-mat 0.289 and 0.054 either way; `velvet-shiny` 0.2325 against 0.2346
/// at 4 steps and 0.1665 against 0.1717 at 24 (3 % better); for 9 % more resampling time at
/// 4 steps, which the default build's 3 minutes did not leave.)
const LM_ITERATIONS: usize = 6;
/// Iterations of the first round when started from an earlier fit.
const WARM_ITERATIONS: usize = 3;
/// Iterations of the re-weighted round, which starts from the first round's result.
const ROBUST_ITERATIONS: usize = 4;

/// One measured sample: directions in the texel frame, f_r in linear RGB.
#[derive(Clone, Copy, Debug)]
pub struct FitSample {
    /// Towards the camera.
    pub view: DVec3,
    /// Towards the LED.
    pub light: DVec3,
    /// The measured f_r.
    pub fr: [f64; 3],
}

impl Fit {
    /// The model's f_r at (`view`, `light`), zero below the horizon.
    pub fn eval(&self, view: DVec3, light: DVec3) -> [f64; 3] {
        if view.z <= 0.0 || light.z <= 0.0 {
            return [0.0; 3];
        }
        let shape = Shape::from_frame(self.axis, self.tangent, self.widths, self.retro_width);
        let [one, s, r, g, w] = shape.basis(view, light);
        std::array::from_fn(|c| {
            one * self.diffuse[c]
                + s * self.lobe[c]
                + r * self.retro[c]
                + g * self.grazing[c]
                + w * self.wide[c]
        })
    }

    /// The shape parameters `[theta, phi, psi, ln a1, ln a2, ln b]` of this fit ([`Shape::new`]).
    fn shape_params(&self) -> [f64; 6] {
        let a = self.axis;
        let (theta, phi) = (a.z.clamp(-1.0, 1.0).acos(), a.y.atan2(a.x));
        let (st, ct) = theta.sin_cos();
        let (sp, cp) = phi.sin_cos();
        let e1_0 = DVec3::new(cp * ct, sp * ct, -st);
        let e2_0 = a.cross(e1_0);
        let psi = self.tangent.dot(e2_0).atan2(self.tangent.dot(e1_0));
        [
            theta,
            phi,
            psi,
            self.widths[0].ln(),
            self.widths[1].ln(),
            self.retro_width.ln(),
        ]
    }

    /// The parameters as the store keeps them, in the order of [`PARAM_NAMES`].
    pub fn to_params(&self) -> [f32; N_PARAMS] {
        let mut p = [0.0f32; N_PARAMS];
        let values = self
            .diffuse
            .iter()
            .chain(&self.lobe)
            .chain(&self.retro)
            .chain(&self.grazing)
            .chain(&self.wide)
            .copied()
            .chain(self.axis.to_array())
            .chain(self.tangent.to_array())
            .chain(self.widths)
            .chain([self.retro_width, self.explained]);
        p.iter_mut().zip(values).for_each(|(p, v)| *p = v as f32);
        p
    }

    /// A fit back from its stored parameters.
    pub fn from_params(p: &[f32; N_PARAMS]) -> Self {
        let v = |i: usize| f64::from(p[i]);
        let rgb = |i: usize| [v(i), v(i + 1), v(i + 2)];
        Self {
            diffuse: rgb(0),
            lobe: rgb(3),
            retro: rgb(6),
            grazing: rgb(9),
            wide: rgb(12),
            axis: DVec3::new(v(15), v(16), v(17)),
            tangent: DVec3::new(v(18), v(19), v(20)),
            widths: [v(21), v(22)],
            retro_width: v(23),
            explained: v(24),
        }
    }
}

/// The non-linear part of the model, with the lobe frame it implies.
#[derive(Clone, Copy, Debug)]
struct Shape {
    axis: DVec3,
    e1: DVec3,
    e2: DVec3,
    inv_w2: [f64; 2],
    inv_b: f64,
}

impl Shape {
    /// The shape of parameters `[theta, phi, psi, ln a1, ln a2, ln b]`.
    fn new(p: &[f64; 6]) -> Self {
        let (st, ct) = p[0].sin_cos();
        let (sp, cp) = p[1].sin_cos();
        let axis = DVec3::new(st * cp, st * sp, ct);
        // A frame about the axis that turns smoothly with it: e1 starts as the azimuthal
        // direction's projection, then rotates by psi about the axis.
        let e1_0 = DVec3::new(cp * ct, sp * ct, -st);
        let e2_0 = axis.cross(e1_0);
        let (ss, cs) = p[2].sin_cos();
        let e1 = cs * e1_0 + ss * e2_0;
        Self::from_frame(axis, e1, [p[3].exp(), p[4].exp()], p[5].exp())
    }

    fn from_frame(axis: DVec3, e1: DVec3, widths: [f64; 2], retro_width: f64) -> Self {
        Self {
            axis,
            e1,
            e2: axis.cross(e1),
            inv_w2: widths.map(|w| 1.0 / (w * w)),
            inv_b: 1.0 / retro_width,
        }
    }

    /// The basis values at a pair: 1, the lobe, the retro lobe, the grazing term.
    fn basis(&self, view: DVec3, light: DVec3) -> [f64; NB] {
        self.basis_at(&Pair::new(view, light))
    }

    /// [`Self::basis`] at a pair whose shape-free terms are computed already.
    fn basis_at(&self, g: &Pair) -> [f64; NB] {
        let (lobe, wide) = self.lobes(g);
        [1.0, lobe, self.retro(g), g.grazing, wide]
    }

    /// The lobe and the wide lobe at a pair (with the grazing term).
    fn lobes(&self, g: &Pair) -> (f64, f64) {
        let e = g.half.map_or(f64::INFINITY, |h| {
            let c = h.dot(self.axis);
            if c <= 1e-6 {
                return f64::INFINITY;
            }
            let (x, y) = (h.dot(self.e1) / c, h.dot(self.e2) / c);
            x * x * self.inv_w2[0] + y * y * self.inv_w2[1]
        });
        let wide = (-e / (WIDE * WIDE)).exp();
        ((-e).exp() * g.grazing, wide * g.grazing)
    }

    /// The retro-reflection lobe at a pair.
    fn retro(&self, g: &Pair) -> f64 {
        (g.cos_vl_less_1 * self.inv_b).exp()
    }
}

/// What the basis needs of a pair and no shape changes: the half vector, the grazing term
/// and `v.l - 1`, computed once per sample of a fit (its solves evaluate the basis at every
/// sample seventy times and more).
#[derive(Clone, Copy, Debug)]
struct Pair {
    half: Option<DVec3>,
    grazing: f64,
    cos_vl_less_1: f64,
}

impl Pair {
    fn new(view: DVec3, light: DVec3) -> Self {
        let (ci, co) = (light.z.max(0.0), view.z.max(0.0));
        Self {
            half: (view + light).try_normalize(),
            grazing: 1.0 / (ci * co).max(0.0025).sqrt(),
            cos_vl_less_1: view.dot(light) - 1.0,
        }
    }
}

/// Which basis values a solve takes from an earlier solve's instead of evaluating them: a
/// step in the retro width leaves the lobes as they were, and a step in any other shape
/// parameter the retro lobe, bit for bit (the Jacobian's columns are such steps).
#[derive(Clone, Copy)]
enum Known<'a> {
    Nothing,
    Lobes(&'a [[f64; NB]]),
    Retro(&'a [[f64; NB]]),
}

/// Clamps shape parameters to their bounds.
fn clamp(p: &mut [f64; 6]) {
    p[0] = p[0].clamp(0.0, MAX_AXIS_THETA);
    let ln = |r: [f64; 2]| [r[0].ln(), r[1].ln()];
    let (w, b) = (ln(WIDTH_RANGE), ln(RETRO_RANGE));
    p[3] = p[3].clamp(w[0], w[1]);
    p[4] = p[4].clamp(w[0], w[1]);
    p[5] = p[5].clamp(b[0], b[1]);
}

/// The samples of a fit with their loss weights.
struct Problem<'a> {
    samples: &'a [FitSample],
    /// Per sample, the shape-free part of its basis.
    pairs: Vec<Pair>,
    /// Per sample: the loss weight (log-like scaling times the robust weight).
    weights: Vec<f64>,
}

/// Linear basis functions of the model: 1, the lobe, the retro lobe, the grazing term.
const NB: usize = 5;
/// The wide lobe's widths against the narrow one's.
const WIDE: f64 = 3.0;

/// The colours of one shape (per channel, per basis function) and its weighted residuals,
/// with the basis at every sample.
struct Solved {
    colours: [[f64; NB]; 3],
    residuals: Vec<f64>,
    cost: f64,
    bases: Vec<[f64; NB]>,
}

impl Problem<'_> {
    /// The best non-negative colours of `shape`, with every weighted residual (3 per sample).
    fn solve(&self, shape: &Shape) -> Solved {
        self.solve_knowing(shape, Known::Nothing)
    }

    /// [`Self::solve`], with the basis values `known` names taken as they are.
    fn solve_knowing(&self, shape: &Shape, known: Known) -> Solved {
        let bases: Vec<[f64; NB]> = match known {
            Known::Nothing => self.pairs.iter().map(|g| shape.basis_at(g)).collect(),
            Known::Lobes(b) => self
                .pairs
                .iter()
                .zip(b)
                .map(|(g, b)| [b[0], b[1], shape.retro(g), b[3], b[4]])
                .collect(),
            Known::Retro(b) => self
                .pairs
                .iter()
                .zip(b)
                .map(|(g, b)| {
                    let (lobe, wide) = shape.lobes(g);
                    [b[0], lobe, b[2], b[3], wide]
                })
                .collect(),
        };
        let mut gram = [[0.0; NB]; NB];
        let mut rhs = [[0.0; NB]; 3];
        for ((b, s), &w) in bases.iter().zip(self.samples).zip(&self.weights) {
            for i in 0..NB {
                for j in 0..NB {
                    gram[i][j] += w * b[i] * b[j];
                }
                for c in 0..3 {
                    rhs[c][i] += w * b[i] * s.fr[c];
                }
            }
        }
        let colours = nnls(&gram, &rhs);
        let mut residuals = Vec::with_capacity(3 * bases.len());
        for ((b, s), &w) in bases.iter().zip(self.samples).zip(&self.weights) {
            let sw = w.sqrt();
            for c in 0..3 {
                let pred: f64 = (0..NB).map(|k| b[k] * colours[c][k]).sum();
                residuals.push(sw * (pred - s.fr[c]));
            }
        }
        let cost = residuals.iter().map(|r| r * r).sum();
        Solved {
            colours,
            residuals,
            cost,
            bases,
        }
    }

    /// Levenberg-Marquardt over the shape from `p`; returns the best shape found.
    fn minimise(&self, mut p: [f64; 6], iterations: usize) -> ([f64; 6], Solved) {
        clamp(&mut p);
        let mut cur = self.solve(&Shape::new(&p));
        let mut lambda = 1e-2;
        for _ in 0..iterations {
            // Forward-difference Jacobian of the residuals (projected colours re-solved).
            let steps = [1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4];
            let cols: Vec<Vec<f64>> = (0..6)
                .map(|k| {
                    let mut q = p;
                    q[k] += steps[k];
                    // Parameter 5 is the retro width: the others leave the retro lobe.
                    let known = if k == 5 {
                        Known::Lobes(&cur.bases)
                    } else {
                        Known::Retro(&cur.bases)
                    };
                    let r = self.solve_knowing(&Shape::new(&q), known).residuals;
                    r.iter()
                        .zip(&cur.residuals)
                        .map(|(a, b)| (a - b) / steps[k])
                        .collect()
                })
                .collect();
            let mut jtj = [[0.0; 6]; 6];
            let mut jtr = [0.0; 6];
            for i in 0..6 {
                for j in i..6 {
                    let v: f64 = cols[i].iter().zip(&cols[j]).map(|(a, b)| a * b).sum();
                    jtj[i][j] = v;
                    jtj[j][i] = v;
                }
                jtr[i] = cols[i].iter().zip(&cur.residuals).map(|(a, b)| a * b).sum();
            }
            let mut improved = false;
            for _ in 0..6 {
                let mut a = jtj;
                for (i, row) in a.iter_mut().enumerate() {
                    row[i] += lambda * (jtj[i][i] + 1e-12);
                }
                let Some(delta) = solve6(a, jtr.map(|v| -v)) else {
                    lambda *= 10.0;
                    continue;
                };
                let mut q = p;
                (0..6).for_each(|k| q[k] += delta[k]);
                clamp(&mut q);
                let next = self.solve(&Shape::new(&q));
                if next.cost < cur.cost {
                    let gain = (cur.cost - next.cost) / cur.cost.max(f64::MIN_POSITIVE);
                    p = q;
                    cur = next;
                    lambda = (lambda * 0.3).max(1e-7);
                    improved = gain > 1e-6;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        (p, cur)
    }
}

/// Fits the model to a texel's valid samples, at most `max_samples` of them (an even stride
/// through them); `None` with too few of them or when the fit does not come out finite.
pub fn fit(all: &[FitSample], max_samples: usize) -> Option<Fit> {
    fit_from(all, max_samples, None)
}

/// [`fit`], started from the shape of an earlier fit of the same texel (`start`, for example
/// one on a subset of its views), with fewer iterations.
pub fn fit_from(all: &[FitSample], max_samples: usize, start: Option<&Fit>) -> Option<Fit> {
    let valid = |s: &&FitSample| {
        s.view.z > 0.0 && s.light.z > 0.0 && s.fr.iter().all(|v| v.is_finite() && *v >= 0.0)
    };
    let n_valid = all.iter().filter(valid).count();
    if n_valid < MIN_FIT_SAMPLES {
        return None;
    }
    let stride = n_valid.div_ceil(max_samples);
    let samples: Vec<FitSample> = all.iter().filter(valid).step_by(stride).copied().collect();
    let lum = |s: &FitSample| (s.fr[0] + s.fr[1] + s.fr[2]) / 3.0;
    let mean = samples.iter().map(lum).sum::<f64>() / samples.len() as f64;
    if !(mean > 0.0 && mean.is_finite()) {
        return None;
    }
    let floor = LOSS_FLOOR * mean;
    let scale: Vec<f64> = samples
        .iter()
        .map(|s| 1.0 / (lum(s) + floor).powi(2))
        .collect();
    let mut problem = Problem {
        samples: &samples,
        pairs: samples.iter().map(|s| Pair::new(s.view, s.light)).collect(),
        weights: scale.clone(),
    };
    let (start, iterations) = match start {
        Some(f) => (f.shape_params(), WARM_ITERATIONS),
        None => (initial_shape(&samples, lum), LM_ITERATIONS),
    };
    let (p, solved) = problem.minimise(start, iterations);
    // One round of Cauchy re-weighting on the relative residuals (scale 0.5: a sample off
    // by half its value counts half).
    let robust: Vec<f64> = (0..samples.len())
        .map(|k| {
            let r2: f64 = (0..3)
                .map(|c| solved.residuals[3 * k + c].powi(2))
                .sum::<f64>()
                / 3.0;
            1.0 / (1.0 + r2 / 0.25)
        })
        .collect();
    problem.weights = scale.iter().zip(&robust).map(|(s, r)| s * r).collect();
    let (p, solved) = problem.minimise(p, ROBUST_ITERATIONS);
    // R^2: the share of the data's weighted variance about its mean that the model explains
    // (a constant fits the mean already, so a fit that explains nothing scores 0).
    let w_sum: f64 = problem.weights.iter().sum();
    let mean: [f64; 3] = std::array::from_fn(|c| {
        samples
            .iter()
            .zip(&problem.weights)
            .map(|(s, w)| w * s.fr[c])
            .sum::<f64>()
            / w_sum.max(f64::MIN_POSITIVE)
    });
    let (sst, energy) = samples
        .iter()
        .zip(&problem.weights)
        .fold((0.0, 0.0), |(v, e), (s, w)| {
            (
                v + w * (0..3).map(|c| (s.fr[c] - mean[c]).powi(2)).sum::<f64>(),
                e + w * s.fr.iter().map(|x| x * x).sum::<f64>(),
            )
        });
    let explained = if sst > 1e-12 * energy {
        1.0 - solved.cost / sst
    } else if solved.cost <= 1e-12 * energy {
        1.0
    } else {
        0.0
    };
    let shape = Shape::new(&p);
    let c = solved.colours;
    let result = Fit {
        diffuse: [c[0][0], c[1][0], c[2][0]],
        lobe: [c[0][1], c[1][1], c[2][1]],
        retro: [c[0][2], c[1][2], c[2][2]],
        grazing: [c[0][3], c[1][3], c[2][3]],
        wide: [c[0][4], c[1][4], c[2][4]],
        axis: shape.axis,
        tangent: shape.e1,
        widths: [p[3].exp(), p[4].exp()],
        retro_width: p[5].exp(),
        explained,
    };
    result
        .to_params()
        .iter()
        .all(|v| v.is_finite())
        .then_some(result)
}

/// The starting shape: the lobe axis at the mean half vector of the brightest tenth of the
/// samples, moderate widths, a moderate retro lobe.
fn initial_shape(samples: &[FitSample], lum: impl Fn(&FitSample) -> f64) -> [f64; 6] {
    let mut order: Vec<usize> = (0..samples.len()).collect();
    order.sort_by(|&a, &b| lum(&samples[b]).total_cmp(&lum(&samples[a])));
    let top = (samples.len() / 10).max(1);
    let h = order[..top]
        .iter()
        .filter_map(|&k| (samples[k].view + samples[k].light).try_normalize())
        .fold(DVec3::ZERO, |a, h| a + h)
        .try_normalize()
        .unwrap_or(DVec3::Z);
    let h = if h.z > 0.0 { h } else { DVec3::Z };
    [
        h.z.clamp(-1.0, 1.0).acos(),
        h.y.atan2(h.x),
        0.0,
        0.25f64.ln(),
        0.25f64.ln(),
        0.3f64.ln(),
    ]
}

/// The non-negative least-squares solutions of `min x'Gx - 2 x'b_c` over `x >= 0` with
/// [`NB`] unknowns, for the three channels' `b_c` at once, by trying every set of free
/// variables (thirty-one) and keeping the best feasible. The channels share `G`, so each
/// set's elimination serves all three (each channel's arithmetic is what it would be alone).
fn nnls(g: &[[f64; NB]; NB], b: &[[f64; NB]; 3]) -> [[f64; NB]; 3] {
    // The unconstrained minimum, where it is feasible, is the answer (the objective is
    // convex).
    let mut a = [[0.0; 6]; 6];
    let mut r = [[0.0; 6]; 3];
    for i in 0..NB {
        a[i][..NB].copy_from_slice(&g[i]);
        a[i][i] += 1e-12 * (g[i][i] + 1e-30);
        (0..3).for_each(|c| r[c][i] = b[c][i]);
    }
    let mut done = [None; 3];
    for (c, sol) in solve_n(a, r, NB).into_iter().enumerate() {
        if let Some(sol) = sol
            && sol[..NB].iter().all(|&v| v >= 0.0)
        {
            done[c] = Some(std::array::from_fn(|i| sol[i]));
        }
    }
    if let [Some(x0), Some(x1), Some(x2)] = done {
        return [x0, x1, x2];
    }
    let mut best = [([0.0; NB], 0.0); 3];
    for mask in 1u32..(1 << NB) - 1 {
        let mut free = [0usize; NB];
        let mut n = 0;
        for i in (0..NB).filter(|i| mask & (1 << i) != 0) {
            free[n] = i;
            n += 1;
        }
        let free = &free[..n];
        let mut a = [[0.0; 6]; 6];
        let mut r = [[0.0; 6]; 3];
        for (i, &fi) in free.iter().enumerate() {
            for (j, &fj) in free.iter().enumerate() {
                a[i][j] = g[fi][fj];
            }
            a[i][i] += 1e-12 * (g[fi][fi] + 1e-30);
            (0..3).for_each(|c| r[c][i] = b[c][fi]);
        }
        for (c, sol) in solve_n(a, r, n).into_iter().enumerate() {
            let Some(sol) = sol.filter(|_| done[c].is_none()) else {
                continue;
            };
            if sol[..n].iter().any(|&v| v < 0.0) {
                continue;
            }
            let mut x = [0.0; NB];
            free.iter().enumerate().for_each(|(i, &fi)| x[fi] = sol[i]);
            // x'Gx - 2 x'b, which is -x'b at the stationary point of the free set.
            let value = -(0..NB).map(|i| x[i] * b[c][i]).sum::<f64>();
            if value < best[c].1 {
                best[c] = (x, value);
            }
        }
    }
    std::array::from_fn(|c| done[c].unwrap_or(best[c].0))
}

fn solve6(a: [[f64; 6]; 6], b: [f64; 6]) -> Option<[f64; 6]> {
    let [x, _, _] = solve_n(a, [b, [0.0; 6], [0.0; 6]], 6);
    x
}

/// Gaussian elimination with partial pivoting on the leading `n x n` block, for three
/// right-hand sides at once (the pivots depend on `a` alone, so each side's arithmetic is
/// what it would be alone); `None` for a side whose solution is not finite, and for all
/// three where `a` is singular. Written out rather than taken from a linear algebra crate:
/// the solves here are at most 6 x 6, run thousands of times per texel, and need no
/// allocation.
fn solve_n(mut a: [[f64; 6]; 6], mut b: [[f64; 6]; 3], n: usize) -> [Option<[f64; 6]>; 3] {
    for col in 0..n {
        let piv = (col..n)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap_or(col);
        if a[piv][col].abs() < 1e-300 || !a[piv][col].is_finite() {
            return [None; 3];
        }
        a.swap(col, piv);
        b.iter_mut().for_each(|b| b.swap(col, piv));
        for row in col + 1..n {
            let f = a[row][col] / a[col][col];
            for k in col..n {
                a[row][k] -= f * a[col][k];
            }
            b.iter_mut().for_each(|b| b[row] -= f * b[col]);
        }
    }
    b.map(|b| {
        let mut x = [0.0; 6];
        for row in (0..n).rev() {
            let s: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
            x[row] = (b[row] - s) / a[row][row];
        }
        x.iter().all(|v| v.is_finite()).then_some(x)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dirs(n: usize) -> Vec<DVec3> {
        btf_core::grid::AngularGrid::ubo151()
            .unit_vectors()
            .into_iter()
            .take(n)
            .collect()
    }

    #[test]
    fn the_model_recovers_its_own_parameters() {
        let truth = Fit {
            diffuse: [0.1, 0.05, 0.02],
            lobe: [0.8, 0.4, 0.2],
            retro: [0.05, 0.02, 0.01],
            grazing: [0.02, 0.01, 0.0],
            wide: [0.1, 0.05, 0.0],
            axis: DVec3::new(0.4, 0.1, 0.9).normalize(),
            tangent: DVec3::X,
            widths: [0.1, 0.3],
            retro_width: 0.2,
            explained: 1.0,
        };
        let tangent = (DVec3::X - truth.axis * truth.axis.x).normalize();
        let truth = Fit { tangent, ..truth };
        let d = dirs(151);
        let samples: Vec<FitSample> = d
            .iter()
            .step_by(3)
            .flat_map(|v| d.iter().map(move |l| (*v, *l)))
            .map(|(view, light)| FitSample {
                view,
                light,
                fr: truth.eval(view, light),
            })
            .collect();
        let f = fit(&samples, MAX_FIT_SAMPLES).unwrap();
        println!("{f:?}");
        assert!(f.explained > 0.999, "explained {}", f.explained);
        let worst = samples
            .iter()
            .map(|s| {
                let (a, b) = (f.eval(s.view, s.light), s.fr);
                (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        assert!(worst < 0.02, "worst error {worst}");
    }

    #[test]
    fn the_model_is_reciprocal_bit_for_bit() {
        // The resampler evaluates it once per pair of grid targets (i, j) and (j, i).
        let f = Fit {
            diffuse: [0.1, 0.2, 0.3],
            lobe: [1.0, 0.5, 0.25],
            retro: [0.3, 0.1, 0.0],
            grazing: [0.1, 0.0, 0.05],
            wide: [0.0, 0.2, 0.1],
            axis: DVec3::new(0.2, 0.3, 0.9).normalize(),
            tangent: DVec3::new(0.9, -0.2, 0.0).normalize(),
            widths: [0.07, 0.4],
            retro_width: 0.3,
            explained: 0.9,
        };
        let d = dirs(151);
        for v in &d {
            for l in &d {
                assert_eq!(f.eval(*v, *l), f.eval(*l, *v), "{v} {l}");
            }
        }
    }

    #[test]
    fn the_stored_parameters_give_the_same_model() {
        let f = Fit {
            diffuse: [0.1, 0.2, 0.3],
            lobe: [1.0, 0.5, 0.25],
            retro: [0.0, 0.1, 0.0],
            grazing: [0.1, 0.0, 0.05],
            wide: [0.0, 0.2, 0.1],
            axis: DVec3::new(0.0, 0.6, 0.8),
            tangent: DVec3::X,
            widths: [0.2, 0.4],
            retro_width: 0.5,
            explained: 0.9,
        };
        let g = Fit::from_params(&f.to_params());
        let (v, l) = (
            DVec3::new(0.3, 0.2, 0.9).normalize(),
            DVec3::new(-0.2, 0.4, 0.8).normalize(),
        );
        let (a, b) = (f.eval(v, l), g.eval(v, l));
        (0..3).for_each(|c| assert!((a[c] - b[c]).abs() < 1e-6 * a[c].max(1.0)));
    }

    #[test]
    fn too_few_or_broken_samples_give_no_fit() {
        let s = FitSample {
            view: DVec3::Z,
            light: DVec3::Z,
            fr: [1.0; 3],
        };
        assert!(fit(&[s; 10], MAX_FIT_SAMPLES).is_none());
        let nan = FitSample {
            fr: [f64::NAN; 3],
            ..s
        };
        assert!(fit(&[nan; 100], MAX_FIT_SAMPLES).is_none());
        let zero = FitSample { fr: [0.0; 3], ..s };
        assert!(fit(&[zero; 100], MAX_FIT_SAMPLES).is_none());
    }
}
