//! The CLI's `render --input IN.npy --out OUT.png|gif --style S` path on arbitrary bytes: the first
//! byte picks the output (.png strip or .gif) and the style, the rest is the `.npy` read by
//! `headmotion_cli::render::frames_from_npy` and drawn by the same `StreamWriter` the command uses.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, body)) = data.split_first() else {
        return;
    };
    let Ok(streams) = headmotion_cli::render::frames_from_npy(body) else {
        return;
    };
    let ext = if sel & 1 == 0 { "png" } else { "gif" };
    let name = headmotion_render::Style::NAMES
        [(sel as usize >> 1) % headmotion_render::Style::NAMES.len()];
    let style = headmotion_render::Style::named(name).unwrap();
    let dir = std::env::temp_dir().join(format!("hm-fuzz-render-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let out = dir.join(format!("out.{ext}"));
    // finite frames of any size either draw or fail with a named error, never a panic
    let _ = headmotion_cli::export::write_streams_styled(&out, &streams, &style);
});
