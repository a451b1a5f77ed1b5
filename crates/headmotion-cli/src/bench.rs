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
use crate::generate::{load_model, resolve_model_in};

/// Options of `headmotion bench` (parsed by clap).
///
/// Without `--model`: runs the generator's benchmarks (random weights of the cpu/paper presets, one
/// thread): step time per crowd size, GFLOP/s against the measured single-core sgemm peak (best of
/// several runs of the linear microkernel, measured before and after the cases), characters animated
/// per core at 25 fps, and the Transformer's cost early vs late in a stream. With `--model`: times
/// `Crowd::step` of that model file (or shipped model name) per crowd size.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct BenchArgs {
    /// A fast smoke run (cpu preset, 1 and 8 characters, 0.1 s per case); other options still apply
    #[arg(long)]
    pub quick: bool,
    /// Comma-separated presets: cpu, paper (default cpu,paper)
    #[arg(long, value_name = "LIST", value_delimiter = ',', value_parser = ["cpu", "paper"])]
    pub presets: Option<Vec<String>>,
    /// Comma-separated kinds: rnn, transformer (default both)
    #[arg(long, value_name = "LIST", value_delimiter = ',', value_parser = ["rnn", "transformer", "suhmo-rnn", "suhmo-transformer"])]
    pub kinds: Option<Vec<String>>,
    /// Comma-separated crowd sizes, each 1 to 4096 (default 1,64,256; with --model 1,16,256)
    #[arg(long, value_name = "LIST", value_delimiter = ',',
          value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub characters: Option<Vec<u64>>,
    /// Measuring time per case in seconds, 0.01 to 600 (default 1)
    #[arg(long, value_name = "S", value_parser = seconds)]
    pub seconds: Option<f64>,
    /// Frame of the late Transformer measurement, 200 to 1000000 (default 10000)
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(200..=1_000_000))]
    pub late_frame: Option<u64>,
    /// Weight storages to time: f32, f16 or f32,f16 (default f32,f16; f16 holds the weights as half
    /// floats, as the crate does for f16 model files)
    #[arg(long, value_name = "LIST", value_delimiter = ',', value_parser = ["f32", "f16"])]
    pub weights: Option<Vec<String>>,
    /// Thread counts of the crowd-threads table, each 1 to 64; the first is the baseline (default 1,2)
    #[arg(long, value_name = "LIST", value_delimiter = ',',
          value_parser = clap::value_parser!(u64).range(1..=64))]
    pub threads: Option<Vec<u64>>,
    /// Crowd sizes of the crowd-threads table, each 1 to 4096 (default 64,256,1024,4096)
    #[arg(long, value_name = "LIST", value_delimiter = ',',
          value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub thread_characters: Option<Vec<u64>>,
    /// Also write the report as JSON (crate benchmarks only)
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Benchmark this model file or shipped model instead
    #[arg(long, value_name = "M")]
    pub model: Option<String>,
    /// With --model: comma-separated step block sizes in rows, each 2 to 65536, one table row per size
    /// and crowd (default: the crate's, `headmotion::rnn::BLOCK_ROWS`; frames are the same for any)
    #[arg(long, value_name = "LIST", value_delimiter = ',', requires = "model",
          value_parser = clap::value_parser!(u64).range(2..=65536))]
    pub block_rows: Option<Vec<u64>>,
    /// With --model: comma-separated KV-cache storages of a Transformer, f32, f16 and/or i8, one table
    /// row per storage and crowd (default f32; f16 halves the cache and rounds it, i8 quantises it to
    /// bytes with a scale per slot and head, see `Model::with_kv_storage`)
    #[arg(long, value_name = "LIST", value_delimiter = ',', requires = "model",
          value_parser = ["f32", "f16", "i8"])]
    pub kv: Option<Vec<String>>,
    /// Kernel path: auto (the fastest this CPU has, or HEADMOTION_KERNELS), avx512, avx2 or portable;
    /// an AVX-512 machine can time the AVX2 path this way
    #[arg(long, value_name = "PATH", value_parser = ["auto", "avx512", "avx2", "portable"])]
    pub kernels: Option<String>,
}

