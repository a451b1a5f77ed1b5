//! `headmotion bench`: the generator crate's benchmarks ([`headmotion::bench::run`]: random
//! weights of the `cpu` and `paper` presets, both kinds, crowds, sgemm peak, Transformer early
//! vs late frame cost), or, with `--model M`, the step time of one model file through the public
//! streaming API.
//!
//! With `--model`, for each crowd size a [`Crowd`] is built on the mean face, warmed up, then
//! stepped for about `--seconds`; the table gives the median and 95th percentile step time, the
//! time per character and how many characters fit in the 40 ms budget of a 25 fps frame.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use headmotion::{CharacterSpec, Crowd, Face, ModelKind};

use crate::faces::MEAN_FACE;
use crate::generate::{load_model, resolve_model};

/// Help text of `headmotion bench`.
pub const USAGE: &str = "\
usage: headmotion bench [--quick] [--presets LIST] [--kinds LIST] [--characters LIST]
                        [--seconds S] [--late-frame N] [--weights LIST] [--json PATH]
       headmotion bench --model M [--characters LIST] [--seconds S]

Without --model: runs the generator's benchmarks (random weights of the cpu/paper presets, one
thread): step time per crowd size, GFLOP/s against the measured single-core sgemm peak,
characters animated per core at 25 fps, and the Transformer's cost early vs late in a stream.
With --model: times Crowd::step of that model file (or shipped model name) per crowd size.

