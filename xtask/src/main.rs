//! `cargo xtask`: project automation in the cargo-xtask pattern. It stays thin: the real
//! work runs through the `btf` binary (`cargo run --release -p btf-cli -- ...`), so building
//! xtask compiles nothing but this file. Avoid adding dependencies.

mod bench;
mod fuzz;
mod help;
mod material;
mod run;
mod test;
mod web;

use bench::{bench, report_compress};
use fuzz::fuzz;
use help::HELP;
use material::{build_material, synth_capture};
use run::*;
use std::process::ExitCode;
use test::{ensure_slurm, ensure_software_vulkan, ensure_web_tools};
use web::web;

#[path = "../../crates/btf-build/src/bench_line.rs"]
mod bench_line;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("build-material") => build_material(&args[1..]),
        Some("synth-capture") => synth_capture(&args[1..]),
        Some("bench") => bench(&args[1..]),
        Some("report") if args.get(1).map(String::as_str) == Some("compress") => report_compress(),
        Some("fuzz") => fuzz(&args[1..]),
        Some("web") => web(&args[1..]),
        Some("test") if args.get(1).map(String::as_str) == Some("--fast") => {
            // The quick tier: every crate's unit tests and the tidy checks in the dev
            // profile, where debug assertions and overflow checks are on (the release gate
            // has neither); the slow end-to-end tests stay in the full gate.
            ensure_software_vulkan().and_then(|()| {
                quiet_mesa();
                cargo(&["test", "--workspace", "--lib", "--bins"], &args[2..])?;
                cargo(&["test", "-p", "xtask", "--test", "tidy"], &[])
            })
        }
        Some("test") => ensure_software_vulkan().and_then(|()| {
            quiet_mesa();
            // The gate installs every tool its tests need, so a missing one fails a test
            // there; a plain `cargo test` skips those tests with a note instead.
            child_env("BTF_REQUIRE_TOOLS", std::path::Path::new("1"));
            ensure_web_tools()?;
            ensure_slurm()?;
            cargo(&["test", "--workspace", "--release"], &args[1..])
        }),
        Some("help" | "--help" | "-h") | None => {
            print!("{HELP}");
            Ok(())
        }
        Some(other) => Err(format!("unknown command '{other}'\n\n{HELP}")),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
