//! The one parser of the `key=value` lines that every `btf` stage prints for machines
//! (`bench: ...`, and `usage: ...` with the process's wall time, CPU time and peak memory).
//! The build records them, `cargo xtask bench` tabulates them and the tests check them; all
//! three use this file (xtask and the tests include it by path, since xtask has no
//! dependencies), so the format has one reader.

use std::collections::BTreeMap;

/// Every `key=value` of the `bench:` lines of `stdout`, and of its `usage:` lines with the
/// keys prefixed `usage_`; a later line's key wins.
pub fn parse(stdout: &str) -> BTreeMap<String, String> {
    let mut map = BTreeMap::new();
    for line in stdout.lines() {
        let (prefix, rest) = if let Some(r) = line.strip_prefix("bench:") {
            ("", r)
        } else if let Some(r) = line.strip_prefix("usage:") {
            ("usage_", r)
        } else {
            continue;
        };
        for kv in rest.split_whitespace() {
            if let Some((k, v)) = kv.split_once('=') {
                map.insert(format!("{prefix}{k}"), v.to_owned());
            }
        }
    }
    map
}
