//! The material description: the top level of a material config (`configs/materials/*.toml`).
//!
//! It names the material, its dominant fibre direction (or none), its symmetry and its states,
//! each with its kind, its brush angle and where its DFMF file (or, for the build, its capture
//! manifest) is. The `[synthetic]` and `[build]` tables belong to other stages and are kept
//! opaque here; a config with a `[synthetic]` section and no `[[states]]` takes its states
//! (name, kind, brush angle) from `synthetic.states`.

use crate::state_table::Symmetry;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub use btf_core::state::StateKind;

/// One state of the description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSpec {
    /// Name: ASCII letters, digits, `-` or `_` (it prefixes tensor names and file names).
    pub name: String,
    /// Initial or brushed.
    pub kind: StateKind,
    /// Brush angle relative to the dominant direction, degrees towards +v (brushed states).
    #[serde(default)]
    pub brush_angle_deg: f64,
    /// Where the dominant fibre direction points in this state's texture, degrees from +u;
    /// the material's own when absent. A state captured rotated is refused by merge.
    #[serde(default)]
    pub nap_direction_deg: Option<f64>,
    /// The state's DFMF file, relative to the config; `<inputs>/<name>.btf` when absent.
    #[serde(default)]
    pub dfmf: Option<PathBuf>,
    /// The state's capture manifest, relative to the config (for a real capture's build).
    #[serde(default)]
    pub manifest: Option<PathBuf>,
}

/// The whole description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialDescription {
    /// Name: ASCII letters, digits, `-` or `_`.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// The dominant fibre direction (the nap) in uv, degrees from +u towards +v; absent for a
    /// material without one.
    #[serde(default)]
    pub dominant_direction_deg: Option<f64>,
    /// Symmetry; `none` with a dominant direction and `isotropic` without one by default.
    #[serde(default)]
    pub symmetry: Option<Symmetry>,
    /// The states; taken from `synthetic.states` when absent.
    #[serde(default)]
    pub states: Vec<StateSpec>,
    /// The synthesis section (read by btf-synth).
    #[serde(default)]
    pub synthetic: Option<toml::Table>,
    /// Build settings (read by `cargo xtask build-material`).
    #[serde(default)]
    pub build: Option<toml::Table>,
}

/// Why a description could not be used.
pub type DescriptionError = btf_core::toml_file::FileError;

/// A valid name for a material or state.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_".contains(c))
}

/// The three fields merge reads from a synthetic state.
#[derive(Deserialize)]
struct SyntheticState {
    name: String,
    kind: StateKind,
    #[serde(default)]
    brush_angle_deg: f64,
}

impl MaterialDescription {
    /// Reads and checks a description.
    pub fn load(path: &Path) -> Result<Self, DescriptionError> {
        let text = btf_core::toml_file::read(path)?;
        Self::parse(&text, path)
    }

