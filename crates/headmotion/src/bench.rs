//! Benchmarks of the generator on this machine, single-threaded: per-frame step time for one pair and
//! for crowds, both kinds, paper and cpu presets (random weights of the right shapes), achieved GFLOP/s
//! next to a measured single-core sgemm peak, and the Transformer's frame cost early vs late in a stream.
//!
//! Used by `cargo bench -p headmotion` (`benches/step.rs`) and the CLI's `headmotion bench`. Times are
//! medians over repeated steps; FLOPs count 2 per multiply-add of the per-frame graph
//! ([`ModelConfig::macs_per_row_step`]).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::animator::{CharacterSpec, Crowd};
use crate::config::{ModelConfig, ModelKind};
use crate::error::Error;
use crate::face::Face;
use crate::kernels::cpu::{fma_peak_gflops, KernelPath};
use crate::kernels::linear::sgemm_peak_gflops;
use crate::kernels::linear::WeightStorage;
use crate::landmarks::template_face;
use crate::model::Model;

/// What to measure.
#[derive(Clone, Debug)]
pub struct Options {
    /// Presets to run: `"cpu"`, `"paper"`.
    pub presets: Vec<String>,
    /// Kinds to run.
    pub kinds: Vec<ModelKind>,
    /// Crowd sizes in characters (1 = one pair).
    pub characters: Vec<usize>,
    /// Time spent stepping each case (after warm-up).
    pub seconds_per_case: f64,
    /// Frame at which the late Transformer cost is measured (default 10,000).
    pub late_frame: u64,
    /// Presets for the early/late Transformer comparison.
    pub flat_presets: Vec<String>,
    /// Where to write the JSON report (`None`: don't).
    pub json: Option<PathBuf>,
    /// Weight storages to time each case with (f32, and half as an f16 file is held).
    pub storages: Vec<WeightStorage>,
    /// Crowd sizes of the threads table (`cpu` preset, f32; Transformer crowds up to 1,024); empty: no
    /// threads table.
    pub thread_characters: Vec<usize>,
    /// Thread counts of the threads table ([`Crowd::with_threads`]); the first is the baseline.
    pub thread_counts: Vec<usize>,
    /// The kernel path every model runs ([`Model::with_kernel_path`]; `Auto`: the process default).
    pub path: KernelPath,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            presets: vec!["cpu".into(), "paper".into()],
            kinds: vec![ModelKind::Rnn, ModelKind::Transformer],
            characters: vec![1, 64, 256],
            seconds_per_case: 1.0,
            late_frame: 10_000,
            flat_presets: vec!["cpu".into()],
            json: None,
            storages: vec![WeightStorage::F32, WeightStorage::F16],
            thread_characters: vec![64, 256, 1024, 4096],
            thread_counts: vec![1, 2],
            path: KernelPath::Auto,
        }
    }
}

impl Options {
    /// A fast smoke run (cpu preset, small crowds, short timings).
    pub fn quick() -> Self {
        Options {
            presets: vec!["cpu".into()],
            characters: vec![1, 8],
            seconds_per_case: 0.1,
            late_frame: 1_000,
            thread_characters: vec![64],
            ..Options::default()
        }
    }
}

/// One timed case.
#[derive(Clone, Debug)]
pub struct Case {
    /// `suhmo-rnn` or `suhmo-transformer`.
    pub kind: ModelKind,
    /// Preset name.
    pub preset: String,
    /// How the weights were held.
    pub storage: WeightStorage,
    /// Characters (pairs); rows = 2x.
    pub characters: usize,
    /// Median seconds per crowd step.
    pub step_s: f64,
    /// Steps timed.
    pub steps: usize,
    /// Achieved GFLOP/s.
    pub gflops: f64,
    /// `gflops / sgemm peak`.
    pub frac_peak: f64,
    /// Characters one core animates at 25 fps (`characters / (25 * step_s)`).
    pub chars_per_core_25fps: f64,
    /// Bytes of per-row state streamed per step, all rows.
    pub stream_bytes: usize,
    /// Roofline against the report's peak and bandwidth (set once both are measured).
    pub roofline: Option<Roofline>,
}

