//! The landmark `.npz` reader (zip container, then the `landmarks` member) on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = headmotion_cli::faces::npz_array_from_bytes(data, "landmarks", std::path::Path::new("fuzz.npz"));
});
