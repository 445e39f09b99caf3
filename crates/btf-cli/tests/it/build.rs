//! `btf build` (behind `cargo xtask build-material`): caching per stage, resuming after a
//! kill, and clear errors for a broken config.

use crate::common::{Edit, btf, root, text};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The default material at one turntable step, 16 x 16 texels and a one-point sweep: small,
/// same stages.
fn config(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let default =
        std::fs::read_to_string(root().join("configs/materials/velvet-default.toml")).unwrap();
    assert!(default.contains("sweep = []") && default.contains("resolution = [64, 64]"));
    let text = default
        .edit("turntable_steps = 4", "turntable_steps = 1")
        .edit("resolution = [64, 64]", "resolution = [16, 16]")
        .edit("sweep = []", "sweep = [4]");
    let path = dir.join(name);
    std::fs::write(&path, edit(text)).unwrap();
    path
}

fn build(config: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "build",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(extra);
    let o = btf(&args);
    assert!(o.status.success(), "{}", text(&o));
    text(&o)
}

/// What a build that must fail printed.
fn build_error(config: &Path, out: &Path) -> String {
    let o = btf(&[
        "build",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success(), "the build succeeded: {}", text(&o));
    text(&o)
}

/// The stages a build ran, from its summary line.
fn ran(output: &str) -> Vec<String> {
    if output.contains("nothing to do") {
        return vec![];
    }
    let line = output
        .lines()
        .find(|l| l.starts_with("ran "))
        .unwrap_or_else(|| panic!("no summary in\n{output}"));
    let mut v: Vec<String> = line
        .split_once(": ")
        .unwrap()
        .1
        .split(", ")
        .map(str::to_owned)
        .collect();
    v.sort();
    v
}

/// `first`, then the merge and every preview of a material with `states`, sorted.
fn then_merged(first: &[&str], states: &[&str]) -> Vec<String> {
    let previews = states.iter().map(|s| format!("preview.{s}"));
    let renders = ["initial", "along", "across", "cushion", "sphere", "strokes"]
        .map(|r| format!("preview.render-{r}"));
    let mut v: Vec<String> = first.iter().map(|s| s.to_string()).collect();
    v.push("merge".into());
    v.extend(
        previews
            .chain(renders)
            .chain(["preview.stroke".to_string()]),
    );
    v.sort();
    v
}

fn sorted(v: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = v.iter().map(|s| s.to_string()).collect();
    v.sort();
    v
}

#[test]
fn each_setting_reruns_exactly_the_stages_after_it_and_a_kill_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "velvet.toml", |t| t);
    let a = dir.path().join("a");
    let first = build(&cfg, &a, &[]);
    // 3 states x (synth, resample, compress), merge, 3 + 3 previews, the cushion, the sphere,
    // the strokes plane and the stroke animation, 1 sweep point.
    assert_eq!(ran(&first).len(), 21, "{first}");
    for needle in ["material: ", "previews: ", "report:   "] {
        assert!(first.contains(needle), "{first}");
    }
    let report = std::fs::read_to_string(a.join("report.md")).unwrap();
    for needle in [
        "| resample.along |",
        "Masked and filled",
        "DFMF vs truth",
        "averaged over each texel's area",
        "sweep.png",
    ] {
        assert!(report.contains(needle), "{needle}");
    }
    for png in [
        "sweep.png",
        "singular-values-Y.png",
        "previews/against.png",
        "previews/render-initial.png",
        "previews/render-along.png",
    ] {
        assert!(a.join(png).is_file(), "{png}");
    }
    default_outputs_look_right(&a);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["states"].as_array().unwrap().len(), 3);
    let material = std::fs::read(a.join("velvet-default.material")).unwrap();
    // The final render against the same scene rendered from the analytic model: reported,
    // finite, and of the size of the resampling error (the capture has 1 turntable step).
    let record = std::fs::read_to_string(a.join(".build/preview.render-along.toml")).unwrap();
    let e: f64 = record
        .lines()
        .find_map(|l| l.strip_prefix("rel_rmse_vs_truth = "))
        .unwrap_or_else(|| panic!("no render error in\n{record}"))
        .trim_matches('"')
        .parse()
        .unwrap();
    // Measured 0.231 on this capture (1 turntable step, 16 x 16 texels; 0.153 before the
    // fit prior and area texels, although the resampled error fell from 0.48 to 0.44: with
    // every camera on one spoke, the render's view lies where no camera was and the fit's
    // lobe is extrapolated there); the bound leaves 30 %, so a regression of the
    // resampling, compression or renderer shows.
    println!("render against the truth: {e}");
    assert!(e.is_finite() && e > 0.0 && e < 0.30, "{e}");
    assert!(a.join("previews/render-along-truth.png").is_file());

    // Nothing changed: nothing runs.
    let again = build(&cfg, &a, &[]);
    assert!(again.contains("nothing to do"), "{again}");
    // A memory budget cannot change an output: still nothing.
    assert!(build(&cfg, &a, &["--memory-budget", "64MiB"]).contains("nothing to do"));
    // Killed after the last stage, before the report's record: the rerun writes the report
    // again and says so (it used to say "nothing to do" over a report of another build).
    std::fs::remove_file(a.join(".build/report.toml")).unwrap();
    std::fs::write(a.join("report.md"), "a report of another build\n").unwrap();
    let again = build(&cfg, &a, &[]);
    assert!(again.contains("report             written"), "{again}");
    assert!(
        again.contains("the report was missing or out of date"),
        "{again}"
    );
    let rewritten = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert!(rewritten.contains("| resample.along |"), "{rewritten}");

    // Component counts: compression, merge and previews; not synthesis, resampling or the
    // sweep (whose components are its own).
    let cfg2 = config(dir.path(), "velvet2.toml", |t| {
        t.edit("sweep = [4]", "sweep = [4]\ncomponents = [20, 6, 6]")
    });
    assert_eq!(
        ran(&build(&cfg2, &a, &[])),
        then_merged(
            &["compress.upright", "compress.along", "compress.against"],
            &["upright", "along", "against"]
        )
    );
    // One state's physics: that state's whole chain, then merge (and the previews, as
    // above: left out from here on with `--stages`, which the previews cost most of).
    let cfg3 = config(dir.path(), "velvet3.toml", |t| {
        t.edit("lean_deg = 45.0", "lean_deg = 40.0")
            .edit("sweep = [4]", "sweep = [4]\ncomponents = [20, 6, 6]")
    });
    let material_only = ["--stages", "synth,resample,compress,merge"];
    assert_eq!(
        ran(&build(&cfg3, &a, &material_only)),
        sorted(&[
            "synth.against",
            "resample.against",
            "compress.against",
            "merge"
        ])
    );
    // A deleted output is rebuilt; keys hash settings and upstream keys, not bytes, and
    // the stages are deterministic, so what depends on it stays valid.
    let before = std::fs::read(a.join("along.btf")).unwrap();
    std::fs::remove_file(a.join("along.btf")).unwrap();
    assert_eq!(
        ran(&build(&cfg3, &a, &material_only)),
        sorted(&["compress.along"])
    );
    assert!(
        std::fs::read(a.join("along.btf")).unwrap() == before,
        "along.btf differs"
    );

    // Killed in the middle of a stage (the whole process group: the build and the stage it
    // runs), then resumed: the same material as the uninterrupted run. The kill is
    // deterministic: the stage stops at a named point (`BTF_PAUSE_AT`) and says so.
    let b = dir.path().join("b");
    let marker = dir.path().join("paused");
    // One stage at a time, so that the stages before the killed one are known to be done.
    // The resampler of `along` stops half-way through its images and waits.
    let paused_build = || {
        let _ = std::fs::remove_file(&marker);
        let mut child = Command::new(env!("CARGO_BIN_EXE_btf"))
            .args([
                "build",
                cfg.to_str().unwrap(),
                "--out",
                b.to_str().unwrap(),
                "--parallel",
                "1",
            ])
            .env("BTF_PAUSE_AT", "resample.along.half")
            .env("BTF_PAUSE_MARKER", &marker)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .process_group(0)
            .spawn()
            .unwrap();
        let waited = std::time::Instant::now();
        while !marker.exists() {
            if let Some(status) = child.try_wait().unwrap() {
                let mut err = String::new();
                std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
                panic!("the build ended ({status}) before resample.along half-way:\n{err}");
            }
            assert!(
                waited.elapsed().as_secs() < 600,
                "the build never reached resample.along half-way"
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        child
    };
    let child = paused_build();
    // Mid-stage for certain: its output is a partial file.
    let partial = std::fs::read_dir(&b).unwrap().flatten().any(|e| {
        e.file_name()
            .to_string_lossy()
            .contains("along.resampled.partial-")
    });
    assert!(partial, "no partial store while paused");
    // Stopped by SIGTERM, sent to the build alone: it passes the signal on to the stage,
    // which removes its partial store; the build says so and exits 128 + 15.
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    assert!(status.unwrap().success());
    let stopped = child.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&stopped.stderr).into_owned();
    assert_eq!(stopped.status.code(), Some(143), "{said}");
    assert!(
        said.contains("stopped by SIGTERM (passed on to 1 stage"),
        "{said}"
    );
    let partials = |dir: &Path| -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".partial-") || n.contains(".buckets"))
            .collect()
    };
    assert!(partials(&b).is_empty(), "{:?}", partials(&b));
    // Then again to the same point, and killed outright.
    let mut child = paused_build();
    // Kill build and stage together.
    let pgid = child.id().to_string();
    let status = Command::new("kill")
        .args(["-KILL", "--", &format!("-{pgid}")])
        .status();
    assert!(status.unwrap().success());
    let _ = child.wait();
    assert!(!b.join(".build/resample.along.toml").exists());
    assert!(!b.join("velvet-default.material").exists());
    let resumed = build(
        &cfg,
        &b,
        &[&["--parallel", "1"], &material_only[..]].concat(),
    );
    let stages = ran(&resumed);
    assert!(!stages.contains(&"synth.upright".to_string()), "{resumed}");
    assert!(stages.contains(&"resample.along".to_string()), "{resumed}");
    assert_eq!(
        std::fs::read(b.join("velvet-default.material")).unwrap(),
        material
    );
    // A killed process cannot clean up after itself; the rerun of its stage did.
    let leftovers: Vec<_> = std::fs::read_dir(&b)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".partial-"))
        .map(|e| e.file_name())
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// The default scenes' outputs: previews of at least 1024 x 768, an animated PNG with the
/// stated frame count, and no dark frame at the sample's edge in the unbrushed preview.
fn default_outputs_look_right(out: &Path) {
    for name in [
        "render-initial",
        "render-along",
        "render-across",
        "render-cushion",
        "render-sphere",
        "render-strokes",
        "render-strokes-truth",
    ] {
        let img = image::open(out.join(format!("previews/{name}.png")))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(
            img.width() >= 1024 && img.height() >= 768,
            "{name}: {}x{}",
            img.width(),
            img.height()
        );
    }
    // The brushed scenes report their continuity, the strokes scene its field truth.
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "render-cushion: rendered",
        "render-strokes: rendered",
        "at the largest step",
        "on the strokes",
    ] {
        assert!(
            report.contains(needle),
            "'{needle}' missing from the report:\n{report}"
        );
    }
    // The animation decodes frame by frame.
    let file = std::fs::File::open(out.join("previews/stroke.png")).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let frames = reader.info().animation_control().unwrap().num_frames;
    assert_eq!(frames, 24);
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let mut decoded = 0;
    let mut first: Option<Vec<u8>> = None;
    let mut last = Vec::new();
    while let Ok(info) = reader.next_frame(&mut buf) {
        let frame = buf[..info.buffer_size()].to_vec();
        first.get_or_insert_with(|| frame.clone());
        last = frame;
        decoded += 1;
    }
    assert_eq!(decoded, 24);
    assert_ne!(first.unwrap(), last, "the stroke must change the frame");
    // No dark border: the unbrushed state's decoded texture (previews/upright.png, each
    // texel a block of pixels) is as bright at its outermost texels as inside.
    let img = image::open(out.join("previews/upright.png"))
        .unwrap()
        .to_luma32f();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (bw, bh) = (w / 16, h / 16);
    let (mut edge, mut ne, mut inner, mut ni) = (0f64, 0f64, 0f64, 0f64);
    for (x, y, p) in img.enumerate_pixels() {
        let (tx, ty) = (x as usize / bw.max(1), y as usize / bh.max(1));
        let v = p.0[0] as f64;
        if tx == 0 || ty == 0 || tx == 15 || ty == 15 {
            edge += v;
            ne += 1.0;
        } else if (4..12).contains(&tx) && (4..12).contains(&ty) {
            inner += v;
            ni += 1.0;
        }
    }
    let ratio = (edge / ne) / (inner / ni);
    eprintln!(
        "unbrushed preview: edge texels at {:.3} of the interior",
        ratio
    );
    // Measured: 0.99 (the first release's frame was 0.6 dark).
    assert!((ratio - 1.0).abs() < 0.05, "edge over interior {ratio}");
}

