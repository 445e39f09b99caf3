//! The GPU path against the CPU path on small stores: the same factors up to sign and the
//! same errors, to stated tolerances. Runs on Mesa's software Vulkan driver in CI (lavapipe);
//! `BTF_SKIP_GPU=1` skips it where no driver can be installed, and says so.

use btf_compress::{
    ColumnSource, Components, FnColumns, Method, Precision, Settings, compress, compress_with,
};
use btf_compress_gpu::GpuProducts;

/// A source whose channel c is `sum_j s_j f_j g_j^T` with smooth orthogonal-ish bases and a
/// power-law spectrum scaled per channel, plus a little deterministic noise.
fn synthetic(
    rows: usize,
    cols: usize,
    noise: f64,
) -> FnColumns<impl Fn(usize, usize, usize) -> f32 + Sync> {
    let value = move |c: usize, r: usize, j: usize| {
        let scale = [1.0, 0.3, -0.2][c];
        let mut v = 0.0f64;
        for k in 0..40 {
            let s = (k as f64 + 1.0).powf(-1.5);
            let f = (std::f64::consts::PI * (r as f64 + 0.5) * k as f64 / rows as f64).cos();
            let g = (std::f64::consts::PI * (j as f64 + 0.5) * (k + c) as f64 / cols as f64).cos();
            v += s * f * g;
        }
        let noise = (((r * 7919 + j * 104_729 + c * 31) % 1000) as f64 / 1000.0 - 0.5) * noise;
        (scale * (v + noise)) as f32
    };
    FnColumns { rows, cols, value }
}

/// The GPU products, or `None` where the test skips: `BTF_SKIP_GPU`, or no adapter under a
/// plain `cargo test`; under `cargo xtask test` (`BTF_REQUIRE_TOOLS=1`) a missing adapter
/// fails. (The rule of `btf_core::gate`, which this crate does not depend on.)
fn gpu() -> Option<GpuProducts> {
    if std::env::var_os("BTF_SKIP_GPU").is_some() {
        eprintln!("note: BTF_SKIP_GPU is set: GPU tests skipped");
        return None;
    }
    match GpuProducts::new() {
        Ok(g) => Some(g),
        Err(e) if std::env::var_os("BTF_REQUIRE_TOOLS").is_some() => {
            panic!(
                "{e}\n(set BTF_SKIP_GPU=1 to skip the GPU tests where no driver can be installed)"
            )
        }
        Err(e) => {
            eprintln!(
                "note: skipped: {e} (`cargo xtask test` installs Mesa's software Vulkan driver)"
            );
            None
        }
    }
}

#[test]
fn gpu_factors_match_the_cpu_path() {
    let Some(mut gpu) = gpu() else { return };
    // Tiles of 48 columns, the last one narrower; the default randomized settings (fused).
    let src = synthetic(333, 200, 1e-3);
    let settings = Settings {
        method: Method::DEFAULT_RANDOMIZED,
        components: Components::Fixed([12, 4, 4]),
        seed: 5,
        tile_cols: 48,
        precision: Precision::F64,
    };
    let cpu = compress(&src, &settings, &|_| {}).unwrap();
    let g = compress_with(&src, &settings, Some(&mut gpu), &|_| {}).unwrap();
    println!("adapter: {}", g.accelerator.as_deref().unwrap_or("?"));
    assert!(g.accelerator.is_some());
    assert_eq!(g.passes, cpu.passes, "the same fused passes");
    for (c, (a, b)) in cpu.channels.iter().zip(&g.channels).enumerate() {
        assert_eq!(a.k, b.k);
        assert!(b.is_finite());
        // Errors agree to 1e-3 relative (f32 products against f64 ones).
        println!(
            "channel {c}: cpu error {:.6e}, gpu error {:.6e} ({:?})",
            a.rel_error, b.rel_error, g.precision[c]
        );
        assert!(
            (a.rel_error - b.rel_error).abs() <= 1e-3 * a.rel_error + 1e-6,
            "channel {c}"
        );
        // Singular values to 1e-4 relative of the largest.
        for (x, y) in a.s.iter().zip(&b.s) {
            assert!((x - y).abs() <= 1e-4 * a.s[0], "channel {c}: s {x} vs {y}");
        }
        // Leading components up to sign: |cos| of the angle between eigen-ABRDFs.
        let rows = src.rows;
        for i in 0..4.min(a.k) {
            let dot: f64 = (0..rows).map(|r| a.u[r * a.k + i] * b.u[r * b.k + i]).sum();
            assert!(
                dot.abs() > 1.0 - 1e-4,
                "channel {c}, component {i}: |cos| {}",
                dot.abs()
            );
        }
    }
    // The reported error is what the GPU factors achieve, measured here in f64.
    let ch = &g.channels[0];
    let (mut e, mut n) = (0.0, 0.0);
    let mut buf = vec![0.0f32; 3 * src.rows];
    for j in 0..src.cols {
        src.read_columns(j, &mut buf).unwrap();
        for (r, &x) in buf[..src.rows].iter().enumerate() {
            let x = x as f64;
            e += (ch.decode(r, j) - x).powi(2);
            n += x * x;
        }
    }
    let measured = (e / n).sqrt();
    assert!(
        (measured - ch.rel_error).abs() <= 1e-3 * measured,
        "{measured} vs {}",
        ch.rel_error
    );
}

#[test]
fn the_gpu_refuses_other_methods_and_falls_back_below_the_f32_floor() {
    let Some(mut gpu) = gpu() else { return };
    let src = synthetic(100, 60, 0.0);
    let single = Settings {
        method: Method::SinglePass,
        ..Settings::default()
    };
    let e = compress_with(&src, &single, Some(&mut gpu), &|_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("randomized"), "{e}");
    // 45 components of a rank-40 matrix: the error is rounding, far below what f32 resolves,
    // so every such channel is redone on the CPU in f64.
    let settings = Settings {
        components: Components::Fixed([45, 45, 45]),
        tile_cols: 16,
        ..Settings::default()
    };
    let f = compress_with(&src, &settings, Some(&mut gpu), &|_| {}).unwrap();
    for (c, ch) in f.channels.iter().enumerate() {
        if ch.rel_error < btf_compress::F32_FLOOR {
            assert_eq!(f.precision[c], Precision::F64, "channel {c}");
        }
    }
    assert!(f.precision.contains(&Precision::F64), "{:?}", f.precision);
}
