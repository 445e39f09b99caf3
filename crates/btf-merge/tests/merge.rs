//! Merging DFMF states: exact decodes, mismatches named, subsets that read less.

use btf_core::AngularGrid;
use btf_core::dfmf::{Channel, Dfmf, Scalar};
use btf_merge::format::{self, MaterialFile};
use btf_merge::merge::{self, MergeError, StateInput};
use btf_merge::{MaterialDescription, Subset};
use std::path::{Path, PathBuf};

/// A small grid (rings at 0, 30, 60 deg) keeps the tables small and the test fast.
fn grid() -> Vec<[f32; 2]> {
    let g = AngularGrid::from_rings(
        "test",
        &[
            btf_core::grid::Ring::new(0.0, 1, 0.0),
            btf_core::grid::Ring::new(30.0, 6, 0.0),
            btf_core::grid::Ring::new(60.0, 12, 15.0),
        ],
    )
    .unwrap();
    g.directions()
        .iter()
        .map(|d| [d.theta_rad as f32, d.phi_rad as f32])
        .collect()
}

/// A deterministic value that is exactly a half float, in about [-2, 2].
fn value(seed: u64, i: usize) -> f32 {
    let h =
        (seed ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    let x = ((h >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0;
    half::f16::from_f32(x).to_f32()
}

fn dfmf(seed: u64, width: u32, height: u32, k: [usize; 3]) -> Dfmf {
    let views = grid();
    let lights = grid();
    let rows = views.len() * lights.len();
    let cols = (width * height) as usize;
    let channels = k
        .iter()
        .enumerate()
        .map(|(c, &k)| Channel {
            k,
            rows,
            cols,
            s: (0..k).map(|i| 10.0 / (1 + i) as f32).collect(),
            u: (0..rows * k).map(|i| value(seed + c as u64, i)).collect(),
            sxv: (0..cols * k)
                .map(|i| value(seed + 100 + c as u64, i))
                .collect(),
        })
        .collect();
    Dfmf::model11("test", 0.8, (views, lights), (width, height), channels)
}

fn write_dfmf(dir: &Path, name: &str, d: &Dfmf) -> PathBuf {
    let path = dir.join(format!("{name}.btf"));
    let mut bytes = Vec::new();
    d.write(&mut bytes, Scalar::F16).unwrap();
    std::fs::write(&path, bytes).unwrap();
    path
}

const DESCRIPTION: &str = r#"
name = "test-velvet"
dominant_direction_deg = 0.0
[[states]]
name = "upright"
kind = "initial"
[[states]]
name = "along"
kind = "brushed"
brush_angle_deg = 0.0
[[states]]
name = "against"
kind = "brushed"
brush_angle_deg = 180.0
"#;

fn description(text: &str) -> MaterialDescription {
    MaterialDescription::parse(text, Path::new("test.toml")).unwrap()
}

/// Writes three states (K differs per state, and 50 and 6 are not multiples of 4) and merges.
fn merged(dir: &Path) -> (PathBuf, Vec<StateInput>) {
    let ks = [[50, 8, 8], [12, 6, 5], [1, 4, 3]];
    let inputs: Vec<StateInput> = ["upright", "along", "against"]
        .iter()
        .zip(ks)
        .enumerate()
        .map(|(i, (name, k))| {
            let d = dfmf(7 * i as u64 + 1, 5, 3, k);
            let path = write_dfmf(dir, name, &d);
            // Read back, as merge would: what the file holds is the reference.
            let dfmf = merge::read_dfmf(&path).unwrap();
            StateInput { path, dfmf }
        })
        .collect();
    let (header, tensors) = merge::merge(&description(DESCRIPTION), &inputs).unwrap();
    let out = dir.join("test.material");
    format::write(&out, &header, &tensors).unwrap();
    (out, inputs)
}

#[test]
fn every_state_decodes_exactly_as_its_dfmf_file() {
    let dir = tempfile::tempdir().unwrap();
    let (out, inputs) = merged(dir.path());
    let mut file = MaterialFile::open(&out).unwrap();
    let m = file.load(&Subset::default()).unwrap();
    assert_eq!(m.states.len(), 3);
    for input in &inputs {
        let name = input.path.file_stem().unwrap().to_str().unwrap();
        let state = m.state(name).unwrap();
        let d = &input.dfmf;
        for view in 0..d.views.len() {
            for light in 0..d.lights.len() {
                for texel in 0..(d.width * d.height) as usize {
                    // Bit for bit: the same f16 values summed in the same order.
                    assert_eq!(
                        m.decode_rgb(state, view, light, texel),
                        d.decode_rgb(view, light, texel),
                        "{name} {view} {light} {texel}"
                    );
                }
            }
        }
        for (c, ch) in state.channels.iter().enumerate() {
            assert_eq!(ch.k, d.channels[c].k);
            assert_eq!(ch.singular_values, d.channels[c].s);
            assert_eq!(ch.dtype, safetensors::Dtype::F16);
        }
    }
    assert_eq!(m.views, inputs[0].dfmf.views);
    // The lookup table holds valid barycentric coordinates of its grid.
    assert!(
        m.view_lookup
            .indices
            .iter()
            .all(|&i| (i as usize) < m.views.len())
    );
    for cell in m.view_lookup.weights.chunks_exact(4) {
        let sum: f32 = cell[..3].iter().sum();
        assert!(cell.iter().all(|w| (0.0..=1.0).contains(w)) && sum <= 1.0 + 1e-5);
    }
}

#[test]
fn subsets_read_less_and_decode_the_same_for_the_parts_kept() {
    let dir = tempfile::tempdir().unwrap();
    let (out, inputs) = merged(dir.path());
    let mut full = MaterialFile::open(&out).unwrap();
    let all = full.load(&Subset::default()).unwrap();
    let full_read = full.bytes_read();
    assert!(full_read <= std::fs::metadata(&out).unwrap().len());

    let mut part = MaterialFile::open(&out).unwrap();
    let header_read = part.bytes_read();
    let subset = Subset {
        states: Some(vec!["against".into()]),
        components: Some([6, 2, 8]),
        dye: false,
    };
    let some = part.load(&subset).unwrap();
    let part_read = part.bytes_read() - header_read;
    // Initial state first, then the requested one; "along" never read.
    let names: Vec<&str> = some.states.iter().map(|s| s.header.name.as_str()).collect();
    assert_eq!(names, ["upright", "against"]);

    // Exactly the layers needed: ceil(k / 4) per channel, plus singular values and tables.
    let texels = 15;
    let rows = some.views.len() * some.lights.len();
    let layer_bytes = |layers: usize| (layers * (texels + rows) * 4 * 2) as u64;
    let expected_states: u64 = [[6usize, 2, 8], [1, 2, 3]]
        .iter()
        .map(|ks| {
            ks.iter()
                .map(|&k| layer_bytes(k.div_ceil(4)) + 4 * k as u64)
                .sum::<u64>()
        })
        .sum();
    let tables = (some.views.len() + some.lights.len()) as u64 * 8 + 2 * 256 * 256 * 4 * 8;
    assert_eq!(part_read, expected_states + tables);
    // Of the factor bytes, under a third were read: 8 of 27 layers (tables are always read).
    let factors_full = full_read - header_read - tables;
    assert!(
        expected_states * 3 < factors_full,
        "{expected_states} of {factors_full}"
    );

    // The kept parts decode as the DFMF file truncated to the same components.
    for (loaded, input) in some.states.iter().zip([&inputs[0], &inputs[2]]) {
        let mut truncated = input.dfmf.clone();
        for (c, ch) in truncated.channels.iter_mut().enumerate() {
            let k = subset.components.unwrap()[c].min(ch.k);
            ch.u =
                ch.u.chunks_exact(ch.k)
                    .flat_map(|r| r[..k].to_vec())
                    .collect();
            ch.sxv = ch
                .sxv
                .chunks_exact(ch.k)
                .flat_map(|r| r[..k].to_vec())
                .collect();
            ch.s.truncate(k);
            ch.k = k;
            // Lanes past k in the last layer are zero, so a shader may sum whole layers.
            let l = &loaded.channels[c];
            assert_eq!(l.k, k);
            for t in 0..texels {
                for j in k..4 * l.layers {
                    assert_eq!(l.value(&l.textures, texels, t, j), 0.0);
                }
            }
        }
        for view in 0..input.dfmf.views.len() {
            for light in 0..input.dfmf.lights.len() {
                for texel in 0..texels {
                    assert_eq!(
                        some.decode_rgb(loaded, view, light, texel),
                        truncated.decode_rgb(view, light, texel)
                    );
                }
            }
        }
    }
    // And the full load agrees with the partial one where both hold the same components.
    assert_eq!(all.state("upright").unwrap().header, some.states[0].header);

    let e = MaterialFile::open(&out)
        .unwrap()
        .load(&Subset {
            states: Some(vec!["sideways".into()]),
            components: None,
            dye: false,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("sideways") && e.contains("test.material"), "{e}");
}

fn merge_err(inputs: &[StateInput], text: &str) -> String {
    match merge::merge(&description(text), inputs) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("merged"),
    }
}

#[test]
fn mismatched_states_name_both_files_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let good = dfmf(1, 5, 3, [4, 2, 2]);
    let input = |name: &str, d: Dfmf| StateInput {
        path: write_dfmf(dir.path(), name, &d),
        dfmf: d,
    };
    let mut lights = good.clone();
    lights.lights[3][1] += 0.01;
    let mut model = good.clone();
    model.colour_model = 0;
    let mut ppmm = good.clone();
    ppmm.meta.ppmm = 1.6;
    for (bad, field) in [
        (dfmf(2, 4, 3, [4, 2, 2]), "resolution"),
        (lights, "lights[3]"),
        (model, "colour model"),
        (ppmm, "ppmm"),
    ] {
        let inputs = [
            input("upright", good.clone()),
            input("along", bad),
            input("against", good.clone()),
        ];
        let e = merge_err(&inputs, DESCRIPTION);
        assert!(
            e.contains("upright.btf") && e.contains("along.btf") && e.contains(field),
            "{field}: {e}"
        );
    }
}

#[test]
fn a_state_captured_rotated_is_refused_with_the_angle() {
    let dir = tempfile::tempdir().unwrap();
    let d = dfmf(1, 5, 3, [4, 2, 2]);
    let inputs: Vec<StateInput> = ["upright", "along", "against"]
        .iter()
        .map(|n| StateInput {
            path: write_dfmf(dir.path(), n, &d),
            dfmf: d.clone(),
        })
        .collect();
    let text = DESCRIPTION.replace(
        "brush_angle_deg = 180.0",
        "brush_angle_deg = 180.0\nnap_direction_deg = 372.0",
    );
    let e = merge_err(&inputs, &text);
    assert!(
        e.contains("against.btf") && e.contains("nap_direction_deg") && e.contains("12.0 deg"),
        "{e}"
    );
    // Within half a degree it is the same direction.
    let text = DESCRIPTION.replace(
        "brush_angle_deg = 180.0",
        "brush_angle_deg = 180.0\nnap_direction_deg = 359.8",
    );
    assert!(merge::merge(&description(&text), &inputs).is_ok());
}

#[test]
fn a_single_dfmf_file_becomes_a_one_state_material() {
    let dir = tempfile::tempdir().unwrap();
    let d = dfmf(3, 5, 3, [8, 4, 4]);
    let path = write_dfmf(dir.path(), "ubo", &d);
    let (header, tensors) = merge::single_state(
        "ubo",
        StateInput {
            path,
            dfmf: d.clone(),
        },
    )
    .unwrap();
    let out = dir.path().join("ubo.material");
    format::write(&out, &header, &tensors).unwrap();
    let m = MaterialFile::open(&out)
        .unwrap()
        .load(&Subset::default())
        .unwrap();
    assert_eq!(m.states.len(), 1);
    assert_eq!(m.header.dominant_direction_deg, None);
    assert_eq!(m.decode_rgb(&m.states[0], 3, 5, 7), d.decode_rgb(3, 5, 7));
    // No brushed state: every stroke keeps the initial one.
    assert_eq!(m.header.select_state(1.0, 0.0).0, "initial");
}

#[test]
fn values_that_are_not_half_floats_are_kept_in_f32() {
    let dir = tempfile::tempdir().unwrap();
    let mut d = dfmf(3, 5, 3, [4, 4, 4]);
    d.channels[0].sxv[5] = 1.0e-3 + 1.0e-9; // not a half float
    d.channels[1].u[2] = 1.0e6; // beyond half range
    let (header, tensors) = merge::single_state(
        "f32",
        StateInput {
            path: dir.path().join("f32.btf"),
            dfmf: d.clone(),
        },
    )
    .unwrap();
    assert_eq!(header.states[0].dtypes, ["F32", "F32", "F16"]);
    let out = dir.path().join("f32.material");
    format::write(&out, &header, &tensors).unwrap();
    let m = MaterialFile::open(&out)
        .unwrap()
        .load(&Subset::default())
        .unwrap();
    for texel in 0..15 {
        assert_eq!(
            m.decode_rgb(&m.states[0], 0, 2, texel),
            d.decode_rgb(0, 2, texel)
        );
    }
}

#[test]
fn corrupt_material_files_are_named_errors_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let (out, _) = merged(dir.path());
    let bytes = std::fs::read(&out).unwrap();
    let bad = dir.path().join("bad.material");
    // Every prefix length class and a few byte flips in the header and the data.
    let mut cases: Vec<Vec<u8>> = [0, 4, 8, 9, 100, bytes.len() / 2, bytes.len() - 1]
        .iter()
        .map(|&n| bytes[..n].to_vec())
        .collect();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    for at in [0, 3, 7, 8, 9, 20, n / 2, n + 7] {
        let mut b = bytes.clone();
        b[at] ^= 0x5a;
        cases.push(b);
    }
    let mut huge = bytes.clone();
    huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    cases.push(huge);
    // A NaN in the data: the F16 bit pattern 0x7e00 at the first texture value.
    let metadata: safetensors::tensor::Metadata = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let at = 8 + n + metadata.info("along.c0.textures").unwrap().data_offsets.0;
    let mut nan = bytes.clone();
    nan[at..at + 2].copy_from_slice(&0x7e00u16.to_le_bytes());
    std::fs::write(&bad, &nan).unwrap();
    let e = MaterialFile::open(&bad)
        .unwrap()
        .load(&Subset::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("along.c0.textures") && e.contains("not finite"),
        "{e}"
    );
    for (i, case) in cases.into_iter().enumerate() {
        std::fs::write(&bad, &case).unwrap();
        let result = MaterialFile::open(&bad).and_then(|mut f| f.load(&Subset::default()));
        if let Err(e) = result {
            let e = e.to_string();
            assert!(e.contains("bad.material"), "case {i}: {e}");
        }
    }
}

#[test]
fn non_finite_factors_are_refused_by_merge() {
    let mut d = dfmf(3, 5, 3, [4, 4, 4]);
    d.channels[2].u[9] = f32::NAN;
    let e = merge::single_state(
        "nan",
        StateInput {
            path: PathBuf::from("nan.btf"),
            dfmf: d,
        },
    )
    .map(|_| ())
    .unwrap_err();
    assert!(matches!(e, MergeError::State { .. }), "{e}");
    assert!(
        e.to_string().contains("nan.btf") && e.to_string().contains("channel 2"),
        "{e}"
    );
}

#[test]
fn hostile_dye_tensors_and_recolours_are_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (out, _) = merged(dir.path());
    let mut file = MaterialFile::open(&out).unwrap();
    let header = file.header().clone();
    assert!(header.dye.is_some(), "merge writes the dye split");
    let tensors = file.read_tensors().unwrap();
    let rewrite = |name: &str, h: &btf_merge::Header, t: &std::collections::BTreeMap<_, _>| {
        let path = dir.path().join(name);
        format::write(&path, h, t).unwrap();
        path
    };
    let open_err = |path: &Path| MaterialFile::open(path).unwrap_err().to_string();
    let load_err = |path: &Path| {
        MaterialFile::open(path)
            .unwrap()
            .load(&Subset {
                dye: true,
                ..Subset::default()
            })
            .unwrap_err()
            .to_string()
    };
    // A dye header without its tensors.
    let mut t = tensors.clone();
    t.remove("dye.chroma");
    let e = open_err(&rewrite("no-chroma.material", &header, &t));
    assert!(e.contains("dye.chroma") && e.contains("missing"), "{e}");
    // NaN in the dye's chroma.
    let mut t = tensors.clone();
    let chroma = t.get_mut("dye.chroma").unwrap();
    chroma.data[..4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = load_err(&rewrite("nan.material", &header, &t));
    assert!(e.contains("dye") && e.contains("not finite"), "{e}");
    // A recolour without a dye split, a negative factor, a mask that is not there, a mask
    // weight out of range.
    let recolour = btf_merge::format::RecolourHeader {
        to: [0.1, 0.2, 0.3],
        factors: [1.0, 2.0, 3.0],
        masked: false,
    };
    let mut h = header.clone();
    h.dye = None;
    h.recolour = Some(recolour.clone());
    let e = open_err(&rewrite("no-dye.material", &h, &tensors));
    assert!(e.contains("recolour") && e.contains("dye"), "{e}");
    let mut h = header.clone();
    h.recolour = Some(btf_merge::format::RecolourHeader {
        factors: [1.0, -2.0, 3.0],
        ..recolour.clone()
    });
    let e = open_err(&rewrite("negative.material", &h, &tensors));
    assert!(e.contains("non-negative"), "{e}");
    let mut h = header.clone();
    h.recolour = Some(btf_merge::format::RecolourHeader {
        masked: true,
        ..recolour
    });
    let e = open_err(&rewrite("no-mask.material", &h, &tensors));
    assert!(e.contains("recolour.mask"), "{e}");
    let mut t = tensors.clone();
    let (w, ht) = (header.width as usize, header.height as usize);
    t.insert(
        "recolour.mask".into(),
        format::Tensor::f32(vec![ht, w], &vec![1.5; w * ht]),
    );
    let e = load_err(&rewrite("mask.material", &h, &t));
    assert!(e.contains("recolour.mask") && e.contains("[0, 1]"), "{e}");
}
