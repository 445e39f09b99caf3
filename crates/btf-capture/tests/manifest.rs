//! Capture manifests: round trip, and one clear error naming the field for each kind of
//! bad manifest.

use btf_capture::manifest::{ImageFile, ImageTable, Manifest};
use std::path::Path;

const GOOD: &str = r#"
format_version = 1
state = "upright"
device = "dome2"

[turntable]
angles_deg = [0.0, 180.0]

[sample]
size_mm = [20.0, 20.0]
resolution = [16, 16]

[images]
pattern = "rot{rotation:02}/cam{camera:02}/led{led:03}.exr"
"#;

fn parse(text: &str) -> Result<Manifest, String> {
    Manifest::parse(text, Path::new("capture.toml"), Path::new("/data/cap"))
        .map_err(|e| e.to_string())
}

/// Checks that `text` fails with a message that mentions every fragment.
#[track_caller]
fn check_error(text: &str, fragments: &[&str]) {
    let message = parse(text).expect_err("the manifest must be rejected");
    for f in fragments {
        assert!(message.contains(f), "expected {f:?} in: {message}");
    }
    assert!(
        message.contains("capture.toml"),
        "the file is named: {message}"
    );
}

#[test]
fn good_manifest_resolves_the_builtin_device_and_image_paths() {
    let m = parse(GOOD).unwrap();
    assert_eq!(m.device.cameras.len(), 11);
    assert_eq!(m.device.leds.len(), 198);
    assert_eq!(m.n_images(), 2 * 11 * 198);
    let refs = m.image_refs();
    assert_eq!(refs[0].path, Path::new("/data/cap/rot00/cam00/led000.exr"));
    let last = refs.last().unwrap();
    assert_eq!((last.rotation, last.camera, last.led), (1, 10, 197));
    assert_eq!(last.path, Path::new("/data/cap/rot01/cam10/led197.exr"));
}

#[test]
fn round_trip_through_toml_with_inline_device_and_explicit_files() {
    let mut m = parse(GOOD).unwrap();
    m.description = "round trip".into();
    m.sensor.saturation = Some(60000.0);
    m.provenance.insert("operator".into(), "lab".into());
    let text = m.to_toml();
    let back = Manifest::parse(&text, Path::new("capture.toml"), Path::new("/data/cap")).unwrap();
    assert_eq!(back.device, m.device);
    assert_eq!(back.sample, m.sample);
    assert_eq!(back.sensor, m.sensor);
    assert_eq!(back.provenance, m.provenance);
    assert_eq!(back.image_refs(), m.image_refs());
    // The same capture, listed file by file in shuffled order, resolves to the same images.
    let mut files: Vec<ImageFile> = m
        .image_refs()
        .iter()
        .map(|r| ImageFile {
            rotation: r.rotation,
            camera: r.camera,
            led: r.led,
            path: r
                .path
                .strip_prefix("/data/cap")
                .unwrap()
                .display()
                .to_string(),
        })
        .collect();
    files.reverse();
    m.images = ImageTable::Files(files);
    let listed = Manifest::parse(
        &m.to_toml(),
        Path::new("capture.toml"),
        Path::new("/data/cap"),
    )
    .unwrap();
    assert_eq!(listed.image_refs(), back.image_refs());
}

#[test]
fn missing_field_is_named() {
    check_error(&GOOD.replace("resolution = [16, 16]", ""), &["resolution"]);
    check_error(&GOOD.replace("state = \"upright\"", ""), &["state"]);
}

#[test]
fn unknown_field_is_named() {
    check_error(
        &GOOD.replace("[sample]", "[sample]\nsize_inch = 3"),
        &["size_inch"],
    );
}

#[test]
fn unknown_device_is_named() {
    check_error(
        &GOOD.replace("\"dome2\"", "\"dome3\""),
        &["`device`", "dome3", "dome2"],
    );
    check_error(&GOOD.replace("\"dome2\"", "42"), &["`device`", "integer"]);
}

