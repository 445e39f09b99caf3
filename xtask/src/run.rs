//! What every command here uses: the workspace root, running cargo and `btf` (with the
//! environment a command passes on), and writing result tables.

use std::path::{Path, PathBuf};
use std::process::Command;

pub(crate) fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask sits in the workspace")
        .to_owned()
}

/// Runs cargo in the workspace root with `args` followed by `extra`.
pub(crate) fn cargo(args: &[&str], extra: &[String]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(root()).args(args).args(extra);
    EXTRA_ENV.with(|e| {
        for (k, v) in e.borrow().iter() {
            cmd.env(k, v);
        }
    });
    let status = cmd.status().map_err(|e| format!("cannot run cargo: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("cargo {} failed ({status})", args.join(" ")))
    }
}

/// Whether this runs as root (who may install system packages).
pub(crate) fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// `cargo run` of the renderer's benchmark example (`crates/btf-render/examples/bench_render.rs`).
pub(crate) const BENCH_RENDER: &[&str] = &[
    "run",
    "--release",
    "--quiet",
    "-p",
    "btf-render",
    "--example",
    "bench_render",
];

/// Mesa warns on every device when XDG_RUNTIME_DIR is unset; point it at a private folder.
pub(crate) fn quiet_mesa() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let dir = root().join("target").join("xdg-runtime");
        if std::fs::create_dir_all(&dir).is_ok() {
            let _ = Command::new("chmod").arg("700").arg(&dir).status();
            child_env("XDG_RUNTIME_DIR", &dir);
        }
    }
}

/// Sets a variable for the children xtask starts (`std::env::set_var` would need `unsafe`
/// in edition 2024, which the workspace forbids).
pub(crate) fn child_env(key: &str, value: &Path) {
    EXTRA_ENV.with(|e| {
        e.borrow_mut()
            .push((key.to_owned(), value.display().to_string()))
    });
}

thread_local! {
    static EXTRA_ENV: std::cell::RefCell<Vec<(String, String)>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Builds `btf` in release mode. The first time (no binary yet) cargo shows its progress
/// and a line says how long it takes; afterwards it is quiet (a rebuild takes seconds).
pub(crate) fn build_btf() -> Result<(), String> {
    if root().join("target/release/btf").is_file() {
        return cargo(&["build", "--release", "--quiet", "-p", "btf-cli"], &[]);
    }
    eprintln!(
        "compiling btf in release mode: the first compile takes 10 to 15 minutes on 2 cores \
         (later runs take seconds)"
    );
    cargo(&["build", "--release", "-p", "btf-cli"], &[])
}

pub(crate) fn btf(args: &[String]) -> Result<(), String> {
    build_btf()?;
    cargo(
        &["run", "--release", "--quiet", "-p", "btf-cli", "--"],
        args,
    )
}

/// Makes a path given relative to where xtask was started absolute (cargo runs `btf` in the
/// workspace root).
pub(crate) fn absolute(path: &str) -> String {
    let p = Path::new(path);
    if p.is_absolute() {
        path.to_owned()
    } else {
        std::env::current_dir()
            .map(|d| d.join(p).display().to_string())
            .unwrap_or_else(|_| path.to_owned())
    }
}

/// Runs the release `btf` binary and returns its stdout, failing with its output.
pub(crate) fn btf_output(args: &[String]) -> Result<String, String> {
    let exe = root().join("target/release/btf");
    let out = Command::new(&exe)
        .args(args)
        .output()
        .map_err(|e| format!("cannot run {}: {e}", exe.display()))?;
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() {
        return Err(format!(
            "btf {} failed:\n{stdout}{}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    Ok(stdout)
}

/// Writes `rows` under `header` as `dir/report.md` and `dir/report.csv` (commas inside a
/// cell become semicolons) and returns the Markdown.
pub(crate) fn write_table(
    dir: &Path,
    header: &[&str],
    rows: &[Vec<String>],
) -> Result<String, String> {
    write_named_table(dir, "report", header, rows)
}

/// Writes `NAME.md` and `NAME.csv` in `dir`; returns the Markdown.
pub(crate) fn write_named_table(
    dir: &Path,
    name: &str,
    header: &[&str],
    rows: &[Vec<String>],
) -> Result<String, String> {
    let mut md = format!(
        "| {} |\n|{}\n",
        header.join(" | "),
        "---|".repeat(header.len())
    );
    let mut csv = format!("{}\n", header.join(","));
    for r in rows {
        md += &format!("| {} |\n", r.join(" | "));
        csv += &format!(
            "{}\n",
            r.iter()
                .map(|c| c.replace(',', ";"))
                .collect::<Vec<_>>()
                .join(",")
        );
    }
    std::fs::write(dir.join(format!("{name}.md")), &md).map_err(|e| e.to_string())?;
    std::fs::write(dir.join(format!("{name}.csv")), &csv).map_err(|e| e.to_string())?;
    Ok(md)
}
