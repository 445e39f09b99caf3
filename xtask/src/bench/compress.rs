//! `cargo xtask bench compress` and `cargo xtask report compress`: compression against one
//! read of its store, every method and precision.

use super::common::*;
use crate::run::*;
use std::path::{Path, PathBuf};

/// `btf compress` flags of the first release's passes (q = 2, p = 10, f64, separate), the
/// baseline of both compression benchmarks.
pub(crate) const FIRST_RELEASE_FLAGS: &[&str] = &[
    "--power-iterations",
    "2",
    "--oversampling",
    "10",
    "--precision",
    "f64",
    "--passes",
    "separate",
];

/// The compression variants `cargo xtask bench compress` times, with `btf compress` flags,
/// and whether `--quick` keeps them.
pub(crate) const COMPRESS_VARIANTS: [(&str, &[&str], bool); 6] = [
    (
        "q=2 p=10 f64 separate (the first release's passes)",
        FIRST_RELEASE_FLAGS,
        false,
    ),
    (
        "q=2 p=10 f64 fused",
        // The first release's flags but `--passes separate`.
        FIRST_RELEASE_FLAGS.split_at(6).0,
        false,
    ),
    (
        "q=2 p=10 f32 fused",
        &["--power-iterations", "2", "--oversampling", "10"],
        true,
    ),
    ("q=1 p=10 f32 fused", &["--oversampling", "10"], false),
    ("q=1 p=20 f32 fused (default)", &[], true),
    ("single-pass f32", &["--method", "single-pass"], true),
];
// The single-pass rows' Frobenius errors are sketched estimates (about 15 % standard
// error); the RGB column is measured over a stratified texel subset for every row.

/// With `--gpu`: the same passes on the GPU (any wgpu adapter; Mesa's software driver
/// without one, which is far slower than the CPU path).
pub(crate) const GPU_VARIANTS: [(&str, &[&str], bool); 2] = [
    ("q=1 p=20 gpu fused", &["--device", "gpu"], true),
    (
        "q=2 p=10 gpu fused",
        &[
            "--device",
            "gpu",
            "--power-iterations",
            "2",
            "--oversampling",
            "10",
        ],
        true,
    ),
];

