//! Fuzz target: `btf_fuzz::config` (see fuzz/src/lib.rs).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| btf_fuzz::config(data));
