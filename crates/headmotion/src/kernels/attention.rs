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
//! The cache is a ring of `cap = W` slots per row and layer, `(cap, E)` row-major; position `t` lives in
//! slot `t % cap`. Keys are visited oldest first, so the cached result is bit-identical to recomputing
//! the window from a list of the same keys.
//!
//! Kernels: with AVX-512 and heads of 16 dimensions (the shipped SUHMo-Transformer: E 64, 4 heads) one
//! head is one register: `q . k` is a multiply and a fixed-order lane reduction, the weighted values
//! accumulate with FMAs in 4 chains; otherwise a portable loop. The two give slightly different bits
//! (FMA, reduction order), each deterministic and independent of the batch. The cache holds f32 or, as
//! [`KvStorage::F16`], IEEE halves (widened exactly in registers): half the bytes a crowd step streams,
//! which bounds large Transformer crowds (`headmotion bench`'s roofline column).

use super::activations::exp_fast;
use crate::weights::{f16_to_f32, f32_to_f16};

/// How a KV cache holds its keys and values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum KvStorage {
    /// 4 bytes per value: exactly what the projections computed (the PyTorch parity fixtures hold).
    #[default]
    F32,
    /// 2 bytes per value (IEEE half): each cached key and value rounded to the nearest half (relative
    /// error at most 2^-11) when it enters the cache; half the memory and half the bytes a step reads.
    F16,
}

/// Rounds `src` into IEEE halves `dst` (same length): `vcvtps2ph` (nearest even) with AVX-512, else
/// [`f32_to_f16`] (nearest even too; NaN payloads may differ).
pub fn store_f16(src: &[f32], dst: &mut [u16]) {
    assert_eq!(src.len(), dst.len(), "store_f16: lengths");
    #[cfg(target_arch = "x86_64")]
    {
        if super::linear::has_avx512() {
            // SAFETY: AVX-512F was detected at run time; lengths checked above.
            unsafe { store_f16_avx512(src, dst) };
            return;
        }
    }
    for (d, &v) in dst.iter_mut().zip(src) {
        *d = f32_to_f16(v);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn store_f16_avx512(src: &[f32], dst: &mut [u16]) {
    // SAFETY: the caller's contract (see the function's doc) covers every access below.
    unsafe {
        use std::arch::x86_64::*;
        let mut i = 0;
        while i + 16 <= src.len() {
            let h = _mm512_cvtps_ph::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
                _mm512_loadu_ps(src.as_ptr().add(i)),
            );
            _mm256_storeu_si256(dst.as_mut_ptr().add(i) as *mut __m256i, h);
            i += 16;
        }
        for j in i..src.len() {
            dst[j] = f32_to_f16(src[j]);
        }
    }
}

/// [`attend_cached`] over a cache of IEEE halves (see [`KvStorage::F16`]); `widen (>= 2 cap E)` is
/// scratch for the portable path, which widens the window to f32 first.
#[allow(clippy::too_many_arguments)]
pub fn attend_cached_f16(
    q: &[f32],
    keys: &[u16],
    values: &[u16],
    cap: usize,
    n: usize,
    newest: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    widen: &mut [f32],
) {
    let e = q.len();
    assert!(
        n >= 1
            && n <= cap
            && keys.len() >= cap * e
            && values.len() >= cap * e
            && out.len() >= e
            && scores.len() >= cap
            && heads >= 1
            && e % heads == 0,
        "attend_cached_f16: window"
    );
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: AVX-512F detected; every slot index < cap and every head offset < e, and scores
        // holding heads x cap, checked here and above.
        if super::linear::has_avx512()
            && e == heads * 16
            && scores.len() >= heads * cap
            && unsafe { attend16_f16(q, keys, values, cap, n, newest, heads, out, scores) }
        {
            return;
        }
    }
    let (wk, wv) = widen[..2 * cap * e].split_at_mut(cap * e);
    load_f16(&keys[..cap * e], wk);
    load_f16(&values[..cap * e], wv);
    attend_cached(q, wk, wv, cap, n, newest, heads, out, scores);
}

