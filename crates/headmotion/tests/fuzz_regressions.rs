//! Every input in `tests/fuzz_regressions/` (crash inputs of the `weights` fuzz target, see
//! `fuzz/README.md`) loads as a model or fails with a named error, never a panic.

use std::path::Path;

#[test]
fn regression_inputs_never_panic_the_loader() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let p = e.unwrap().path();
        if p.extension()
            .is_some_and(|x| x == "bin" || x == "safetensors")
        {
            let _ = headmotion::Model::from_bytes(&std::fs::read(&p).unwrap());
            n += 1;
        }
    }
    eprintln!("{n} regression inputs");
}
