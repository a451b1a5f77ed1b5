//! `cargo bench -p headmotion [-- --quick | --full] [--json PATH] [--preset cpu|paper] [--kind rnn|transformer]
//! [--chars 1,64,256] [--seconds S] [--weights f32|f16|both]`: per-frame step times (f32 and half weight storage), GFLOP/s vs the
//! single-core sgemm peak, Transformer frame cost early vs late; table on stdout, JSON to
//! `reports/bench/generator.json` (workspace root) unless `--json` says otherwise.

use std::path::PathBuf;

use headmotion::bench::{run, Options};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut opts = if args.iter().any(|a| a == "--quick") {
        Options::quick()
    } else {
        Options::default()
    };
    if args.iter().any(|a| a == "--full") {
        opts.flat_presets = vec!["cpu".into(), "paper".into()];
    }
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    if let Some(p) = value("--preset") {
        opts.presets = vec![p];
    }
    if let Some(k) = value("--kind") {
        opts.kinds = match k.as_str() {
            "rnn" | "suhmo-rnn" => vec![headmotion::ModelKind::Rnn],
            _ => vec![headmotion::ModelKind::Transformer],
        };
    }
    if let Some(c) = value("--chars") {
        opts.characters = c.split(',').filter_map(|v| v.parse().ok()).collect();
    }
    if let Some(w) = value("--weights") {
        opts.storages = match w.as_str() {
            "f32" => vec![headmotion::WeightStorage::F32],
            "f16" => vec![headmotion::WeightStorage::F16],
            _ => opts.storages,
        };
    }
    if let Some(s) = value("--seconds") {
        opts.seconds_per_case = s.parse().unwrap_or(opts.seconds_per_case);
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    opts.json = Some(
        match args
            .iter()
            .position(|a| a == "--json")
            .and_then(|i| args.get(i + 1))
        {
            Some(p) => PathBuf::from(p),
            None => root.join("reports/bench/generator.json"),
        },
    );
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
