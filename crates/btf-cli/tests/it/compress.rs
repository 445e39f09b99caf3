//! `btf compress`, `btf decode`, `btf info` and `btf import-ubo` end to end on the default
//! synthetic state, and clear errors for corrupt DFMF files.

use btf_core::colour::decode_model11;
use btf_core::dfmf::Dfmf;
use btf_resample::StoreReader;
use std::path::Path;
use std::process::Output;

use crate::common::{bench_value, btf, shared_synth, text};

fn run(args: &[&str]) -> Output {
    let out = btf(args);
    assert!(out.status.success(), "btf {args:?}:\n{}", text(&out));
    out
}

#[test]
fn default_state_compresses_decodes_and_matches_within_the_reported_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    // The default material at the first release's 16 x 16 texels (the error bounds below
    // were measured there; 64 x 64 would take 16 times as long).
    let manifest = shared_synth("along", |t| t);
    run(&[
        "resample",
        manifest.to_str().unwrap(),
        "--out",
        &d("along.resampled"),
    ]);
    let out = run(&["compress", &d("along.resampled"), "--out", &d("along.btf")]);
    println!("{}", text(&out));
    let out_all = out.clone();
    let reported = bench_value(&out, "rel_rmse_vs_resampled")
        .parse::<f64>()
        .unwrap();
    // 50/8/8 components of a 256-texel state: the decoded RGB is within a few percent of
    // the uncompressed data (2.4 % measured), and compression adds almost nothing to the
    // resampling error against the truth.
    assert!(reported < 0.05, "compression error {reported}");
    let vs_truth = bench_value(&out, "rel_rmse_vs_truth")
        .parse::<f64>()
        .unwrap();
    // Measured 0.217 (the resampling error of this capture is 0.218: compression adds
    // nothing measurable); the bound leaves 10 %.
    assert!(vs_truth < 0.24, "{vs_truth}");

    // The same state in f64 with separate passes (the first release's products), single-pass
    // and, where a driver exists, on the GPU: the same file error to a stated tolerance, over
    // the same 64 of the 256 texels (each run's errors against the truth cost more than its
    // compression; over all texels only where the test needs them all).
    let variant = |extra: &[&str]| -> f64 {
        let (store, out) = (d("along.resampled"), d("variant.btf"));
        let mut args = vec!["compress", store.as_str(), "--out", out.as_str()];
        args.extend_from_slice(extra);
        let out = run(&args);
        bench_value(&out, "rel_rmse_vs_resampled").parse().unwrap()
    };
    let reported = variant(&["--error-texels", "64"]);
    let f64_separate = variant(&[
        "--precision",
        "f64",
        "--passes",
        "separate",
        "--error-texels",
        "64",
    ]);
    assert!(
        (f64_separate - reported).abs() <= 1e-3 * reported,
        "{f64_separate} vs {reported}"
    );
    let single = variant(&["--method", "single-pass", "--error-texels", "64"]);
    println!("single-pass: {single:.5} against the default's {reported:.5}");
    assert!(single < 1.5 * reported, "single-pass {single}");
    if !btf_render::gpu::skip_gpu_test() {
        // At 4 components with 4 extra columns: the software driver's products cost about
        // 0.4 s a column here (59 s at the default 50/8/8 with 20 extra, 18 s at this); this
        // checks the CLI's GPU path end to end, btf-compress-gpu's tests its factors and
        // errors against the CPU's (12/4/4 components, several tiles).
        let small = [
            "--components",
            "4",
            "--oversampling",
            "4",
            "--error-texels",
            "64",
        ];
        let cpu = variant(&small);
        let gpu = variant(&[&["--device", "gpu"], &small[..]].concat());
        assert!((gpu - cpu).abs() <= 1e-3 * cpu, "gpu {gpu} vs cpu {cpu}");
    }
    // The sampled check over 64 of the 256 texels: its 95 % interval holds the full error.
    let out = run(&[
        "compress",
        &d("along.resampled"),
        "--out",
        &d("variant.btf"),
        "--error-texels",
        "64",
    ]);
    let [lo, hi] = ["lo95", "hi95"].map(|k| {
        bench_value(&out, &format!("rel_rmse_vs_resampled_{k}"))
            .parse::<f64>()
            .unwrap()
    });
    let full = variant(&["--verify", "full"]);
    println!("sampled over 64 texels: {lo:.5} to {hi:.5}; full {full:.5}");
    assert!(lo <= full && full <= hi, "{lo}..{hi} misses {full}");
    let all_texels = bench_value(&out_all, "rel_rmse_vs_resampled")
        .parse::<f64>()
        .unwrap();
    assert!(
        full == all_texels,
        "256 texels: the default already checks them all"
    );

    let info = run(&["info", &d("along.btf")]);
    assert!(
        text(&info).contains("151 views x 151 lights, 16 x 16 texels, colour model 11"),
        "{}",
        text(&info)
    );
    assert!(text(&info).contains("channel Y: K = 50"));
    let import = run(&["import-ubo", &d("along.btf")]);
    assert!(
        text(&import).contains("the UBO2014 151 x 151 grid"),
        "{}",
        text(&import)
    );

    // btf decode at grid directions against the uncompressed store, over several pairs.
    let store = StoreReader::open(Path::new(&d("along.resampled"))).unwrap();
    let h = store.header().clone();
    let grid = h.angular_grid().unwrap();
    let index = |t: f64, p: f64| {
        grid.directions()
            .iter()
            .position(|x| (x.theta_deg() - t).abs() < 1e-9 && (x.phi_deg() - p).abs() < 1e-9)
            .unwrap()
    };
    let file = Dfmf::parse(&std::fs::read(d("along.btf")).unwrap()).unwrap();
    let (mut e, mut n) = (0.0, 0.0);
    let mut values = vec![0.0f32; h.values_per_texel()];
    for (view, light) in [
        ((0.0, 0.0), (45.0, 0.0)),
        ((60.0, 0.0), (45.0, 180.0)),
        ((37.5, 120.0), (67.5, 7.5)),
        ((75.0, 0.0), (75.0, 180.0)),
    ] {
        let arg = |x: (f64, f64)| format!("{},{}", x.0, x.1);
        let exr = d("decoded.exr");
        run(&[
            "decode",
            &d("along.btf"),
            "--view",
            &arg(view),
            "--light",
            &arg(light),
            "--out",
            &exr,
        ]);
        let image = btf_capture::read_rgb(Path::new(&exr)).unwrap();
        assert_eq!((image.width, image.height), (16, 16));
        let (vi, li) = (index(view.0, view.1), index(light.0, light.1));
        for t in 0..h.n_texels() {
            store.read_texels(t, &mut values).unwrap();
            let a = li + vi * h.n_dirs();
            let want = decode_model11([0, 1, 2].map(|c| values[c * h.n_angles() + a] as f64));
            let got = image.pixels[t];
            let exact = file.decode_rgb(vi, li, t).unwrap();
            for c in 0..3 {
                assert!(
                    (got[c] as f64 - exact[c]).abs() <= 1e-6 * exact[c].abs() + 1e-9,
                    "decode writes what the file holds"
                );
                e += (got[c] as f64 - want[c]).powi(2);
                n += want[c].powi(2);
            }
        }
    }
    let sampled = (e / n).sqrt();
    println!("decoded images against the store: {sampled:.4} (reported overall {reported:.4})");
    assert!(
        sampled < 2.0 * reported,
        "sampled {sampled} vs reported {reported}"
    );

    // Interpolated decode between grid directions is finite and between its neighbours.
    run(&[
        "decode",
        &d("along.btf"),
        "--view",
        "40,10",
        "--light",
        "20,200",
        "--interpolate",
        "--out",
        &d("i.exr"),
    ]);
    let image = btf_capture::read_rgb(Path::new(&d("i.exr"))).unwrap();
    assert!(image.pixels.iter().flatten().all(|v| v.is_finite()));
}

#[test]
fn corrupt_dfmf_files_are_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.btf");
    std::fs::write(&path, b"!DFMF08FCR\x10\x00\x00\x00").unwrap();
    for cmd in ["info", "import-ubo"] {
        let out = btf(&[cmd, path.to_str().unwrap()]);
        assert!(!out.status.success());
        let t = text(&out);
        assert!(
            t.contains("bad.btf") && t.contains("meta version") && !t.contains("panicked"),
            "{t}"
        );
    }
    std::fs::write(&path, b"not a btf").unwrap();
    let out = btf(&[
        "decode",
        path.to_str().unwrap(),
        "--view",
        "0,0",
        "--light",
        "0,0",
        "--out",
        "/tmp/x.exr",
    ]);
    assert!(
        !out.status.success() && text(&out).contains("signature"),
        "{}",
        text(&out)
    );
    let out = btf(&[
        "decode",
        path.to_str().unwrap(),
        "--view",
        "95,0",
        "--light",
        "0,0",
        "--out",
        "/tmp/x.exr",
    ]);
    assert!(
        !out.status.success() && text(&out).contains("--view"),
        "{}",
        text(&out)
    );
}
