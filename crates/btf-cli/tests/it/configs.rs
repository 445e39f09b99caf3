//! Every file under `configs/` (and the committed example device) parses with the reader
//! its folder implies; a file in a folder nobody reads is an error.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
fn every_config_file_parses() {
    let mut checked = 0;
    for entry in std::fs::read_dir(root().join("configs")).unwrap().flatten() {
        let folder = entry.file_name().to_string_lossy().into_owned();
        for file in std::fs::read_dir(entry.path()).unwrap().flatten() {
            let path = file.path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            match folder.as_str() {
                "devices" => {
                    btf_capture::manifest::load_device(&path).unwrap_or_else(|e| panic!("{e}"));
                }
                "materials" => {
                    let text = std::fs::read_to_string(&path).unwrap();
                    if text.contains("[synthetic") {
                        let config = btf_synth::MaterialConfig::load(&path)
                            .unwrap_or_else(|e| panic!("{e}"));
                        btf_synth::Plan::new(&config, &path).unwrap_or_else(|e| panic!("{e}"));
                    }
                    // Benchmark-only captures without an initial state are not materials.
                    if !text.contains("not a\n# material to merge") {
                        btf_merge::MaterialDescription::load(&path)
                            .unwrap_or_else(|e| panic!("{e}"));
                    }
                }
                "scenes" => {
                    btf_render::scene::Scene::load(&path).unwrap_or_else(|e| panic!("{e}"));
                }
                other => panic!("configs/{other}/ has no reader: add one to this test"),
            }
            checked += 1;
        }
    }
    assert!(checked >= 3, "only {checked} config files found");
    btf_capture::manifest::load_device(&root().join("testdata/lab-example/device.toml")).unwrap();
}
