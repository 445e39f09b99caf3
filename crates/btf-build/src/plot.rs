//! Small PNG plots for reports (error against run time, singular-value decay): points and
//! lines per series on a linear x axis and a linear or log10 y axis, with a title, axis
//! labels, tick labels and a legend.
//!
//! Text uses a built-in 5 x 7 pixel font (upper case, digits and a little punctuation), so
//! that a report plot needs neither a plotting stack nor system fonts.

use anyhow::{Context, Result, bail};
use std::path::Path;

/// One series: a name and its (x, y) points.
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// Points, joined by lines in the order given (for a sweep: the order of the sweep).
    pub points: Vec<(f64, f64)>,
}

const W: u32 = 960;
const H: u32 = 600;
const LEFT: u32 = 100;
const RIGHT: u32 = 260;
const TOP: u32 = 50;
const BOTTOM: u32 = 70;
const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];

fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 17, 10, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '/' => [0, 1, 2, 4, 8, 16, 0],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        _ => [0; 7],
    }
}

struct Canvas {
    img: image::RgbImage,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < W && (y as u32) < H {
            self.img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }

    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            for d in 0..2 {
                self.put(x.round() as i64, y.round() as i64 + d, c);
            }
        }
    }

    /// Text at scale 2, left edge at x (or centred on x when `centre`), top at y.
    fn text(&mut self, x: i64, y: i64, s: &str, centre: bool, c: [u8; 3]) {
        let width = s.chars().count() as i64 * 12;
        let x0 = if centre { x - width / 2 } else { x };
        for (i, ch) in s.chars().enumerate() {
            for (row, bits) in glyph(ch).iter().enumerate() {
                for col in 0..5 {
                    if bits & (16 >> col) != 0 {
                        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.put(
                                x0 + i as i64 * 12 + col * 2 + dx,
                                y + row as i64 * 2 + dy,
                                c,
                            );
                        }
                    }
                }
            }
        }
    }
}

fn tick_label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if (1e-2..1e4).contains(&v.abs()) {
        let s = format!("{v:.2}");
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        format!("{v:.0e}")
    }
}

/// Writes a plot of `series` to `out` (PNG).
pub fn plot(
    out: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> Result<()> {
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log_y || *y > 0.0))
        .collect();
    if pts.is_empty() {
        bail!("nothing to plot for '{title}'");
    }
    let fy = |y: f64| if log_y { y.log10() } else { y };
    let (x_min, x_max) = (
        0.0f64.min(pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min)),
        pts.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max) * 1.05,
    );
    let (mut y_min, mut y_max) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(fy(p.1)), hi.max(fy(p.1)))
        });
    if log_y {
        (y_min, y_max) = (y_min.floor(), y_max.ceil().max(y_min.floor() + 1.0));
    } else {
        let pad = ((y_max - y_min) * 0.05).max(1e-12);
        (y_min, y_max) = (y_min.min(0.0), y_max + pad);
    }
    let x_max = if x_max > x_min { x_max } else { x_min + 1.0 };
    let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
    let sx = |x: f64| LEFT as f64 + (x - x_min) / (x_max - x_min) * pw;
    let sy = |y: f64| TOP as f64 + ph - (fy(y) - y_min) / (y_max - y_min) * ph;
    let mut c = Canvas {
        img: image::RgbImage::from_pixel(W, H, image::Rgb([255, 255, 255])),
    };
    let (grey, black) = ([220, 220, 220], [0, 0, 0]);
    // Grid, ticks and tick labels.
    for i in 0..=5 {
        let x = x_min + (x_max - x_min) * i as f64 / 5.0;
        c.line((sx(x), TOP as f64), (sx(x), (H - BOTTOM) as f64), grey);
        c.text(
            sx(x) as i64,
            (H - BOTTOM + 8) as i64,
            &tick_label(x),
            true,
            black,
        );
    }
    let y_ticks: Vec<f64> = if log_y {
        (y_min as i64..=y_max as i64)
            .map(|e| 10f64.powi(e as i32))
            .collect()
    } else {
        (0..=5)
            .map(|i| y_min + (y_max - y_min) * i as f64 / 5.0)
            .collect()
    };
    for y in y_ticks {
        c.line((LEFT as f64, sy(y)), ((W - RIGHT) as f64, sy(y)), grey);
        let label = tick_label(y);
        c.text(
            LEFT as i64 - 8 - label.len() as i64 * 12,
            sy(y) as i64 - 7,
            &label,
            false,
            black,
        );
    }
    c.line(
        (LEFT as f64, TOP as f64),
        (LEFT as f64, (H - BOTTOM) as f64),
        black,
    );
    c.line(
        (LEFT as f64, (H - BOTTOM) as f64),
        ((W - RIGHT) as f64, (H - BOTTOM) as f64),
        black,
    );
    // Series.
    for (i, s) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let p: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log_y || *y > 0.0))
            .collect();

        for w in p.windows(2) {
            c.line((sx(w[0].0), sy(w[0].1)), (sx(w[1].0), sy(w[1].1)), colour);
        }
        for &(x, y) in &p {
            for dx in -3..=3 {
                for dy in -3..=3 {
                    c.put(sx(x) as i64 + dx, sy(y) as i64 + dy, colour);
                }
            }
        }
        let ly = TOP as i64 + 10 + i as i64 * 24;
        for dx in 0..16 {
            for dy in 0..6 {
                c.put((W - RIGHT + 16) as i64 + dx, ly + 4 + dy, colour);
            }
        }
        c.text((W - RIGHT + 40) as i64, ly, &s.name, false, black);
    }
    c.text(
        (LEFT + (W - LEFT - RIGHT) / 2) as i64,
        6,
        title,
        true,
        black,
    );
    c.text(
        (LEFT + (W - LEFT - RIGHT) / 2) as i64,
        (H - 30) as i64,
        x_label,
        true,
        black,
    );
    c.text(8, (TOP - 20) as i64, y_label, false, black);
    save_png(&c.img, out)
}

/// Plots columns of a CSV file (as the report commands write): one series per distinct
/// value of `series_col`.
pub fn plot_csv(
    csv: &Path,
    x_col: &str,
    y_col: &str,
    series_col: &str,
    log_y: bool,
    title: &str,
    out: &Path,
) -> Result<()> {
    let text =
        std::fs::read_to_string(csv).with_context(|| format!("cannot read '{}'", csv.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("empty CSV")?.split(',').collect();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).with_context(|| {
            format!(
                "'{}' has no column '{name}'; it has {header:?}",
                csv.display()
            )
        })
    };
    let (xi, yi, si) = (col(x_col)?, col(y_col)?, col(series_col)?);
    let mut series: Vec<Series> = Vec::new();
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        let (Some(x), Some(y), Some(name)) = (cells.get(xi), cells.get(yi), cells.get(si)) else {
            continue;
        };
        let (Ok(x), Ok(y)) = (x.parse::<f64>(), y.parse::<f64>()) else {
            continue;
        };
        match series.iter_mut().find(|s| s.name == *name) {
            Some(s) => s.points.push((x, y)),
            None => series.push(Series {
                name: name.to_string(),
                points: vec![(x, y)],
            }),
        }
    }
    plot(out, title, x_col, y_col, &series, log_y)
}

/// Writes `image` as a PNG at `out` through the crash-safe writer.
pub fn save_png(image: &image::RgbImage, out: &Path) -> Result<()> {
    btf_core::io::write_atomically(out, |w| {
        image
            .write_to(w, image::ImageFormat::Png)
            .map_err(std::io::Error::other)
    })
    .with_context(|| format!("cannot write '{}'", out.display()))
}
