//! Every input in `tests/fuzz_regressions/` (crash inputs of the fuzz campaign, `fuzz/README.md`, and the
//! panics found while writing it) goes through each face reader, the CLI's `--face PATH` path and its
//! `render --input` path: each must give a face (frames that draw) or a named error, never a panic.

use std::path::{Path, PathBuf};

fn inputs() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    assert!(!v.is_empty(), "no regression inputs in {}", dir.display());
    v
}

#[test]
fn regression_inputs_never_panic_any_reader() {
    let tmp = std::env::temp_dir().join(format!("hm-fuzz-regress-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    for input in inputs() {
        let bytes = std::fs::read(&input).unwrap();
        let _ = headmotion_cli::npy::parse(&bytes);
        let _ = headmotion_cli::faces::npz_array_from_bytes(&bytes, "landmarks", &input);
        if let Ok(streams) = headmotion_cli::render::frames_from_npy(&bytes) {
            for ext in ["png", "gif"] {
                let out = tmp.join(format!("render.{ext}"));
                for name in headmotion_render::Style::NAMES {
                    let style = headmotion_render::Style::named(name).unwrap();
                    let _ = headmotion_cli::export::write_streams_styled(&out, &streams, &style);
                }
            }
        }
        if let Ok(text) = std::str::from_utf8(&bytes) {
            let _ = headmotion_cli::faces::parse_json_face(text);
        }
        for ext in ["json", "npy", "npz"] {
            let p = tmp.join(format!("face.{ext}"));
            std::fs::write(&p, &bytes).unwrap();
            for frame in [None, Some(0), Some(3)] {
                if let Err(e) = headmotion_cli::generate::resolve_face(p.to_str(), frame) {
                    assert!(
                        e.to_string().contains("face."),
                        "{}: the error does not name the file: {e}",
                        input.display()
                    );
                }
            }
        }
    }
    std::fs::remove_dir_all(&tmp).unwrap();
}
