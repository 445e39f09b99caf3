//! A stage's input is its key: every leaf field of the default config (with every default
//! written out, `[build]` included) is changed in turn on a small build, and
//!
//! - every output of the rebuilt folder equals, byte for byte, a clean build of the changed
//!   config in the same place (a stage that said "up to date" kept an output the change
//!   would not have left alone: a field missing from its key);
//! - every stage that reran while every stage it reads stayed up to date changed an output
//!   or a printed figure (a field in its key that reaches nothing of it). A stage downstream
//!   of a rerun reruns even where its input came out the same: keys chain (the key of an
//!   upstream stage, not its output's content, is a downstream key's input), so there is no
//!   early cut-off yet.
//!
//! The gate walks the fields that always matter (the description, and one field per stage
//! kind) and a seeded sample of the others; `BTF_FIELD_WALK=all` walks every field (57 of
//! them, 28 minutes on 2 cores), `BTF_FIELD_WALK=a.b,c` the fields named.

use crate::common::{btf, root, text};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The fields the gate always walks: the description (the merge's header and the report
/// carry it) and one field per stage kind.
const ALWAYS: [&str; 5] = [
    "description",
    "synthetic.states[1].lean_deg",
    "build.interpolation",
    "build.components[0]",
    "build.preview_light",
];

/// How many further fields the gate walks, chosen by a seed from the rest.
const SAMPLED: usize = 1;

#[test]
fn every_field_reruns_exactly_the_stages_it_reaches() {
    // `all`, or a comma-separated list of fields (`synthetic.capture.sensor.seed,name`).
    let asked = std::env::var("BTF_FIELD_WALK").unwrap_or_default();
    let all = asked == "all";
    let listed: Vec<&str> = asked.split(',').filter(|f| !f.is_empty() && !all).collect();
    let base = base_config();
    let leaves = leaves(&base);
    let walks = |path: &str| match listed.is_empty() {
        true => all || ALWAYS.contains(&path),
        false => listed.contains(&path),
    };
    let mut chosen: Vec<&(String, toml::Value)> =
        leaves.iter().filter(|(path, _)| walks(path)).collect();
    let expected = if listed.is_empty() {
        ALWAYS.len()
    } else {
        listed.len()
    };
    assert!(
        all || chosen.len() == expected,
        "the config has no field among those asked for: {:?}",
        if listed.is_empty() {
            &ALWAYS[..]
        } else {
            &listed[..]
        }
    );
    if !all && listed.is_empty() {
        // A seeded sample of the rest (a different one each day would be flaky to debug).
        let rest: Vec<_> = leaves
            .iter()
            .filter(|(p, _)| !ALWAYS.contains(&p.as_str()))
            .collect();
        let mut state = 0x2026_1224u64;
        for _ in 0..SAMPLED {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            chosen.push(rest[(state >> 33) as usize % rest.len()]);
        }
    }
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("field-walk-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("out");
    let saved = dir.join("base");
    let config = dir.join("velvet.toml");
    std::fs::write(&config, toml::to_string(&base).unwrap()).unwrap();
    build(&config, &out);
    copy_tree(&out, &saved);
    let base_outputs = outputs(&out);
    let base_records = records(&saved);
    let mut failures = Vec::new();
    let mut walked = 0;
    for (path, value) in chosen {
        let Some(changed) = changed_value(path, value) else {
            continue;
        };
        walked += 1;
        let mut edited = base.clone();
        set(&mut edited, path, changed.clone());
        std::fs::write(&config, toml::to_string(&edited).unwrap()).unwrap();
        // The base folder rebuilt with the change, then a clean build of it in the same
        // place (outputs name their folder: stores their manifest, scenes their material).
        std::fs::remove_dir_all(&out).unwrap();
        copy_tree(&saved, &out);
        let ran = build(&config, &out);
        let rebuilt = outputs(&out);
        let rebuilt_records = records(&out);
        std::fs::remove_dir_all(&out).unwrap();
        build(&config, &out);
        let clean = outputs(&out);
        // Files of the clean build that the rebuilt folder lacks or holds otherwise. (Files
        // only the rebuilt folder holds are what a renamed material or state left behind:
        // no stage of the changed config reads them.)
        let stale: Vec<&String> = clean
            .iter()
            .filter(|(f, h)| rebuilt.get(*f) != Some(h))
            .map(|(f, _)| f)
            .collect();
        if !stale.is_empty() {
            failures.push(format!(
                "{path} = {changed}: ran {ran:?}, but these outputs differ from a clean build: {stale:?}"
            ));
        }
        for id in ran.iter().filter(|id| !reads_a_stage_that_ran(id, &ran)) {
            // A synthesis's outputs are its state's whole capture folder (its record names
            // the manifest, which says the capture is complete).
            let capture = id
                .strip_prefix("synth.")
                .map(|state| format!("capture/{state}/"));
            let outputs_changed = rebuilt_records
                .get(id)
                .map(|(files, _)| files)
                .into_iter()
                .flatten()
                .any(|f| base_outputs.get(f) != rebuilt.get(f))
                || capture.is_some_and(|dir| {
                    let of = |m: &BTreeMap<String, u64>| -> Vec<(String, u64)> {
                        m.iter()
                            .filter(|(f, _)| f.starts_with(&dir))
                            .map(|(f, h)| (f.clone(), *h))
                            .collect()
                    };
                    of(&base_outputs) != of(&rebuilt)
                });
            let figures_changed =
                base_records.get(id).map(|(_, b)| b) != rebuilt_records.get(id).map(|(_, b)| b);
            if !outputs_changed && !figures_changed {
                failures.push(format!(
                    "{path} = {changed}: stage {id} reran, but neither its outputs nor its figures changed"
                ));
            }
        }
        eprintln!("field walk: {path} = {changed}: ran {ran:?}");
    }
    assert!(
        walked >= if all { 40 } else { expected },
        "walked only {walked} fields"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Whether stage `id` reads the output of a stage in `ran` (its rerun is then explained by
/// that stage's, whatever its own output: keys chain, so a stage downstream of a rerun
/// reruns even where its input came out the same).
fn reads_a_stage_that_ran(id: &str, ran: &[String]) -> bool {
    let (kind, name) = id.split_once('.').unwrap_or((id, ""));
    let state = name.split_once(".rows-").map_or(name, |(n, _)| n);
    ran.iter().any(|r| {
        let (k, n) = r.split_once('.').unwrap_or((r.as_str(), ""));
        let n = n.split_once(".rows-").map_or(n, |(s, _)| s);
        match kind {
            "resample" => k == "synth" && n == state,
            "compress" => k == "resample" && n == state,
            "merge" => k == "compress",
            "preview" => k == "merge",
            "sweep" => k == "resample",
            _ => false,
        }
    })
}

/// The default config at 16 x 16 texels from one turntable step, with every default
/// written out (the synthesis's and `[build]`'s), so that the walk reaches every field a
/// stage could read.
fn base_config() -> toml::Table {
    let text = std::fs::read_to_string(root().join("configs/materials/velvet-default.toml"))
        .unwrap()
        .replace("resolution = [64, 64]", "resolution = [16, 16]")
        .replace("turntable_steps = 4", "turntable_steps = 1");
    let path = Path::new("velvet-default.toml");
    let parsed = btf_synth::MaterialConfig::parse(&text, path).unwrap();
    let mut table: toml::Table = toml::to_string(&parsed).unwrap().parse().unwrap();
    let mut build: toml::Table = toml::to_string(&btf_build::BuildSettings::default())
        .unwrap()
        .parse()
        .unwrap();
    let given: toml::Table = text.parse().unwrap();
    if let Some(toml::Value::Table(b)) = given.get("build") {
        build.extend(b.clone());
    }
    table.insert("build".into(), toml::Value::Table(build));
    table
}

/// Every leaf of `table` with its path (`a.b[2].c`); an array of numbers is walked at its
/// first element, an empty array not at all.
fn leaves(table: &toml::Table) -> Vec<(String, toml::Value)> {
    fn walk(prefix: &str, v: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&p, v, out);
                }
            }
            toml::Value::Array(a) if a.iter().all(|x| x.is_table()) => {
                for (i, x) in a.iter().enumerate() {
                    walk(&format!("{prefix}[{i}]"), x, out);
                }
            }
            toml::Value::Array(a) => {
                if let Some(first) = a.first() {
                    out.push((format!("{prefix}[0]"), first.clone()));
                }
            }
            leaf => out.push((prefix.to_owned(), leaf.clone())),
        }
    }
    let mut out = Vec::new();
    walk("", &toml::Value::Table(table.clone()), &mut out);
    out
}

/// A valid other value for the field at `path`, or `None` for a field with no other valid
/// value (the one angular grid, the one built-in device, a state's kind).
fn changed_value(path: &str, value: &toml::Value) -> Option<toml::Value> {
    let field = path.rsplit('.').next().unwrap_or(path);
    let s = |t: &str| Some(toml::Value::String(t.into()));
    match (field, value) {
        ("kind" | "grid" | "device" | "quantity", _) => None,
        ("name", toml::Value::String(n)) => s(&format!("{n}-walked")),
        ("description", _) => s("A description edited by the field walk."),
        ("symmetry", _) => s("perpendicular-reversal"),
        ("pixel_type", _) => s("float"),
        ("compression", _) => s("piz"),
        ("method", _) => s("exact"),
        ("interpolation", _) => s("separable"),
        ("reciprocity", _) => s("off"),
        ("prior", _) => s("none"),
        ("selection", _) => s("fixed"),
        ("footprint", _) => s("point"),
        ("preview_view", _) => s("40,10"),
        ("preview_light", _) => s("55,170"),
        (_, toml::Value::Integer(n)) => Some(toml::Value::Integer(n + 1)),
        (_, toml::Value::Float(x)) if *x == 0.0 => Some(toml::Value::Float(0.05)),
        (_, toml::Value::Float(x)) => Some(toml::Value::Float(x * 0.9)),
        (_, toml::Value::Boolean(b)) => Some(toml::Value::Boolean(!b)),
        _ => None,
    }
}

/// Sets the leaf at `path` (as [`leaves`] names it).
fn set(table: &mut toml::Table, path: &str, value: toml::Value) {
    let mut parts: Vec<(String, Option<usize>)> = path
        .split('.')
        .map(|p| match p.split_once('[') {
            Some((k, i)) => (k.to_owned(), i.trim_end_matches(']').parse().ok()),
            None => (p.to_owned(), None),
        })
        .collect();
    let (last, last_index) = parts.pop().unwrap();
    let mut t = table;
    for (k, i) in parts {
        let v = t.get_mut(&k).unwrap();
        t = match i {
            Some(i) => v.as_array_mut().unwrap()[i].as_table_mut().unwrap(),
            None => v.as_table_mut().unwrap(),
        };
    }
    match last_index {
        Some(i) => t.get_mut(&last).unwrap().as_array_mut().unwrap()[i] = value,
        None => {
            t.insert(last, value);
        }
    }
}

/// Runs `btf build CONFIG --out OUT` and returns the stages that ran.
fn build(config: &Path, out: &Path) -> Vec<String> {
    let o = btf(&[
        "build",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    t.lines()
        .find_map(|l| l.strip_prefix("ran ").and_then(|r| r.split_once(": ")))
        .map(|(_, ids)| ids.split(", ").map(str::to_owned).collect())
        .unwrap_or_default()
}

/// Every file a stage wrote under `out`, by relative path, with its content's hash: not the
/// records, logs and report (their times differ from run to run), nor the files the build
/// writes itself (scenes, the studio map, the stages' inputs).
fn outputs(out: &Path) -> BTreeMap<String, u64> {
    let mut files = BTreeMap::new();
    let mut stack = vec![out.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            let rel = p.strip_prefix(out).unwrap().to_string_lossy().into_owned();
            let top = rel.split('/').next().unwrap_or("");
            if [".build", "logs", "scenes"].contains(&top) || rel.starts_with("report") {
                continue;
            }
            if p.is_dir() {
                stack.push(p);
            } else {
                files.insert(rel, fnv(&std::fs::read(&p).unwrap()));
            }
        }
    }
    files
}

/// Each stage's record: its outputs (relative to `out`) and its printed figures without the
/// ones that measure the run (times, memory, threads).
fn records(out: &Path) -> BTreeMap<String, (Vec<String>, BTreeMap<String, String>)> {
    let mut map = BTreeMap::new();
    for e in std::fs::read_dir(out.join(".build")).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(id) = name.strip_suffix(".toml") else {
            continue;
        };
        let t: toml::Table = std::fs::read_to_string(e.path()).unwrap().parse().unwrap();
        let files = t
            .get("outputs")
            .and_then(|o| o.as_array())
            .into_iter()
            .flatten()
            .filter_map(|o| o.as_array()?.first()?.as_str().map(PathBuf::from))
            .filter_map(|p| Some(p.strip_prefix(out).ok()?.to_string_lossy().into_owned()))
            .collect();
        let measured = [
            "second", "usage_", "rss", "_mb", "per_s", "threads", "jobs", "_mib",
        ];
        let figures = t
            .get("bench")
            .and_then(|b| b.as_table())
            .into_iter()
            .flatten()
            .filter(|(k, _)| !measured.iter().any(|m| k.contains(m)))
            .map(|(k, v)| (k.clone(), v.to_string()))
            .collect();
        map.insert(id.to_owned(), (files, figures));
    }
    map
}

/// Copies the folder `from` to `to` (which must not exist).
fn copy_tree(from: &Path, to: &Path) {
    let ok = std::process::Command::new("cp")
        .args(["-a", from.to_str().unwrap(), to.to_str().unwrap()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "cp -a {} {}", from.display(), to.display());
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}
