//! Multi-head attention with a causal, windowed KV cache.
//!
//! For a query `q (E)` at position `t` and cached keys/values `k_s, v_s (E)` of positions
//! `s = t-W+1 ..= t` (fewer at the start of a stream), per head `h` of dimension `d = E / NH`:
//! ```text
//! score_s = q_h . k_{s,h} / sqrt(d)      a = softmax_s(score)      out_h = sum_s a_s v_{s,h}
//! ```
//! heads concatenated in order. The same kernel serves self-attention (keys from the row itself) and the
//! batch-cross attention of SUHMo-Transformer (keys/values from the partner row's cache of the same layer).
//!
//! The cache is a ring per row and layer; position `t` lives in slot `t % W`. Two layouts:
//!
//! - **Blocked** ([`attend_blocked`], where [`blocked_supported`]: AVX-512 and heads of 16 dimensions,
//!   the shipped SUHMo-Transformer's E 64 in 4 heads): the window has [`blocked_cap`] slots (W rounded
//!   up to blocks of 16); the keys of each block of 16 slots are stored coordinate-major
//!   ([`blocked_key_index`]), so the scores of 16 slots are one register accumulated by 16 FMAs per
//!   head, with no horizontal sum per key; values stay slot-major `(cap, E)`. Slots `0 .. n` are the
//!   window in some order, and softmax does not depend on the order.
//! - **Slot-major** ([`attend_cached`]): `(W, E)` row-major, keys visited oldest first (the result is
//!   bit-identical to recomputing the window from a list of the same keys); a portable loop, compiled
//!   for AVX-512 where the CPU has it.
//!
//! The two give slightly different bits (FMA, summation order), each deterministic and independent of
//! the batch. The cache holds f32, or IEEE halves ([`KvStorage::F16`], widened exactly in registers),
//! or bytes with a half scale per slot and head ([`KvStorage::I8`]): the bytes a
//! crowd step streams bound large Transformer crowds (`headmotion bench`'s roofline column). The
//! blocked kernel also fetches the next row's window while it computes ([`Ahead`]).

#[cfg(target_arch = "x86_64")]
mod blocked_avx2;
#[cfg(target_arch = "x86_64")]
mod blocked_avx512;

#[cfg(target_arch = "x86_64")]
use blocked_avx2::{attend_blocked_f16_avx2, attend_blocked_f32_avx2, attend_blocked_i8_avx2};
#[cfg(target_arch = "x86_64")]
use blocked_avx512::{
    attend_blocked_f16_avx512, attend_blocked_f32_avx512, attend_blocked_i8_avx512,
};

use super::activations::exp_fast;
use super::codec::f16_to_f32;
use super::cpu::KernelPath;
use super::kv_cache::{blocked_key_index, blocked_supported, Ahead, Fetch, KEY_BLOCK};

// the cache's own items, at their former paths
pub use super::codec::{dequantize_i8, load_f16, quantize_i8, store_f16};
pub use super::kv_cache::{blocked_cap, put_blocked_key, KvStorage};

/// An element type of an f32 or f16 cache for [`attend_blocked`]: `f32`, or `u16` holding IEEE halves
/// ([`KvStorage::F16`], widened exactly in registers).
pub trait CacheElem: Copy + private::Sealed {
    /// The value as f32 (the portable loop).
    fn widen(self) -> f32;

    /// The AVX-512 kernel over windows of this type (the caller checked [`blocked_supported`] and the
    /// lengths of [`attend_blocked`]).
    ///
    /// # Safety
    /// AVX-512F; the lengths of [`attend_blocked`] hold.
    #[cfg(target_arch = "x86_64")]
    #[allow(clippy::too_many_arguments)]
    #[doc(hidden)]
    unsafe fn kernel(
        q: &[f32],
        keys: &[Self],
        values: &[Self],
        cap: usize,
        n: usize,
        heads: usize,
        out: &mut [f32],
        scores: &mut [f32],
        ahead: Ahead,
    );

    /// The AVX2 kernel over windows of this type (same contract, AVX2 + FMA + F16C).
    ///
    /// # Safety
    /// AVX2, FMA and F16C; the lengths of [`attend_blocked`] hold.
    #[cfg(target_arch = "x86_64")]
    #[allow(clippy::too_many_arguments)]
    #[doc(hidden)]
    unsafe fn kernel_avx2(
        q: &[f32],
        keys: &[Self],
        values: &[Self],
        cap: usize,
        n: usize,
        heads: usize,
        out: &mut [f32],
        scores: &mut [f32],
        ahead: Ahead,
    );
}

