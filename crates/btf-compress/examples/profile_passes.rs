//! Where a compression run's time goes, on an in-memory source of store shape (22 801 rows):
//! `cargo run --release -p btf-compress --example profile_passes -- COLS`.

use btf_compress::{ColumnSource, Components, Method, Precision, Settings, compress};
use std::time::Instant;

struct Memory {
    rows: usize,
    cols: usize,
    data: Vec<f32>,
}

impl ColumnSource for Memory {
    fn n_rows(&self) -> usize {
        self.rows
    }
    fn n_cols(&self) -> usize {
        self.cols
    }
    fn read_columns(&self, first: usize, out: &mut [f32]) -> Result<(), String> {
        let at = first * 3 * self.rows;
        out.copy_from_slice(&self.data[at..at + out.len()]);
        Ok(())
    }
}

fn main() {
    let cols: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(2048);
    let rows = 22_801;
    let data: Vec<f32> = (0..3 * rows * cols)
        .map(|i| ((i.wrapping_mul(2_654_435_761) >> 7) % 1000) as f32 * 1e-3)
        .collect();
    let src = Memory { rows, cols, data };
    for (name, method, precision) in [
        ("q=2 fused f32", Method::DEFAULT_RANDOMIZED, Precision::F32),
        ("q=2 fused f64", Method::DEFAULT_RANDOMIZED, Precision::F64),
        ("single-pass f32", Method::SinglePass, Precision::F32),
    ] {
        let settings = Settings {
            method,
            components: Components::Fixed([50, 8, 8]),
            precision,
            ..Settings::default()
        };
        let start = Instant::now();
        let f = compress(&src, &settings, &|_| {}).unwrap();
        let t = f.timing;
        let total = start.elapsed().as_secs_f64();
        let l = 60 + 18 + 18;
        let products = match method {
            Method::SinglePass => 0.0,
            _ => 6.0,
        };
        let flops = products * 2.0 * rows as f64 * cols as f64 * l as f64;
        println!(
            "{name:<16} {total:.2} s: passes {:.2} s (read {:.2}, wait {:.2}), outside the passes {:.2} s; {:.1} GFLOP/s over the passes",
            t.pass_seconds,
            t.read_seconds,
            t.wait_seconds,
            total - t.pass_seconds,
            flops / t.pass_seconds / 1e9
        );
    }
}
