//! The AVX2 + FMA + F16C kernels of the blocked attention ([`super::attend_blocked`]): the AVX-512
//! kernels' FMA chains in pairs of ymm registers, so the same bits (x86-64 only; the caller checked
//! the CPU and the lengths).

use super::*;

#[target_feature(enable = "avx2,fma,f16c")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn attend_blocked_f32_avx2(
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
    use std::arch::x86_64::*;
    let (k, v) = (keys.as_ptr(), values.as_ptr());
    // SAFETY: `blocked_avx2` only loads 16 values inside the windows (its contract).
    let load = |p: *const f32| unsafe { (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))) };
    // SAFETY: the caller's contract (checked by `attend_blocked`) covers every access.
    unsafe { blocked_avx2_heads(q, k, v, None, cap, n, heads, out, scores, ahead, load) }
}

#[target_feature(enable = "avx2,fma,f16c")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn attend_blocked_f16_avx2(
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
    use std::arch::x86_64::*;
    let (k, v) = (keys.as_ptr(), values.as_ptr());
    // SAFETY: `blocked_avx2` only loads 16 values inside the windows (its contract).
    let load = |p: *const u16| unsafe {
        (
            _mm256_cvtph_ps(_mm_loadu_si128(p as *const __m128i)),
            _mm256_cvtph_ps(_mm_loadu_si128(p.add(8) as *const __m128i)),
        )
    };
    // SAFETY: the caller's contract (checked by `attend_blocked`) covers every access.
    unsafe { blocked_avx2_heads(q, k, v, None, cap, n, heads, out, scores, ahead, load) }
}

#[target_feature(enable = "avx2,fma,f16c")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn attend_blocked_i8_avx2(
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
) {
    use std::arch::x86_64::*;
    let (k, v) = (keys.as_ptr(), values.as_ptr());
    let sc = Some((kscale.as_ptr(), vscale.as_ptr()));
    // SAFETY: `blocked_avx2` only loads 16 values inside the windows (its contract).
    let load = |p: *const i8| unsafe {
        let b = _mm_loadu_si128(p as *const __m128i);
        (
            _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(b)),
            _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(_mm_srli_si128::<8>(b))),
        )
    };
    // SAFETY: the caller's contract (checked by `attend_blocked_i8`) covers every access.
    unsafe { blocked_avx2_heads(q, k, v, sc, cap, n, heads, out, scores, ahead, load) }
}

/// AVX2 form of [`blocked_heads`]: heads in groups of two (one for a single head), so a group's
/// accumulators fit the 16 ymm registers. `load` widens 16 cached values into two registers.
///
/// # Safety
/// AVX2, FMA and F16C; otherwise as [`blocked_heads`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn blocked_avx2_heads<T>(
    q: &[f32],
    keys: *const T,
    values: *const T,
    scales: Option<(*const u16, *const u16)>,
    cap: usize,
    n: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut [f32],
    ahead: Ahead,
    load: impl Fn(*const T) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256),
) {
    let e = 16 * heads;
    let blocks = n.div_ceil(KEY_BLOCK);
    let groups = heads.div_ceil(2);
    // the next row's keys over the score loops, its values over the value loops (all groups)
    let mut fk = Fetch::new(ahead.keys, groups * blocks.div_ceil(2) * 16);
    let mut fv = Fetch::new(ahead.values, groups * n.div_ceil(2));
    // SAFETY: forwarded contract; each group addresses heads `h0 .. h0 + G < heads`.
    unsafe {
        if heads == 1 {
            blocked_g_avx2::<T, 1>(
                q, keys, values, scales, cap, n, e, 0, out, scores, &mut fk, &mut fv, &load,
            );
        } else {
            for g in 0..groups {
                blocked_g_avx2::<T, 2>(
                    q,
                    keys,
                    values,
                    scales,
                    cap,
                    n,
                    e,
                    2 * g,
                    out,
                    scores,
                    &mut fk,
                    &mut fv,
                    &load,
                );
            }
        }
    }
}