mod private {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for u16 {}
}

impl CacheElem for f32 {
    fn widen(self) -> f32 {
        self
    }

    #[cfg(target_arch = "x86_64")]
    unsafe fn kernel(
        q: &[f32],
        keys: &[f32],
        values: &[f32],
        cap: usize,
        n: usize,
        heads: usize,
        out: &mut [f32],
        scores: &mut [f32],
        ahead: Ahead,
    ) {
        // SAFETY: forwarded contract.
        unsafe { attend_blocked_f32_avx512(q, keys, values, cap, n, heads, out, scores, ahead) }
    }

    #[cfg(target_arch = "x86_64")]
    unsafe fn kernel_avx2(
        q: &[f32],
        keys: &[f32],
        values: &[f32],
        cap: usize,
        n: usize,
        heads: usize,
        out: &mut [f32],
        scores: &mut [f32],
        ahead: Ahead,
    ) {
        // SAFETY: forwarded contract.
        unsafe { attend_blocked_f32_avx2(q, keys, values, cap, n, heads, out, scores, ahead) }
    }
}

impl CacheElem for u16 {
    fn widen(self) -> f32 {
        f16_to_f32(self)
    }

    #[cfg(target_arch = "x86_64")]
    unsafe fn kernel(
        q: &[f32],
        keys: &[u16],
        values: &[u16],
        cap: usize,
        n: usize,
        heads: usize,
        out: &mut [f32],
        scores: &mut [f32],
        ahead: Ahead,
    ) {
        // SAFETY: forwarded contract.
        unsafe { attend_blocked_f16_avx512(q, keys, values, cap, n, heads, out, scores, ahead) }
    }

    #[cfg(target_arch = "x86_64")]
    unsafe fn kernel_avx2(
        q: &[f32],
        keys: &[u16],
        values: &[u16],
        cap: usize,
        n: usize,
        heads: usize,
        out: &mut [f32],
        scores: &mut [f32],
        ahead: Ahead,
    ) {
        // SAFETY: forwarded contract.
        unsafe { attend_blocked_f16_avx2(q, keys, values, cap, n, heads, out, scores, ahead) }
    }
}

/// Attention of one query over slots `0 .. n` of a blocked window of an f32 or f16 cache
/// ([`CacheElem`]): keys blocked ([`blocked_key_index`]), values slot-major `(cap, E)`, `cap` a
/// multiple of [`KEY_BLOCK`]. The ring of the caller puts position `t` in slot `t % W` (`W <= cap` the
/// context), so slots `0 .. n` are exactly the window whatever the order; softmax does not depend on it.
///
/// `q (E)`, `out (E)`, `scores (>= heads cap)` scratch; `1 <= n <= cap`; `ahead`: the next row's window
/// to fetch meanwhile. The AVX-512 or AVX2 kernel (the same bits) when [`blocked_supported`] on
/// `path`, else a portable loop over the same layout (the reference of the tests).
#[allow(clippy::too_many_arguments)]
pub fn attend_blocked<T: CacheElem>(
    q: &[f32],
    keys: &[T],
    values: &[T],
    cap: usize,
    n: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    ahead: Ahead,
    path: KernelPath,
) {
    check_blocked(
        q.len(),
        keys.len(),
        values.len(),
        cap,
        n,
        heads,
        out.len(),
        scores.len(),
    );
    #[cfg(target_arch = "x86_64")]
    if blocked_supported(q.len(), heads, path) {
        // SAFETY: the resolved path's instructions exist on this CPU; the window, query, output and
        // scratch lengths were checked above.
        unsafe {
            if path.resolve() == KernelPath::Avx512 {
                T::kernel(q, keys, values, cap, n, heads, out, scores, ahead)
            } else {
                T::kernel_avx2(q, keys, values, cap, n, heads, out, scores, ahead)
            }
        };
        return;
    }
    let e = q.len();
    let k = |j: usize, d: usize| keys[blocked_key_index(j, d, e)].widen();
    let v = |j: usize, d: usize| values[j * e + d].widen();
    blocked_portable(q, cap, n, heads, out, scores, k, v);
}

