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
//! The cache is a ring of `cap = W` slots per row and layer; position `t` lives in slot `t % cap`, so the
//! valid slots are always `0..n` with `n = min(t + 1, W)`. Keys are stored transposed, `(E, cap)`, so the
//! scores of one head are `d` broadcast-multiply-adds over contiguous slots (no horizontal sums); values
//! are `(cap, E)`. Softmax and the weighted sum are order-free, so slots are visited in storage order.

/// Attention of one query over the `n` valid slots `0..n` of a cache.
///
/// `q (E)`, `keys_t (E, cap)` (transposed), `values (cap, E)`, `out (E)`, `scores (>= heads * cap)`
/// scratch; `1 <= n <= cap`. Vectorised with AVX-512 when the CPU has it (the same IEEE operations, so
/// the same bits either way).
#[allow(clippy::too_many_arguments)]
pub fn attend_cached(
    q: &[f32],
    keys_t: &[f32],
    values: &[f32],
    cap: usize,
    n: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
) {
    let e = q.len();
    assert!(
        n >= 1 && n <= cap && heads >= 1 && e % heads == 0,
        "attend_cached: bad sizes"
    );
    assert!(
        keys_t.len() >= cap * e
            && values.len() >= cap * e
            && out.len() >= e
            && scores.len() >= heads * cap,
        "attend_cached: short slices"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if super::linear::has_avx512() {
            // SAFETY: AVX-512F was detected at run time.
            unsafe { attend_avx512(q, keys_t, values, cap, n, heads, out, scores) };
            return;
        }
    }
    attend_impl(q, keys_t, values, cap, n, heads, out, scores);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_avx512(
    q: &[f32],
    keys_t: &[f32],
    values: &[f32],
    cap: usize,
    n: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
) {
    attend_impl(q, keys_t, values, cap, n, heads, out, scores);
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attend_impl(
    q: &[f32],
    keys_t: &[f32],
    values: &[f32],
    cap: usize,
    n: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
) {
    let e = q.len();
    let d = e / heads;
    let scale = 1.0 / (d as f32).sqrt();
    for h in 0..heads {
        let s = &mut scores[h * cap..h * cap + n];
        s.fill(0.0);
        for i in h * d..(h + 1) * d {
            let qi = q[i] * scale;
            for (sv, kv) in s.iter_mut().zip(&keys_t[i * cap..i * cap + n]) {
                *sv += qi * kv;
            }
        }
        let m = s.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        let mut sum = 0.0;
        for v in s.iter_mut() {
            *v = super::activations::exp_fast(*v - m);
            sum += *v;
        }
        let inv = 1.0 / sum;
        for v in s.iter_mut() {
            *v *= inv;
        }
    }
    let out = &mut out[..e];
    out.fill(0.0);
    for j in 0..n {
        let v = &values[j * e..(j + 1) * e];
        for h in 0..heads {
            let a = scores[h * cap + j];
            for (o, x) in out[h * d..(h + 1) * d]
                .iter_mut()
                .zip(&v[h * d..(h + 1) * d])
            {
                *o += a * x;
            }
        }
    }
}

/// Writes one token's key `k (E)` into slot `slot` of a transposed key cache `keys_t (E, cap)`.
pub fn store_key_t(keys_t: &mut [f32], cap: usize, slot: usize, k: &[f32]) {
    for (i, &v) in k.iter().enumerate() {
        keys_t[i * cap + slot] = v;
    }
}

/// Reference: full recomputation over a whole sequence with a banded causal mask.
///
/// `q (T, E)` queries; `k, v (T, E)` keys/values (the same row for self-attention, the partner's for
/// cross attention); position `t` attends to `s` in `max(0, t-W+1) ..= t`. Writes `out (T, E)`.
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
            let mut scores = vec![0.0; heads * cap];
            let mut out = vec![0.0; e];
            for t in 0..t_len {
                let slot = t % cap;
                store_key_t(&mut kc, cap, slot, &k[t * e..(t + 1) * e]);
                vc[slot * e..(slot + 1) * e].copy_from_slice(&v[t * e..(t + 1) * e]);
                let n = (t + 1).min(cap);
                attend_cached(
                    &q[t * e..(t + 1) * e],
                    &kc,
                    &vc,
                    cap,
                    n,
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
}
