//! Fuzz target: `btf_fuzz::height_map` (see fuzz/src/lib.rs).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| btf_fuzz::height_map(data));
