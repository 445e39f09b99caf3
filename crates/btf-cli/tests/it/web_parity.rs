//! The web page against the renderer, on files from disk (`web/test/parity.mjs` runs the
//! page's own `material.js` in node): the same material files through both header readers
//! give the same verdict (the fuzz corpus's material files, every crash ever found, and a
//! well-formed material edited field by field), and the bytes the page uploads for a
//! material (layers, mip chains, means, `layer_base`) are `gpu::pack_layers`'s, bit for bit,
//! in half and in f32, with every component and with a subset, with and without mip maps;
//! and the page's brush (`brush.js`) paints the default scenes' strokes into the same
//! direction texture as `brush.rs`.
//!
//! Needs Node.js, as the other web tests (`BTF_SKIP_WEB=1` skips them).

use crate::common::{root, text};
use crate::web::{node, skip};
use btf_merge::format::{MaterialFile, Subset};
use btf_render::shade::{Evaluator, Filter, Sampling};
use btf_render::testing::{Options, write_material_with};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `web/test/parity.mjs ARGS` and returns its stdout.
fn parity(node: &Path, args: &[&str]) -> String {
    let out = Command::new(node)
        .arg(root().join("web/test/parity.mjs"))
        .args(args)
        .output()
        .unwrap();
    assert!(out.status.success(), "parity.mjs {args:?}: {}", text(&out));
    String::from_utf8(out.stdout).unwrap()
}

/// A material file's safetensors header and data, split.
fn split(bytes: &[u8]) -> (Value, &[u8]) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (
        serde_json::from_slice(&bytes[8..8 + n]).unwrap(),
        &bytes[8 + n..],
    )
}

fn join(top: &Value, data: &[u8]) -> Vec<u8> {
    let json = serde_json::to_vec(top).unwrap();
    let mut out = (json.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&json);
    out.extend_from_slice(data);
    out
}

type Edit = fn(&mut Value, &mut Value);

/// Edits of a well-formed material, each a field a reader might let through: `(name, edit of
/// the btf-material header, edit of the safetensors header)`.
fn edits() -> Vec<(&'static str, Edit)> {
    vec![
        ("unchanged", |_, _| {}),
        ("colour model 0", |m, _| m["colour_model"] = json!(0)),
        ("colour model 5", |m, _| m["colour_model"] = json!(5)),
        ("cosine flag 2", |m, _| m["cosine_flag"] = json!(2)),
        ("initial angle null", |m, _| {
            m["states"][0]["brush_angle_deg"] = Value::Null
        }),
        ("dtype U32", |m, _| {
            m["states"][0]["dtypes"][0] = json!("U32")
        }),
        ("dtype F32 over F16 tensors", |m, _| {
            m["states"][0]["dtypes"][0] = json!("F32")
        }),
        ("unknown field", |m, _| m["extra"] = json!(1)),
        ("unknown state field", |m, _| {
            m["states"][1]["extra"] = json!(1)
        }),
        ("no ppmm", |m, _| {
            m.as_object_mut().unwrap().remove("ppmm");
        }),
        ("no dominant direction", |m, _| {
            m.as_object_mut().unwrap().remove("dominant_direction_deg");
        }),
        ("dominant direction null", |m, _| {
            m["dominant_direction_deg"] = Value::Null
        }),
        ("no name", |m, _| {
            m.as_object_mut().unwrap().remove("name");
        }),
        ("a huge texture", |m, _| {
            m["width"] = json!(16384);
            m["height"] = json!(16384);
        }),
        ("width 0", |m, _| m["width"] = json!(0)),
        ("no components", |m, _| {
            m["states"][0]["components"] = json!([0, 3, 2])
        }),
        ("fractional components", |m, _| {
            m["states"][0]["components"] = json!([5.5, 3, 2])
        }),
        ("state name with a slash", |m, _| {
            m["states"][0]["name"] = json!("../x")
        }),
        ("no views", |m, _| m["n_views"] = json!(0)),
        ("lookup of 9000 cells", |m, _| {
            m["lookup_resolution"] = json!(9000)
        }),
        ("symmetry constructor", |m, _| {
            m["symmetry"] = json!("constructor")
        }),
        ("no states", |m, _| m["states"] = json!([])),
        ("two initial states", |m, _| {
            m["states"][1]["kind"] = json!("initial")
        }),
        ("kind Brushed", |m, _| {
            m["states"][1]["kind"] = json!("Brushed")
        }),
        ("two channel names", |m, _| {
            m["channel_names"] = json!(["Y", "U"])
        }),
        ("version 2", |m, _| m["version"] = json!(2)),
        ("negative bytes", |m, _| m["states"][0]["bytes"] = json!(-1)),
        ("numeric provenance", |m, _| {
            m["provenance"] = json!({"tool": 1})
        }),
        ("singular values renamed", |_, t| {
            let o = t.as_object_mut().unwrap();
            let v = o.remove("initial.c1.singular_values").unwrap();
            o.insert("initial.c1.s".into(), v);
        }),
        ("no dye split", |m, _| {
            m.as_object_mut().unwrap().remove("dye");
        }),
        (
            "a stored recolour",
            |m, _| {
                m["recolour"] =
                    json!({"to": [0.1, 0.2, 0.3], "factors": [1.0, 2.0, 3.0], "masked": false})
            },
        ),
        ("a recolour without a dye split", |m, _| {
            m.as_object_mut().unwrap().remove("dye");
            m["recolour"] =
                json!({"to": [0.1, 0.2, 0.3], "factors": [1.0, 2.0, 3.0], "masked": false})
        }),
        (
            "a masked recolour without its mask",
            |m, _| {
                m["recolour"] =
                    json!({"to": [0.1, 0.2, 0.3], "factors": [1.0, 2.0, 3.0], "masked": true})
            },
        ),
        ("a negative measured dye", |m, _| {
            m["dye"]["measured_albedo"] = json!([-1.0, 0.0, 0.0])
        }),
        ("grid lights as F16", |_, t| {
            t["grid.lights"]["dtype"] = json!("F16");
            let shape = t["grid.lights"]["shape"].clone();
            t["grid.lights"]["shape"] = json!([shape[0], 4]);
        }),
    ]
}