/// One crowd stepped on several threads ([`Crowd::with_threads`]), timed by the wall clock.
#[derive(Clone, Debug)]
pub struct ThreadCase {
    /// `suhmo-rnn` or `suhmo-transformer`.
    pub kind: ModelKind,
    /// Characters.
    pub characters: usize,
    /// Threads.
    pub threads: usize,
    /// Median wall seconds per crowd step.
    pub step_s: f64,
    /// Steps timed.
    pub steps: usize,
    /// Wall time of the first thread count's row over this row's.
    pub speedup: f64,
}

/// Transformer cost early and late in one pair's stream.
#[derive(Clone, Debug)]
pub struct Flat {
    /// Preset name.
    pub preset: String,
    /// Context window W.
    pub context: usize,
    /// Median step seconds around frame 100.
    pub early_s: f64,
    /// Median step seconds around `late_frame`.
    pub late_s: f64,
    /// The late frame.
    pub late_frame: u64,
}

/// Everything measured.
#[derive(Clone, Debug)]
pub struct Report {
    /// CPU model name.
    pub cpu: String,
    /// The kernel path that ran (resolved: never `Auto`).
    pub path: KernelPath,
    /// Whether the AVX-512 kernels ran (`path == Avx512`).
    pub avx512: bool,
    /// Single-core f32 FMA peak of the linear microkernel on L1-resident data.
    pub sgemm_peak_gflops: f64,
    /// Single-core f32 FMA throughput of a register-only loop on the same path
    /// ([`fma_peak_gflops`]): the core's ceiling, against which the microkernel's peak is judged.
    pub fma_peak_gflops: f64,
    /// Single-core streaming read bandwidth, GB/s ([`stream_read_gbps`]).
    pub stream_read_gbps: f64,
    /// Step timings.
    pub cases: Vec<Case>,
    /// Transformer early/late frame cost.
    pub flat: Vec<Flat>,
    /// Crowds on several threads.
    pub threaded: Vec<ThreadCase>,
}

fn config(kind: ModelKind, preset: &str) -> Result<ModelConfig, Error> {
    match preset {
        "paper" => Ok(ModelConfig::paper(kind)),
        "cpu" => Ok(ModelConfig::cpu(kind)),
        other => Err(Error::BadArgument(format!(
            "unknown preset `{other}`; use `cpu` or `paper`"
        ))),
    }
}

/// A stopwatch over this thread's CPU time (Linux `CLOCK_THREAD_CPUTIME_ID`), so other processes sharing
/// the cores do not inflate the numbers; wall time elsewhere.
#[derive(Clone, Copy)]
pub struct Clock {
    wall: Instant,
    cpu: Option<f64>,
}

