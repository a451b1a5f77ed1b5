//! `headmotion-bench-rust --weights W.safetensors --start S.safetensors [--chars 1,64,256] [--seconds 1]
//! [--min-steps 5] [--runtimes crate,candle] [--late-frames 100,1000,10000]`
//!
//! The Rust half of `bench/compare.py` (issue 9): times one generated frame for every row of a crowd
//! (a character = one pair = 2 rows) in the headmotion crate (`Generator::step`) and in candle
//! (`net.rs`, the same graphs written with candle ops) on the same weights file, one thread
//! (`RAYON_NUM_THREADS=1` for candle), and prints one JSON object on stdout:
//!
//! - `cases`: `{runtime, characters, us_cpu, us_wall, steps}`: medians of per-step thread CPU time and
//!   wall time after warm-up; the Transformer in its steady state (full KV windows: the crate steps `W`
//!   warm-up frames, candle starts from full random windows); candle on a semantic model steps the
//!   check rows' inputs tiled to every row with the first check step's draws held fixed (latent,
//!   activity innovation, knot innovations; the RNN from its `init` on them), its step the whole
//!   semantic step of `net::Semantic` (the slow layer's knot advance on every `slow_hold`-th frame);
//! - `checks`: max abs difference of the first free-running frames of pair 0 from PyTorch's
//!   (`torch.pos (S,2,136)` of the start file, same start `start.frames`, `start.vel0 (R,136)`); for a
//!   semantic (v2) model candle instead chains the steps of PyTorch's `Stream.advance` in the start file
//!   (`step.*`: the same state and draws; free-running frames cannot match, the noise is drawn
//!   differently) and reports the max abs difference of the tokens and the landmarks over all of them;
//!   the crate free-runs with its own noise (the report prints n/a);
//! - `crate`: allocations per step (a counting global allocator), state bytes per character, bytes
//!   held by the loaded model, the crate's sgemm peak, the Transformer's one-pair frame cost at the
//!   `--late-frames`, and candle's allocations per step for comparison.

#[cfg(feature = "candle")]
mod net;

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicIsize, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

#[cfg(feature = "candle")]
use candle_core::{Device, Tensor};
use headmotion::bench::Clock;
use headmotion::{Generator, Model};
use serde_json::json;

/// Counts allocations and live bytes of the whole process.
struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);
static LIVE: AtomicIsize = AtomicIsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        LIVE.fetch_add(l.size() as isize, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size() as isize, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        LIVE.fetch_add(l.size() as isize, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        LIVE.fetch_add(new as isize - l.size() as isize, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// What can go wrong; each message names the fix.
#[derive(Debug)]
enum BenchError {
    Args(String),
    Crate(headmotion::Error),
    #[cfg(feature = "candle")]
    Candle(candle_core::Error),
}

impl std::fmt::Display for BenchError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BenchError::Args(m) => write!(f, "{m}"),
            BenchError::Crate(e) => write!(f, "headmotion: {e}"),
            #[cfg(feature = "candle")]
            BenchError::Candle(e) => write!(
                f,
                "candle: {e} (re-run bench/compare.py to rewrite the weights and start files)"
            ),
        }
    }
}

impl From<headmotion::Error> for BenchError {
    fn from(e: headmotion::Error) -> Self {
        BenchError::Crate(e)
    }
}

#[cfg(feature = "candle")]
impl From<candle_core::Error> for BenchError {
    fn from(e: candle_core::Error) -> Self {
        BenchError::Candle(e)
    }
}

struct Args {
    weights: PathBuf,
    start: PathBuf,
    chars: Vec<usize>,
    seconds: f64,
    min_steps: usize,
    runtimes: Vec<String>,
    late_frames: Vec<u64>,
}

