//! The leaf crate of the pipeline: the vocabulary every stage shares.
//!
//! It owns directions and local frames in the project's convention ([`dir`]), angular
//! sampling grids such as the 151-direction UBO2014 set ([`grid`]), barycentric
//! interpolation over a grid in the parabolic map ([`interp`]), the colour models of the
//! Bonn DFMF files ([`colour`]), the error metrics every stage reports ([`metrics`]), the kind of a fibre state ([`state`]) and
//! the crash-safe write that every output goes through ([`io`]).
//!
//! It must not depend on any other crate of the workspace, does no GPU work, reads no
//! capture files and holds no stage logic: stage crates build on it, never the other way.

pub mod colour;
pub mod dfmf;
pub mod dir;
pub mod gate;
pub mod grid;
pub mod interp;
pub mod io;
pub mod metrics;
pub mod names;
pub mod state;
pub mod toml_file;
pub mod units;

pub use dir::{Frame, Spherical};
pub use grid::AngularGrid;
pub use state::StateKind;