options:
  --quick              a fast smoke run (cpu preset, 1 and 8 characters, 0.1 s per case)
  --presets LIST       comma-separated presets: cpu, paper (default cpu,paper)
  --kinds LIST         comma-separated kinds: rnn, transformer (default both)
  --characters LIST    comma-separated crowd sizes, each 1 to 4096 (default 1,64,256)
  --seconds S          measuring time per case, 0.01 to 600 (default 1)
  --late-frame N       frame of the late Transformer measurement, 200 to 1000000 (default 10000)
  --weights LIST       weight storages to time: f32, f16 or f32,f16 (default f32,f16; f16 holds the
                       weights as half floats, as the crate does for f16 model files)
  --json PATH          also write the report as JSON (crate benchmarks only)
  --model M            benchmark this model file or shipped model instead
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
pub fn measure(
    model: Arc<headmotion::Model>,
    characters: usize,
    seconds: f64,
) -> Result<BenchRow, headmotion::Error> {
    let face = Face::from_points(&MEAN_FACE)?;
    let specs = (0..characters as u64)
        .map(|s| CharacterSpec::new(face.clone(), s))
        .collect();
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
    Ok(BenchRow {
        characters,
        steps: times.len(),
        median: pick(0.5),
        p95: pick(0.95),
    })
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
    let mut opts = headmotion::bench::Options::default();
    let mut sizes: Option<Vec<usize>> = None;
    let mut seconds: Option<f64> = None;
    let mut it = args.iter();
    let usage = |m: String| BenchFailure::Usage(m);
    while let Some(a) = it.next() {
        let (name, inline) = match a.split_once('=') {
            Some((n, v)) => (n, Some(v.to_string())),
            None => (a.as_str(), None),
        };
        if name == "--quick" {
            let q = headmotion::bench::Options::quick();
            opts = headmotion::bench::Options {
                json: opts.json.take(),
                ..q
            };
            continue;
        }
        let mut value = || {
            inline
                .clone()
                .or_else(|| it.next().cloned())
                .ok_or_else(|| {
                    BenchFailure::Usage(format!(
                        "option `{name}` needs a value; see `headmotion bench --help`"
                    ))
                })
        };
        match name {
            "--model" => model_arg = Some(value()?),
            "--characters" => {
                let v = value()?;
                sizes = Some(
                    v.split(',')
                        .map(|s| s.trim().parse::<usize>().ok().filter(|n| (1..=4096).contains(n)))
                        .collect::<Option<Vec<_>>>()
                        .filter(|l| !l.is_empty())
                        .ok_or_else(|| {
                            usage(format!(
                                "invalid --characters `{v}`: expected comma-separated whole numbers from 1 to 4096"
                            ))
                        })?,
                );
            }
            "--seconds" => {
                let v = value()?;
                seconds = Some(
                    v.trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|s| (0.01..=600.0).contains(s))
                        .ok_or_else(|| {
                            usage(format!(
                                "invalid --seconds `{v}`: expected a number from 0.01 to 600"
                            ))
                        })?,
                );
            }
            "--presets" => {
                let v = value()?;
                let list: Vec<String> = v.split(',').map(|s| s.trim().to_string()).collect();
                if list.is_empty() || list.iter().any(|p| p != "cpu" && p != "paper") {
                    return Err(usage(format!(
                        "invalid --presets `{v}`: use cpu, paper or cpu,paper"
                    )));
                }
                opts.flat_presets = vec![list[0].clone()];
                opts.presets = list;
            }
            "--kinds" => {
                let v = value()?;
                opts.kinds = v
                    .split(',')
                    .map(|k| match k.trim() {
                        "rnn" | "suhmo-rnn" => Some(ModelKind::Rnn),
                        "transformer" | "suhmo-transformer" => Some(ModelKind::Transformer),
                        _ => None,
                    })
                    .collect::<Option<Vec<_>>>()
                    .ok_or_else(|| {
                        usage(format!(
                            "invalid --kinds `{v}`: use rnn, transformer or rnn,transformer"
                        ))
                    })?;
            }
            "--late-frame" => {
                let v = value()?;
                opts.late_frame = v.trim().parse::<u64>().ok().filter(|n| (200..=1_000_000).contains(n)).ok_or_else(|| {
                    usage(format!("invalid --late-frame `{v}`: expected a whole number from 200 to 1000000"))
                })?;
            }
            "--weights" => {
                let v = value()?;
                opts.storages = v
                    .split(',')
                    .map(|k| match k.trim() {
                        "f32" => Some(headmotion::WeightStorage::F32),
                        "f16" => Some(headmotion::WeightStorage::F16),
                        _ => None,
                    })
                    .collect::<Option<Vec<_>>>()
                    .filter(|l| !l.is_empty())
                    .ok_or_else(|| {
                        usage(format!("invalid --weights `{v}`: use f32, f16 or f32,f16"))
                    })?;
            }
            "--json" => opts.json = Some(PathBuf::from(value()?)),
            other => {
                return Err(usage(format!(
                    "unknown option `{other}` for `bench`; see `headmotion bench --help`"
                )))
            }
        }
    }
    if model_arg.is_none() {
        if let Some(sz) = sizes {
            opts.characters = sz;
        }
        if let Some(s) = seconds {
            opts.seconds_per_case = s;
        }
        let report =
            headmotion::bench::run(&opts).map_err(|e| BenchFailure::Failed(e.to_string()))?;
        print!("{}", report.table());
        if let Some(p) = &opts.json {
            println!("wrote {}", p.display());
        }
        return Ok(());
    }
    let sizes = sizes.unwrap_or_else(|| vec![1, 16, 256]);
    let seconds = seconds.unwrap_or(1.0);
    let path =
        resolve_model(model_arg.as_deref()).map_err(|e| BenchFailure::Failed(e.to_string()))?;
    let model = load_model(&path).map_err(|e| BenchFailure::Failed(e.to_string()))?;
    let info = model.info();
    println!(
        "model {} ({} / {}, {} multiply-adds per row-step, weights held as {:?}, {:.1} MiB), one thread",
        path.display(),
        info.kind.as_str(),
        info.variant.as_str(),
        model.macs_per_row_step(),
        model.storage(),
        model.weight_bytes() as f64 / (1 << 20) as f64
    );
    println!(
        "{:>10} {:>8} {:>12} {:>12} {:>14} {:>16}",
        "characters", "steps", "median ms", "p95 ms", "us/character", "fit in 40 ms"
    );
    for n in sizes {
        let row =
            measure(model.clone(), n, seconds).map_err(|e| BenchFailure::Failed(e.to_string()))?;
        let med = row.median.as_secs_f64();
        let per = med / n as f64;
        println!(
            "{:>10} {:>8} {:>12.3} {:>12.3} {:>14.1} {:>16.0}",
            n,
            row.steps,
            med * 1e3,
            row.p95.as_secs_f64() * 1e3,
            per * 1e6,
            if per > 0.0 {
                0.040 / per
            } else {
                f64::INFINITY
            }
        );
    }
    Ok(())
}
