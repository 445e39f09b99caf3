//! Stiff and extreme inputs against exact references computed in f64.
//!
//! Every case builds a matrix in f64, rounds it to f32 (what the resampled store holds), and
//! computes the reference SVD of that f32 matrix in f64 with faer's dense SVD. Tolerances:
//! - the exact method must reproduce the optimal (Eckart-Young) rank-k error to 1e-9
//!   relative: both are the same f64 SVD;
//! - the randomized method (q = 2, p = 10) must come within 1 % of the optimal error when
//!   the spectrum decays (the Halko et al. bound for q = 2 is far tighter than that there),
//!   and within 5 % on a flat or clustered spectrum, where any basis of the cluster is
//!   optimal but the sketch converges slowly;
//! - on exactly low-rank data the error must be at f32 rounding level (1e-6 relative),
//!   because the input itself only has 7 digits;
//! - the error each run reports matches the error of its factors, measured here, to 1e-6
//!   relative (plus 1.5e-8 absolute for randomized, whose estimate subtracts energies);
//! - no factor is ever NaN or infinite, and components beyond the rank carry nothing.

use btf_compress::{
    ColumnSource, Components, ERROR_SKETCH, F32_FLOOR, FnColumns, Method, Precision, Settings,
    compress,
};
use faer::Mat;

struct Dense {
    rows: usize,
    cols: usize,
    /// channel-major copies of the three channels (the same matrix scaled per channel).
    data: Vec<Mat<f32>>,
}

impl ColumnSource for Dense {
    fn n_rows(&self) -> usize {
        self.rows
    }
    fn n_cols(&self) -> usize {
        self.cols
    }
    fn read_columns(&self, first: usize, out: &mut [f32]) -> Result<(), String> {
        let value = |c: usize, r: usize, j: usize| self.data[c][(r, j)];
        let (rows, cols) = (self.rows, self.cols);
        FnColumns { rows, cols, value }.read_columns(first, out)
    }
}

impl Dense {
    /// The squared Frobenius error of channel 0's factors `ch` and the squared norm of the
    /// channel.
    fn error_of(&self, ch: &btf_compress::ChannelFactors) -> (f64, f64) {
        let (mut err, mut norm) = (0.0, 0.0);
        for i in 0..self.rows {
            for j in 0..self.cols {
                let x = self.data[0][(i, j)] as f64;
                err += (ch.decode(i, j) - x).powi(2);
                norm += x * x;
            }
        }
        (err, norm)
    }
}

/// What single-pass may lose against the optimal error on these small, stiff cases: with
/// the natural sketch sizes Tropp et al. bound the expected squared error by three times the
/// optimal tail; measured here it stays far inside that.
const SINGLE_PASS_BOUND: f64 = 1.5;