#[cfg(all(target_os = "linux", target_pointer_width = "64"))]
fn thread_cpu_seconds() -> Option<f64> {
    #[repr(C)]
    struct Timespec {
        sec: i64,
        nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec { sec: 0, nsec: 0 };
    // SAFETY: clock_gettime writes one timespec (two 64-bit fields on 64-bit Linux) into `ts`.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.sec as f64 + ts.nsec as f64 * 1e-9)
}

#[cfg(not(all(target_os = "linux", target_pointer_width = "64")))]
fn thread_cpu_seconds() -> Option<f64> {
    None
}

/// [`sgemm_peak_gflops`] on `path` timed by [`Clock`] (thread CPU time where the OS offers it).
pub fn peak_gflops(path: KernelPath, reps: usize) -> f64 {
    sgemm_peak_gflops(path, reps, Clock::start, Clock::elapsed)
}

/// [`fma_peak_gflops`] on `path` timed by [`Clock`].
pub fn core_fma_gflops(path: KernelPath, reps: usize) -> f64 {
    fma_peak_gflops(path, reps, Clock::start, Clock::elapsed)
}

/// Bytes of the streaming-read buffer of [`stream_read_gbps`]: 256 MiB, far beyond any cache.
pub const STREAM_BYTES: usize = 256 << 20;

/// Single-core streaming read bandwidth in GB/s (1e9 bytes), the roofline's memory limit, with a
/// documented method: one pass summing a [`STREAM_BYTES`] f32 buffer (written once first, so its pages
/// exist) with 16 independent accumulators (the loop vectorises; far more loads in flight than DRAM
/// needs), `reps` passes (at least 3), each timed by [`Clock`]; returns the **fastest** pass, as
/// [`peak_gflops`] does, so a noisy pass lowers nothing.
pub fn stream_read_gbps(reps: usize) -> f64 {
    let n = STREAM_BYTES / 4;
    let buf: Vec<f32> = (0..n).map(|i| (i & 7) as f32).collect();
    let mut best = f64::INFINITY;
    let mut sink = 0.0f32;
    for _ in 0..reps.max(3) {
        let t = Clock::start();
        let mut acc = [0.0f32; 16];
        for c in buf.chunks_exact(16) {
            for j in 0..16 {
                acc[j] += c[j];
            }
        }
        sink += acc.iter().sum::<f32>();
        best = best.min(t.elapsed());
    }
    std::hint::black_box(sink);
    STREAM_BYTES as f64 / best / 1e9
}

/// The roofline of one timed case: which limit bounds it and how close it comes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Roofline {
    /// Seconds the arithmetic needs at the sgemm peak.
    pub compute_s: f64,
    /// Seconds the streamed per-row state needs at the read bandwidth
    /// ([`ModelConfig::stream_bytes_per_row_step`]; the weights are shared and cache-resident).
    pub memory_s: f64,
    /// `true` when the memory limit is the larger (bandwidth-bound).
    pub bandwidth_bound: bool,
    /// The larger limit over the measured time: the fraction of the bounding limit reached.
    pub fraction: f64,
}

/// The roofline of a step of `rows` rows of `model` (its KV storage counted) measured at `step_s`
/// seconds, against `peak_gflops` and `gbps`.
pub fn roofline(model: &Model, rows: usize, step_s: f64, peak_gflops: f64, gbps: f64) -> Roofline {
    let flops = 2.0 * model.macs_per_row_step() as f64 * rows as f64;
    let bytes = model.stream_bytes_per_row_step() as f64 * rows as f64;
    roofline_of(flops, bytes, step_s, peak_gflops, gbps)
}

/// The roofline of a step of `flops` arithmetic and `bytes` of streamed state measured at `step_s`.
pub fn roofline_of(flops: f64, bytes: f64, step_s: f64, peak_gflops: f64, gbps: f64) -> Roofline {
    let compute_s = flops / (peak_gflops * 1e9);
    let memory_s = bytes / (gbps * 1e9);
    let bandwidth_bound = memory_s > compute_s;
    let fraction = compute_s.max(memory_s) / step_s;
    Roofline {
        compute_s,
        memory_s,
        bandwidth_bound,
        fraction,
    }
}

impl Roofline {
    /// Bandwidth-bound by this count yet faster than the DRAM bandwidth allows: the streamed state was
    /// in cache (small crowds), so no DRAM fraction applies ([`Roofline::label`] says `cache`).
    pub fn in_cache(&self) -> bool {
        self.bandwidth_bound && self.fraction > 1.0
    }

    /// `compute`, `memory` (DRAM bandwidth) or `cache` (see [`Roofline::in_cache`]).
    pub fn label(&self) -> &'static str {
        if self.in_cache() {
            "cache"
        } else if self.bandwidth_bound {
            "memory"
        } else {
            "compute"
        }
    }

    /// The fraction of the bounding limit reached, `None` when the data was in cache.
    pub fn fraction_of_limit(&self) -> Option<f64> {
        (!self.in_cache()).then_some(self.fraction)
    }
}

impl Clock {
    /// Starts the stopwatch.
    pub fn start() -> Clock {
        Clock {
            wall: Instant::now(),
            cpu: thread_cpu_seconds(),
        }
    }

