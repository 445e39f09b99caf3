//! Lab scale (docs/resampling.md, "Resampling at lab scale"): the one-read bucket path gives the tiled
//! path's store bit for bit, a scratch disk that is too small or fills up is a named error
//! that leaves nothing behind, a killed run's rerun starts clean, and a state resampled in
//! three bands of texel rows compresses (alone and through `btf build`) to the same DFMF
//! file as the whole state.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common;
use crate::common::{Edit, bench_value, btf, resample, shared_synth, text};

/// Every entry of `dir`, names only, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// Starts `btf ARGS` with the resampler set to stop half-way through its images
/// (`BTF_PAUSE_AT`), stderr piped, and returns once it has stopped there.
fn paused(args: &[String], marker: &Path) -> std::process::Child {
    let child = Command::new(env!("CARGO_BIN_EXE_btf"))
        .args(args)
        .env("BTF_PAUSE_AT", "resample.along.half")
        .env("BTF_PAUSE_MARKER", marker)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !marker.exists() {
        assert!(start.elapsed().as_secs() < 300, "the run never paused");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child
}

/// A bucket run's folders: the default capture's `along` state, an empty scratch folder and
/// an empty output folder, and the `btf resample` arguments that read `manifest` by buckets
/// into `out/along.resampled`.
struct BucketRun {
    manifest: PathBuf,
    scratch: PathBuf,
    out_dir: PathBuf,
    store: PathBuf,
}

impl BucketRun {
    fn new(dir: &Path) -> Self {
        let manifest = shared_synth("along", |t| t);
        let scratch = dir.join("scratch");
        let out_dir = dir.join("out");
        std::fs::create_dir(&scratch).unwrap();
        std::fs::create_dir(&out_dir).unwrap();
        let store = out_dir.join("along.resampled");
        Self {
            manifest,
            scratch,
            out_dir,
            store,
        }
    }

    fn args(&self, manifest: &Path) -> Vec<String> {
        [
            "resample",
            manifest.to_str().unwrap(),
            "--out",
            self.store.to_str().unwrap(),
            "--read",
            "buckets",
            "--scratch",
            self.scratch.to_str().unwrap(),
        ]
        .map(str::to_owned)
        .to_vec()
    }
}

#[test]
fn buckets_give_the_tiled_store_bit_for_bit_and_the_plan_is_printed_first() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = shared_synth("along", |t| t);
    let scratch = dir.path().join("scratch");
    std::fs::create_dir(&scratch).unwrap();
    // 16 x 16 texels x 8712 images: 27 MB of samples; a 26 MiB budget holds tiles of a few
    // dozen texels, so the tiles method reads every image once per tile.
    // Two workers pinned: the budget holds a tile only at a known thread count (each worker
    // decodes an image of its own), so the test means the same on a bigger machine.
    let budget = ["--memory-budget", "26MiB", "--jobs", "2"];
    let tiled = dir.path().join("tiled.resampled");
    let out = resample(
        &manifest,
        &tiled,
        &[&budget[..], &["--read", "tiles"]].concat(),
    );
    assert!(out.status.success(), "{}", text(&out));
    let tiles: usize = bench_value(&out, "tiles").parse().unwrap();
    assert!(tiles >= 4, "{tiles} tiles");
    assert_eq!(bench_value(&out, "passes"), tiles.to_string());

    // The default (auto) picks the buckets by the cost model and prints the plan before it
    // starts.
    let bucketed = dir.path().join("bucketed.resampled");
    let scratch_arg = scratch.to_str().unwrap();
    let out = resample(
        &manifest,
        &bucketed,
        &[&budget[..], &["--scratch", scratch_arg]].concat(),
    );
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert_eq!(bench_value(&out, "read"), "buckets", "{t}");
    assert_eq!(bench_value(&out, "passes"), "1");
    // Tiles of the buckets method may be larger (they need no decoded image per worker).
    let bucket_tiles: usize = bench_value(&out, "tiles").parse().unwrap();
    assert!(
        bucket_tiles > 1 && bucket_tiles <= tiles,
        "{bucket_tiles} of {tiles}"
    );
    let plan_at = t.find("plan: ").expect("the plan is printed");
    assert!(plan_at < t.find("resampled 'along'").unwrap(), "{t}");
    for line in [
        "passes over the 8712 images: 1",
        "scratch: ",
        scratch_arg,
        "peak memory: ",
        "decode measured on ",
        "estimated reading time by tiles",
        "estimated reading time by buckets",
    ] {
        assert!(t.contains(line), "no '{line}' in:\n{t}");
    }
    // 12 bytes per texel and image.
    assert_eq!(
        bench_value(&out, "scratch_bytes"),
        (256 * 8712 * 12).to_string()
    );
    let rss: f64 = bench_value(&out, "peak_rss_mb").parse().unwrap();
    assert!(rss < 26.0, "peak RSS {rss} MiB over a 26 MiB budget");
    assert_eq!(
        std::fs::read(&tiled).unwrap(),
        std::fs::read(&bucketed).unwrap(),
        "the bucket path changed the store"
    );
    assert!(listing(&scratch).is_empty(), "{:?}", listing(&scratch));

    // A scratch limit below the whole file: the tiles are bucketed in groups, one read of
    // the images per group, and the store is still the same.
    let grouped = dir.path().join("grouped.resampled");
    let out = resample(
        &manifest,
        &grouped,
        &[
            &budget[..],
            &["--scratch", scratch_arg, "--scratch-limit", "8MB"],
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", text(&out));
    let passes: usize = bench_value(&out, "passes").parse().unwrap();
    assert!(
        passes > 1 && passes < tiles,
        "{passes} reads for {tiles} tiles"
    );
    assert!(text(&out).contains(" groups of "), "{}", text(&out));
    assert_eq!(
        std::fs::read(&tiled).unwrap(),
        std::fs::read(&grouped).unwrap()
    );
    assert!(listing(&scratch).is_empty(), "{:?}", listing(&scratch));
}

#[test]
fn a_scratch_disk_too_small_or_filling_up_is_a_named_error_that_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let run = BucketRun::new(dir.path());
    let (manifest, scratch, out_dir) = (&run.manifest, &run.scratch, &run.out_dir);
    let args = |m: &Path| run.args(m);

    // Too small before the run: the same images claimed for 4096 x 4096 texels, with a
    // budget that holds them in one tile, need 1.75 PB of bucket file for that tile, more
    // than any disk here has free (planning allocates nothing).
    // Beside the shared capture (its image paths are relative to the manifest), under a name
    // no other test uses.
    let big = manifest.with_file_name("big.toml");
    let text_m = std::fs::read_to_string(manifest).unwrap();
    assert!(text_m.contains("resolution = [16, 16]"));
    std::fs::write(
        &big,
        text_m.edit("resolution = [16, 16]", "resolution = [4096, 4096]"),
    )
    .unwrap();
    let needed = (4096u64 * 4096 * 8712 * 12).to_string();
    let mut big_args = args(&big);
    big_args.extend(["--memory-budget".into(), "100000GB".into()]);
    let out = btf(&big_args.iter().map(String::as_str).collect::<Vec<_>>());
    let t = text(&out);
    assert!(!out.status.success(), "{t}");
    assert!(
        t.contains(&format!("scratch folder '{}'", scratch.display()))
            && t.contains(&format!("needs {needed} bytes"))
            && t.contains("are free"),
        "{t}"
    );
    assert!(listing(scratch).is_empty() && listing(out_dir).is_empty());
    // A limit below one tile's samples is the same error, before the run.
    let mut limited = args(manifest);
    limited.extend(["--scratch-limit".into(), "1MB".into()]);
    let out = btf(&limited.iter().map(String::as_str).collect::<Vec<_>>());
    let t = text(&out);
    assert!(
        !out.status.success() && t.contains("within --scratch-limit 1000000 bytes"),
        "{t}"
    );
    assert!(listing(scratch).is_empty() && listing(out_dir).is_empty());

    // Filling up mid-run: files may not grow past 8 MiB (`ulimit -f`, with SIGXFSZ ignored
    // so that the write fails with EFBIG as a full disk fails with ENOSPC); the 27 MB bucket
    // file reaches that after about a third of the images.
    let cmd = format!(
        "trap '' XFSZ; ulimit -f 8192; exec {} {}",
        env!("CARGO_BIN_EXE_btf"),
        args(manifest).join(" ")
    );
    let out = Command::new("bash").args(["-c", &cmd]).output().unwrap();
    let t = text(&out);
    assert!(!out.status.success(), "{t}");
    assert!(
        t.contains(&format!("scratch folder '{}'", scratch.display()))
            && t.contains(&format!("needs {} bytes", 256 * 8712 * 12))
            && t.contains("--scratch DIR"),
        "{t}"
    );
    assert!(listing(scratch).is_empty(), "{:?}", listing(scratch));
    assert!(listing(out_dir).is_empty(), "{:?}", listing(out_dir));
}

#[test]
fn a_killed_bucket_run_is_rerun_from_a_clean_start() {
    let dir = tempfile::tempdir().unwrap();
    let run = BucketRun::new(dir.path());
    let (manifest, scratch, out_dir, store) =
        (&run.manifest, &run.scratch, &run.out_dir, &run.store);
    let marker = dir.path().join("paused");
    let owned = run.args(manifest);
    let args: Vec<&str> = owned.iter().map(String::as_str).collect();
    let mut child = paused(&owned, &marker);
    // Half-way through the one read: the bucket file and the store's temporary exist.
    let held = listing(scratch);
    assert!(
        held.len() == 1 && held[0].starts_with(".along.resampled.buckets-"),
        "{held:?}"
    );
    assert_eq!(listing(out_dir).len(), 1);
    child.kill().unwrap();
    child.wait().unwrap();

    let out = btf(&args);
    assert!(out.status.success(), "{}", text(&out));
    assert!(listing(scratch).is_empty(), "{:?}", listing(scratch));
    assert_eq!(listing(out_dir), ["along.resampled"]);
    let tiled = dir.path().join("tiled.resampled");
    let out = resample(manifest, &tiled, &["--read", "tiles"]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        std::fs::read(&tiled).unwrap(),
        std::fs::read(store).unwrap()
    );
}

#[test]
fn a_bucket_run_stopped_by_sigterm_or_sigint_removes_its_files_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let run = BucketRun::new(dir.path());
    let owned = run.args(&run.manifest);
    for signal in ["TERM", "INT"] {
        let marker = dir.path().join(format!("paused-{signal}"));
        let child = paused(&owned, &marker);
        let bucket = listing(&run.scratch);
        let partial = listing(&run.out_dir);
        assert!(
            bucket.len() == 1 && partial.len() == 1,
            "{bucket:?} {partial:?}"
        );
        let sent = Command::new("kill")
            .args([format!("-{signal}"), child.id().to_string()])
            .status()
            .unwrap();
        assert!(sent.success());
        let out = child.wait_with_output().unwrap();
        let said = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(
            out.status.code(),
            Some(if signal == "TERM" { 143 } else { 130 }),
            "{said}"
        );
        // Both removed at once (no rerun needed), and named with their sizes.
        assert!(
            listing(&run.scratch).is_empty(),
            "{:?}",
            listing(&run.scratch)
        );
        assert!(
            listing(&run.out_dir).is_empty(),
            "{:?}",
            listing(&run.out_dir)
        );
        assert!(
            said.contains(&format!("stopped by SIG{signal}"))
                && said.contains(&bucket[0])
                && said.contains(&partial[0])
                && said.contains(" MB)"),
            "{said}"
        );
    }
}

