//! Measurement against a truth: what the pipeline's outputs are compared with where the
//! material is synthetic, so that the truth (btf-synth's analytic model) meets a stage's
//! output in one crate.
//!
//! - `truth`: a resampled store or a decoded DFMF file against the model at the grid's
//!   directions (area and point truths), the seeded texel subsets and confidence intervals
//!   of sampled errors, and the decomposition of the resampling error into its floors.
//! - `render`: a scene rendered from the model, the field truth and the rule truth, for the
//!   error of a rendered frame.
//!
//! - `recolour`: a recoloured material against the truth of the same pile re-dyed.
//!
//! It depends on the stage crates it measures and on btf-synth; no stage crate depends on
//! it, and with btf-build it is the only library that reads btf-synth.

pub mod recolour;
pub mod render;
pub mod truth;