    /// Seconds of this thread's CPU time since start (wall time where unavailable).
    pub fn elapsed(&self) -> f64 {
        match (self.cpu, thread_cpu_seconds()) {
            (Some(a), Some(b)) => b - a,
            _ => self.wall.elapsed().as_secs_f64(),
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    v[v.len() / 2]
}

fn crowd(model: Arc<Model>, n: usize) -> Result<Crowd, Error> {
    crowd_threads(model, n, 1)
}

fn crowd_threads(model: Arc<Model>, n: usize, threads: usize) -> Result<Crowd, Error> {
    let face = Face::normalised(&template_face())?;
    Crowd::with_threads(
        model,
        (0..n)
            .map(|s| CharacterSpec::new(face.clone(), s as u64))
            .collect(),
        threads,
    )
}

/// Median seconds per `c.step()` over at least `min_steps` steps and about `seconds` of wall time,
/// each step timed by `start()` / `elapsed(&started)`; returns it with the number of steps.
fn time_steps_by<T>(
    c: &mut Crowd,
    seconds: f64,
    min_steps: usize,
    start: impl Fn() -> T,
    elapsed: impl Fn(&T) -> f64,
) -> (f64, usize) {
    let mut times = Vec::new();
    let budget = Duration::from_secs_f64(seconds);
    let t0 = Instant::now();
    while times.len() < min_steps || (t0.elapsed() < budget && times.len() < 100_000) {
        let t = start();
        c.step();
        times.push(elapsed(&t));
    }
    let n = times.len();
    (median(times), n)
}

/// Steps timed by this thread's CPU clock ([`Clock`]): other processes sharing the core count less.
fn time_steps(c: &mut Crowd, seconds: f64, min_steps: usize) -> (f64, usize) {
    time_steps_by(c, seconds, min_steps, Clock::start, Clock::elapsed)
}

/// Steps timed by the wall clock (the other threads' work counts; this thread's CPU time would not).
fn time_steps_wall(c: &mut Crowd, seconds: f64, min_steps: usize) -> (f64, usize) {
    time_steps_by(c, seconds, min_steps, Instant::now, |t| {
        t.elapsed().as_secs_f64()
    })
}

/// Runs the benchmarks (prints nothing; see [`Report::table`]). Writes `opts.json` if set.
///
/// Errors: an unknown preset, an unwritable JSON path, or state that cannot be allocated.
pub fn run(opts: &Options) -> Result<Report, Error> {
    // the peak is the best of several runs, measured before and after the cases (the larger is kept), so
    // no case is reported against a peak lower than another run of the same kernel reached
    let path = opts.path.resolve();
    let peak_before = peak_gflops(path, 9);
    let mut cases = Vec::new();
    for preset in &opts.presets {
        for &kind in &opts.kinds {
            let cfg = config(kind, preset)?;
            let base = Model::random(cfg, 1)?.with_kernel_path(path);
            let macs = cfg.macs_per_row_step() as f64;
            for &storage in &opts.storages {
                let model = Arc::new(base.with_storage(storage));
                for &n in &opts.characters {
                    let mut c = crowd(model.clone(), n)?;
                    for _ in 0..cfg.steady_state_steps() + 2 {
                        c.step(); // full KV windows: the Transformer's steady state
                    }
                    let (step_s, steps) = time_steps(&mut c, opts.seconds_per_case, 3);
                    let gflops = 2.0 * macs * (2 * n) as f64 / step_s / 1e9;
                    cases.push(Case {
                        kind,
                        preset: preset.clone(),
                        storage,
                        characters: n,
                        step_s,
                        steps,
                        gflops,
                        frac_peak: gflops,
                        chars_per_core_25fps: n as f64 / (25.0 * step_s),
                        stream_bytes: cfg.stream_bytes_per_row_step() * 2 * n,
                        roofline: None,
                    });
                }
            }
        }
    }
    let mut flat = Vec::new();
    if opts.kinds.contains(&ModelKind::Transformer) {
        for preset in &opts.flat_presets {
            let cfg = config(ModelKind::Transformer, preset)?;
            let context = match cfg {
                ModelConfig::Transformer(t) => t.context,
                ModelConfig::Rnn(_) => 0,
            };
            let model = Arc::new(Model::random(cfg, 2)?.with_kernel_path(path));
            let mut c = crowd(model, 1)?;
            let window = 50usize;
            let at = |c: &mut Crowd, frame: u64| {
                while c.frame_index(0) < frame {
                    c.step();
                }
                let mut v = Vec::with_capacity(window);
                for _ in 0..window {
                    let t = Clock::start();
                    c.step();
                    v.push(t.elapsed());
                }
                median(v)
            };
            let early_s = at(&mut c, 100);
            let late_frame = opts.late_frame.max(200);
            let late_s = at(&mut c, late_frame);
            flat.push(Flat {
                preset: preset.clone(),
                context,
                early_s,
                late_s,
                late_frame,
            });
        }
    }
    let mut threaded = Vec::new();
    for &kind in &opts.kinds {
        let model = Arc::new(Model::random(config(kind, "cpu")?, 3)?.with_kernel_path(path));
        for &n in &opts.thread_characters {
            if kind == ModelKind::Transformer && n > 1024 {
                continue; // 131 KB of KV cache per row: 4,096 characters would need 1 GB
            }
            let mut base = None;
            for &t in &opts.thread_counts {
                let mut c = crowd_threads(model.clone(), n, t)?;
                for _ in 0..model.config().steady_state_steps() + 2 {
                    c.step();
                }
                let (step_s, steps) = time_steps_wall(&mut c, opts.seconds_per_case, 3);
                let b = *base.get_or_insert(step_s);
                threaded.push(ThreadCase {
                    kind,
                    characters: n,
                    threads: c.threads(),
                    step_s,
                    steps,
                    speedup: b / step_s,
                });
            }
        }
    }
    let peak = peak_before.max(peak_gflops(path, 9));
    let fma = core_fma_gflops(path, 5);
    let gbps = stream_read_gbps(5);
    for c in &mut cases {
        c.frac_peak /= peak;
        let flops = c.gflops * 1e9 * c.step_s;
        c.roofline = Some(roofline_of(
            flops,
            c.stream_bytes as f64,
            c.step_s,
            peak,
            gbps,
        ));
    }
    let report = Report {
        cpu: cpu_name(),
        path,
        avx512: path == KernelPath::Avx512,
        sgemm_peak_gflops: peak,
        fma_peak_gflops: fma,
        stream_read_gbps: gbps,
        cases,
        flat,
        threaded,
    };
    if let Some(path) = &opts.json {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|source| Error::Io {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        std::fs::write(path, report.to_json()).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
    }
    Ok(report)
}

fn storage_name(s: WeightStorage) -> &'static str {
    match s {
        WeightStorage::F32 => "f32",
        WeightStorage::F16 => "f16",
    }
}

/// The CPU model name (`/proc/cpuinfo`; `unknown` elsewhere), printed beside every benchmark.
pub fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

impl Report {
    /// The report as a plain-text table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "cpu: {} | kernels: {} | single-core sgemm peak: {:.1} GFLOP/s ({:.0}% of the core's register-only FMA loop, {:.1} GFLOP/s), streaming read {:.1} GB/s (1 thread)",
            self.cpu, self.path, self.sgemm_peak_gflops, 100.0 * self.sgemm_peak_gflops / self.fma_peak_gflops, self.fma_peak_gflops, self.stream_read_gbps
        );
        let _ = writeln!(
            s,
            "{:<18} {:<6} {:<7} {:>6} {:>11} {:>11} {:>9} {:>7} {:>14} {:>9} {:>8}",
            "kind",
            "preset",
            "weights",
            "chars",
            "step ms",
            "us/char",
            "GFLOP/s",
            "% peak",
            "chars@25fps",
            "bound",
            "% limit"
        );
        for c in &self.cases {
            let (bound, frac) = match c.roofline {
                Some(r) => (
                    r.label(),
                    r.fraction_of_limit()
                        .map_or("-".to_string(), |f| format!("{:.1}%", 100.0 * f)),
                ),
                None => ("-", "-".to_string()),
            };
            let _ = writeln!(
                s,
                "{:<18} {:<6} {:<7} {:>6} {:>11.3} {:>11.2} {:>9.1} {:>6.1}% {:>14.0} {:>9} {:>8}",
                c.kind.as_str(),
                c.preset,
                storage_name(c.storage),
                c.characters,
                c.step_s * 1e3,
                c.step_s * 1e6 / c.characters as f64,
                c.gflops,
                100.0 * c.frac_peak,
                c.chars_per_core_25fps,
                bound,
                frac
            );
        }
        if !self.threaded.is_empty() {
            let _ = writeln!(
                s,
                "crowd threads (cpu preset, f32, wall clock):\n{:<18} {:>6} {:>8} {:>11} {:>11} {:>9}",
                "kind", "chars", "threads", "step ms", "us/char", "speed-up"
            );
            for c in &self.threaded {
                let _ = writeln!(
                    s,
                    "{:<18} {:>6} {:>8} {:>11.3} {:>11.2} {:>8.2}x",
                    c.kind.as_str(),
                    c.characters,
                    c.threads,
                    c.step_s * 1e3,
                    c.step_s * 1e6 / c.characters as f64,
                    c.speedup
                );
            }
        }
        for f in &self.flat {
            let _ = writeln!(
                s,
                "transformer {} (context {}): one pair, frame 100: {:.3} ms, frame {}: {:.3} ms (x{:.2})",
                f.preset,
                f.context,
                f.early_s * 1e3,
                f.late_frame,
                f.late_s * 1e3,
                f.late_s / f.early_s
            );
        }
        s
    }

