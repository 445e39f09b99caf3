//! `btf synth`: a material config's analytic material into a capture.

use crate::{peak_rss_mb, progress};
use anyhow::{Context, Result, bail};
use btf_synth::{MaterialConfig, Plan};
use std::path::Path;
use std::time::Instant;

/// Command-line overrides of a material config's capture settings.
pub(crate) struct SynthOverrides {
    pub(crate) turntable_steps: Option<u32>,
    pub(crate) noise_relative: Option<f64>,
    pub(crate) noise_absolute: Option<f64>,
}

pub(crate) fn synth(
    config_path: &Path,
    out: &Path,
    states: &[String],
    o: SynthOverrides,
) -> Result<()> {
    let text = std::fs::read_to_string(config_path)
        .with_context(|| format!("cannot read '{}'", config_path.display()))?;
    let mut config = MaterialConfig::parse(&text, config_path)?;
    let capture = &mut config.synthetic.capture;
    if let Some(n) = o.turntable_steps {
        if n == 0 {
            bail!("--turntable-steps must be at least 1");
        }
        capture.turntable_steps = Some(n);
    }
    if let Some(x) = o.noise_relative {
        capture.sensor.noise_relative = x;
    }
    if let Some(x) = o.noise_absolute {
        capture.sensor.noise_absolute = x;
    }
    // The copy next to the capture is what its truth is evaluated from: it must say what
    // was actually synthesized, overrides included.
    let text = toml::to_string(&config).context("config serializes")?;
    let config = MaterialConfig::parse(&text, config_path)?;
    let plan = Plan::new(&config, config_path)?;
    let n_states = plan.select_states(states)?.len();
    let total = n_states * plan.images_per_state();
    println!(
        "synthesizing '{}': {n_states} states x {} rotations x {} cameras x {} LEDs = {total} images of {}x{}",
        config.name,
        plan.angles_deg.len(),
        plan.device.cameras.len(),
        plan.device.leds.len(),
        config.synthetic.capture.image_size[0],
        config.synthetic.capture.image_size[1],
    );
    let bar = progress(total, "synth");
    let start = Instant::now();
    let summary = plan.synthesize(out, states, &text, || bar.inc(1))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} images ({:.1} MB) in {secs:.1} s ({:.0} images/s)",
        summary.n_images,
        summary.image_bytes as f64 / 1e6,
        summary.n_images as f64 / secs
    );
    for m in &summary.manifests {
        println!("  manifest: {}", m.display());
    }
    if let Some(mb) = peak_rss_mb() {
        println!("peak RSS {mb:.0} MiB");
    }
    Ok(())
}