/// The kernel path `--kernels` names, refused when this CPU cannot run it.
fn kernel_path(arg: Option<&str>) -> Result<headmotion::KernelPath, BenchFailure> {
    let p = arg
        .and_then(headmotion::KernelPath::parse)
        .unwrap_or_default();
    if !p.is_supported() {
        return Err(BenchFailure::Usage(format!(
            "--kernels {p}: this CPU cannot run the {p} kernels; use one of {} (or auto)",
            headmotion::KernelPath::supported()
                .iter()
                .map(|p| p.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    Ok(p)
}

fn seconds(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| (0.01..=600.0).contains(v))
        .ok_or_else(|| "expected a number from 0.01 to 600".to_string())
}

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

/// Time `Crowd::step` of `model` with `characters` characters for about `seconds` (each step by this
/// thread's CPU time, [`headmotion::bench::Clock`]).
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
    let warm = model.config().steady_state_steps() + 2;
    let mut crowd = Crowd::new(model, specs)?;
    for _ in 0..warm {
        crowd.step(); // the Transformer's KV windows full: its steady state
    }
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < 5 || (start.elapsed().as_secs_f64() < seconds && times.len() < 1_000_000) {
        // this thread's CPU time: other processes sharing the cores do not count (wall time elsewhere)
        let t0 = headmotion::bench::Clock::start();
        crowd.step();
        times.push(Duration::from_secs_f64(t0.elapsed()));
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

/// Run `headmotion bench` with parsed arguments and print the table; `assets` is `--assets DIR`.
///
/// # Errors
/// [`BenchFailure::Failed`] when the model or the benchmark fails.
pub fn run(args: &BenchArgs, assets: Option<&std::path::Path>) -> Result<(), BenchFailure> {
    let mut opts = if args.quick {
        headmotion::bench::Options::quick()
    } else {
        headmotion::bench::Options::default()
    };
    opts.json = args.json.clone();
    let path = kernel_path(args.kernels.as_deref())?;
    opts.path = path;
    if let Some(list) = &args.presets {
        opts.flat_presets = vec![list[0].clone()];
        opts.presets = list.clone();
    }
    if let Some(kinds) = &args.kinds {
        opts.kinds = kinds
            .iter()
            .map(|k| {
                if k.contains("transformer") {
                    ModelKind::Transformer
                } else {
                    ModelKind::Rnn
                }
            })
            .collect();
    }
    if let Some(t) = &args.threads {
        opts.thread_counts = t.iter().map(|&n| n as usize).collect();
    }
    if let Some(c) = &args.thread_characters {
        opts.thread_characters = c.iter().map(|&n| n as usize).collect();
    }
    if let Some(n) = args.late_frame {
        opts.late_frame = n;
    }
    if let Some(w) = &args.weights {
        opts.storages = w
            .iter()
            .map(|k| {
                if k == "f16" {
                    headmotion::WeightStorage::F16
                } else {
                    headmotion::WeightStorage::F32
                }
            })
            .collect();
    }
    let sizes: Option<Vec<usize>> = args
        .characters
        .as_ref()
        .map(|v| v.iter().map(|&n| n as usize).collect());
    let seconds = args.seconds;
    let model_arg = args.model.clone();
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
    let path = resolve_model_in(model_arg.as_deref(), assets)
        .map_err(|e| BenchFailure::Failed(e.to_string()))?;
    let model = load_model(&path)
        .map_err(|e| BenchFailure::Failed(e.to_string()))?
        .with_kernel_path(opts.path);
    let info = model.info();
    println!(
        "model {} ({} / {}, {} multiply-adds per row-step, weights held as {:?}, {:.1} MiB), one thread, {} kernels on {}",
        path.display(),
        info.kind.as_str(),
        info.variant.as_str(),
        model.macs_per_row_step(),
        model.storage(),
        model.weight_bytes() as f64 / (1 << 20) as f64,
        opts.path.resolve(),
        headmotion::bench::cpu_name()
    );
    let peak = headmotion::bench::peak_gflops(opts.path, 9);
    let gbps = headmotion::bench::stream_read_gbps(5);
    println!(
        "roofline limits (1 thread): sgemm peak {peak:.1} GFLOP/s, streaming read {gbps:.1} GB/s; \
         {} bytes of per-row state streamed per row-step (f32 cache)",
        model.stream_bytes_per_row_step()
    );
    println!(
        "{:>10} {:>10} {:>4} {:>8} {:>12} {:>12} {:>14} {:>16} {:>9} {:>8}",
        "characters",
        "block rows",
        "kv",
        "steps",
        "median ms",
        "p95 ms",
        "us/character",
        "fit in 40 ms",
        "bound",
        "% limit"
    );
    let blocks: Vec<usize> = match &args.block_rows {
        Some(b) => b.iter().map(|&n| n as usize).collect(),
        None => vec![model.block_rows()],
    };
    let kvs: Vec<headmotion::KvStorage> = match &args.kv {
        // clap admits only the names KvStorage::parse knows
        Some(k) => k
            .iter()
            .filter_map(|s| headmotion::KvStorage::parse(s))
            .collect(),
        None => vec![model.kv_storage()],
    };
    let combos: Vec<(usize, headmotion::KvStorage)> = blocks
        .iter()
        .flat_map(|&b| kvs.iter().map(move |&k| (b, k)))
        .collect();
    for n in sizes {
        for &(b, kv) in &combos {
            let m = Arc::new(model.with_block_rows(b).with_kv_storage(kv));
            let row =
                measure(m.clone(), n, seconds).map_err(|e| BenchFailure::Failed(e.to_string()))?;
            let med = row.median.as_secs_f64();
            let per = med / n as f64;
            let r = headmotion::bench::roofline(&m, 2 * n, med, peak, gbps);
            println!(
                "{:>10} {:>10} {:>4} {:>8} {:>12.3} {:>12.3} {:>14.1} {:>16.0} {:>9} {:>8}",
                n,
                m.block_rows(),
                kv.as_str(),
                row.steps,
                med * 1e3,
                row.p95.as_secs_f64() * 1e3,
                per * 1e6,
                if per > 0.0 {
                    0.040 / per
                } else {
                    f64::INFINITY
                },
                r.label(),
                r.fraction_of_limit()
                    .map_or("-".to_string(), |f| format!("{:.1}%", 100.0 * f))
            );
            if let Some(us) = slow_alone_us(&m, 2 * n, seconds.min(1.0)) {
                println!(
                    "{:>10} slow layer alone (SPEC 9.8): {:.3} us per character-step, {:.2}% of this step",
                    "",
                    us,
                    100.0 * us / (per * 1e6)
                );
            }
        }
    }
    Ok(())
}

/// CPU time (us) per character-step of `model`'s slow layer alone (SPEC 9.8: knots and offsets of
/// `rows` rows at amplitude 1, what [`headmotion::Generator::step`] adds), or `None` without one.
fn slow_alone_us(model: &headmotion::Model, rows: usize, seconds: f64) -> Option<f64> {
    let w = model.slow_layer()?;
    let d = model.config().width();
    let mut st = headmotion::slow::SlowState::new(w, model.info().slow.hold, rows).ok()?;
    for r in 0..rows {
        st.start(w, r, headmotion::latent::latent_key(0, r as u64));
    }
    let mut out = vec![0.0f32; d];
    let (mut t, mut sink, mut spent) = (1u64, 0.0f32, 0.0f64);
    let start = Instant::now();
    while t < 20 || (start.elapsed().as_secs_f64() < seconds && t < 10_000_000) {
        let c = headmotion::bench::Clock::start(); // 64 steps per reading: the clock costs about a microsecond
        for _ in 0..64 {
            for r in 0..rows {
                st.offset(w, r, t, 1.0, &mut out);
                sink += out[0];
            }
            t += 1;
        }
        spent += c.elapsed();
    }
    std::hint::black_box(sink);
    Some(spent / (t - 1) as f64 / (rows as f64 / 2.0) * 1e6)
}