fn parse_args() -> Result<Args, BenchError> {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let value = |flag: &str| {
        argv.iter()
            .position(|a| a == flag)
            .and_then(|i| argv.get(i + 1))
            .cloned()
    };
    let list = |flag: &str, default: &str| -> Result<Vec<u64>, BenchError> {
        value(flag)
            .unwrap_or_else(|| default.into())
            .split(',')
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.trim().parse::<u64>().map_err(|_| {
                    BenchError::Args(format!("{flag} needs a comma list of integers, got `{s}`"))
                })
            })
            .collect()
    };
    let weights = value("--weights")
        .ok_or_else(|| BenchError::Args("missing --weights FILE.safetensors".into()))?;
    let start = value("--start").ok_or_else(|| {
        BenchError::Args("missing --start FILE (written by bench/compare.py)".into())
    })?;
    let chars: Vec<usize> = list("--chars", "1,64,256")?
        .into_iter()
        .map(|c| c as usize)
        .collect();
    if chars.is_empty() || chars.iter().any(|&c| c == 0 || c > 4096) {
        return Err(BenchError::Args(
            "--chars needs crowd sizes in 1..=4096".into(),
        ));
    }
    let seconds: f64 = value("--seconds")
        .unwrap_or_else(|| "1".into())
        .parse()
        .map_err(|_| BenchError::Args("--seconds needs a number".into()))?;
    if !(0.001..=600.0).contains(&seconds) {
        return Err(BenchError::Args("--seconds must be in 0.001..=600".into()));
    }
    let min_steps = list("--min-steps", "5")?
        .first()
        .copied()
        .unwrap_or(5)
        .max(1) as usize;
    let runtimes: Vec<String> = value("--runtimes")
        .unwrap_or_else(|| "crate,candle".into())
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    if let Some(r) = runtimes.iter().find(|r| *r != "crate" && *r != "candle") {
        return Err(BenchError::Args(format!(
            "unknown runtime `{r}`: use crate, candle"
        )));
    }
    let late_frames = list("--late-frames", "100,1000,10000")?;
    Ok(Args {
        weights: weights.into(),
        start: start.into(),
        chars,
        seconds,
        min_steps,
        runtimes,
        late_frames,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Times `step` like `bench/compare.py` does: at least `min_steps` calls and `seconds` of wall time.
/// The 10th and 90th percentile of per-step thread CPU times of the last [`time_steps`] call (the
/// spread the report prints beside the medians).
/// Also their mean (which includes the rare steps a median leaves out, such as the slow layer's knot
/// advance every `slow_hold` frames).
static SPREAD: std::sync::Mutex<(f64, f64, f64)> = std::sync::Mutex::new((0.0, 0.0, 0.0));

fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

fn time_steps(
    mut step: impl FnMut() -> Result<(), BenchError>,
    seconds: f64,
    min_steps: usize,
) -> Result<(f64, f64, usize), BenchError> {
    let (mut cpu, mut wall) = (Vec::new(), Vec::new());
    let t0 = Instant::now();
    while cpu.len() < min_steps || (t0.elapsed().as_secs_f64() < seconds && cpu.len() < 20_000) {
        let (c, w) = (Clock::start(), Instant::now());
        step()?;
        cpu.push(c.elapsed() * 1e6);
        wall.push(w.elapsed().as_secs_f64() * 1e6);
    }
    let n = cpu.len();
    *SPREAD.lock().unwrap() = (
        percentile(&cpu, 0.1),
        percentile(&cpu, 0.9),
        cpu.iter().sum::<f64>() / n as f64,
    );
    Ok((median(cpu), median(wall), n))
}

/// Allocations per call of `step`, averaged over `n` calls.
fn allocs_per_step(
    mut step: impl FnMut() -> Result<(), BenchError>,
    n: usize,
) -> Result<f64, BenchError> {
    let a0 = ALLOCS.load(Ordering::Relaxed);
    for _ in 0..n {
        step()?;
    }
    Ok((ALLOCS.load(Ordering::Relaxed) - a0) as f64 / n as f64)
}

/// The start rows: `frames`, `vel0` `(R, 136)` and PyTorch's first frames of pair 0 `(S, 2, 136)`.
struct Start {
    frames: Vec<Vec<f32>>,
    vel0: Vec<Vec<f32>>,
    torch_pos: Vec<f32>,
    check_steps: usize,
}

impl Start {
    fn load(path: &PathBuf) -> Result<Start, BenchError> {
        let bad = |why: String| {
            BenchError::Args(format!(
                "{}: {why}; re-run bench/compare.py to rewrite it",
                path.display()
            ))
        };
        let bytes = std::fs::read(path).map_err(|e| bad(format!("cannot read ({e})")))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| bad(format!("not safetensors ({e})")))?;
        let get = |n: &str| -> Result<(Vec<usize>, Vec<f32>), BenchError> {
            let t = st
                .tensor(n)
                .map_err(|_| bad(format!("tensor `{n}` missing")))?;
            if t.dtype() != safetensors::Dtype::F32 {
                return Err(bad(format!("tensor `{n}` is not F32")));
            }
            let v = t
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            Ok((t.shape().to_vec(), v))
        };
        let rows = |n: &str| -> Result<Vec<Vec<f32>>, BenchError> {
            let (shape, v) = get(n)?;
            if shape.len() != 2 || shape[1] != 136 || shape[0] == 0 {
                return Err(bad(format!("tensor `{n}` must be (R, 136), is {shape:?}")));
            }
            Ok(v.chunks_exact(136).map(<[f32]>::to_vec).collect())
        };
        let (frames, vel0) = (rows("start.frames")?, rows("start.vel0")?);
        let (pshape, torch_pos) = get("torch.pos")?;
        if frames.len() != vel0.len() || pshape.len() != 3 || pshape[1] != 2 || pshape[2] != 136 {
            return Err(bad(format!(
                "start.vel0 or torch.pos (S, 2, 136) has the wrong shape ({pshape:?})"
            )));
        }
        Ok(Start {
            frames,
            vel0,
            torch_pos,
            check_steps: pshape[0],
        })
    }

    fn rows(&self) -> usize {
        self.frames.len()
    }

    /// Tokens `[P, V]` of the first `rows` rows as a candle tensor `(rows, 272)`.
    #[cfg(feature = "candle")]
    fn tokens(&self, rows: usize) -> Result<Tensor, BenchError> {
        let mut v = Vec::with_capacity(rows * 272);
        for r in 0..rows {
            v.extend_from_slice(&self.frames[r]);
            v.extend_from_slice(&self.vel0[r]);
        }
        Ok(Tensor::from_vec(v, (rows, 272), &Device::Cpu)?)
    }

    fn generator(&self, model: &Arc<Model>, chars: usize) -> Result<Generator, BenchError> {
        let mut g = Generator::new(model.clone(), chars)?;
        let arr = |v: &Vec<f32>| -> [f32; 136] {
            let mut a = [0.0; 136];
            a.copy_from_slice(v);
            a
        };
        for p in 0..chars {
            let (f0, f1) = (arr(&self.frames[2 * p]), arr(&self.frames[2 * p + 1]));
            let (v0, v1) = (arr(&self.vel0[2 * p]), arr(&self.vel0[2 * p + 1]));
            // landmark models (the random-init presets) ignore the reference faces; give frame 0
            g.start_pair(p, [&f0, &f1], [&v0, &v1], [&f0, &f1], None);
        }
        Ok(g)
    }
}

/// A semantic model's check from the start file (`bench/compare.py` `semantic_check`): PyTorch's
/// `Stream.advance` on 2 keyed rows for `K` steps. The inputs at its first step (`step.x (2, 2D)`,
/// `step.partner`, the rows' constants `step.s_ref`, `step.centre`, `step.ref_pose`, `step.ident`, and
/// as the model has them `step.origin`, `step.z0`, `step.level`, the carry `step.t`, `step.knots`,
/// `step.u`, the state tensors `step.<name>` of [`net::Net::state_names`]), every step's draws
/// (`step.z (K, 2, L)`, `step.act_n (K, 2, 1)`, `step.slow_n (K, 2, S)`) and its results
/// (`step.x_out (K, 2, 2D)`, `step.pos (K, 2, 136)`).
#[cfg(feature = "candle")]
struct SemanticCheck {
    x: Tensor,
    partner: Tensor,
    rows: net::Rows,
    t: u64,
    knots: Option<Tensor>,
    u: Option<Tensor>,
    state: Vec<Tensor>,
    z: Tensor,
    act_n: Option<Tensor>,
    slow_n: Option<Tensor>,
    x_out: Tensor,
    pos: Tensor,
}

#[cfg(feature = "candle")]
impl SemanticCheck {
    fn load(path: &PathBuf, net: &net::Net) -> Result<SemanticCheck, BenchError> {
        let t = candle_core::safetensors::load(path, &Device::Cpu)?;
        let opt = |n: &str| t.get(&format!("step.{n}")).cloned();
        let get = |n: &str| -> Result<Tensor, BenchError> {
            opt(n).ok_or_else(|| {
                BenchError::Args(format!(
                    "{}: tensor `step.{n}` missing; re-run bench/compare.py to rewrite it",
                    path.display()
                ))
            })
        };
        let rows = net::Rows {
            s_ref: get("s_ref")?,
            centre: get("centre")?,
            ref_pose: get("ref_pose")?,
            ident: get("ident")?,
            origin: opt("origin"),
            z0: opt("z0"),
            level: opt("level"),
        };
        let state = net
            .state_names()
            .iter()
            .map(|n| get(n))
            .collect::<Result<_, _>>()?;
        let frame = match opt("t") {
            Some(t) => t
                .flatten_all()?
                .to_vec1::<i64>()?
                .first()
                .copied()
                .unwrap_or(0)
                .max(0) as u64,
            None => 0,
        };
        Ok(SemanticCheck {
            x: get("x")?,
            partner: get("partner")?.to_dtype(candle_core::DType::U32)?,
            rows,
            t: frame,
            knots: opt("knots"),
            u: opt("u"),
            state,
            z: get("z")?,
            act_n: opt("act_n"),
            slow_n: opt("slow_n"),
            x_out: get("x_out")?,
            pos: get("pos")?,
        })
    }

    /// The number of steps `K`.
    fn steps(&self) -> Result<usize, BenchError> {
        Ok(self.z.dim(0)?)
    }

    /// The carry at the first step.
    fn carry(&self) -> net::Carry {
        net::Carry {
            t: self.t,
            knots: self.knots.clone(),
            u: self.u.clone(),
        }
    }

    /// The draws of step `k`.
    fn draws(&self, k: usize) -> Result<net::Draws, BenchError> {
        let at = |x: &Option<Tensor>| x.as_ref().map(|x| x.get(k)).transpose();
        Ok(net::Draws {
            z: self.z.get(k)?,
            act_n: at(&self.act_n)?,
            slow_n: at(&self.slow_n)?,
        })
    }

    /// The max abs difference of candle's `K` chained steps (from the first step's state, with every
    /// step's draws) from PyTorch's tokens and landmarks.
    fn max_diff(&self, sem: &net::Semantic, net: &net::Net) -> Result<f64, BenchError> {
        let flat = |t: &Tensor| -> Result<Vec<f32>, BenchError> { Ok(t.flatten_all()?.to_vec1()?) };
        let (mut st, mut carry, mut x, mut diff) = (
            net.state_from(self.state.clone())?,
            self.carry(),
            self.x.clone(),
            0.0f64,
        );
        for k in 0..self.steps()? {
            let (x1, pos) = sem.step(
                net,
                &x,
                &self.draws(k)?,
                &self.rows,
                &mut carry,
                &mut st,
                &self.partner,
            )?;
            diff = diff
                .max(max_diff(&flat(&x1)?, &flat(&self.x_out.get(k)?)?))
                .max(max_diff(&flat(&pos)?, &flat(&self.pos.get(k)?)?));
            x = x1;
        }
        Ok(diff)
    }
}

/// CPU time (us) per character-step of `f(t)` (one frame `t` of `rows` rows), over blocks of 64 frames
/// (the clock costs about a microsecond) for at least `seconds` and 640 frames.
fn per_character_us(rows: usize, seconds: f64, mut f: impl FnMut(u64)) -> f64 {
    let (mut t, mut spent, start) = (1u64, 0.0f64, Instant::now());
    while t < 640 || (start.elapsed().as_secs_f64() < seconds && t < 10_000_000) {
        let c = Clock::start();
        for _ in 0..64 {
            f(t);
            t += 1;
        }
        spent += c.elapsed();
    }
    spent / (t - 1) as f64 / (rows as f64 / 2.0) * 1e6
}

/// The crate's slow layer alone (SPEC 9.8: `SlowState::offset` of `rows` rows every frame at the file's
/// gain, its knot drawn every `slow_hold` frames), us per character-step; `None` without one.
fn slow_alone_us(model: &Model, rows: usize, seconds: f64) -> Option<f64> {
    let w = model.slow_layer()?;
    let mut st = headmotion::slow::SlowState::new(w, model.info().slow.hold, rows).ok()?;
    let (scale, mut out, mut sink) = (
        model.info().slow.gain,
        vec![0.0f32; model.config().width()],
        0.0f32,
    );
    let us = per_character_us(rows, seconds, |t| {
        for r in 0..rows {
            st.offset(w, r, t, scale, &mut out);
            sink += out[0];
        }
    });
    std::hint::black_box(sink);
    Some(us)
}

/// The crate's activity envelope alone (SPEC 9.9: `ActivityState::gain` of `rows` rows every frame,
/// amplitude 1), us per character-step; `None` without one.
fn activity_alone_us(model: &Model, rows: usize, seconds: f64) -> Option<f64> {
    let cfg = model.info().activity;
    if !cfg.is_on() {
        return None;
    }
    let (mut st, mut sink) = (headmotion::activity::ActivityState::new(cfg, rows), 0.0f32);
    let us = per_character_us(rows, seconds, |t| {
        for r in 0..rows {
            sink += st.gain(r, t, 1.0);
        }
    });
    std::hint::black_box(sink);
    Some(us)
}

fn max_diff(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() as f64)
        .fold(0.0, f64::max)
}