pub(crate) fn bench_compress(args: &[String]) -> Result<(), String> {
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let resolution = value("--resolution").unwrap_or_else(|| "400x400".into());
    let dir = value("--dir").map_or_else(|| root().join("target/bench-compress"), PathBuf::from);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    // --store: an existing resampled state (a real spectrum) instead of a made one; its optimal
    // errors come from an exact run first.
    let given = value("--store").map(PathBuf::from);
    let label = match &given {
        Some(p) => p
            .file_stem()
            .map_or("store".into(), |s| s.to_string_lossy().into_owned()),
        None => resolution.clone(),
    };
    if given.is_none() {
        let texels: u64 = resolution
            .split('x')
            .map(|v| {
                v.parse::<u64>()
                    .map_err(|_| format!("--resolution {resolution}: expected WxH"))
            })
            .product::<Result<u64, String>>()?;
        // 151 x 151 angles x 3 channels of f32, and a margin for the DFMF file and the header.
        let needed = texels * 22_801 * 3 * 4 + (1 << 30);
        if let Some(free) = free_bytes(&dir)
            && free < needed
        {
            return Err(format!(
                "a {resolution} f32 store needs {:.1} GB in '{}', which has {:.1} GB free: {:.1} GB are missing \
                 (pass --dir on a disk with room)",
                needed as f64 / 1e9,
                dir.display(),
                free as f64 / 1e9,
                (needed - free) as f64 / 1e9
            ));
        }
    }
    build_btf()?;
    let store = given
        .clone()
        .unwrap_or_else(|| dir.join(format!("bench-{resolution}.resampled")));
    let s = |p: &Path| p.display().to_string();
    let out = s(&dir.join(format!("bench-{label}.btf")));
    let opt: Result<[f64; 3], String> = if given.is_some() {
        btf_output(&[
            "compress".into(),
            s(&store),
            "--out".into(),
            out.clone(),
            "--method".into(),
            "exact".into(),
        ])
        .map(|stdout| {
            let f = bench_fields(&stdout);
            ["Y", "U", "V"].map(|c| {
                field(&f, &format!("rel_frob_{c}"))
                    .parse()
                    .unwrap_or(f64::NAN)
            })
        })
    } else {
        btf_output(&[
            "make-store".into(),
            "--resolution".into(),
            resolution.clone(),
            "--out".into(),
            s(&store),
        ])
        .map(|made| {
            print!("{made}");
            // "optimal relative errors at 50/8/8: Y 7.9452e-3, U ..., V ...".
            let optimal = |c: &str| -> f64 {
                made.split(&format!(" {c} "))
                    .nth(1)
                    .and_then(|t| t.split([',', ' ', '\n']).next())
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(f64::NAN)
            };
            ["Y", "U", "V"].map(optimal)
        })
    };
    let result = opt.and_then(|opt| {
        println!(
            "optimal relative errors: Y {:.4e}, U {:.4e}, V {:.4e}",
            opt[0], opt[1], opt[2]
        );
        let mut rows = Vec::new();
        let mut variants = COMPRESS_VARIANTS.to_vec();
        if args.iter().any(|a| a == "--gpu") {
            variants.extend(GPU_VARIANTS);
        }
        let quick = args.iter().any(|a| a == "--quick");
        for (name, extra, _) in variants.into_iter().filter(|v| v.2 || !quick) {
            let mut args: Vec<String> = ["compress", &s(&store), "--out", &out, "--baseline-read"]
                .iter()
                .map(|a| a.to_string())
                .collect();
            args.extend(extra.iter().map(|a| a.to_string()));
            let stdout = btf_output(&args)?;
            let f = bench_fields(&stdout);
            let get = |key: &str| field(&f, key);
            let num = |key: &str| get(key).parse::<f64>().unwrap_or(f64::NAN);
            let ratio = |c: usize, key: &str| format!("{:.4}", num(key) / opt[c]);
            println!(
                "{name:<28} {} s, {} passes, {}x one read, {}-bound",
                get("seconds"),
                get("passes"),
                get("ratio_to_read_once"),
                get("bound")
            );
            rows.push(vec![
                name.to_owned(),
                get("passes"),
                get("read_once_seconds"),
                get("seconds"),
                get("ratio_to_read_once"),
                get("bound"),
                get("read_seconds"),
                get("compute_seconds"),
                get("wait_seconds"),
                get("peak_rss_mb"),
                get("rel_frob_Y"),
                ratio(0, "rel_frob_Y"),
                // On a log axis: at least 1e-3 % (a sketch wider than the rank is exact).
                format!(
                    "{:.4}",
                    ((num("rel_frob_Y") / opt[0] - 1.0) * 100.0).max(1e-3)
                ),
                ratio(1, "rel_frob_U"),
                ratio(2, "rel_frob_V"),
                format!(
                    "{} ({} to {})",
                    get("rel_rmse_vs_resampled"),
                    get("rel_rmse_vs_resampled_lo95"),
                    get("rel_rmse_vs_resampled_hi95")
                ),
                get("precision"),
            ]);
        }
        let header = [
            "method",
            "passes",
            "one read s",
            "compression s",
            "ratio to one read",
            "bound",
            "reading s",
            "computing s",
            "waiting s",
            "peak RSS MiB",
            "Y error",
            "Y achieved/optimal",
            "Y above optimal %",
            "U achieved/optimal",
            "V achieved/optimal",
            "RGB vs store (95 %)",
            "precision Y,U,V",
        ];
        let md = write_named_table(&dir, &format!("bench-{label}"), &header, &rows)?;
        btf_output(&[
            "plot".into(),
            s(&dir.join(format!("bench-{label}.csv"))),
            "--x".into(),
            "ratio to one read".into(),
            "--y".into(),
            "Y above optimal %".into(),
            "--series".into(),
            "method".into(),
            "--title".into(),
            format!("COMPRESSION OF {label}: Y ERROR ABOVE OPTIMAL (%) AGAINST TIME / ONE READ"),
            "--log-y".into(),
            "--out".into(),
            s(&dir.join(format!("bench-{label}.png"))),
        ])?;
        println!(
            "\n{md}\nwritten: {}",
            dir.join(format!("bench-{label}.md")).display()
        );
        Ok(())
    });
    if given.is_none() {
        let _ = std::fs::remove_file(&store);
    }
    result
}

