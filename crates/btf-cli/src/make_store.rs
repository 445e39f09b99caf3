//! `btf make-store`: a resampled store of any size with a known spectrum, for compression
//! benchmarks at UBO2014 and paper scale (400 x 400, 900 x 400 texels), which no capture on
//! this machine could produce in time.
//!
//! Channel c holds `A = sum_j s_j f_j g_j^T` with orthonormal cosine bases (DCT-II) over the
//! angles (f_j) and the texels (g_j), so its singular values are exactly the s_j and the
//! optimal rank-k relative error is `sqrt(sum_{j >= k} s_j^2 / sum_j s_j^2)`, printed for the
//! components the paper keeps. Y: rank 64, s_j = 100 (j + 1)^-1.5 plus an offset of ln 0.1 in
//! the first component; U, V: rank 12, ten times smaller. Values are plausible model-11 data
//! (ln Y around -2.3, small chroma), not a material.

use anyhow::{Context, Result};
use btf_resample::store::{Coverage, StoreHeader, StoreWriter};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::Path;
use std::time::Instant;

const RANKS: [usize; 3] = [64, 12, 12];

fn spectrum(c: usize) -> Vec<f64> {
    let scale = if c == 0 { 100.0 } else { 10.0 };
    (0..RANKS[c])
        .map(|j| scale * ((j + 1) as f64).powf(-1.5))
        .collect()
}

/// The optimal relative Frobenius error of rank k for channel c.
pub fn optimal(c: usize, k: usize) -> f64 {
    let s = spectrum(c);
    let total: f64 = s.iter().map(|x| x * x).sum();
    let tail: f64 = s.iter().skip(k).map(|x| x * x).sum();
    (tail / total).sqrt()
}

fn basis(j: usize, i: usize, n: usize) -> f64 {
    let norm = if j == 0 {
        (1.0 / n as f64).sqrt()
    } else {
        (2.0 / n as f64).sqrt()
    };
    norm * (PI * (i as f64 + 0.5) * j as f64 / n as f64).cos()
}

/// `btf make-store --resolution WxH --out STORE`.
pub fn make_store_cmd(resolution: &str, out: &Path) -> Result<()> {
    let (w, h) = resolution
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .filter(|&(w, h): &(u32, u32)| w > 0 && h > 0)
        .with_context(|| format!("--resolution '{resolution}': expected WxH, e.g. 400x400"))?;
    make_store(out, [w, h])
}

/// Writes the store.
pub fn make_store(out: &Path, resolution: [u32; 2]) -> Result<()> {
    let start = Instant::now();
    let grid = btf_core::AngularGrid::ubo151();
    let size_mm = [resolution[0] as f64 / 10.0, resolution[1] as f64 / 10.0];
    let mut header = StoreHeader::new("benchmark", &grid, resolution, size_mm);
    header.provenance = BTreeMap::from([(
        "generator".to_owned(),
        "btf make-store: known spectrum (see crates/btf-cli/src/make_store.rs)".to_owned(),
    )]);
    let n_angles = header.n_angles();
    let texels = header.n_texels();
    let per_texel = header.values_per_texel();
    // f_j over the angles, scaled by s_j, per channel: [c][j][angle].
    let f: Vec<Vec<Vec<f32>>> = (0..3)
        .map(|c| {
            let s = spectrum(c);
            (0..RANKS[c])
                .map(|j| {
                    (0..n_angles)
                        .map(|a| (s[j] * basis(j, a, n_angles)) as f32)
                        .collect()
                })
                .collect()
        })
        .collect();
    let mut writer = StoreWriter::create(out, header)?;
    let chunk = 256;
    let mut buf = vec![0f32; chunk * per_texel];
    let mut t0 = 0;
    while t0 < texels {
        let n = chunk.min(texels - t0);
        buf[..n * per_texel]
            .par_chunks_mut(per_texel)
            .enumerate()
            .for_each(|(i, texel)| {
                let t = t0 + i;
                for (c, fc) in f.iter().enumerate() {
                    let out = &mut texel[c * n_angles..(c + 1) * n_angles];
                    out.fill(0.0);
                    for (j, fj) in fc.iter().enumerate() {
                        let g = basis(j, t, texels) as f32;
                        for (o, v) in out.iter_mut().zip(fj) {
                            *o += g * v;
                        }
                    }
                }
            });
        writer.write_texels(&buf[..n * per_texel])?;
        t0 += n;
        if (t0 / chunk) % 64 == 0 {
            eprint!("\r  {t0} of {texels} texels");
        }
    }
    eprintln!();
    let coverage = vec![[1.0, 0.0, 0.0, 0.0]; texels];
    writer.finish(Coverage::default(), &coverage)?;
    let bytes = std::fs::metadata(out).context("the store")?.len();
    println!(
        "wrote {} ({} x {} texels, {:.1} GB) in {:.1} s; optimal relative errors at 50/8/8: \
         Y {:.4e}, U {:.4e}, V {:.4e}",
        out.display(),
        resolution[0],
        resolution[1],
        bytes as f64 / 1e9,
        start.elapsed().as_secs_f64(),
        optimal(0, 50),
        optimal(1, 8),
        optimal(2, 8)
    );
    Ok(())
}