fn run() -> Result<serde_json::Value, BenchError> {
    let args = parse_args()?;
    let live0 = LIVE.load(Ordering::Relaxed);
    let model = Arc::new(Model::load(&args.weights)?);
    let model_bytes = LIVE.load(Ordering::Relaxed) - live0;
    let start = Start::load(&args.start)?;
    let max_chars = *args.chars.iter().max().unwrap_or(&1);
    if 2 * max_chars > start.rows() {
        return Err(BenchError::Args(format!("the start file has {} rows, --chars needs {}; re-run bench/compare.py with these --chars", start.rows(), 2 * max_chars)));
    }
    let window = match model.config() {
        headmotion::ModelConfig::Transformer(c) => c.context,
        _ => 0,
    };
    let macs = model.macs_per_row_step() as f64;
    let want = |r: &str| args.runtimes.iter().any(|x| x == r);
    let mut cases = Vec::new();
    let mut checks = Vec::new();
    let mut crate_info = serde_json::Map::new();
    let s = start.check_steps;

    if want("crate") {
        // same motion as PyTorch
        let mut g = start.generator(&model, 1)?;
        let mut got = Vec::new();
        for _ in 0..s {
            g.step();
            got.extend_from_slice(g.position(0));
            got.extend_from_slice(g.position(1));
        }
        checks.push(json!({"runtime": "crate", "what": format!("{s} free-running frames"), "max_abs_diff": max_diff(&got, &start.torch_pos)}));
        let peak = headmotion::bench::peak_gflops(headmotion::KernelPath::Auto, 7);
        crate_info.insert("sgemm_peak_gflops".into(), json!(peak));
        let gbps = headmotion::bench::stream_read_gbps(5);
        crate_info.insert("stream_read_gbps".into(), json!(gbps));
        crate_info.insert(
            "stream_bytes_per_row_step".into(),
            json!(model.stream_bytes_per_row_step()),
        );
        crate_info.insert(
            "avx512".into(),
            json!(headmotion::kernels::linear::has_avx512()),
        );
        crate_info.insert(
            "kernels".into(),
            json!(headmotion::KernelPath::Auto.resolve().as_str()),
        );
        crate_info.insert("cpu".into(), json!(headmotion::bench::cpu_name()));
        crate_info.insert(
            "fma_peak_gflops".into(),
            json!(headmotion::bench::core_fma_gflops(
                headmotion::KernelPath::Auto,
                5
            )),
        );
        crate_info.insert("model_bytes".into(), json!(model_bytes));
        // the crate as shipped (f32 KV cache), and for Transformers the f16 and i8 KV caches as more rows
        let mut variants = vec![("crate", model.clone())];
        if window > 0 {
            variants.push((
                "crate-f16kv",
                Arc::new(model.with_kv_storage(headmotion::KvStorage::F16)),
            ));
            variants.push((
                "crate-i8kv",
                Arc::new(model.with_kv_storage(headmotion::KvStorage::I8)),
            ));
        }
        for (runtime, model) in variants {
            for &chars in &args.chars {
                let live = LIVE.load(Ordering::Relaxed);
                let mut g = start.generator(&model, chars)?;
                let state_bytes = LIVE.load(Ordering::Relaxed) - live;
                for _ in 0..window + 2 {
                    g.step();
                }
                let allocs = allocs_per_step(
                    || {
                        g.step();
                        Ok(())
                    },
                    10,
                )?;
                let (us_cpu, us_wall, steps) = time_steps(
                    || {
                        g.step();
                        Ok(())
                    },
                    args.seconds,
                    args.min_steps,
                )?;
                let gflops = 2.0 * macs * (2 * chars) as f64 / (us_cpu * 1e-6) / 1e9;
                let roof =
                    headmotion::bench::roofline(&model, 2 * chars, us_cpu * 1e-6, peak, gbps);
                let (p10, p90, mean) = *SPREAD.lock().unwrap();
                cases.push(json!({"runtime": runtime, "characters": chars, "us_cpu": us_cpu, "us_wall": us_wall, "steps": steps,
                "us_cpu_p10": p10, "us_cpu_p90": p90, "us_cpu_mean": mean,
                "allocations_per_step": allocs, "state_bytes": state_bytes, "gflops": gflops, "fraction_of_peak": gflops / peak,
                "stream_bytes": model.stream_bytes_per_row_step() * 2 * chars,
                "bound": roof.label(), "fraction_of_limit": roof.fraction_of_limit(),
                "characters_per_core_at_25fps": chars as f64 / (25.0 * us_cpu * 1e-6)}));
                if runtime == "crate" {
                    // what the slow layer and the activity envelope add to this step, each timed alone
                    let case = cases
                        .last_mut()
                        .and_then(|c| c.as_object_mut())
                        .expect("just pushed");
                    let secs = args.seconds.min(0.5);
                    case.insert(
                        "slow_us_per_character".into(),
                        json!(slow_alone_us(&model, 2 * chars, secs)),
                    );
                    case.insert(
                        "activity_us_per_character".into(),
                        json!(activity_alone_us(&model, 2 * chars, secs)),
                    );
                }
                if chars == max_chars && runtime == "crate" {
                    crate_info.insert("allocations_per_step".into(), json!(allocs));
                    crate_info.insert(
                        "state_bytes_per_character".into(),
                        json!(state_bytes as f64 / chars as f64),
                    );
                }
            }
        }
        if window > 0 {
            let mut g = start.generator(&model, 1)?;
            let mut late = BTreeMap::new();
            for &f in &args.late_frames {
                while g.frame_index(0) < f {
                    g.step();
                }
                let mut v = Vec::with_capacity(50);
                for _ in 0..50 {
                    let c = Clock::start();
                    g.step();
                    v.push(c.elapsed() * 1e6);
                }
                late.insert(f.to_string(), median(v));
            }
            crate_info.insert("late_frames_us".into(), json!(late));
        }
    }

    #[cfg(not(feature = "candle"))]
    if want("candle") {
        return Err(BenchError::Args(
            "built without candle: build with the default features".into(),
        ));
    }
    #[cfg(feature = "candle")]
    if want("candle") {
        let net = net::Net::load(&args.weights, model.config())?;
        let pm = model.config().pair_mixing();
        // semantic (v2) models: PyTorch's steps on 2 rows, from the start file
        let semantic = match model.state().is_semantic() {
            true => Some((
                net::Semantic::load(&args.weights, model.config())?,
                SemanticCheck::load(&args.start, &net)?,
            )),
            false => None,
        };
        if let Some((sem, c)) = &semantic {
            // chained steps from exactly PyTorch's state with its draws (free-running cannot match: the
            // noise is drawn differently), the knot advance and the activity included
            let what = format!("{} steps, same start and draws", c.steps()?);
            checks.push(json!({"runtime": "candle", "what": what, "same_inputs": true, "max_abs_diff": c.max_diff(sem, &net)?}));
        } else {
            // same motion as PyTorch (from frame 0, growing windows)
            let p2 = net::partner(2, pm)?;
            let mut x = start.tokens(2)?;
            let mut st = net.start(&x, &p2)?;
            let mut got = Vec::new();
            for _ in 0..s {
                x = net.step(&x, &mut st, &p2)?;
                got.extend(net::positions(&x, 2)?);
            }
            checks.push(json!({"runtime": "candle", "what": format!("{s} free-running frames"), "max_abs_diff": max_diff(&got, &start.torch_pos)}));
        }
        for &chars in &args.chars {
            let rows = 2 * chars;
            let partner = net::partner(rows, pm)?;
            // semantic: the check rows' inputs and first draws tiled to every row (values do not change
            // the cost), the RNN from its `init` on those tokens
            let tiled = match &semantic {
                Some((_, c)) => Some((
                    c.x.repeat((chars, 1))?,
                    c.draws(0)?.tile(chars)?,
                    c.rows.tile(chars)?,
                )),
                None => None,
            };
            let mut x = match &tiled {
                Some((x, ..)) => x.clone(),
                None => start.tokens(rows)?,
            };
            let mut st = net.start(&x, &partner)?;
            if tiled.is_none() {
                for _ in 0..2 {
                    x = net.step(&x, &mut st, &partner)?;
                }
            }
            if let (net::Net::Transformer(t), true) = (&net, net.window() > 0) {
                st = net::State::Transformer(t.full_windows(rows)?);
            }
            let mut carry = semantic
                .as_ref()
                .map(|(_, c)| c.carry().tile(chars))
                .transpose()?;
            let mut step = || -> Result<(), BenchError> {
                x = match (&semantic, &tiled, carry.as_mut()) {
                    (Some((sem, _)), Some((_, d, r)), Some(c)) => {
                        sem.step(&net, &x, d, r, c, &mut st, &partner)?.0
                    }
                    _ => net.step(&x, &mut st, &partner)?,
                };
                Ok(())
            };
            for _ in 0..2 {
                step()?;
            }
            let allocs = allocs_per_step(&mut step, 5)?;
            let (us_cpu, us_wall, steps) = time_steps(&mut step, args.seconds, args.min_steps)?;
            let (p10, p90, mean) = *SPREAD.lock().unwrap();
            cases.push(json!({"runtime": "candle", "characters": chars, "us_cpu": us_cpu, "us_wall": us_wall, "steps": steps,
                "us_cpu_p10": p10, "us_cpu_p90": p90, "us_cpu_mean": mean,
                "allocations_per_step": allocs}));
            if chars == *args.chars.iter().min().unwrap_or(&1) {
                crate_info.insert("candle_allocations_per_step".into(), json!(allocs));
            }
        }
    }
    Ok(json!({
        "candle_version": "0.11",
        "candle_threads": candle_threads(),
        "window": window,
        "macs_per_row": macs,
        "cases": cases,
        "checks": checks,
        "crate": crate_info,
    }))
}

fn candle_threads() -> usize {
    #[cfg(feature = "candle")]
    return candle_core::utils::get_num_threads();
    #[cfg(not(feature = "candle"))]
    0
}

fn main() {
    match run() {
        Ok(v) => println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
