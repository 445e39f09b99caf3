//! `cargo xtask bench recolour`: the default red material recoloured to navy, olive and
//! cream, against the same pile re-dyed and built with the same settings.

use super::common::*;
use crate::run::*;
use std::path::Path;

/// The re-dyes: name and the fibres' mean albedo (linear RGB, the simulator's parameter).
pub(crate) const TARGETS: [(&str, &str); 3] = [
    ("navy", "0.04,0.06,0.30"),
    ("olive", "0.25,0.25,0.04"),
    ("cream", "0.85,0.75,0.55"),
];

/// The one `.material` file in `dir`.
fn material_in(dir: &Path) -> Result<String, String> {
    std::fs::read_dir(dir)
        .map_err(|e| format!("{}: {e}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "material"))
        .map(|p| p.display().to_string())
        .ok_or_else(|| format!("no material in {}", dir.display()))
}

pub(crate) fn bench_recolour() -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/bench-recolour");
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let s = |p: &Path| p.display().to_string();
    let build = |config: &Path, out: &Path| -> Result<(), String> {
        println!("== building {} (cached across runs)", config.display());
        btf_output(&["build".into(), s(config), "--out".into(), s(out)]).map(|_| ())
    };
    let red_dir = dir.join("red");
    build(
        &root().join("configs/materials/velvet-default.toml"),
        &red_dir,
    )?;
    let red = material_in(&red_dir)?;
    let mut rows = Vec::new();
    let mut ring_rows = Vec::new();
    let mut render_rows = Vec::new();
    let mut worst = 0.0f64;
    for (name, albedo) in TARGETS {
        let config = dir.join(format!("{name}.toml"));
        btf_output(&[
            "redye".into(),
            s(&root().join("configs/materials/velvet-default.toml")),
            "--fibre-albedo".into(),
            albedo.into(),
            "--out".into(),
            s(&config),
        ])?;
        let out = dir.join(name);
        build(&config, &out)?;
        let images = dir.join(format!("{name}.png"));
        println!("== {name}: recolour-check");
        let text = btf_output(&[
            "recolour-check".into(),
            red.clone(),
            material_in(&out)?,
            "--captures".into(),
            s(&out.join("capture")),
            "--scene".into(),
            s(&red_dir.join("scenes/render-cushion.toml")),
            "--images".into(),
            s(&images),
        ])?;
        print!("{text}");
        let f = bench_fields(&text);
        let get = |k: &str| field(&f, k);
        worst = worst.max(get("worst_ratio").parse().unwrap_or(f64::INFINITY));
        render_rows.push(vec![
            name.to_string(),
            get("render_recoloured"),
            get("render_red"),
        ]);
        for state in ["upright", "along", "against"] {
            let g = |what: &str| get(&format!("{state}_{what}"));
            rows.push(vec![
                name.to_string(),
                get("target"),
                state.to_string(),
                g("recoloured"),
                g("redyed"),
                g("ratio"),
                g("naive"),
                g("km"),
                g("vs_material"),
            ]);
            for (what, label) in [
                ("rings_recoloured", "recoloured"),
                ("rings_redyed", "re-dyed"),
                ("rings_naive", "naive"),
            ] {
                let mut row = vec![name.to_string(), state.to_string(), label.to_string()];
                row.extend(
                    g(what)
                        .split(',')
                        .filter_map(|r| r.split_once(':'))
                        .map(|(_, e)| e.to_owned()),
                );
                ring_rows.push(row);
            }
        }
    }
    let table = write_named_table(
        &dir,
        "report",
        &[
            "target",
            "dye albedo",
            "state",
            "recoloured",
            "re-dyed",
            "ratio",
            "naive",
            "Kubelka-Munk",
            "vs re-dyed material",
        ],
        &rows,
    )?;
    let rings = write_named_table(
        &dir,
        "rings",
        &[
            "target", "state", "material", "0", "11", "24", "30", "38", "45", "52", "60", "68",
            "75",
        ],
        &ring_rows,
    )?;
    let renders = write_named_table(
        &dir,
        "renders",
        &["target", "recoloured render", "red render (not recoloured)"],
        &render_rows,
    )?;
    println!("\nrelative RMSE against the re-dyed capture's truth (area), 512 texels:\n{table}");
    println!("the cushion rendered, against the re-dyed material's render:\n{renders}");
    println!("per view ring (theta in degrees):\n{rings}");
    println!(
        "worst ratio recoloured / re-dyed: {worst:.2} (aim <= 1.5); images {}/{{navy,olive,cream}}.png",
        dir.display()
    );
    Ok(())
}
