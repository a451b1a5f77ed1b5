//! Which instruction set the kernels run: [`KernelPath`], a per-model choice (and a process default)
//! that every kernel follows, detected at run time.
//!
//! | path | instructions | registers | chosen by `Auto` when |
//! |---|---|---|---|
//! | [`KernelPath::Avx512`] | AVX-512F (with its F16 conversions) | 32 zmm (16 f32) | the CPU has AVX-512F |
//! | [`KernelPath::Avx2`] | AVX2 + FMA + F16C | 16 ymm (8 f32) | the CPU has AVX2, FMA and F16C |
//! | [`KernelPath::Portable`] | none (`std` only) | - | otherwise, and on every non-x86 CPU |
//!
//! **Bits per path.** Every f32 kernel keeps one fixed order of operations per output whatever the
//! path, batch or thread count. The linear layers add `x[i] W[o, i]` with one fused multiply-add per
//! input on AVX-512 and AVX2 (the same bits on both) and with a separate multiply and add on the
//! portable path (other bits). The pointwise kernels (LSTM cell, LayerNorm, decode, softmax) are the
//! same scalar IEEE operations on every path (Rust never contracts a multiply and an add on its own),
//! compiled for each instruction set. The blocked attention kernel gives the same bits on AVX-512 and
//! AVX2; the slot-major loop is one portable loop compiled per path.
//!
//! The process default comes from the environment, read once at the first kernel call:
//! [`KERNELS_ENV`]`=avx512|avx2|portable` (or `auto`), with [`PORTABLE_ENV`]`=1` kept as an alias of
//! `portable`. A path the CPU lacks is never run: [`KernelPath::resolve`] steps down to the best path
//! below it that the CPU has.

/// Environment variable that sets the process default of [`KernelPath::Auto`]: `avx512`, `avx2`,
/// `portable` or `auto` (read once per process, at the first kernel call).
pub const KERNELS_ENV: &str = "HEADMOTION_KERNELS";

/// Environment variable kept as an alias: `HEADMOTION_PORTABLE=1` (or `true`, `yes`) means
/// `HEADMOTION_KERNELS=portable`; [`KERNELS_ENV`] wins when both are set.
pub const PORTABLE_ENV: &str = "HEADMOTION_PORTABLE";

/// Which kernel implementations a model (or a layer) runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum KernelPath {
    /// The process default: [`KERNELS_ENV`] / [`PORTABLE_ENV`] when set, else the fastest path this
    /// CPU has (AVX-512 > AVX2 + FMA > portable).
    #[default]
    Auto,
    /// AVX-512F kernels (zmm registers).
    Avx512,
    /// AVX2 + FMA + F16C kernels (ymm registers): what most consumer CPUs without AVX-512 run.
    Avx2,
    /// No `std::arch`, whatever the CPU: the reference of the other paths and what non-x86 CPUs run.
    Portable,
}

impl KernelPath {
    /// The concrete paths, fastest first.
    pub const CONCRETE: [KernelPath; 3] =
        [KernelPath::Avx512, KernelPath::Avx2, KernelPath::Portable];

    /// The name [`KERNELS_ENV`] and the CLI take: `auto`, `avx512`, `avx2` or `portable`.
    pub fn as_str(self) -> &'static str {
        match self {
            KernelPath::Auto => "auto",
            KernelPath::Avx512 => "avx512",
            KernelPath::Avx2 => "avx2",
            KernelPath::Portable => "portable",
        }
    }

    /// The path named `name` ([`KernelPath::as_str`], any case, surrounding blanks ignored), if any.
    pub fn parse(name: &str) -> Option<KernelPath> {
        let name = name.trim().to_ascii_lowercase();
        [KernelPath::Auto]
            .into_iter()
            .chain(KernelPath::CONCRETE)
            .find(|p| p.as_str() == name)
    }

    /// Whether this CPU can run the path (`Auto` and `Portable` always can).
    pub fn is_supported(self) -> bool {
        match self {
            KernelPath::Auto | KernelPath::Portable => true,
            KernelPath::Avx512 => detected() == KernelPath::Avx512,
            KernelPath::Avx2 => matches!(detected(), KernelPath::Avx512 | KernelPath::Avx2),
        }
    }

    /// The concrete path the kernels run for this request: `Auto` becomes the process default
    /// ([`process_default`]); a path this CPU lacks steps down to the best one below it that it has
    /// (AVX-512 -> AVX2 -> portable), so no kernel ever runs an instruction the CPU does not have.
    #[inline]
    pub fn resolve(self) -> KernelPath {
        let p = if self == KernelPath::Auto {
            process_default()
        } else {
            self
        };
        match p {
            KernelPath::Avx512 if !KernelPath::Avx512.is_supported() => KernelPath::Avx2.resolve(),
            KernelPath::Avx2 if !KernelPath::Avx2.is_supported() => KernelPath::Portable,
            KernelPath::Auto => KernelPath::Portable, // process_default never returns Auto
            p => p,
        }
    }

    /// Every concrete path this CPU runs, fastest first (what the parity tests loop over).
    pub fn supported() -> Vec<KernelPath> {
        KernelPath::CONCRETE
            .into_iter()
            .filter(|p| p.is_supported())
            .collect()
    }
}

impl std::fmt::Display for KernelPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The fastest path this CPU has, ignoring the environment (detected once).
pub fn detected() -> KernelPath {
    static DETECTED: std::sync::OnceLock<KernelPath> = std::sync::OnceLock::new();
    *DETECTED.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                return KernelPath::Avx512;
            }
            if std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("fma")
                && std::is_x86_feature_detected!("f16c")
            {
                return KernelPath::Avx2;
            }
        }
        KernelPath::Portable
    })
}