#[test]
fn three_bands_compress_to_the_whole_state_by_hand_and_through_the_build() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = shared_synth("along", |t| t);
    let whole = dir.path().join("whole.resampled");
    let out = resample(&manifest, &whole, &[]);
    assert!(out.status.success(), "{}", text(&out));
    let bands: Vec<PathBuf> = ["0..5", "5..11", "11..16"]
        .iter()
        .map(|rows| {
            let path = dir.path().join(format!("band{rows}.resampled"));
            let out = resample(&manifest, &path, &["--texel-rows", rows]);
            assert!(out.status.success(), "{}", text(&out));
            assert!(text(&out).contains("a partial store"), "{}", text(&out));
            path
        })
        .collect();
    let compress = |inputs: &[&Path], out_file: &Path| {
        let mut args = vec!["compress"];
        args.extend(inputs.iter().map(|p| p.to_str().unwrap()));
        args.extend(["--out", out_file.to_str().unwrap()]);
        btf(&args)
    };
    let whole_btf = dir.path().join("whole.btf");
    let out = compress(&[&whole], &whole_btf);
    assert!(out.status.success(), "{}", text(&out));
    // Given in any order; the set reads as one matrix, so the seeded randomized method sees
    // the same products and the files agree to the byte (within its tolerance would do).
    let bands_btf = dir.path().join("bands.btf");
    let out = compress(&[&bands[2], &bands[0], &bands[1]], &bands_btf);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        std::fs::read(&whole_btf).unwrap(),
        std::fs::read(&bands_btf).unwrap(),
        "three bands compressed to another file than the whole state"
    );
    // A missing band is named.
    let out = compress(&[&bands[0], &bands[2]], &dir.path().join("x.btf"));
    let t = text(&out);
    assert!(
        !out.status.success() && t.contains("texel_rows") && t.contains("rows 11..16"),
        "{t}"
    );
    assert!(!dir.path().join("x.btf").exists());

    // The build: three band jobs, then one run that compresses them together.
    let config = common::default_at_16(dir.path(), "config.toml", |t| t);
    let build_out = dir.path().join("build");
    let build = |extra: &[&str]| {
        let mut args = vec![
            "build",
            config.to_str().unwrap(),
            "--out",
            build_out.to_str().unwrap(),
            "--state",
            "along",
        ];
        args.extend_from_slice(extra);
        btf(&args)
    };
    for rows in ["0..5", "5..11", "11..16"] {
        let out = build(&["--texel-rows", rows]);
        assert!(out.status.success(), "{}", text(&out));
        assert!(
            text(&out).contains("once every band is done"),
            "{}",
            text(&out)
        );
    }
    assert!(!build_out.join("along.btf").exists());
    let out = build(&[]);
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(
        t.contains("ran 1 of 5 stages") && t.contains(": compress.along"),
        "{t}"
    );
    assert!(
        !build_out.join("along.resampled").exists(),
        "the whole state was resampled"
    );
    assert_eq!(
        std::fs::read(build_out.join("along.btf")).unwrap(),
        std::fs::read(&whole_btf).unwrap()
    );
    let out = build(&["--texel-rows", "0..5", "--state", "upright"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("exactly one --state"), "{}", text(&out));
}
