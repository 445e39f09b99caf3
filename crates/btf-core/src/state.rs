//! The kind of a fibre state, shared by the synthetic material (btf-synth), the material
//! description and file (btf-merge) and the renderer.

use serde::{Deserialize, Serialize};

/// Whether a state is the initial (unbrushed) one or a brushed one; written `initial` and
/// `brushed` in configs and material files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StateKind {
    /// The sample before any stroke, fibres as it comes; exactly one per material.
    Initial,
    /// After a stroke at the state's brush angle: fibres brushed flat in one direction.
    Brushed,
}

impl StateKind {
    /// Every kind.
    pub const ALL: [Self; 2] = [Self::Initial, Self::Brushed];

    /// The name in configs and material files (serde's).
    pub fn name(self) -> &'static str {
        match self {
            Self::Initial => "initial",
            Self::Brushed => "brushed",
        }
    }
}