/// The AVX2 kernel for heads `h0 .. h0 + G` of 16 dimensions over a blocked window of `E`-wide keys:
/// per lane exactly the operations of [`blocked_h`] (one block of 16 slot scores is two ymm registers;
/// scores from the same FMA chain over the 16 coordinates, the same softmax loop, values in the same
/// two chains per head, even and odd slots), so the bits equal the AVX-512 kernel's.
///
/// # Safety
/// As [`blocked_avx2_heads`], with `h0 + G <= heads` and `e = 16 heads`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn blocked_g_avx2<T, const G: usize>(
    q: &[f32],
    keys: *const T,
    values: *const T,
    scales: Option<(*const u16, *const u16)>,
    cap: usize,
    n: usize,
    e: usize,
    h0: usize,
    out: &mut [f32],
    scores: &mut [f32],
    fk: &mut Fetch,
    fv: &mut Fetch,
    load: &impl Fn(*const T) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256),
) {
    // SAFETY: the caller's contract covers every access below: blocks `< n.div_ceil(16) <= cap / 16`,
    // slots `< n <= cap`, scores `heads cap`, heads `h0 .. h0 + G`.
    unsafe {
        use std::arch::x86_64::*;
        let mut qs = [[0.0f32; 16]; G];
        for (i, qh) in qs.iter_mut().enumerate() {
            for (d, v) in qh.iter_mut().enumerate() {
                *v = q[(h0 + i) * 16 + d] * 0.25; // 1 / sqrt(16), exact
            }
        }
        let sp = scores.as_mut_ptr();
        let blocks = n.div_ceil(KEY_BLOCK);
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        // lanes of block `b`'s half `hi` that hold slots < n (all ones), for the running maximum
        let valid = |b: usize, hi: usize| {
            let v = (n - b * KEY_BLOCK).min(KEY_BLOCK) as i32 - 8 * hi as i32;
            _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(v), lane))
        };
        let mut vmax = [[_mm256_set1_ps(f32::NEG_INFINITY); 2]; G];
        let mut b = 0;
        while b < blocks {
            let two = b + 1 < blocks;
            let k0 = keys.add(b * e * KEY_BLOCK);
            let k1 = if two { k0.add(e * KEY_BLOCK) } else { k0 };
            let mut a0 = [[_mm256_setzero_ps(); 2]; G];
            let mut a1 = [[_mm256_setzero_ps(); 2]; G];
            // hot kernel: `d` also offsets the key pointers, so the index stays explicit
            #[allow(clippy::needless_range_loop)]
            for d in 0..16 {
                fk.next();
                for i in 0..G {
                    let qv = _mm256_set1_ps(qs[i][d]);
                    let off = ((h0 + i) * 16 + d) * KEY_BLOCK;
                    let (l0, u0) = load(k0.add(off));
                    let (l1, u1) = load(k1.add(off));
                    a0[i][0] = _mm256_fmadd_ps(qv, l0, a0[i][0]);
                    a0[i][1] = _mm256_fmadd_ps(qv, u0, a0[i][1]);
                    a1[i][0] = _mm256_fmadd_ps(qv, l1, a1[i][0]);
                    a1[i][1] = _mm256_fmadd_ps(qv, u1, a1[i][1]);
                }
            }
            if let Some((ks, _)) = scales {
                let scale = |at: usize, hi: usize| {
                    _mm256_cvtph_ps(_mm_loadu_si128(ks.add(at + 8 * hi) as *const __m128i))
                };
                for i in 0..G {
                    let h = h0 + i;
                    for hi in 0..2 {
                        a0[i][hi] = _mm256_mul_ps(a0[i][hi], scale(h * cap + b * KEY_BLOCK, hi));
                        if two {
                            a1[i][hi] =
                                _mm256_mul_ps(a1[i][hi], scale(h * cap + (b + 1) * KEY_BLOCK, hi));
                        }
                    }
                }
            }
            for i in 0..G {
                let h = h0 + i;
                for hi in 0..2 {
                    _mm256_storeu_ps(sp.add(h * cap + b * KEY_BLOCK + 8 * hi), a0[i][hi]);
                    let m = _mm256_max_ps(vmax[i][hi], a0[i][hi]);
                    vmax[i][hi] = _mm256_blendv_ps(vmax[i][hi], m, valid(b, hi));
                    if two {
                        _mm256_storeu_ps(sp.add(h * cap + (b + 1) * KEY_BLOCK + 8 * hi), a1[i][hi]);
                        let m = _mm256_max_ps(vmax[i][hi], a1[i][hi]);
                        vmax[i][hi] = _mm256_blendv_ps(vmax[i][hi], m, valid(b + 1, hi));
                    }
                }
            }
            b += 2;
        }
        let mut inv = [0.0f32; G];
        for (i, iv) in inv.iter_mut().enumerate() {
            let h = h0 + i;
            let sc = std::slice::from_raw_parts_mut(sp.add(h * cap), n);
            let mut lanes = [0.0f32; 16];
            _mm256_storeu_ps(lanes.as_mut_ptr(), vmax[i][0]);
            _mm256_storeu_ps(lanes.as_mut_ptr().add(8), vmax[i][1]);
            let m = lanes.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            let mut acc = [0.0f32; 16];
            for c in sc.chunks_mut(16) {
                for (a, v) in acc.iter_mut().zip(c.iter_mut()) {
                    *v = exp_fast(*v - m);
                    *a += *v;
                }
            }
            *iv = 1.0 / acc.iter().sum::<f32>();
            if let Some((_, vs)) = scales {
                for b in 0..blocks {
                    for hi in 0..2 {
                        let at = h * cap + b * KEY_BLOCK + 8 * hi;
                        let s = _mm256_cvtph_ps(_mm_loadu_si128(vs.add(at) as *const __m128i));
                        _mm256_storeu_ps(sp.add(at), _mm256_mul_ps(_mm256_loadu_ps(sp.add(at)), s));
                    }
                }
            }
        }
        let mut o0 = [[_mm256_setzero_ps(); 2]; G];
        let mut o1 = [[_mm256_setzero_ps(); 2]; G];
        let mut j = 0;
        while j + 1 < n {
            fv.next();
            let (v0, v1) = (values.add(j * e), values.add((j + 1) * e));
            for i in 0..G {
                let h = h0 + i;
                let w0 = _mm256_set1_ps(*sp.add(h * cap + j));
                let w1 = _mm256_set1_ps(*sp.add(h * cap + j + 1));
                let (l0, u0) = load(v0.add(h * 16));
                let (l1, u1) = load(v1.add(h * 16));
                o0[i][0] = _mm256_fmadd_ps(w0, l0, o0[i][0]);
                o0[i][1] = _mm256_fmadd_ps(w0, u0, o0[i][1]);
                o1[i][0] = _mm256_fmadd_ps(w1, l1, o1[i][0]);
                o1[i][1] = _mm256_fmadd_ps(w1, u1, o1[i][1]);
            }
            j += 2;
        }
        if j < n {
            fv.next();
            let v0 = values.add(j * e);
            // hot kernel: `i` also gives the head `h0 + i`, as in the two-slot loop above
            #[allow(clippy::needless_range_loop)]
            for i in 0..G {
                let h = h0 + i;
                let w0 = _mm256_set1_ps(*sp.add(h * cap + j));
                let (l0, u0) = load(v0.add(h * 16));
                o0[i][0] = _mm256_fmadd_ps(w0, l0, o0[i][0]);
                o0[i][1] = _mm256_fmadd_ps(w0, u0, o0[i][1]);
            }
        }
        for i in 0..G {
            let h = h0 + i;
            for hi in 0..2 {
                let o = _mm256_mul_ps(_mm256_add_ps(o0[i][hi], o1[i][hi]), _mm256_set1_ps(inv[i]));
                _mm256_storeu_ps(out.as_mut_ptr().add(h * 16 + 8 * hi), o);
            }
        }
    }
}