/// [`attend_blocked`] over a [`KvStorage::I8`] cache: `keys`, `values` as for [`attend_blocked`] in
/// bytes, `kscale`, `vscale (heads, cap)` their half scales ([`quantize_i8`]). The AVX-512 kernel
/// applies a key's scale to its score and a value's scale to its weight.
#[allow(clippy::too_many_arguments)]
pub fn attend_blocked_i8(
    q: &[f32],
    keys: &[i8],
    kscale: &[u16],
    values: &[i8],
    vscale: &[u16],
    cap: usize,
    n: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    ahead: Ahead,
    path: KernelPath,
) {
    check_blocked(
        q.len(),
        keys.len(),
        values.len(),
        cap,
        n,
        heads,
        out.len(),
        scores.len(),
    );
    assert!(
        super::holds(kscale.len(), heads, cap) && super::holds(vscale.len(), heads, cap),
        "attend_blocked_i8: scales"
    );
    #[cfg(target_arch = "x86_64")]
    if blocked_supported(q.len(), heads, path) {
        // SAFETY: the resolved path's instructions exist on this CPU; windows, scales, query, output
        // and scratch checked above.
        unsafe {
            if path.resolve() == KernelPath::Avx512 {
                attend_blocked_i8_avx512(
                    q, keys, kscale, values, vscale, cap, n, heads, out, scores, ahead,
                )
            } else {
                attend_blocked_i8_avx2(
                    q, keys, kscale, values, vscale, cap, n, heads, out, scores, ahead,
                )
            }
        };
        return;
    }
    let e = q.len();
    let hd = e / heads;
    let k = |j, d| keys[blocked_key_index(j, d, e)] as f32 * f16_to_f32(kscale[(d / hd) * cap + j]);
    let v = |j, d| values[j * e + d] as f32 * f16_to_f32(vscale[(d / hd) * cap + j]);
    blocked_portable(q, cap, n, heads, out, scores, k, v);
}

#[allow(clippy::too_many_arguments)]
fn check_blocked(
    e: usize,
    nk: usize,
    nv: usize,
    cap: usize,
    n: usize,
    heads: usize,
    no: usize,
    ns: usize,
) {
    // checked products: huge sizes must not wrap around and pass with short slices (the AVX-512
    // kernel trusts these lengths)
    assert!(
        heads >= 1
            && e.is_multiple_of(heads)
            && cap.is_multiple_of(KEY_BLOCK)
            && n >= 1
            && n <= cap
            && super::holds(nk, cap, e)
            && super::holds(nv, cap, e)
            && no >= e
            && super::holds(ns, heads, cap),
        "attend_blocked: window"
    );
}

/// The portable loop of [`attend_blocked`]: `key(slot, d)`, `value(slot, d)` read coordinate `d` of a
/// slot's key and value.
#[allow(clippy::too_many_arguments)]
fn blocked_portable(
    q: &[f32],
    cap: usize,
    n: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    key: impl Fn(usize, usize) -> f32,
    value: impl Fn(usize, usize) -> f32,
) {
    let e = q.len();
    let d = e / heads;
    let scale = 1.0 / (d as f32).sqrt();
    for h in 0..heads {
        let sc = &mut scores[h * cap..h * cap + n];
        for (j, s) in sc.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for (i, &qi) in q.iter().enumerate().take((h + 1) * d).skip(h * d) {
                acc += qi * key(j, i);
            }
            *s = acc * scale;
        }
        let m = sc.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0;
        for s in sc.iter_mut() {
            *s = exp_fast(*s - m);
            sum += *s;
        }
        let inv = 1.0 / sum;
        for (i, o) in out.iter_mut().enumerate().take((h + 1) * d).skip(h * d) {
            let mut acc = 0.0;
            for (j, &s) in sc.iter().enumerate() {
                acc += s * value(j, i);
            }
            *o = acc * inv;
        }
    }
}

