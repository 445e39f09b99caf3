//! Fuzz target: `btf_fuzz::exr` (see fuzz/src/lib.rs).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| btf_fuzz::exr(data));
