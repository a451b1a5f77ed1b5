//! The AVX-512 kernels of the blocked attention ([`super::attend_blocked`]): one zmm register of 16
//! scores per key block and head (x86-64 only; the caller checked the CPU and the lengths).

use super::*;

#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn attend_blocked_f32_avx512(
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
    // SAFETY: the caller's contract (checked by `attend_blocked`) covers every access.
    unsafe {
        blocked_heads(q, k, v, None, cap, n, heads, out, scores, ahead, |p| {
            _mm512_loadu_ps(p)
        })
    }
}

#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn attend_blocked_f16_avx512(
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
    // SAFETY: `blocked_heads` only loads inside the windows (its contract).
    let load = |p: *const u16| _mm512_cvtph_ps(unsafe { _mm256_loadu_si256(p as *const __m256i) });
    // SAFETY: the caller's contract (checked by `attend_blocked_f16`) covers every access.
    unsafe { blocked_heads(q, k, v, None, cap, n, heads, out, scores, ahead, load) }
}

#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn attend_blocked_i8_avx512(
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
    // SAFETY: `blocked_heads` only loads inside the windows (its contract).
    let load = |p: *const i8| {
        _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(unsafe {
            _mm_loadu_si128(p as *const __m128i)
        }))
    };
    // SAFETY: the caller's contract (checked by `attend_blocked_i8`) covers every access.
    unsafe { blocked_heads(q, k, v, sc, cap, n, heads, out, scores, ahead, load) }
}

/// Dispatches on the head count (1, 2, 4, 8: [`blocked_supported`]) so [`blocked_h`] keeps its
/// accumulators in registers. `load` widens 16 cached values; it is defined inside the two
/// `target_feature` callers, so it inlines with AVX-512 (a closure written elsewhere would not).
///
/// `scales`: the key and value half scales `(heads, cap)` of an [`KvStorage::I8`] window, else `None`.
///
/// # Safety
/// AVX-512F; the lengths of [`check_blocked`] (and `heads cap` scales); `heads` one of 1, 2, 4, 8 and
/// `E = 16 heads`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn blocked_heads<T>(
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
    load: impl Fn(*const T) -> std::arch::x86_64::__m512,
) {
    // SAFETY: forwarded contract.
    unsafe {
        match heads {
            1 => blocked_h::<T, 1>(q, keys, values, scales, cap, n, out, scores, ahead, load),
            2 => blocked_h::<T, 2>(q, keys, values, scales, cap, n, out, scores, ahead, load),
            4 => blocked_h::<T, 4>(q, keys, values, scales, cap, n, out, scores, ahead, load),
            8 => blocked_h::<T, 8>(q, keys, values, scales, cap, n, out, scores, ahead, load),
            _ => unreachable!("blocked_supported admits 1, 2, 4 or 8 heads"),
        }
    }
}