pub(crate) fn report_compress() -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/report-compress");
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let cap = dir.join("capture");
    let store = dir.join("along.resampled");
    let s = |p: &Path| p.display().to_string();
    if !store.is_file() {
        let config = default_at_16(&dir)?;
        synth_along(&config, &cap)?;
        btf_output(&[
            "resample".into(),
            s(&cap.join("along/manifest.toml")),
            "--out".into(),
            s(&store),
        ])?;
    }
    let components = ["4,1,1", "8,2,2", "16,4,4", "32,8,8", "50,8,8", "80,16,16"];
    let methods: [(&str, &[&str]); 6] = [
        ("exact", &["--method", "exact"]),
        ("randomized q=0 p=20", &["--power-iterations", "0"]),
        ("randomized q=1 p=20 (default)", &[]),
        (
            "randomized q=2 p=10",
            &["--power-iterations", "2", "--oversampling", "10"],
        ),
        ("q=2 p=10 f64 separate (first release)", FIRST_RELEASE_FLAGS),
        ("single-pass", &["--method", "single-pass"]),
    ];
    let mut rows: Vec<Vec<String>> = Vec::new();
    let mut optimal: Vec<(String, [f64; 3])> = Vec::new();
    for k in components {
        for (name, extra) in &methods {
            let out_file = dir.join("out.btf");
            let mut args = vec![
                "compress".to_owned(),
                s(&store),
                "--out".into(),
                s(&out_file),
                "--components".into(),
                k.into(),
            ];
            args.extend(extra.iter().map(|a| a.to_string()));
            let out = btf_output(&args)?;
            let f = bench_fields(&out);
            let get = |key: &str| field(&f, key);
            let frob: [f64; 3] =
                ["Y", "U", "V"].map(|c| get(&format!("rel_frob_{c}")).parse().unwrap_or(f64::NAN));
            if *name == "exact" {
                optimal.push((k.to_owned(), frob));
            }
            let opt = optimal
                .iter()
                .find(|(kk, _)| kk == k)
                .map(|(_, o)| *o)
                .unwrap_or([f64::NAN; 3]);
            let ratio = |c: usize| {
                if opt[c] > 0.0 {
                    format!("{:.4}", frob[c] / opt[c])
                } else {
                    "1".into()
                }
            };
            println!("{k:>9} {name:<15} {} s", get("seconds"));
            rows.push(vec![
                k.to_owned(),
                name.to_string(),
                get("seconds"),
                get("passes"),
                format!("{:.2}", get("bytes").parse::<f64>().unwrap_or(0.0) / 1e6),
                format!("{:.3e}", frob[0]),
                format!("{:.3e}", opt[0]),
                ratio(0),
                format!("{:.3e}", frob[1]),
                ratio(1),
                format!("{:.3e}", frob[2]),
                ratio(2),
                get("rel_rmse_vs_resampled"),
                get("rel_rmse_vs_truth"),
                get("peak_rss_mb"),
            ]);
        }
    }
    let header = [
        "components Y/U/V",
        "method",
        "seconds",
        "passes",
        "MB",
        "Y rel Frobenius",
        "Y optimal",
        "Y achieved/optimal",
        "U rel Frobenius",
        "U achieved/optimal",
        "V rel Frobenius",
        "V achieved/optimal",
        "RGB vs resampled",
        "RGB vs truth",
        "peak RSS MiB",
    ];
    let md = write_table(&dir, &header, &rows)?;
    for (y, file, title, log_y) in [
        (
            "RGB vs resampled",
            "error-vs-time.png",
            "COMPRESSION: RGB ERROR AGAINST RUN TIME",
            true,
        ),
        (
            "Y achieved/optimal",
            "optimality-vs-time.png",
            "Y ERROR / OPTIMAL RANK-K ERROR",
            false,
        ),
    ] {
        let mut args: Vec<String> = [
            "plot",
            &s(&dir.join("report.csv")),
            "--x",
            "seconds",
            "--y",
            y,
            "--series",
            "method",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect();
        if log_y {
            args.push("--log-y".into());
        }
        args.extend([
            "--title".into(),
            title.into(),
            "--out".into(),
            s(&dir.join(file)),
        ]);
        btf_output(&args)?;
    }
    println!(
        "\n{md}\nwritten: {} with report.csv, error-vs-time.png and optimality-vs-time.png",
        dir.join("report.md").display()
    );
    Ok(())
}
