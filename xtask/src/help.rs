//! The text of `cargo xtask help`, which every command's usage error ends with.

pub(crate) const HELP: &str = "\
cargo xtask <command>

Commands:
  build-material <config.toml> [--out DIR] [--jobs N] [--parallel N] [--memory-budget SIZE] [--force]
                 [--state NAME]... [--texel-rows START..END] [--stages KIND,...] [--scratch DIR]
                 [--slurm [--bands N] [--sbatch-args \"...\"] [--submit]]
        The whole pipeline for one material (the README's main job): per state
        synthesize (synthetic configs) -> resample -> compress; then merge, previews,
        a component sweep and a report (default output: out/<name>/). Cached: a rerun
        does only what changed settings need. With --state, build only those states'
        DFMF files (one job per state); a later run without --state merges them.
        With one --state and --texel-rows, resample only those texel rows of it (one job
        per band); a later run without --texel-rows compresses every band together.
        With --slurm, write the SLURM jobs of the whole build into OUT/slurm/ and print
        the sbatch commands; with --submit, submit those not up to date (docs/building.md).
  synth-capture <config.toml> [--out DIR] [--state NAME]...
        Synthesize the DOME II capture of a material config's analytic material
        (default output: out/<config name>/capture), check every image, and write a
        PNG contact sheet per state (out/<config name>/preview-<state>.png).
  bench resample --scale
        Lab scale: the 'along' state with realistic images (4 turntable steps x 11 x 198 =
        8712 images of 384 x 384, half ZIP; 32 x 32 texels) resampled at budgets whose
        tile counts are a real state's (52 272 images, 900 x 400 texels) at 16 to 1 GiB:
        tiles against buckets, passes, bytes read, scratch bytes, wall time against one
        plain read of the images (btf check), peak RSS, and whether the store is the same;
        writes target/bench-resample-scale/report.md and .csv (about 10 minutes on 2 cores).
  bench resample --relief
        The default material on a sample with relief (waves of 1 and 2 mm) against the
        flat sample: error per view ring through the height map and with the flat
        assumption, samples the relief hides, and the run time of both at 64 x 64.
  bench resample [--full] [--measured | --measured-builds]
        The resampling ablation: the 'along' state of the default and the shiny material
        (configs/materials/velvet-shiny.toml) captured with 4, 12 and 24 turntable steps,
        resampled with every interpolation method (the separable baseline, each new part
        alone, all together, and the other blended quantities), and with sensor noise at 4
        steps; then the four materials measured by a gonio-photometer
        (configs/materials/rgl-*.toml) at 4, 12 and 24 steps with the baseline, each rule
        of the default alone and the default (--measured: those alone, into
        target/bench-resample-measured/); writes target/bench-resample/report.md and .csv (seconds, time per image
        against the baseline of the same capture, relative RMSE against the analytic truth
        overall, central, edge, per view and light ring, reciprocity residual), rings.csv,
        floor.md (where the error comes from: btf resample-floor), aims.md (the default
        against the baseline: overall at 4 and 24 steps, the worst view and light ring) and
        one error-against-run-time plot per material; with --measured also
        measured-builds.md: each measured material built whole at 16 x 16 texels, 4 steps
        (resampled and DFMF against the measured truth, the default scene's render against
        the truth's render; --measured-builds: that table alone). With --full, also the
        benchmark-scale dome2-full capture (about 2 GB, minutes).
  bench compress [--resolution WxH | --store STATE.resampled] [--dir DIR] [--gpu] [--quick]
        Compression at scale: a resampled store of WxH texels (default 400x400, UBO2014's;
        44 GB of f32 at 151 x 151) with a known spectrum (btf make-store), then btf compress
        at 50/8/8 with every method and precision (q = 2 f64 separate passes as in the first
        release, q = 2 f64 fused, q = 1 and q = 2 f32 fused, single-pass; --quick: the
        default, q = 2 f32 and single-pass), each after one plain read
        of the store: seconds, passes, ratio to the read, disk- or compute-bound, peak
        memory, achieved against optimal error and the sampled RGB error with its interval
        (DIR/bench-WxH.md, .csv and an error-against-time .png). --store runs the variants
        on an existing resampled state instead (a real spectrum; its optimum from an exact
        run first, DIR/bench-STEM.*). --gpu adds the q = 1 and
        q = 2 runs with --device gpu. Says how much disk is missing when the store does not
        fit; deletes the store afterwards.
  bench recolour
        Colour editing against re-dyed captures: the default red material (built in
        target/bench-recolour/red) recoloured to navy, olive and cream, each the same pile
        re-dyed (btf redye: every albedo scaled per channel) and built with the same
        settings; relative RMSE against the re-dyed capture's truth per state and view ring
        of the recolour, the re-dyed material itself, a naive recolour (RGB times the
        albedo ratio) and the Kubelka-Munk response, and recoloured | re-dyed | difference
        renders of the cushion with their errors (target/bench-recolour/report.md,
        rings.md, renders.md, NAME.png; 21 minutes on 2 cores, 5 once the builds are
        cached).
  bench render [--quick]
        Frame times of the renderer for a 900 x 400 material at 50/8/8 (three states), idle
        and while painting, one light and eight, at 1280 x 720 and 1920 x 1080, on the GPU
        (Mesa's software driver without one) and the CPU reference in the same run; texture
        bytes fetched per fragment (target/bench-render/report.md).
  bench web
        The browser viewer in headless Chromium (WebGPU on SwiftShader) loading a
        paper-sized material (900 x 400 texels, 50/8/8, three states) progressively
        against the whole file at once, on loopback and at 50 Mbit/s (DevTools' network
        emulation): first frame, bytes before it, all components, frame time
        (target/bench-web/report.md; a few minutes).
  bench synth [config.toml]
        Time the synthesis of one state of a config (default: the embedded default
        material) on one worker and on all cores, and print images/s, the parallel
        speed-up (a ratio measured in the same run), output size and peak memory.
  report compress
        Sweep components per channel, power iterations and method on the default
        synthetic state ('along', resampled first) and write the table of error against
        run time (target/report-compress/report.md and .csv): per-channel relative
        Frobenius error against the optimal rank-k error (Eckart-Young, from the exact
        SVD), and the decoded RGB error against the uncompressed data and the truth.
  fuzz [--seconds N] [TARGET...]
        Run the fuzz targets (fuzz/: dfmf, material, manifest, config, exr) for N seconds
        each (default 60) with cargo-fuzz on nightly, installing both if missing, from the
        committed seeds (fuzz/corpus/<target>/). Inputs that grow coverage land in
        fuzz/work/<target>/ (not committed), crashes in fuzz/artifacts/; after a fix, copy
        a crash into fuzz/regressions/<target>/ (replayed by the tests).
  test [ARGS...]
        The whole test gate: cargo test --workspace --release [ARGS...]
        (formatting, tidy checks, config parsing and all unit and integration tests).
  test --fast [ARGS...]
        The quick tier while working: every crate's unit tests and the tidy checks in the
        dev profile, with debug assertions and overflow checks on. .ci/run runs the full
        gate.
  web [MATERIAL] [--scene SCENE] [--port N] [--bind ADDR] [--out DIR]
        The browser viewer (web/: WebGPU, drawing with shaders/render.wgsl itself) on
        http://127.0.0.1:8080/ with MATERIAL (default: the default material,
        out/velvet-default/velvet-default.material, built first if missing) and SCENE
        (default: configs/scenes/velvet-plane.toml), the material served with HTTP range
        requests for progressive loading. --out DIR writes the static site instead.
        The page needs no build step; runs `btf web`.
  help
        This text.
";