#[test]
fn both_header_readers_give_the_same_verdict_on_every_file() {
    if skip() {
        return;
    }
    let Some(node) = node() else { return };
    let dir = tempfile::tempdir().unwrap();
    let good = write_material_with(
        dir.path(),
        "none",
        &[("along", 30.0)],
        6,
        4,
        [6, 3, 2],
        Options::default(),
    );
    let bytes = std::fs::read(&good).unwrap();
    let mut files: Vec<PathBuf> = Vec::new();
    for (i, (name, edit)) in edits().into_iter().enumerate() {
        let (mut top, data) = split(&bytes);
        let mut meta: Value =
            serde_json::from_str(top["__metadata__"]["btf-material"].as_str().unwrap()).unwrap();
        edit(&mut meta, &mut top);
        top["__metadata__"]["btf-material"] = json!(meta.to_string());
        let path = dir
            .path()
            .join(format!("{i:02}-{}.material", name.replace(' ', "-")));
        std::fs::write(&path, join(&top, data)).unwrap();
        files.push(path);
    }
    for folder in ["fuzz/corpus/material", "fuzz/regressions/material"] {
        for entry in std::fs::read_dir(root().join(folder)).unwrap() {
            files.push(entry.unwrap().path());
        }
    }
    let args: Vec<&str> = files.iter().map(|f| f.to_str().unwrap()).collect();
    let page: Vec<Value> = parity(&node, &[&["header"], &args[..]].concat())
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(page.len(), files.len());
    let mut differ = Vec::new();
    for (file, verdict) in files.iter().zip(&page) {
        let rust = MaterialFile::open(file)
            .map(|_| ())
            .map_err(|e| e.to_string());
        let ok = verdict["ok"].as_bool().unwrap();
        println!(
            "{}: Rust {}, page {}",
            file.file_name().unwrap().to_string_lossy(),
            rust.as_ref().map_or_else(|e| e.as_str(), |_| "reads it"),
            verdict["error"].as_str().unwrap_or("reads it")
        );
        if ok != rust.is_ok() {
            differ.push(file.file_name().unwrap().to_string_lossy().into_owned());
        }
    }
    assert!(differ.is_empty(), "the readers disagree on {differ:?}");
    // The edits reach both ends: the unchanged file reads, most edits are refused.
    assert!(page[0]["ok"].as_bool().unwrap());
    assert!(page.iter().filter(|v| !v["ok"].as_bool().unwrap()).count() > 20);
}