/// What [`KernelPath::Auto`] means in this process: [`KERNELS_ENV`] (or the alias [`PORTABLE_ENV`])
/// when set to a path name, else [`detected`]. Never `Auto`; may name a path the CPU lacks (then
/// [`KernelPath::resolve`] steps down). An unknown value is ignored (the detected path runs).
pub fn process_default() -> KernelPath {
    static DEFAULT: std::sync::OnceLock<KernelPath> = std::sync::OnceLock::new();
    *DEFAULT.get_or_init(|| {
        let named = std::env::var(KERNELS_ENV)
            .ok()
            .and_then(|v| KernelPath::parse(&v));
        match named {
            Some(KernelPath::Auto) | None => {
                let portable = std::env::var(PORTABLE_ENV)
                    .is_ok_and(|v| matches!(v.trim(), "1" | "true" | "yes"));
                if portable && named.is_none() {
                    KernelPath::Portable
                } else {
                    detected()
                }
            }
            Some(p) => p,
        }
    })
}

/// Measures the core's f32 FMA throughput on `path` with a register-only loop: `CHAINS` independent
/// accumulators (more than FMA latency times issue width on current x86 cores), each updated by one
/// FMA per iteration from registers (no loads or stores in the loop), `reps` runs of 2^20 iterations
/// timed by `start()` / `elapsed(&started)`; returns GFLOP/s (2 flops per lane per FMA) of the fastest
/// run. The ceiling the GEMM microkernel is judged against (`headmotion bench`). Portable: the same
/// loop in scalar code (a separate multiply and add, as the portable kernels run).
pub fn fma_peak_gflops<T>(
    path: KernelPath,
    reps: usize,
    start: impl Fn() -> T,
    elapsed: impl Fn(&T) -> f64,
) -> f64 {
    let path = path.resolve();
    let iters = 1usize << 20;
    let mut best = f64::INFINITY;
    let mut lanes = 1usize;
    for _ in 0..reps.max(3) {
        let t0 = start();
        let (sink, l) = match path {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path resolved to AVX-512, so the CPU has AVX-512F.
            KernelPath::Avx512 => (unsafe { fma_loop_avx512(iters) }, 16),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path resolved to AVX2, so the CPU has AVX2 and FMA.
            KernelPath::Avx2 => (unsafe { fma_loop_avx2(iters) }, 8),
            _ => (fma_loop_portable(iters), 1),
        };
        lanes = l;
        let t = elapsed(&t0);
        std::hint::black_box(sink);
        if t > 0.0 {
            best = best.min(t);
        }
    }
    (iters * CHAINS * lanes * 2) as f64 / best / 1e9
}

/// Independent accumulators of [`fma_peak_gflops`]: 12 chains cover a 4-5 cycle FMA latency on two
/// FMA pipes with room to spare, and fit AVX2's 16 registers with the two operands.
const CHAINS: usize = 12;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_loop_avx2(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm256_set1_ps(0.999_9);
    let b = _mm256_set1_ps(1e-7);
    let mut acc = [_mm256_setzero_ps(); CHAINS];
    for (i, v) in acc.iter_mut().enumerate() {
        *v = _mm256_set1_ps(i as f32);
    }
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_ps(*v, a, b);
        }
    }
    let mut s = _mm256_setzero_ps();
    for v in acc {
        s = _mm256_add_ps(s, v);
    }
    let mut out = [0.0f32; 8];
    // SAFETY: `out` holds 8 floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
    out.iter().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_loop_avx512(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm512_set1_ps(0.999_9);
    let b = _mm512_set1_ps(1e-7);
    let mut acc = [_mm512_setzero_ps(); CHAINS];
    for (i, v) in acc.iter_mut().enumerate() {
        *v = _mm512_set1_ps(i as f32);
    }
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm512_fmadd_ps(*v, a, b);
        }
    }
    let mut s = _mm512_setzero_ps();
    for v in acc {
        s = _mm512_add_ps(s, v);
    }
    _mm512_reduce_add_ps(s)
}

fn fma_loop_portable(iters: usize) -> f32 {
    let mut acc = [0.0f32; CHAINS];
    for (i, v) in acc.iter_mut().enumerate() {
        *v = i as f32;
    }
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = std::hint::black_box(*v) * 0.999_9 + 1e-7;
        }
    }
    acc.iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_resolution_never_runs_a_missing_path() {
        for p in [KernelPath::Auto].into_iter().chain(KernelPath::CONCRETE) {
            assert_eq!(KernelPath::parse(p.as_str()), Some(p));
            assert_eq!(
                KernelPath::parse(&format!(" {} ", p.as_str().to_uppercase())),
                Some(p)
            );
            let r = p.resolve();
            assert_ne!(r, KernelPath::Auto);
            assert!(
                r.is_supported(),
                "{p} resolved to {r}, which this CPU lacks"
            );
        }
        assert_eq!(KernelPath::parse("sse9"), None);
        assert_eq!(KernelPath::Portable.resolve(), KernelPath::Portable);
        let s = KernelPath::supported();
        assert_eq!(s.last(), Some(&KernelPath::Portable));
        assert_eq!(s[0], detected());
        // a supported concrete path resolves to itself
        for p in s {
            assert_eq!(p.resolve(), p);
        }
    }

    #[test]
    fn the_fma_peak_is_positive_on_every_path() {
        let now = std::time::Instant::now;
        for p in KernelPath::supported() {
            let g = fma_peak_gflops(p, 3, now, |t: &std::time::Instant| {
                t.elapsed().as_secs_f64()
            });
            assert!(g.is_finite() && g > 0.0, "{p}: {g}");
        }
    }
}
