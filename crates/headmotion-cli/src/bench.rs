//! `headmotion bench`: step-time benchmark of a model through the public streaming API.
//!
//! For each crowd size, builds a [`Crowd`] on the mean face, warms up, then steps it for about
//! `--seconds` and reports the median and the 95th percentile of the step time, the time per
//! character and how many characters fit in the 40 ms budget of a 25 fps frame.

use std::sync::Arc;
use std::time::{Duration, Instant};

use headmotion::{CharacterSpec, Crowd, Face};

use crate::faces::MEAN_FACE;
use crate::generate::{load_model, resolve_model};

/// Help text of `headmotion bench`.
pub const USAGE: &str = "\
usage: headmotion bench [--model M] [--characters LIST] [--seconds S]

Times Crowd::step of model M (a .safetensors file or a shipped name; default: the default
shipped model) for each crowd size and prints median and p95 step time, the time per character
and the characters that fit in one 25 fps frame (40 ms) on one core.

options:
  --model M            model to benchmark (default: the default shipped model)
  --characters LIST    comma-separated crowd sizes, each 1 to 4096 (default 1,16,256)
  --seconds S          measuring time per crowd size, 0.05 to 600 (default 1)
  -h, --help           print this help";

/// Why `bench` stopped.
#[derive(Debug)]
pub enum BenchFailure {
    /// Bad arguments (exit code 2).
    Usage(String),
    /// The model failed (exit code 1).
    Failed(String),
}

/// One measured crowd size.
#[derive(Debug, Clone, Copy)]
pub struct BenchRow {
    /// Characters in the crowd.
    pub characters: usize,
    /// Steps measured.
    pub steps: usize,
    /// Median step time.
    pub median: Duration,
    /// 95th-percentile step time.
    pub p95: Duration,
}

/// Time `Crowd::step` of `model` with `characters` characters for about `seconds`.
///
/// # Errors
/// The generator's error when the crowd cannot be built.
pub fn measure(model: Arc<headmotion::Model>, characters: usize, seconds: f64) -> Result<BenchRow, headmotion::Error> {
    let face = Face::from_points(&MEAN_FACE)?;
    let specs = (0..characters as u64).map(|s| CharacterSpec::new(face.clone(), s)).collect();
    let mut crowd = Crowd::new(model, specs)?;
    for _ in 0..3 {
        crowd.step();
    }
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < 5 || (start.elapsed().as_secs_f64() < seconds && times.len() < 1_000_000) {
        let t0 = Instant::now();
        crowd.step();
        times.push(t0.elapsed());
    }
    times.sort();
    let pick = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    Ok(BenchRow { characters, steps: times.len(), median: pick(0.5), p95: pick(0.95) })
}

/// Parse the arguments of `headmotion bench` and print the table.
///
/// # Errors
/// [`BenchFailure::Usage`] for bad arguments, [`BenchFailure::Failed`] when the model fails.
pub fn run_cli(args: &[String]) -> Result<(), BenchFailure> {
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("{USAGE}");
        return Ok(());
    }
    let mut model_arg: Option<String> = None;
    let mut sizes = vec![1usize, 16, 256];
    let mut seconds = 1.0f64;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let (name, inline) = match a.split_once('=') {
            Some((n, v)) => (n, Some(v.to_string())),
            None => (a.as_str(), None),
        };
        let mut value = || {
            inline.clone().or_else(|| it.next().cloned()).ok_or_else(|| {
                BenchFailure::Usage(format!("option `{name}` needs a value; see `headmotion bench --help`"))
            })
        };
        match name {
            "--model" => model_arg = Some(value()?),
            "--characters" => {
                let v = value()?;
                sizes = v
                    .split(',')
                    .map(|s| s.trim().parse::<usize>().ok().filter(|n| (1..=4096).contains(n)))
                    .collect::<Option<Vec<_>>>()
                    .filter(|l| !l.is_empty())
                    .ok_or_else(|| {
                        BenchFailure::Usage(format!(
                            "invalid --characters `{v}`: expected comma-separated whole numbers from 1 to 4096"
                        ))
                    })?;
            }
            "--seconds" => {
                let v = value()?;
                seconds = v.trim().parse::<f64>().ok().filter(|s| (0.05..=600.0).contains(s)).ok_or_else(|| {
                    BenchFailure::Usage(format!("invalid --seconds `{v}`: expected a number from 0.05 to 600"))
                })?;
            }
            other => {
                return Err(BenchFailure::Usage(format!(
                    "unknown option `{other}` for `bench`; see `headmotion bench --help`"
                )))
            }
        }
    }
    let path = resolve_model(model_arg.as_deref()).map_err(|e| BenchFailure::Failed(e.to_string()))?;
    let model = load_model(&path).map_err(|e| BenchFailure::Failed(e.to_string()))?;
    let info = model.info();
    println!(
        "model {} ({} / {}, {} multiply-adds per row-step), one thread",
        path.display(),
        info.kind.as_str(),
        info.variant.as_str(),
        model.macs_per_row_step()
    );
    println!("{:>10} {:>8} {:>12} {:>12} {:>14} {:>16}", "characters", "steps", "median ms", "p95 ms", "us/character", "fit in 40 ms");
    for n in sizes {
        let row = measure(model.clone(), n, seconds).map_err(|e| BenchFailure::Failed(e.to_string()))?;
        let med = row.median.as_secs_f64();
        let per = med / n as f64;
        println!(
            "{:>10} {:>8} {:>12.3} {:>12.3} {:>14.1} {:>16.0}",
            n,
            row.steps,
            med * 1e3,
            row.p95.as_secs_f64() * 1e3,
            per * 1e6,
            if per > 0.0 { 0.040 / per } else { f64::INFINITY }
        );
    }
    Ok(())
}