/// The AVX-512 kernel for `H` heads of 16 dimensions over a blocked window.
///
/// Scores: per block of 16 slots and head, 16 FMAs of a broadcast query coordinate with 16 keys'
/// coordinate (one register of 16 slot scores; blocks in pairs, `2 H` independent chains). Softmax per
/// head over slots `0 .. n` (vectorised [`exp_fast`], sums in 16 partial lanes, fixed order). Values:
/// slot-major, one FMA per slot and head with the unnormalised weight, two chains per head (even and
/// odd slots), the sum times `1 / sum` once at the end. With `scales` (I8): each block's scores times
/// its keys' scales, each weight times its value's scale (after the sum, which normalises the
/// unscaled weights).
///
/// # Safety
/// As [`blocked_heads`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn blocked_h<T, const H: usize>(
    q: &[f32],
    keys: *const T,
    values: *const T,
    scales: Option<(*const u16, *const u16)>,
    cap: usize,
    n: usize,
    out: &mut [f32],
    scores: &mut [f32],
    ahead: Ahead,
    load: impl Fn(*const T) -> std::arch::x86_64::__m512,
) {
    // SAFETY: the caller's contract covers every access below: blocks `< n.div_ceil(16) <= cap / 16`,
    // slots `< n <= cap`, scores `H cap`.
    unsafe {
        use std::arch::x86_64::*;
        let e = 16 * H;
        let mut qs = [0.0f32; 128];
        for (d, v) in qs[..e].iter_mut().enumerate() {
            *v = q[d] * 0.25; // 1 / sqrt(16), exact
        }
        let sp = scores.as_mut_ptr();
        let blocks = n.div_ceil(KEY_BLOCK);
        // running maximum of the valid lanes (slots < n) per head, kept in a register
        let mut vmax = [_mm512_set1_ps(f32::NEG_INFINITY); H];
        let valid = |b: usize| -> __mmask16 {
            let v = (n - b * KEY_BLOCK).min(KEY_BLOCK);
            ((1u32 << v) - 1) as __mmask16
        };
        // the next row's keys over this one's score loop, its values over the value loop
        let mut fk = Fetch::new(ahead.keys, blocks.div_ceil(2) * 16);
        let mut fv = Fetch::new(ahead.values, n.div_ceil(2));
        let mut b = 0;
        while b < blocks {
            let two = b + 1 < blocks;
            let k0 = keys.add(b * e * KEY_BLOCK);
            let k1 = if two { k0.add(e * KEY_BLOCK) } else { k0 };
            let mut a0 = [_mm512_setzero_ps(); H];
            let mut a1 = [_mm512_setzero_ps(); H];
            for d in 0..16 {
                fk.next();
                for h in 0..H {
                    let qv = _mm512_set1_ps(qs[h * 16 + d]);
                    let off = (h * 16 + d) * KEY_BLOCK;
                    a0[h] = _mm512_fmadd_ps(qv, load(k0.add(off)), a0[h]);
                    a1[h] = _mm512_fmadd_ps(qv, load(k1.add(off)), a1[h]);
                }
            }
            if let Some((ks, _)) = scales {
                let scale =
                    |at: usize| _mm512_cvtph_ps(_mm256_loadu_si256(ks.add(at) as *const __m256i));
                for h in 0..H {
                    a0[h] = _mm512_mul_ps(a0[h], scale(h * cap + b * KEY_BLOCK));
                    if two {
                        a1[h] = _mm512_mul_ps(a1[h], scale(h * cap + (b + 1) * KEY_BLOCK));
                    }
                }
            }
            for h in 0..H {
                _mm512_storeu_ps(sp.add(h * cap + b * KEY_BLOCK), a0[h]);
                vmax[h] = _mm512_mask_max_ps(vmax[h], valid(b), vmax[h], a0[h]);
                if two {
                    _mm512_storeu_ps(sp.add(h * cap + (b + 1) * KEY_BLOCK), a1[h]);
                    vmax[h] = _mm512_mask_max_ps(vmax[h], valid(b + 1), vmax[h], a1[h]);
                }
            }
            b += 2;
        }
        let mut inv = [0.0f32; H];
        for (h, iv) in inv.iter_mut().enumerate() {
            let sc = std::slice::from_raw_parts_mut(sp.add(h * cap), n);
            let m = _mm512_reduce_max_ps(vmax[h]);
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
                    let at = h * cap + b * KEY_BLOCK;
                    let s = _mm512_cvtph_ps(_mm256_loadu_si256(vs.add(at) as *const __m256i));
                    _mm512_storeu_ps(sp.add(at), _mm512_mul_ps(_mm512_loadu_ps(sp.add(at)), s));
                }
            }
        }
        let mut o0 = [_mm512_setzero_ps(); H];
        let mut o1 = [_mm512_setzero_ps(); H];
        let mut j = 0;
        while j + 1 < n {
            fv.next();
            let (v0, v1) = (values.add(j * e), values.add((j + 1) * e));
            for h in 0..H {
                let w0 = _mm512_set1_ps(*sp.add(h * cap + j));
                let w1 = _mm512_set1_ps(*sp.add(h * cap + j + 1));
                o0[h] = _mm512_fmadd_ps(w0, load(v0.add(h * 16)), o0[h]);
                o1[h] = _mm512_fmadd_ps(w1, load(v1.add(h * 16)), o1[h]);
            }
            j += 2;
        }
        if j < n {
            fv.next();
            let v0 = values.add(j * e);
            // hot kernel: `h` also offsets the value and score pointers, as in the two-slot loop above
            #[allow(clippy::needless_range_loop)]
            for h in 0..H {
                let w0 = _mm512_set1_ps(*sp.add(h * cap + j));
                o0[h] = _mm512_fmadd_ps(w0, load(v0.add(h * 16)), o0[h]);
            }
        }
        for h in 0..H {
            let o = _mm512_mul_ps(_mm512_add_ps(o0[h], o1[h]), _mm512_set1_ps(inv[h]));
            _mm512_storeu_ps(out.as_mut_ptr().add(h * 16), o);
        }
    }
}
