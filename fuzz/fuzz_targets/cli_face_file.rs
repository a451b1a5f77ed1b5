//! The CLI's argument-to-file path (`--face PATH`, as `headmotion generate` resolves it) for each
//! format: the first byte picks json, npy or npz, the rest is written to a file of that extension and
//! loaded, with and without `--face-frame`.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, body)) = data.split_first() else { return };
    let ext = ["json", "npy", "npz"][(sel % 3) as usize];
    let frame = if sel & 0x80 != 0 { Some((sel as usize >> 2) & 7) } else { None };
    let dir = std::env::temp_dir().join(format!("hm-fuzz-cli-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!("face.{ext}"));
    if std::fs::write(&path, body).is_ok() {
        let _ = headmotion_cli::generate::resolve_face(path.to_str(), frame);
    }
});