/// Attention of one query over the `n` newest cached tokens, the newest in slot `newest`.
///
/// `q (E)`, `keys, values (cap, E)`, `out (E)`, `scores (>= cap)` scratch; `1 <= n <= cap`. One
/// portable loop, compiled for the instruction set of `path` (the same bits on every path).
#[allow(clippy::too_many_arguments)]
pub fn attend_cached(
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    cap: usize,
    n: usize,
    newest: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    path: KernelPath,
) {
    assert!(
        n >= 1
            && n <= cap
            && super::holds(keys.len(), cap, q.len())
            && super::holds(values.len(), cap, q.len())
            && scores.len() >= n
            && out.len() >= q.len()
            && heads >= 1
            && q.len().is_multiple_of(heads),
        "attend_cached: window"
    );
    match path.resolve() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX-512, so the CPU has AVX-512F.
        KernelPath::Avx512 => unsafe {
            attend_avx512(q, keys, values, cap, n, newest, heads, out, scores)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX2, so the CPU has AVX2 and FMA.
        KernelPath::Avx2 => unsafe {
            attend_avx2(q, keys, values, cap, n, newest, heads, out, scores)
        },
        _ => attend_impl(q, keys, values, cap, n, newest, heads, out, scores),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_avx2(
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    cap: usize,
    n: usize,
    newest: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
) {
    attend_impl(q, keys, values, cap, n, newest, heads, out, scores);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_avx512(
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    cap: usize,
    n: usize,
    newest: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
) {
    attend_impl(q, keys, values, cap, n, newest, heads, out, scores);
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attend_impl(
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    cap: usize,
    n: usize,
    newest: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
) {
    let e = q.len();
    let d = e / heads;
    let scale = 1.0 / (d as f32).sqrt();
    let first = (newest + cap + 1 - n) % cap;
    // slot of the j-th oldest key: first + j, wrapped once (no integer division per key: a `% cap` per
    // key and head cost more than the arithmetic of the shipped model's 16-wide heads)
    let slot = |j: usize| {
        let s = first + j;
        if s >= cap {
            s - cap
        } else {
            s
        }
    };
    for h in 0..heads {
        let qh = &q[h * d..(h + 1) * d];
        let mut m = f32::NEG_INFINITY;
        // hot portable kernel: `j` also picks the key's slot; the loop is left as written
        #[allow(clippy::needless_range_loop)]
        for j in 0..n {
            let slot = slot(j);
            let kh = &keys[slot * e + h * d..slot * e + (h + 1) * d];
            let s = dot(qh, kh) * scale;
            scores[j] = s;
            m = m.max(s);
        }
        let mut sum = 0.0;
        for s in scores[..n].iter_mut() {
            *s = exp_fast(*s - m); // vectorises; libm's expf was 5% of a crowd step
        }
        for s in scores[..n].iter() {
            sum += *s;
        }
        let inv = 1.0 / sum;
        let oh = &mut out[h * d..(h + 1) * d];
        oh.fill(0.0);
        // hot portable kernel: `j` also picks the value's slot; the loop is left as written
        #[allow(clippy::needless_range_loop)]
        for j in 0..n {
            let slot = slot(j);
            let a = scores[j] * inv;
            let vh = &values[slot * e + h * d..slot * e + (h + 1) * d];
            for (o, v) in oh.iter_mut().zip(vh) {
                *o += a * v;
            }
        }
    }
}

/// Dot product with 8 partial sums (vectorises), fixed reduction order.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let mut ca = a.chunks_exact(8);
    let mut cb = b.chunks_exact(8);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for j in 0..8 {
            acc[j] += x[j] * y[j];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Reference: full recomputation over a whole sequence with a banded causal mask.
///
/// `q (T, E)` queries; `k, v (T, E)` keys/values (the same row for self-attention, the partner's for
/// cross attention); position `t` attends to `s` in `max(0, t-W+1) ..= t`. Writes `out (T, E)`.
// the reference takes the same flat (q, k, v, sizes, out) arguments as the kernels it checks
#[allow(clippy::too_many_arguments)]
pub fn attention_naive(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    t_len: usize,
    e: usize,
    heads: usize,
    window: usize,
    out: &mut [f32],
) {
    let d = e / heads;
    for t in 0..t_len {
        let lo = (t + 1).saturating_sub(window);
        for h in 0..heads {
            let mut scores = Vec::with_capacity(t + 1 - lo);
            for s in lo..=t {
                let mut acc = 0.0f32;
                for i in 0..d {
                    acc += q[t * e + h * d + i] * k[s * e + h * d + i];
                }
                scores.push(acc / (d as f32).sqrt());
            }
            let m = scores.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            let ex: Vec<f32> = scores.iter().map(|s| (s - m).exp()).collect();
            let sum: f32 = ex.iter().sum();
            for i in 0..d {
                let mut acc = 0.0;
                for (j, s) in (lo..=t).enumerate() {
                    acc += ex[j] / sum * v[s * e + h * d + i];
                }
                out[t * e + h * d + i] = acc;
            }
        }
    }
}

#[cfg(test)]
mod tests;