#[test]
fn one_state_per_job_then_merge_picks_up_the_finished_ones() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "velvet.toml", |t| {
        t.edit("sweep = [4]", "sweep = []")
    });
    let out = dir.path().join("o");
    for state in ["upright", "along", "against"] {
        let o = build(&cfg, &out, &["--state", state]);
        assert_eq!(
            ran(&o),
            sorted(&[
                &format!("synth.{state}"),
                &format!("resample.{state}"),
                &format!("compress.{state}")
            ]),
            "{o}"
        );
        assert!(out.join(format!("{state}.btf")).is_file());
    }
    assert!(!out.join("velvet-default.material").exists());
    let o = build(&cfg, &out, &[]);
    assert_eq!(ran(&o), then_merged(&[], &["upright", "along", "against"]));
}

#[test]
fn a_broken_config_is_one_clear_error_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    for (edit, needle) in [
        (
            ("sweep = [4]", "sweep = [4]\nmethod = \"fast\""),
            "build.method",
        ),
        (
            ("sweep = [4]", "sweep = [4]\ncomponents = [50, 8]"),
            "components",
        ),
        (("sweep = [4]", "sweep = [4]\ncolour = 1"), "colour"),
        (("kind = \"initial\"", "kind = \"brushed\""), "initial"),
        (
            ("turntable_steps = 1", "turntable_steps = 0"),
            "turntable_steps",
        ),
    ] {
        let cfg = config(dir.path(), "velvet.toml", |t| t.replace(edit.0, edit.1));
        let e = build_error(&cfg, &out);
        assert!(
            e.contains(needle)
                && e.contains("velvet.toml")
                && e.lines().filter(|l| l.starts_with("error:")).count() == 1,
            "{needle}: {e}"
        );
    }
    let o = btf(&["build", "missing.toml"]);
    assert!(!o.status.success() && text(&o).contains("missing.toml"));
}

