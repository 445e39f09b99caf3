//! The `btf` binary's integration tests, one test binary (one link, one harness that keeps
//! every core busy across what used to be fourteen binaries run one after another). Each
//! module is one family; `common` holds the helpers and the syntheses shared between them.

mod common;

mod brushing;
mod build;
mod cli;
mod compress;
mod concurrency;
mod configs;
mod field_walk;
mod fuzz_corpus;
mod hostile;
mod lab_scale;
mod merge;
mod recolour;
mod relief;
mod resample;
mod robustness;
mod slurm;
mod stage_versions;
mod view;
mod web;
mod web_parity;
