//! `btf merge` on the default synthetic material: three states through resample and
//! compress, merged, and every state decoding as its own DFMF file.

use crate::common::{self, Edit, btf, root, text};
use std::path::Path;
use std::process::Output;

fn run(args: &[&str]) -> Output {
    let out = btf(args);
    assert!(out.status.success(), "btf {args:?}\n{}", text(&out));
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn default_material_merges_and_each_state_decodes_as_its_dfmf_file() {
    // The run's shared material (made here first, alphabetically, and read by the browser
    // test): the default at 16 x 16 texels from one turntable step, each state resampled and
    // compressed, then merged.
    let made = common::shared_material();
    assert!(
        made.merge_output.contains("3 states"),
        "{}",
        made.merge_output
    );
    let (material, folder) = (&made.material, &made.dir);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();

    let info = text(&run(&["info", s(material)]));
    for needle in [
        "dominant direction: 0 deg",
        "state 'upright': initial",
        "state 'along': brushed at 0 deg",
        "state 'against': brushed at 180 deg",
        "components [50, 8, 8] (F16/F16/F16)",
        "at 900 x 400 texels",
    ] {
        assert!(info.contains(needle), "{needle}:\n{info}");
    }

    // Decoding a state of the material writes the same EXR as decoding its DFMF file.
    for state in ["upright", "along", "against"] {
        for (view, light) in [("0,0", "0,0"), ("45,30", "60,200"), ("75,0", "11,15")] {
            let a = d.join(format!("{state}-material.exr"));
            let b = d.join(format!("{state}-dfmf.exr"));
            let args = ["--view", view, "--light", light, "--interpolate"];
            let mut m = vec!["decode", s(material), "--state", state, "--out", s(&a)];
            m.extend(args);
            run(&m);
            let dfmf = folder.join(format!("{state}.btf"));
            let mut f = vec!["decode", s(&dfmf), "--out", s(&b)];
            f.extend(args);
            run(&f);
            assert_eq!(
                std::fs::read(&a).unwrap(),
                std::fs::read(&b).unwrap(),
                "{state} {view} {light}"
            );
        }
    }

    // The independent check: Python's safetensors reads the file and decodes a value.
    if std::env::var_os("BTF_CHECK_SAFETENSORS").is_some() {
        let out = std::process::Command::new("python3")
            .arg(root().join("scripts/check_material.py"))
            .arg(material)
            .arg(folder.join("along.btf"))
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", text(&out));
    }

    // The rest breaks things: on copies in a folder of this test's own.
    for name in [
        "velvet.toml",
        "velvet.material",
        "upright.btf",
        "along.btf",
        "against.btf",
    ] {
        std::fs::copy(folder.join(name), d.join(name)).unwrap();
    }
    let (config, material) = (d.join("velvet.toml"), d.join("velvet.material"));
    // A broken description names the file and the field.
    let broken = d.join("broken.toml");
    std::fs::write(
        &broken,
        std::fs::read_to_string(&config)
            .unwrap()
            .edit("symmetry = \"none\"", "symmetry = \"isotropic\""),
    )
    .unwrap();
    let out = btf(&["merge", s(&broken), "--inputs", s(d), "--out", s(&material)]);
    assert!(!out.status.success());
    let e = text(&out);
    assert!(e.contains("broken.toml") && e.contains("`symmetry`"), "{e}");
    // ... and the good material is still in place.
    run(&["info", s(&material)]);

    // A missing state file is named.
    std::fs::remove_file(d.join("against.btf")).unwrap();
    let out = btf(&["merge", s(&config), "--inputs", s(d), "--out", s(&material)]);
    assert!(!out.status.success() && text(&out).contains("against.btf"));

    // A single DFMF file becomes a one-state material in one command.
    let ubo = d.join("ubo.material");
    run(&["import-ubo", s(&d.join("along.btf")), "--out", s(&ubo)]);
    let info = text(&run(&["info", s(&ubo)]));
    assert!(info.contains("state 'initial': initial") && info.contains("dominant direction: none"));
}
