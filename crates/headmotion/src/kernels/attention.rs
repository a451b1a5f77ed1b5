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

/// Attention of one query over the `n` newest cached tokens, the newest in slot `newest`.
///
/// `q (E)`, `keys, values (cap, E)`, `out (E)`, `scores (>= cap)` scratch; `1 <= n <= cap`.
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
    let e = q.len();
    let d = e / heads;
    let scale = 1.0 / (d as f32).sqrt();
    let first = (newest + cap + 1 - n) % cap;
    for h in 0..heads {
        let qh = &q[h * d..(h + 1) * d];
        let mut m = f32::NEG_INFINITY;
        for j in 0..n {
            let slot = (first + j) % cap;
            let kh = &keys[slot * e + h * d..slot * e + (h + 1) * d];
            let s = dot(qh, kh) * scale;
            scores[j] = s;
            m = m.max(s);
        }
        let mut sum = 0.0;
        for s in scores[..n].iter_mut() {
            *s = (*s - m).exp();
            sum += *s;
        }
        let inv = 1.0 / sum;
        let oh = &mut out[h * d..(h + 1) * d];
        oh.fill(0.0);
        for j in 0..n {
            let slot = (first + j) % cap;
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
}
