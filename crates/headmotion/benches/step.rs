//! `cargo bench -p headmotion [-- --quick | --full] [--json PATH]`: per-frame step times, GFLOP/s vs the
//! single-core sgemm peak, Transformer frame cost early vs late; table on stdout, JSON to
//! `reports/bench/generator.json` (workspace root) unless `--json` says otherwise.

use std::path::PathBuf;

use headmotion::bench::{run, Options};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut opts = if args.iter().any(|a| a == "--quick") { Options::quick() } else { Options::default() };
    if args.iter().any(|a| a == "--full") {
        opts.flat_presets = vec!["cpu".into(), "paper".into()];
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    opts.json = Some(match args.iter().position(|a| a == "--json").and_then(|i| args.get(i + 1)) {
        Some(p) => PathBuf::from(p),
        None => root.join("reports/bench/generator.json"),
    });
    match run(&opts) {
        Ok(report) => {
            print!("{}", report.table());
            if let Some(p) = &opts.json {
                println!("json: {}", p.display());
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