/// Widens IEEE halves `src` into `dst` (same length), exactly: `vcvtph2ps` with AVX-512, else
/// [`f16_to_f32`].
pub fn load_f16(src: &[u16], dst: &mut [f32]) {
    assert_eq!(src.len(), dst.len(), "load_f16: lengths");
    #[cfg(target_arch = "x86_64")]
    {
        if super::linear::has_avx512() {
            // SAFETY: AVX-512F was detected at run time; lengths checked above.
            unsafe { load_f16_avx512(src, dst) };
            return;
        }
    }
    for (d, &h) in dst.iter_mut().zip(src) {
        *d = f16_to_f32(h);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn load_f16_avx512(src: &[u16], dst: &mut [f32]) {
    // SAFETY: every access below is inside the two slices of equal length (checked by the caller).
    unsafe {
        use std::arch::x86_64::*;
        let mut i = 0;
        while i + 16 <= src.len() {
            let h = _mm256_loadu_si256(src.as_ptr().add(i) as *const __m256i);
            _mm512_storeu_ps(dst.as_mut_ptr().add(i), _mm512_cvtph_ps(h));
            i += 16;
        }
        for j in i..src.len() {
            dst[j] = f16_to_f32(src[j]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend16_f32(
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    cap: usize,
    n: usize,
    newest: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
) -> bool {
    // SAFETY: the caller's contract (see the function's doc) covers every access below.
    unsafe {
        use std::arch::x86_64::*;
        attend16(
            q,
            keys.as_ptr(),
            values.as_ptr(),
            cap,
            n,
            newest,
            heads,
            out,
            scores,
            |p| _mm512_loadu_ps(p),
        )
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend16_f16(
    q: &[f32],
    keys: &[u16],
    values: &[u16],
    cap: usize,
    n: usize,
    newest: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
) -> bool {
    // SAFETY: the caller's contract (see the function's doc) covers every access below.
    unsafe {
        use std::arch::x86_64::*;
        attend16(
            q,
            keys.as_ptr(),
            values.as_ptr(),
            cap,
            n,
            newest,
            heads,
            out,
            scores,
            |p| _mm512_cvtph_ps(_mm256_loadu_si256(p as *const __m256i)),
        )
    }
}

/// The AVX-512 kernel for heads of 16 dimensions, `E = 16 heads`; `load` widens 16 cached values.
/// Dispatches to [`attend16h`] for 1, 2, 4 or 8 heads (head-count known at compile time, its
/// accumulators in registers), else returns false.
///
/// # Safety
/// AVX-512F; `keys`, `values` hold `cap * E` elements; `q`, `out` `E`; `scores` `>= heads cap`;
/// `1 <= n <= cap`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn attend16<T>(
    q: &[f32],
    keys: *const T,
    values: *const T,
    cap: usize,
    n: usize,
    newest: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    load: impl Fn(*const T) -> std::arch::x86_64::__m512,
) -> bool {
    // SAFETY: forwarded contract.
    unsafe {
        match heads {
            1 => attend16h::<T, 1>(q, keys, values, cap, n, newest, out, scores, load),
            2 => attend16h::<T, 2>(q, keys, values, cap, n, newest, out, scores, load),
            4 => attend16h::<T, 4>(q, keys, values, cap, n, newest, out, scores, load),
            8 => attend16h::<T, 8>(q, keys, values, cap, n, newest, out, scores, load),
            _ => return false,
        }
    }
    true
}

/// [`attend16`] for `H` heads, key-major: each cached slot (`16 H` values, contiguous) is read once
/// for the scores of every head, and once for the weighted values, so a window streams through
/// memory in order; one FMA chain per head.
///
/// # Safety
/// As [`attend16`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn attend16h<T, const H: usize>(
    q: &[f32],
    keys: *const T,
    values: *const T,
    cap: usize,
    n: usize,
    newest: usize,
    out: &mut [f32],
    scores: &mut [f32],
    load: impl Fn(*const T) -> std::arch::x86_64::__m512,
) {
    // SAFETY: the caller's contract (see the function's doc) covers every access below.
    unsafe {
        use std::arch::x86_64::*;
        let e = 16 * H;
        let scale = 0.25f32; // 1 / sqrt(16)
        let first = (newest + cap + 1 - n) % cap;
        let sp = scores.as_mut_ptr();
        let mut qv = [_mm512_setzero_ps(); H];
        for (h, v) in qv.iter_mut().enumerate() {
            *v = _mm512_loadu_ps(q.as_ptr().add(h * 16));
        }
        let mut m = [f32::NEG_INFINITY; H];
        let mut slot = first;
        for j in 0..n {
            let kb = keys.add(slot * e);
            for h in 0..H {
                let s = _mm512_reduce_add_ps(_mm512_mul_ps(qv[h], load(kb.add(h * 16)))) * scale;
                *sp.add(h * cap + j) = s;
                m[h] = m[h].max(s);
            }
            slot = if slot + 1 == cap { 0 } else { slot + 1 };
        }
        let mut inv = [0.0f32; H];
        for h in 0..H {
            let sc = std::slice::from_raw_parts_mut(sp.add(h * cap), n);
            for v in sc.iter_mut() {
                *v = exp_fast(*v - m[h]);
            }
            let mut acc = [0.0f32; 16];
            for c in sc.chunks(16) {
                for (a, &v) in acc.iter_mut().zip(c) {
                    *a += v;
                }
            }
            inv[h] = 1.0 / acc.iter().sum::<f32>();
        }
        let mut o = [_mm512_setzero_ps(); H];
        let mut slot = first;
        for j in 0..n {
            let vb = values.add(slot * e);
            for h in 0..H {
                let a = _mm512_set1_ps(*sp.add(h * cap + j) * inv[h]);
                o[h] = _mm512_fmadd_ps(a, load(vb.add(h * 16)), o[h]);
            }
            slot = if slot + 1 == cap { 0 } else { slot + 1 };
        }
        for (h, v) in o.iter().enumerate() {
            _mm512_storeu_ps(out.as_mut_ptr().add(h * 16), *v);
        }
    }
}

/// Attention of one query over the `n` newest cached tokens, the newest in slot `newest`.
///
/// `q (E)`, `keys, values (cap, E)`, `out (E)`, `scores (>= cap)` scratch (`>= heads cap` for the
/// AVX-512 head-16 kernel); `1 <= n <= cap`. With AVX-512: the head-16 kernel (module doc) or the portable loop compiled for AVX-512.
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
) {
    assert!(
        n >= 1 && n <= cap && keys.len() >= cap * q.len() && values.len() >= cap * q.len(),
        "attend_cached: window"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if super::linear::has_avx512() {
            // SAFETY: AVX-512F detected; the window above, the buffers here.
            let fast = q.len() == heads * 16
                && out.len() >= q.len()
                && scores.len() >= heads * cap
                && unsafe { attend16_f32(q, keys, values, cap, n, newest, heads, out, scores) };
            if !fast {
                // SAFETY: AVX-512F was detected at run time.
                unsafe { attend_avx512(q, keys, values, cap, n, newest, heads, out, scores) };
            }
            return;
        }
    }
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
#[inline]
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
mod tests {
    use super::*;
    use crate::noise::SplitMix64;

    #[test]
    fn cached_ring_matches_full_recomputation() {
        let mut rng = SplitMix64::new(21);
        for &(t_len, e, heads, window) in
            &[(1, 4, 1, 1), (9, 12, 3, 4), (30, 34, 2, 7), (20, 16, 4, 64)]
        {
            let mut r = |n: usize| (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect::<Vec<f32>>();
            let (q, k, v) = (r(t_len * e), r(t_len * e), r(t_len * e));
            let mut want = vec![0.0; t_len * e];
            attention_naive(&q, &k, &v, t_len, e, heads, window, &mut want);
            let cap = window;
            let (mut kc, mut vc) = (vec![0.0; cap * e], vec![0.0; cap * e]);
            let mut scores = vec![0.0; cap];
            let mut out = vec![0.0; e];
            for t in 0..t_len {
                let slot = t % cap;
                kc[slot * e..(slot + 1) * e].copy_from_slice(&k[t * e..(t + 1) * e]);
                vc[slot * e..(slot + 1) * e].copy_from_slice(&v[t * e..(t + 1) * e]);
                let n = (t + 1).min(cap);
                attend_cached(
                    &q[t * e..(t + 1) * e],
                    &kc,
                    &vc,
                    cap,
                    n,
                    slot,
                    heads,
                    &mut out,
                    &mut scores,
                );
                for i in 0..e {
                    assert!(
                        (out[i] - want[t * e + i]).abs() < 1e-5,
                        "T{t_len} E{e} W{window} t{t} i{i}"
                    );
                }
            }
        }
    }

    /// Rolls a ring cache of `t_len` tokens through `attend` (f32 or f16 storage) and compares every
    /// step with the naive recomputation over the stored (for f16: rounded) keys and values.
    fn check_ring(
        storage: KvStorage,
        t_len: usize,
        e: usize,
        heads: usize,
        window: usize,
        seed: u64,
    ) {
        let mut rng = SplitMix64::new(seed);
        let mut r = |n: usize| (0..n).map(|_| rng.uniform(-2.0, 2.0)).collect::<Vec<f32>>();
        let (q, mut k, mut v) = (r(t_len * e), r(t_len * e), r(t_len * e));
        if storage == KvStorage::F16 {
            for x in k.iter_mut().chain(v.iter_mut()) {
                *x = f16_to_f32(f32_to_f16(*x)); // what the cache holds
            }
        }
        let mut want = vec![0.0; t_len * e];
        attention_naive(&q, &k, &v, t_len, e, heads, window, &mut want);
        let cap = window;
        let (mut kc, mut vc) = (vec![0.0f32; cap * e], vec![0.0f32; cap * e]);
        let (mut kh, mut vh) = (vec![0u16; cap * e], vec![0u16; cap * e]);
        let mut scores = vec![0.0; heads * cap]; // room for the head-16 kernel
        let mut widen = vec![0.0; 2 * cap * e];
        let mut out = vec![0.0; e];
        for t in 0..t_len {
            let slot = t % cap;
            let (ks, vs) = (&k[t * e..(t + 1) * e], &v[t * e..(t + 1) * e]);
            let n = (t + 1).min(cap);
            let qt = &q[t * e..(t + 1) * e];
            match storage {
                KvStorage::F32 => {
                    kc[slot * e..(slot + 1) * e].copy_from_slice(ks);
                    vc[slot * e..(slot + 1) * e].copy_from_slice(vs);
                    attend_cached(qt, &kc, &vc, cap, n, slot, heads, &mut out, &mut scores);
                }
                KvStorage::F16 => {
                    store_f16(ks, &mut kh[slot * e..(slot + 1) * e]);
                    store_f16(vs, &mut vh[slot * e..(slot + 1) * e]);
                    attend_cached_f16(
                        qt,
                        &kh,
                        &vh,
                        cap,
                        n,
                        slot,
                        heads,
                        &mut out,
                        &mut scores,
                        &mut widen,
                    );
                }
            }
            for i in 0..e {
                assert!(
                    (out[i] - want[t * e + i]).abs() < 2e-5,
                    "{storage:?} T{t_len} E{e} H{heads} W{window} t{t} i{i}: {} vs {}",
                    out[i],
                    want[t * e + i]
                );
            }
        }
    }

    #[test]
    fn head16_kernel_and_f16_cache_match_the_recomputation() {
        // E = 16 heads takes the AVX-512 head-16 kernel where the CPU has it (1, 2, 4, 8 heads), the
        // portable loop otherwise; the ring wraps in every case with t_len > window
        for storage in [KvStorage::F32, KvStorage::F16] {
            for &(t_len, e, heads, window) in &[
                (70, 64, 4, 64), // the shipped Transformer's sizes
                (10, 32, 2, 8),
                (5, 16, 1, 3),
                (40, 128, 8, 16),
                (12, 48, 3, 5), // 3 heads of 16: no const-head kernel, the portable loop
                (9, 12, 3, 4),  // heads of 4: portable (f16: widened to f32 first)
            ] {
                check_ring(storage, t_len, e, heads, window, 7 + t_len as u64);
            }
        }
    }

    #[test]
    fn load_f16_widens_like_the_scalar_conversion() {
        let src: Vec<u16> = (0..77u16).map(|i| i.wrapping_mul(851)).collect();
        let mut got = vec![0.0f32; src.len()];
        load_f16(&src, &mut got);
        for (g, &h) in got.iter().zip(&src) {
            let want = f16_to_f32(h);
            assert!(
                g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan()),
                "{h:#x}"
            );
        }
    }

    #[test]
    fn store_f16_rounds_like_the_scalar_conversion() {
        let mut rng = SplitMix64::new(3);
        let src: Vec<f32> = (0..77)
            .map(|i| rng.uniform(-1.0, 1.0) * 10f32.powi(i % 9 - 4))
            .collect();
        let mut got = vec![0u16; src.len()];
        store_f16(&src, &mut got);
        for (g, &x) in got.iter().zip(&src) {
            assert_eq!(*g, f32_to_f16(x), "{x}");
        }
    }
}