#[test]
fn the_pages_upload_is_the_renderers_bit_for_bit() {
    if skip() {
        return;
    }
    let Some(node) = node() else { return };
    let dir = tempfile::tempdir().unwrap();
    for f32 in [false, true] {
        let folder = dir.path().join(if f32 { "f32" } else { "f16" });
        std::fs::create_dir_all(&folder).unwrap();
        let options = Options {
            f32,
            ..Options::default()
        };
        let file = write_material_with(
            &folder,
            "none",
            &[("along", 30.0)],
            6,
            4,
            [6, 3, 2],
            options,
        );
        // The recolour layer rides with the mip-mapped cases (its chain is the one to check).
        for components in [[6, 3, 2], [5, 2, 1]] {
            for (filter, recolour) in [
                (Filter::Nearest, false),
                (Filter::Mipmap, false),
                (Filter::Mipmap, true),
            ] {
                let mut material = MaterialFile::open(&file)
                    .unwrap()
                    .load(&Subset {
                        states: None,
                        components: Some(components),
                        dye: recolour,
                    })
                    .unwrap();
                let sampling = Sampling {
                    filter,
                    ..Sampling::default()
                };
                let mut eval = Evaluator::with_sampling(&material, sampling);
                if recolour {
                    let dye = material.dye.take().expect("merge writes the dye split");
                    eval.set_recolour(&dye, [0.5, 2.0, 3.0], None, false);
                }
                let rust = btf_render::gpu::pack_layers(&material, &eval).unwrap();
                let out = folder.join(format!("{components:?}-{filter:?}-{recolour}"));
                let k = components.map(|k| k.to_string()).join(",");
                let levels = eval.levels.to_string();
                let mut args = vec![
                    "plan",
                    file.to_str().unwrap(),
                    &k,
                    &levels,
                    out.to_str().unwrap(),
                ];
                if recolour {
                    args.push("recolour");
                }
                parity(&node, &args);
                let read = |ext: &str| std::fs::read(out.with_extension(ext)).unwrap();
                let case = format!(
                    "{} {components:?} {filter:?} recolour {recolour}",
                    if f32 { "f32" } else { "f16" }
                );
                let plan: Value = serde_json::from_slice(&read("json")).unwrap();
                assert_eq!(plan["half"].as_bool().unwrap(), rust.half, "{case}: half");
                assert_eq!(
                    plan["layers"].as_u64().unwrap(),
                    u64::from(rust.layers),
                    "{case}"
                );
                let bases: Vec<Vec<u32>> =
                    serde_json::from_value(plan["layer_base"].clone()).unwrap();
                for (s, base) in bases.iter().enumerate() {
                    let n = base.len();
                    assert_eq!(
                        base[..],
                        rust.layer_base[s][..n],
                        "{case}: layer_base of state {s}"
                    );
                }
                assert_eq!(
                    bases[0].get(3).copied().unwrap_or(0),
                    rust.layer_base[0][3],
                    "{case}: the recolour layer"
                );
                let means: Vec<u8> = rust
                    .means
                    .iter()
                    .flatten()
                    .flat_map(|v| v.to_le_bytes())
                    .collect();
                assert!(read("means.bin") == means, "{case}: layer means");
                assert!(
                    read("textures.bin") == rust.texture_bytes,
                    "{case}: eigen-textures"
                );
                assert!(
                    read("abrdfs.bin") == rust.abrdf_bytes,
                    "{case}: eigen-ABRDFs"
                );
            }
        }
    }
}

/// The page's brush against `brush.rs`: the strokes of every default scene, painted in order,
/// give the same texels (the page computes in f64 what Rust does in f32: within 1e-4).
#[test]
fn the_page_brushes_the_default_scenes_as_the_renderer_does() {
    if skip() {
        return;
    }
    let Some(node) = node() else { return };
    let dir = tempfile::tempdir().unwrap();
    for name in ["velvet-cushion", "velvet-sphere", "velvet-strokes"] {
        let scene = btf_render::scene::Scene::load(
            &root().join("configs/scenes").join(format!("{name}.toml")),
        )
        .unwrap();
        let [w, h] = scene.scene.direction_resolution;
        let strokes = dir.path().join(format!("{name}.json"));
        std::fs::write(&strokes, serde_json::to_vec(&scene.scene.strokes).unwrap()).unwrap();
        let out = dir.path().join(format!("{name}.bin"));
        parity(
            &node,
            &[
                "brush",
                &w.to_string(),
                &h.to_string(),
                strokes.to_str().unwrap(),
                out.to_str().unwrap(),
            ],
        );
        let page: Vec<f32> = std::fs::read(&out)
            .unwrap()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        let mut rust = btf_render::brush::DirectionTexture::new(w, h);
        for s in &scene.scene.strokes {
            rust.paint(s);
        }
        let rust: Vec<f32> = rust.texels.iter().flatten().copied().collect();
        assert_eq!(page.len(), rust.len(), "{name}");
        let worst = page
            .iter()
            .zip(&rust)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1e-4, "{name}: largest difference {worst}");
        assert!(
            rust.chunks_exact(4).any(|t| t[2] == 1.0),
            "{name}: something painted"
        );
    }
}