fn rng(seed: u64) -> impl FnMut() -> f64 {
    let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let u1 = ((state >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let u2 = (state >> 11) as f64 / (1u64 << 53) as f64;
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A = U diag(s) V^T with random orthonormal U (rows x r) and V (cols x r), r = s.len().
fn with_spectrum(rows: usize, cols: usize, s: &[f64], seed: u64) -> Mat<f64> {
    let mut g = rng(seed);
    let r = s.len();
    let u = Mat::from_fn(rows, r, |_, _| g()).qr().compute_thin_Q();
    let v = Mat::from_fn(cols, r, |_, _| g()).qr().compute_thin_Q();
    let us = Mat::from_fn(rows, r, |i, j| u[(i, j)] * s[j]);
    &us * v.transpose()
}

fn source(a: &Mat<f64>) -> Dense {
    let scales = [1.0, 0.5, -2.0];
    Dense {
        rows: a.nrows(),
        cols: a.ncols(),
        data: scales
            .iter()
            .map(|s| Mat::from_fn(a.nrows(), a.ncols(), |i, j| (a[(i, j)] * s) as f32))
            .collect(),
    }
}

/// The optimal rank-k relative error of channel 0 of `src`, from its exact SVD in f64.
fn optimal(src: &Dense, k: usize) -> f64 {
    let a = Mat::from_fn(src.rows, src.cols, |i, j| src.data[0][(i, j)] as f64);
    let s = a.singular_values().unwrap();
    let total: f64 = s.iter().map(|x| x * x).sum();
    if total == 0.0 {
        return 0.0;
    }
    let tail: f64 = s.iter().skip(k).map(|x| x * x).sum();
    (tail / total).sqrt()
}

/// Every method and precision a case runs with.
fn methods() -> Vec<(&'static str, Method, Precision)> {
    let randomized = |fused| Method::Randomized {
        power_iterations: 2,
        oversampling: 10,
        fused,
    };
    vec![
        ("exact", Method::Exact, Precision::F64),
        ("q=2 f64", randomized(false), Precision::F64),
        ("q=2 fused f64", randomized(true), Precision::F64),
        ("q=2 f32", randomized(false), Precision::F32),
        ("q=2 fused f32", randomized(true), Precision::F32),
        ("single-pass f64", Method::SinglePass, Precision::F64),
        ("single-pass f32", Method::SinglePass, Precision::F32),
    ]
}

/// The errors of one case: the exact method's, the worst randomized run's, the worst
/// single-pass run's, and the optimal rank-k error.
struct Errors {
    exact: f64,
    randomized: f64,
    single_pass: f64,
    optimal: f64,
}

impl Errors {
    /// The randomized method within 1 % of the optimal error, single-pass within its bound.
    fn assert_near_optimal(&self, name: &str) {
        self.assert_within(name, 1.01, 1e-7);
    }

    /// The randomized method within `ratio` of the optimal error, single-pass within its
    /// bound, each but for `slack`.
    fn assert_within(&self, name: &str, ratio: f64, slack: f64) {
        assert!(
            self.randomized <= self.optimal * ratio + slack,
            "{name}: randomized {} vs optimal {}",
            self.randomized,
            self.optimal
        );
        assert!(
            self.single_pass <= self.optimal * SINGLE_PASS_BOUND + slack,
            "{name}: single-pass {}",
            self.single_pass
        );
    }
}

/// Runs every method and precision with k components; checks that no factor is
/// non-finite, that each reported error is what the factors achieve (exactly for exact and
/// randomized, within the sketched estimate's spread for single-pass), that exact is optimal,
/// and that an f32 run whose error f32 cannot resolve was redone in f64.
fn check(name: &str, a: &Mat<f64>, k: usize) -> Errors {
    let src = source(a);
    let opt = optimal(&src, k);
    let mut e = Errors {
        exact: 0.0,
        randomized: 0.0,
        single_pass: 0.0,
        optimal: opt,
    };
    let mut line = format!("{name:>28}: optimal {opt:.3e}");
    for (label, method, precision) in methods() {
        let settings = Settings {
            method,
            components: Components::Fixed([k; 3]),
            seed: 7,
            tile_cols: 7,
            precision,
        };
        let f = compress(&src, &settings, &|_| {}).unwrap();
        for c in &f.channels {
            assert!(c.is_finite(), "{name}, {label}: non-finite factors");
        }
        let ch = &f.channels[0];
        let (err, norm) = src.error_of(ch);
        let measured = if norm == 0.0 {
            0.0
        } else {
            (err / norm).sqrt()
        };
        if f.error_estimated {
            // sqrt(2 / s) relative spread of the squared error; three of them, on the norm.
            let spread = 1.5 * (2.0 / ERROR_SKETCH as f64).sqrt();
            assert!(
                (measured - ch.rel_error).abs() <= spread * measured + 1e-7,
                "{name}, {label}: estimated {} measured {measured}",
                ch.rel_error
            );
        } else {
            // The randomized error subtracts energies: it is good to sqrt(eps) = 1.5e-8.
            let floor = if method == Method::Exact { 1e-12 } else { 3e-8 };
            assert!(
                (measured - ch.rel_error).abs() <= floor + 1e-6 * ch.rel_error,
                "{name}, {label}: reported {} measured {measured}",
                ch.rel_error
            );
        }
        if precision == Precision::F32 && measured < F32_FLOOR * 0.5 && norm > 0.0 {
            assert_eq!(
                f.precision[0],
                Precision::F64,
                "{name}, {label}: no f64 fallback"
            );
        }
        line += &format!("  {label} {measured:.3e}");
        match method {
            Method::Exact => e.exact = measured,
            Method::Randomized { .. } => e.randomized = e.randomized.max(measured),
            Method::SinglePass => e.single_pass = e.single_pass.max(measured),
        }
    }
    println!("{line}");
    assert!(
        (e.exact - opt).abs() <= 1e-9 * opt.max(1e-300) + 1e-12,
        "{name}: exact {} vs optimal {opt}",
        e.exact
    );
    e
}

#[test]
fn ill_conditioned_spectra_reach_the_optimal_error() {
    for (cond, name) in [(1e8f64, "condition 1e8"), (1e12, "condition 1e12")] {
        let n = 40;
        let s: Vec<f64> = (0..n)
            .map(|i| cond.powf(-(i as f64) / (n - 1) as f64))
            .collect();
        let a = with_spectrum(300, 120, &s, 1);
        let e = check(name, &a, 20);
        e.assert_near_optimal(name);
    }
}

#[test]
fn clustered_and_repeated_singular_values() {
    let mut s = vec![1.0; 6];
    s.extend(vec![0.5; 10]);
    s.extend((0..30).map(|i| 0.1 * 0.8f64.powi(i)));
    let a = with_spectrum(200, 90, &s, 2);
    for k in [6, 10] {
        let e = check(&format!("clustered, k = {k}"), &a, k);
        assert!(
            e.randomized <= e.optimal * 1.05,
            "randomized {} vs optimal {}",
            e.randomized,
            e.optimal
        );
        assert!(
            e.single_pass <= e.optimal * SINGLE_PASS_BOUND,
            "single-pass {}",
            e.single_pass
        );
    }
}

#[test]
fn rank_below_k_gives_zero_components_not_noise() {
    let s = [3.0, 2.0, 1.0, 0.5, 0.25];
    let a = with_spectrum(150, 60, &s, 3);
    let e = check("rank 5, k = 20", &a, 20);
    assert!(
        e.randomized < 1e-6 && e.exact < 1e-6 && e.single_pass < 1e-6,
        "{} {} {}",
        e.randomized,
        e.exact,
        e.single_pass
    );
    let src = source(&a);
    let f = compress(
        &src,
        &Settings {
            components: Components::Fixed([20; 3]),
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap();
    let ch = &f.channels[0];
    // Beyond the rank, singular values are at f32 rounding level of the input (1e-7 of the
    // largest) and the components carry no more than that.
    let beyond: f64 = (5..ch.k)
        .map(|i| {
            (0..src.cols)
                .map(|j| ch.sxv[j * ch.k + i].powi(2))
                .sum::<f64>()
        })
        .sum();
    assert!(beyond.sqrt() < 1e-5 * ch.s[0], "{beyond}");
}

#[test]
fn all_zero_and_constant_matrices() {
    let zero = Mat::<f64>::zeros(50, 30);
    let e = check("all zero", &zero, 8);
    assert_eq!((e.randomized, e.exact, e.single_pass), (0.0, 0.0, 0.0));
    let src = source(&zero);
    let f = compress(&src, &Settings::default(), &|_| {}).unwrap();
    assert!(
        f.channels
            .iter()
            .all(|c| c.sxv.iter().chain(&c.u).all(|v| *v == 0.0)),
        "exact zeros"
    );
    let constant = Mat::from_fn(50, 30, |_, _| -11.512_925);
    let e = check("constant (ln eps everywhere)", &constant, 8);
    assert!(e.randomized < 1e-6 && e.exact < 1e-6 && e.single_pass < 1e-6);
}

#[test]
fn hdr_data_through_colour_model_11() {
    // Texels whose linear RGB spans 1e-6 to 1e5 (a specular peak on a near-black base),
    // encoded as the compressor sees them: ln(Y + eps) and chroma ratios.
    let mut g = rng(4);
    let (rows, cols) = (120, 80);
    let mut chans: Vec<Mat<f32>> = (0..3).map(|_| Mat::zeros(rows, cols)).collect();
    let peak: Vec<f64> = (0..cols)
        .map(|_| 10f64.powf(-6.0 + 11.0 * (g() * 0.3 + 0.5).clamp(0.0, 1.0)))
        .collect();
    for j in 0..cols {
        for i in 0..rows {
            let lobe = (-(i as f64 - 60.0).powi(2) / 50.0).exp();
            let rgb = [0.8, 0.3, 0.1].map(|c| c * (1e-6 + peak[j] * lobe));
            let enc = btf_core::colour::encode_model11(rgb);
            for c in 0..3 {
                chans[c][(i, j)] = enc[c] as f32;
            }
        }
    }
    let a = Mat::from_fn(rows, cols, |i, j| chans[0][(i, j)] as f64);
    let e = check("HDR 1e-6..1e5, ln Y", &a, 8);
    e.assert_near_optimal("HDR 1e-6..1e5, ln Y");
}

#[test]
fn tall_wide_and_one_by_one() {
    let mut g = rng(5);
    for (rows, cols, k) in [(400, 6, 4), (6, 400, 4), (1, 1, 1), (1, 50, 1), (50, 1, 3)] {
        let a = Mat::from_fn(rows, cols, |_, _| g());
        let name = format!("{rows} x {cols}, k = {k}");
        check(&name, &a, k).assert_within(&name, 1.05, 1e-6);
    }
}

#[test]
fn non_finite_input_is_an_error_naming_the_position() {
    let mut src = source(&Mat::from_fn(10, 10, |i, j| (i + j) as f64));
    src.data[1][(3, 7)] = f32::NAN;
    let e = compress(&src, &Settings::default(), &|_| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("column 7") && e.contains("channel 1") && e.contains("row 3"),
        "{e}"
    );
}

#[test]
fn error_target_picks_the_fewest_components_that_meet_it() {
    let s: Vec<f64> = (0..30).map(|i| 0.7f64.powi(i)).collect();
    let src = source(&with_spectrum(120, 80, &s, 6));
    for target in [0.3, 0.05, 1e-3] {
        for method in [Method::Exact, Method::DEFAULT_RANDOMIZED] {
            let settings = Settings {
                method,
                components: Components::MaxRelError(target),
                seed: 3,
                tile_cols: 16,
                precision: Precision::F64,
            };
            let f = compress(&src, &settings, &|_| {}).unwrap();
            let ch = &f.channels[0];
            assert!(
                ch.rel_error <= target,
                "{method:?} {target}: {} components give {}",
                ch.k,
                ch.rel_error
            );
            // One component fewer would miss the target (the optimal error with k - 1).
            assert!(
                ch.k == 1 || optimal(&src, ch.k - 1) > target * 0.999,
                "{method:?} {target}: {} is not the fewest",
                ch.k
            );
        }
    }
    let bad = Settings {
        components: Components::MaxRelError(-1.0),
        ..Settings::default()
    };
    assert!(compress(&src, &bad, &|_| {}).is_err());
}

#[test]
fn exact_refuses_matrices_beyond_its_memory_limit() {
    struct Huge;
    impl ColumnSource for Huge {
        fn n_rows(&self) -> usize {
            22_801
        }
        fn n_cols(&self) -> usize {
            400 * 400
        }
        fn read_columns(&self, _: usize, _: &mut [f32]) -> Result<(), String> {
            Err("never read".into())
        }
    }
    let settings = Settings {
        method: Method::Exact,
        ..Settings::default()
    };
    let e = compress(&Huge, &settings, &|_| {}).unwrap_err().to_string();
    assert!(e.contains("randomized") && e.contains("87.6 GB"), "{e}");
}

/// One run of `method` with k components in `precision`: (reported error, measured
/// error, the precision channel 0 ended in).
fn run_one(src: &Dense, method: Method, precision: Precision, k: usize) -> (f64, f64, Precision) {
    let settings = Settings {
        method,
        components: Components::Fixed([k; 3]),
        seed: 11,
        tile_cols: 64,
        precision,
    };
    let f = compress(src, &settings, &|_| {}).unwrap();
    let ch = &f.channels[0];
    let (err, norm) = src.error_of(ch);
    (ch.rel_error, (err / norm).sqrt(), f.precision[0])
}

#[test]
fn f32_products_match_f64_above_their_floor_and_fall_back_below_it() {
    // A BTF-like power-law spectrum (s_j = (j + 1)^-1.5) on a 1500 x 600 matrix: the rank-k
    // errors run from 1e-2 down to below the f32 floor.
    let s: Vec<f64> = (0..300).map(|j| (j as f64 + 1.0).powf(-1.5)).collect();
    let src = source(&with_spectrum(1500, 600, &s, 8));
    let randomized = Method::Randomized {
        power_iterations: 1,
        oversampling: 10,
        fused: false,
    };
    let fused = Method::Randomized {
        power_iterations: 1,
        oversampling: 10,
        fused: true,
    };
    for (k, method) in [8, 50, 200]
        .into_iter()
        .flat_map(|k| [(k, randomized), (k, fused)])
    {
        let opt = optimal(&src, k);
        let (_, e64, _) = run_one(&src, method, Precision::F64, k);
        let (reported, e32, p) = run_one(&src, method, Precision::F32, k);
        println!("k = {k} {method:?}: optimal {opt:.4e}, f64 {e64:.4e}, f32 {e32:.4e} ({p:?})");
        if p == Precision::F32 {
            // Kept in f32: within 0.1 % of the f64 run's error, and the error it reports
            // (measured by the f64 last pass) is what its factors achieve.
            assert!(opt >= F32_FLOOR, "k = {k}: f32 kept below its floor");
            assert!(
                (e32 - e64).abs() <= 1e-3 * e64,
                "k = {k}: f32 {e32} vs f64 {e64}"
            );
            assert!(
                (reported - e32).abs() <= 1e-6 * e32 + 3e-8,
                "k = {k}: {reported} vs {e32}"
            );
        } else {
            assert!(reported < F32_FLOOR, "k = {k}: fell back at {reported}");
        }
    }
    // A fast-decaying spectrum whose rank-80 error (about 1e-6) is below the floor: that
    // channel must be redone in f64, and then reach the f64 error.
    let s: Vec<f64> = (0..200).map(|j| 0.85f64.powi(j)).collect();
    let src = source(&with_spectrum(800, 400, &s, 12));
    let (_, e64, _) = run_one(&src, randomized, Precision::F64, 80);
    let (reported, e32, p) = run_one(&src, randomized, Precision::F32, 80);
    println!(
        "fast decay, k = 80: optimal {:.4e}, f64 {e64:.4e}, f32 run {e32:.4e} ({p:?})",
        optimal(&src, 80)
    );
    assert!(reported < F32_FLOOR);
    assert_eq!(p, Precision::F64);
    assert_eq!(e32, e64, "the redone channel is the f64 run");
}

#[test]
fn fused_power_iterations_match_separate_ones_in_f64() {
    let s: Vec<f64> = (0..300).map(|j| (j as f64 + 1.0).powf(-1.5)).collect();
    let src = source(&with_spectrum(1500, 600, &s, 9));
    for q in [1, 2] {
        let m = |fused| Method::Randomized {
            power_iterations: q,
            oversampling: 10,
            fused,
        };
        let (_, separate, _) = run_one(&src, m(false), Precision::F64, 50);
        let (_, fused, _) = run_one(&src, m(true), Precision::F64, 50);
        println!("q = {q}: separate {separate:.5e}, fused {fused:.5e}");
        assert!((separate - fused).abs() <= 1e-6 * separate, "q = {q}");
    }
}

#[test]
fn single_pass_meets_its_error_bound_on_a_known_spectrum() {
    // Tropp et al. 2017 with k = 2r + 1, l = 2k + 1: E||A - A_hat||^2 <= 4 tau_{r+1}^2, and
    // the rank-r truncation adds at most twice that error to tau_{r+1}: 5 times the optimal.
    let s: Vec<f64> = (0..300).map(|j| (j as f64 + 1.0).powf(-1.5)).collect();
    let src = source(&with_spectrum(1500, 600, &s, 10));
    for (r, q1_bound) in [(8, 1.05), (50, 1.05)] {
        let opt = optimal(&src, r);
        let (estimate, single, _) = run_one(&src, Method::SinglePass, Precision::F64, r);
        let q1 = Method::Randomized {
            power_iterations: 1,
            oversampling: 10,
            fused: true,
        };
        let (_, e1, _) = run_one(&src, q1, Precision::F64, r);
        println!(
            "r = {r}: optimal {opt:.4e}, single-pass {single:.4e} ({:.3}x, estimated {estimate:.4e}), q = 1 {e1:.4e} ({:.3}x)",
            single / opt,
            e1 / opt
        );
        assert!(
            single <= 5.0 * opt,
            "r = {r}: {single} vs bound {}",
            5.0 * opt
        );
        assert!(e1 <= q1_bound * opt, "r = {r}: q = 1 {e1}");
        let spread = 1.5 * (2.0 / ERROR_SKETCH as f64).sqrt();
        assert!(
            (estimate - single).abs() <= spread * single,
            "r = {r}: estimate {estimate}"
        );
    }
}

#[test]
fn a_read_error_mid_stream_is_an_error_and_no_thread_hangs() {
    struct Failing(Dense);
    impl ColumnSource for Failing {
        fn n_rows(&self) -> usize {
            self.0.rows
        }
        fn n_cols(&self) -> usize {
            self.0.cols
        }
        fn read_columns(&self, first: usize, out: &mut [f32]) -> Result<(), String> {
            if first >= 21 {
                return Err(format!("disk gone at column {first}"));
            }
            self.0.read_columns(first, out)
        }
    }
    let src = Failing(source(&Mat::from_fn(30, 40, |i, j| (i * j) as f64 + 1.0)));
    for method in [
        Method::DEFAULT_RANDOMIZED,
        Method::SinglePass,
        Method::Exact,
    ] {
        let settings = Settings {
            method,
            tile_cols: 7,
            ..Settings::default()
        };
        let e = compress(&src, &settings, &|_| {}).unwrap_err().to_string();
        assert!(e.contains("disk gone at column 21"), "{method:?}: {e}");
    }
    // A non-finite value in a later tile, read ahead while an earlier one is multiplied.
    let mut src = source(&Mat::from_fn(30, 40, |i, j| (i + j) as f64));
    src.data[2][(5, 33)] = f32::INFINITY;
    let settings = Settings {
        tile_cols: 7,
        ..Settings::default()
    };
    let e = compress(&src, &settings, &|_| {}).unwrap_err().to_string();
    assert!(e.contains("column 33") && e.contains("channel 2"), "{e}");
}
