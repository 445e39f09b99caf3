//! The measured BRDFs against the reference implementation: Mitsuba 3's `measured` plugin
//! (`scalar_rgb`), on 10,000 direction pairs per material, a fifth of them grazing. Runs
//! where `BTF_CHECK_MITSUBA` is set (`.ci/run` sets it once `pip install mitsuba` works);
//! elsewhere it says it was skipped. See `scripts/check_measured.py`.

use btf_synth::measured::MeasuredBrdf;
use glam::DVec3;
use std::path::{Path, PathBuf};

const FILES: [&str; 4] = [
    "acrylic_felt_green_rgb.bsdf",
    "acrylic_felt_white_rgb.bsdf",
    "cardboard_rgb.bsdf",
    "satin_rosaline_rgb.bsdf",
];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// 10,000 (light, view) pairs: polar angles uniform in cos over the hemisphere for four in
/// five, between 80 and 89.9 degrees for one light or view in five; azimuths uniform.
fn pairs(seed: u64) -> Vec<(DVec3, DVec3)> {
    let mut state = seed;
    let mut next = move || {
        // SplitMix64: enough for directions.
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut dir = |grazing: bool| {
        let theta = if grazing {
            (80.0 + 9.9 * next()).to_radians()
        } else {
            next().acos()
        };
        let phi = 2.0 * std::f64::consts::PI * next();
        DVec3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        )
    };
    (0..10_000)
        .map(|k| (dir(k % 10 == 1), dir(k % 10 == 6)))
        .collect()
}

#[test]
fn measured_brdfs_match_mitsubas_measured_plugin() {
    if std::env::var_os("BTF_CHECK_MITSUBA").is_none() {
        eprintln!(
            "skipped: set BTF_CHECK_MITSUBA=1 with `pip install mitsuba` to compare against \
             Mitsuba 3 (.ci/run does)"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut lines = String::new();
    for (k, name) in FILES.iter().enumerate() {
        let path = root().join("testdata/measured-brdf").join(name);
        let brdf = MeasuredBrdf::load(&path).unwrap();
        for (wi, wo) in pairs(k as u64 + 1) {
            let v = brdf.eval_cos(wi, wo);
            lines += &format!(
                "{} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.9e} {:.9e} {:.9e}\n",
                path.display(),
                wi.x,
                wi.y,
                wi.z,
                wo.x,
                wo.y,
                wo.z,
                v[0],
                v[1],
                v[2]
            );
        }
    }
    let expected = dir.path().join("pairs.txt");
    std::fs::write(&expected, lines).unwrap();
    let out = std::process::Command::new("python3")
        .arg(root().join("scripts/check_measured.py"))
        .arg(&expected)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    assert!(
        out.status.success(),
        "the Mitsuba cross-check failed:\n{text}"
    );
}

/// `[synthetic.material] kind = "measured"`: a config that names a file the simulator can
/// render parses; each bad one is refused naming the field.
#[test]
fn measured_material_configs_are_checked_by_field() {
    use btf_synth::MaterialConfig;
    let path = root().join("configs/materials/rgl-felt-green.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let config = MaterialConfig::parse(&text, &path).unwrap();
    assert!(config.material().measured.is_some());
    let refused = |text: String, needle: &str| {
        let e = MaterialConfig::parse(&text, &path).unwrap_err().to_string();
        assert!(
            e.contains(needle) && e.contains("rgl-felt-green.toml"),
            "{needle}: {e}"
        );
    };
    refused(
        text.replace("kind = \"measured\"", "kind = \"woven\""),
        "\"woven\", expected \"fibre\"",
    );
    refused(
        text.replace("acrylic_felt_green_rgb.bsdf", "missing.bsdf"),
        "synthetic.material.file",
    );
    // A file that is not a tensor file (the config itself) and a device.
    refused(
        text.replace(
            "../../testdata/measured-brdf/acrylic_felt_green_rgb.bsdf",
            "rgl-felt-green.toml",
        ),
        "not a tensor file",
    );
    refused(
        text.replace(
            "../../testdata/measured-brdf/acrylic_felt_green_rgb.bsdf",
            "/dev/zero",
        ),
        "not a regular file",
    );
    refused(
        text.replace(
            "kind = \"measured\"",
            "kind = \"measured\"\nfibre_roughness = 0.3",
        ),
        "fibre_roughness",
    );
    refused(text.replace("file = ", "# file = "), "file");
    let two = text.clone()
        + "\n[[synthetic.states]]\nname = \"b\"\nkind = \"brushed\"\nbrush_angle_deg = 0.0\n\
           lean_deg = 0.0\nlean_jitter_deg = 0.0\nazimuth_jitter_deg = 0.0\n";
    refused(two, "synthetic.states");
}