    /// Parses and checks description text; `path` is for messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self, DescriptionError> {
        let mut d: Self = btf_core::toml_file::parse(text, path, "material description")?;
        let field = |field: &str, message: String| DescriptionError::Field {
            path: path.to_owned(),
            field: field.to_owned(),
            message,
        };
        if d.states.is_empty()
            && let Some(states) = d.synthetic.as_ref().and_then(|s| s.get("states"))
        {
            let synthetic: Vec<SyntheticState> = states
                .clone()
                .try_into()
                .map_err(|e| field("synthetic.states", e.to_string()))?;
            d.states = synthetic
                .into_iter()
                .map(|s| StateSpec {
                    name: s.name,
                    kind: s.kind,
                    brush_angle_deg: s.brush_angle_deg,
                    nap_direction_deg: None,
                    dfmf: None,
                    manifest: None,
                })
                .collect();
        }
        d.check().map_err(|(f, m)| field(&f, m))?;
        Ok(d)
    }

    /// The symmetry in force, with the defaults applied.
    pub fn symmetry(&self) -> Symmetry {
        self.symmetry.unwrap_or(match self.dominant_direction_deg {
            Some(_) => Symmetry::None,
            None => Symmetry::Isotropic,
        })
    }

    /// Index of the initial state.
    pub fn initial(&self) -> usize {
        self.states
            .iter()
            .position(|s| s.kind == StateKind::Initial)
            .unwrap_or(0)
    }

    fn check(&self) -> Result<(), (String, String)> {
        if !valid_name(&self.name) {
            return Err((
                "name".into(),
                format!(
                    "'{}' must be 1 to 64 ASCII letters, digits, - or _",
                    self.name
                ),
            ));
        }
        if let Some(d) = self.dominant_direction_deg
            && !d.is_finite()
        {
            return Err((
                "dominant_direction_deg".into(),
                format!("{d} must be finite"),
            ));
        }
        if self.states.is_empty() {
            return Err((
                "states".into(),
                "no states: give [[states]] or a [synthetic] section with states".into(),
            ));
        }
        let mut initial = 0;
        for (i, s) in self.states.iter().enumerate() {
            let f = |name: &str| format!("states[{i}].{name}");
            if !valid_name(&s.name) {
                return Err((
                    f("name"),
                    format!("'{}' must be 1 to 64 ASCII letters, digits, - or _", s.name),
                ));
            }
            if self.states[..i].iter().any(|o| o.name == s.name) {
                return Err((f("name"), format!("'{}' is used twice", s.name)));
            }
            if !s.brush_angle_deg.is_finite() {
                return Err((
                    f("brush_angle_deg"),
                    format!("{} must be finite", s.brush_angle_deg),
                ));
            }
            if let Some(n) = s.nap_direction_deg
                && !n.is_finite()
            {
                return Err((f("nap_direction_deg"), format!("{n} must be finite")));
            }
            initial += usize::from(s.kind == StateKind::Initial);
        }
        if initial != 1 {
            return Err((
                "states".into(),
                format!("{initial} states of kind \"initial\", expected exactly 1"),
            ));
        }
        let brushed = self
            .states
            .iter()
            .filter(|s| s.kind == StateKind::Brushed)
            .count();
        match (self.dominant_direction_deg, self.symmetry()) {
            (None, Symmetry::Isotropic) if brushed > 1 => Err((
                "states".into(),
                format!(
                    "{brushed} brushed states without a dominant direction: one serves every \
                     angle by rotation, so give one, or set dominant_direction_deg"
                ),
            )),
            (None, Symmetry::Isotropic) => Ok(()),
            (None, s) => Err((
                "symmetry".into(),
                format!(
                    "\"{}\" needs dominant_direction_deg; without one the symmetry is \"isotropic\"",
                    s.name()
                ),
            )),
            (Some(_), Symmetry::Isotropic) => Err((
                "symmetry".into(),
                "\"isotropic\" is for materials without a dominant direction; remove \
                 dominant_direction_deg or choose \"none\" or \"perpendicular-reversal\""
                    .into(),
            )),
            (Some(_), _) => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<MaterialDescription, String> {
        MaterialDescription::parse(text, Path::new("m.toml")).map_err(|e| e.to_string())
    }

    const STATES: &str = r#"
[[states]]
name = "upright"
kind = "initial"
[[states]]
name = "along"
kind = "brushed"
brush_angle_deg = 0.0
"#;

    #[test]
    fn states_come_from_the_synthetic_section_when_absent() {
        let d = parse(
            r#"name = "v"
dominant_direction_deg = 0.0
[[synthetic.states]]
name = "upright"
kind = "initial"
lean_deg = 10.0
[[synthetic.states]]
name = "against"
kind = "brushed"
brush_angle_deg = 180.0
lean_deg = 40.0
[synthetic.capture]
device = "dome2"
"#,
        )
        .unwrap();
        assert_eq!(d.states.len(), 2);
        assert_eq!(d.states[1].brush_angle_deg, 180.0);
        assert_eq!(d.symmetry(), Symmetry::None);
        assert_eq!(d.initial(), 0);
    }

    #[test]
    fn bad_descriptions_name_the_field() {
        for (text, field) in [
            (format!("name = 'a b'\n{STATES}"), "`name`"),
            ("name = 'v'\n".to_string(), "`states`"),
            (
                format!("name = 'v'\nsymmetry = 'none'\n{STATES}"),
                "`symmetry`",
            ),
            (
                format!(
                    "name = 'v'\ndominant_direction_deg = 0.0\nsymmetry = 'isotropic'\n{STATES}"
                ),
                "`symmetry`",
            ),
            (
                format!("name = 'v'\n{STATES}[[states]]\nname = 'x'\nkind = 'brushed'\n"),
                "`states`",
            ),
            (
                format!("name = 'v'\n{STATES}[[states]]\nname = 'along'\nkind = 'brushed'\n"),
                "`states[2].name`",
            ),
            (
                format!("name = 'v'\n{STATES}[[states]]\nname = 'x'\nkind = 'initial'\n"),
                "`states`",
            ),
            (
                format!("name = 'v'\ndominant_direction_deg = nan\n{STATES}"),
                "`dominant_direction_deg`",
            ),
        ] {
            let e = parse(&text).unwrap_err();
            assert!(e.contains(field) && e.contains("m.toml"), "{field}: {e}");
        }
        let e = parse(&format!("name = 'v'\ncolour = 1\n{STATES}")).unwrap_err();
        assert!(e.contains("colour"), "{e}");
        let e = parse(&format!("name = 'v'\n{STATES}brush = 1\n")).unwrap_err();
        assert!(e.contains("brush"), "{e}");
    }

    #[test]
    fn without_a_dominant_direction_one_brushed_state_is_isotropic() {
        let d = parse(&format!("name = 'v'\n{STATES}")).unwrap();
        assert_eq!(d.symmetry(), Symmetry::Isotropic);
    }
}
