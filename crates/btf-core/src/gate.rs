//! Whether a test that needs a system tool (a GPU adapter, an X server) runs: the gate
//! (`cargo xtask test`) installs every tool and sets `BTF_REQUIRE_TOOLS=1`, so a missing one
//! fails there; a plain `cargo test` skips the test with one line saying what is missing and
//! how to run it. Shared by every crate's tests so that they skip alike.

/// True (the caller returns early) where the test should skip: `opt_out` (an environment
/// variable such as `BTF_SKIP_GPU`) is set, or `probe` says `what` is missing and the gate's
/// `BTF_REQUIRE_TOOLS` is not set. Panics where the gate requires it and it is missing.
pub fn skip_unless(what: &str, opt_out: &str, probe: impl FnOnce() -> Result<(), String>) -> bool {
    if std::env::var_os(opt_out).is_some() {
        eprintln!("note: {opt_out} is set: the test that needs {what} is skipped");
        return true;
    }
    match probe() {
        Ok(()) => false,
        Err(why) if std::env::var_os("BTF_REQUIRE_TOOLS").is_some() => {
            panic!("this test needs {what}, which is missing ({why}); or set {opt_out}=1")
        }
        Err(why) => {
            eprintln!(
                "note: skipped: this test needs {what}, which is missing ({why}); \
                 `cargo xtask test` installs it and runs the test"
            );
            true
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_available_tool_runs_the_test() {
        assert!(!skip_unless(
            "a tool",
            "BTF_GATE_TEST_UNSET_VARIABLE",
            || Ok(())
        ));
    }
}