    /// The report as JSON.
    pub fn to_json(&self) -> String {
        let cases: Vec<_> = self
            .cases
            .iter()
            .map(|c| {
                serde_json::json!({
                    "kind": c.kind.as_str(), "preset": c.preset, "weights": storage_name(c.storage), "characters": c.characters, "rows": 2 * c.characters,
                    "step_ms_median": c.step_s * 1e3, "steps_timed": c.steps, "gflops": c.gflops,
                    "fraction_of_peak": c.frac_peak, "characters_per_core_at_25fps": c.chars_per_core_25fps,
                    "stream_bytes_per_step": c.stream_bytes,
                    "bound": c.roofline.map(|r| r.label()),
                    "fraction_of_limit": c.roofline.and_then(|r| r.fraction_of_limit()),
                })
            })
            .collect();
        let flat: Vec<_> = self
            .flat
            .iter()
            .map(|f| {
                serde_json::json!({
                    "preset": f.preset, "context": f.context, "frame_100_ms": f.early_s * 1e3,
                    "late_frame": f.late_frame, "late_frame_ms": f.late_s * 1e3, "ratio": f.late_s / f.early_s,
                })
            })
            .collect();
        let threaded: Vec<_> = self
            .threaded
            .iter()
            .map(|c| {
                serde_json::json!({
                    "kind": c.kind.as_str(), "preset": "cpu", "weights": "f32", "characters": c.characters,
                    "threads": c.threads, "step_ms_median_wall": c.step_s * 1e3, "steps_timed": c.steps,
                    "speedup_over_first": c.speedup,
                })
            })
            .collect();
        let v = serde_json::json!({
            "cpu": self.cpu, "kernels": self.path.as_str(), "avx512": self.avx512, "threads": 1,
            "sgemm_peak_gflops": self.sgemm_peak_gflops, "fma_peak_gflops": self.fma_peak_gflops, "stream_read_gbps": self.stream_read_gbps, "cases": cases, "transformer_flat": flat,
            "crowd_threads": threaded,
        });
        serde_json::to_string_pretty(&v).unwrap_or_default()
    }
}
