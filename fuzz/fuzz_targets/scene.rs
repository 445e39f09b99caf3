//! Fuzz target: `btf_fuzz::scene` (see fuzz/src/lib.rs).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| btf_fuzz::scene(data));