#[test]
fn a_real_capture_builds_from_manifests_through_the_same_command() {
    let dir = tempfile::tempdir().unwrap();
    // Captures on disk, as a lab's software would leave them (synthesized here).
    let synth_cfg = config(dir.path(), "synth.toml", |t| t);
    let o = btf(&[
        "synth",
        synth_cfg.to_str().unwrap(),
        "--out",
        dir.path().join("lab").to_str().unwrap(),
        "--state",
        "upright",
        "--state",
        "along",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let cfg = dir.path().join("lab-velvet.toml");
    std::fs::write(
        &cfg,
        r#"name = "lab-velvet"
dominant_direction_deg = 0.0
[[states]]
name = "upright"
kind = "initial"
manifest = "lab/upright/manifest.toml"
[[states]]
name = "along"
kind = "brushed"
brush_angle_deg = 0.0
manifest = "lab/along/manifest.toml"
[build]
components = [16, 4, 4]
sweep = []
"#,
    )
    .unwrap();
    let out = dir.path().join("o");
    let first = build(&cfg, &out, &[]);
    assert_eq!(
        ran(&first),
        then_merged(
            &[
                "resample.upright",
                "compress.upright",
                "resample.along",
                "compress.along"
            ],
            &["upright", "along"]
        )
    );
    assert!(build(&cfg, &out, &[]).contains("nothing to do"));
    // A re-exported image (new mtime) invalidates its state's chain and what follows it,
    // nothing of the other state.
    let manifest =
        btf_capture::Manifest::load(&dir.path().join("lab/along/manifest.toml")).unwrap();
    let image = &manifest.image_refs()[7].path;
    let bytes = std::fs::read(image).unwrap();
    std::fs::write(image, bytes).unwrap();
    // A new mtime for certain (set, not waited for: a coarse file-system clock could give
    // the rewrite the old one).
    std::fs::File::options()
        .write(true)
        .open(image)
        .unwrap()
        .set_modified(std::time::SystemTime::now() + std::time::Duration::from_secs(5))
        .unwrap();
    assert_eq!(
        ran(&build(&cfg, &out, &[])),
        then_merged(&["resample.along", "compress.along"], &["upright", "along"])
    );
    // A state without a manifest is an error naming the field.
    std::fs::write(
        &cfg,
        std::fs::read_to_string(&cfg)
            .unwrap()
            .edit("manifest = \"lab/along/manifest.toml\"\n", ""),
    )
    .unwrap();
    let e = build_error(&cfg, &out);
    assert!(e.contains("states[1].manifest"), "{e}");
}

/// States given as finished DFMF files are keyed by their content: a file replaced by
/// another of the same size reruns the merge (a key of path and size said "up to date"),
/// and the material equals a plain `btf merge` of the new files.
#[test]
fn a_given_dfmf_file_replaced_by_one_of_the_same_size_reruns_the_merge() {
    let shared = crate::common::shared_material();
    let dir = tempfile::tempdir().unwrap();
    for state in ["upright", "along", "against"] {
        let name = format!("{state}.btf");
        std::fs::copy(shared.dir.join(&name), dir.path().join(&name)).unwrap();
    }
    let config = dir.path().join("given.toml");
    std::fs::write(
        &config,
        "name = \"given\"\ndominant_direction_deg = 0.0\n\n\
         [[states]]\nname = \"upright\"\nkind = \"initial\"\ndfmf = \"upright.btf\"\n\n\
         [[states]]\nname = \"along\"\nkind = \"brushed\"\nbrush_angle_deg = 0.0\ndfmf = \"along.btf\"\n\n\
         [[states]]\nname = \"against\"\nkind = \"brushed\"\nbrush_angle_deg = 180.0\ndfmf = \"against.btf\"\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let only = ["--stages", "merge"];
    assert_eq!(ran(&build(&config, &out, &only)), ["merge"]);
    assert_eq!(ran(&build(&config, &out, &only)), Vec::<String>::new());
    let (along, against) = (dir.path().join("along.btf"), dir.path().join("against.btf"));
    assert_eq!(
        std::fs::metadata(&along).unwrap().len(),
        std::fs::metadata(&against).unwrap().len(),
        "the two states' files have the same size"
    );
    std::fs::copy(&along, &against).unwrap();
    assert_eq!(ran(&build(&config, &out, &only)), ["merge"]);
    let merged = dir.path().join("plain.material");
    let o = btf(&[
        "merge",
        config.to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        std::fs::read(out.join("given.material")).unwrap(),
        std::fs::read(&merged).unwrap()
    );
}