#[test]
fn bad_values_are_named() {
    check_error(
        &GOOD.replace("[0.0, 180.0]", "[]"),
        &["turntable.angles_deg", "at least one"],
    );
    check_error(
        &GOOD.replace("[0.0, 180.0]", "[0.0, 360.0]"),
        &["turntable.angles_deg[1]", "twice"],
    );
    check_error(
        &GOOD.replace("[20.0, 20.0]", "[20.0, -1.0]"),
        &["sample.size_mm"],
    );
    check_error(
        &GOOD.replace("format_version = 1", "format_version = 7"),
        &["format_version", "expected 1"],
    );
    check_error(
        &GOOD.replace("rot{rotation:02}/", ""),
        &["images.pattern", "{rotation}"],
    );
    check_error(
        &GOOD.replace("{led:03}", "{lamp}"),
        &["images.pattern", "lamp"],
    );
}

#[test]
fn the_physical_margin_is_optional_and_validated() {
    // Missing: the material is the whole sample (the first format's meaning), and the
    // manifest writes no margin back.
    let m = parse(GOOD).unwrap();
    assert_eq!(m.sample.margin_mm, 0.0);
    assert_eq!(m.sample.physical_half_mm(), [10.0, 10.0]);
    assert!(!m.to_toml().contains("margin_mm"));
    // Given: the physical sample reaches that far past the material on every side.
    let with = |margin: &str| {
        GOOD.replace(
            "resolution = [16, 16]",
            &format!("resolution = [16, 16]\nmargin_mm = {margin}"),
        )
    };
    let m = parse(&with("4.0")).unwrap();
    assert_eq!(m.sample.physical_half_mm(), [14.0, 14.0]);
    assert_eq!(parse(&m.to_toml()).unwrap().sample, m.sample);
    check_error(&with("-1.0"), &["sample.margin_mm", "-1", "0 or more"]);
    check_error(&with("nan"), &["sample.margin_mm", "NaN"]);
    check_error(&with("\"4\""), &["margin_mm"]);
    // Larger than an image: the nominal DOME II images span 120 mm at the turntable centre
    // (the zenith camera; the grazing ones span more), so a margin in inches or tenths of
    // a mm is caught.
    check_error(
        &with("5000.0"),
        &["sample.margin_mm", "5000 mm", "widest image spans"],
    );
}

#[test]
fn image_list_inconsistent_with_the_device_is_named() {
    let m = parse(GOOD).unwrap();
    let entry = |r: u32, c: u32, l: u32| ImageFile {
        rotation: r,
        camera: c,
        led: l,
        path: format!("{r}-{c}-{l}.exr"),
    };
    let mut files: Vec<ImageFile> = m
        .image_refs()
        .iter()
        .map(|r| entry(r.rotation, r.camera, r.led))
        .collect();
    let with_files = |files: Vec<ImageFile>| {
        let mut m = m.clone();
        m.images = ImageTable::Files(files);
        m.to_toml()
    };
    // A camera index the device does not have.
    let mut bad = files.clone();
    bad[5].camera = 11;
    check_error(
        &with_files(bad),
        &["images.files[5].camera", "11", "11 cameras"],
    );
    // A duplicate.
    let mut dup = files.clone();
    dup[3] = entry(0, 0, 0);
    check_error(&with_files(dup), &["images.files[3]", "twice"]);
    // An image missing.
    files.remove(100);
    check_error(
        &with_files(files),
        &[
            "images.files",
            "4355",
            "4356",
            "rotation 0 camera 0 led 100",
        ],
    );
}

#[test]
fn inline_device_errors_name_the_device_field() {
    let m = parse(GOOD).unwrap();
    let text = m.to_toml().replacen("focal_px = [", "focal_px = [-", 1);
    check_error(&text, &["device.cameras[0].focal_px"]);
    let text = m.to_toml().replacen(
        "world_to_camera = [[0.0, 1.0, 0.0]",
        "world_to_camera = [[0.0, 2.0, 0.0]",
        1,
    );
    check_error(&text, &["device.cameras[0].world_to_camera", "rotation"]);
}
