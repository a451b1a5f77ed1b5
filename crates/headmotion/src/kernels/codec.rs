//! Number codecs: the element types a tensor is stored in ([`Dtype`]), IEEE half <-> f32
//! ([`f16_to_f32`], [`f32_to_f16`], and the vector forms [`store_f16`] / [`load_f16`] through F16C or
//! AVX-512), and the i8 form of a KV cache entry with a half scale per head ([`quantize_i8`],
//! [`dequantize_i8`]).

use super::cpu::KernelPath;

/// Storage dtype of the tensors in the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Dtype {
    /// 32-bit float.
    F32,
    /// IEEE half, widened to f32 at load (exactly).
    F16,
}

/// Widens an IEEE 754 half (bits) to f32, exactly (subnormals, infinities and NaN included).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let man = (h & 0x3ff) as u32;
    let bits = if exp == 0 {
        if man == 0 {
            sign
        } else {
            // subnormal: value = man * 2^-24
            let v = man as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
    } else if exp == 0x1f {
        sign | 0x7f80_0000 | (man << 13)
    } else {
        sign | ((exp + 112) << 23) | (man << 13)
    };
    f32::from_bits(bits)
}

/// Rounds an f32 to the nearest half (ties to even); overflow gives infinity.
pub fn f32_to_f16(v: f32) -> u16 {
    let b = v.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let man = b & 0x7f_ffff;
    if exp == 0xff {
        return sign | 0x7c00 | if man != 0 { 0x200 } else { 0 };
    }
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        if e < -10 {
            return sign;
        }
        let m = man | 0x80_0000;
        let shift = (14 - e) as u32;
        let half = m >> shift;
        let rem = m & ((1 << shift) - 1);
        let mid = 1 << (shift - 1);
        let round = rem > mid || (rem == mid && (half & 1) == 1);
        return sign | (half as u16 + round as u16);
    }
    let half = ((e as u32) << 10) | (man >> 13);
    let rem = man & 0x1fff;
    let round = rem > 0x1000 || (rem == 0x1000 && (half & 1) == 1);
    sign | (half + round as u32) as u16
}

/// Quantises one key or value `src (E)` of `heads` heads for [`KvStorage::I8`](super::kv_cache::KvStorage::I8): per head, the scale
/// `s = max |x| / 127` rounded to an IEEE half (`scales[h]`, bits), and `dst = x / s` rounded to the
/// nearest integer (ties to even) and clamped to `-127 ..= 127` (a head of zeros, or one too small for
/// a half scale, stores zeros; NaN stores 0). A value then reads back as `dst s`. Magnitudes up to
/// about 8e6 keep their scale (a half's range times 127); larger ones saturate. Heads of 16 on the
/// AVX-512 path: one register per head, the same values; the AVX2 path compiles the portable loop.
pub fn quantize_i8(
    src: &[f32],
    heads: usize,
    dst: &mut [i8],
    scales: &mut [u16],
    path: KernelPath,
) {
    let d = src.len() / heads.max(1);
    assert!(
        heads >= 1 && d * heads == src.len() && dst.len() == src.len() && scales.len() >= heads,
        "quantize_i8: lengths"
    );
    match path.resolve() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX-512F (the resolved path); `heads` heads of 16 in `src`, `dst`, `scales >= heads`.
        KernelPath::Avx512 if d == 16 => unsafe { quantize_i8_16_avx512(src, heads, dst, scales) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX2, so the CPU has AVX2 and FMA.
        KernelPath::Avx2 => unsafe { quantize_i8_avx2(src, heads, dst, scales) },
        _ => quantize_i8_portable(src, heads, dst, scales),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn quantize_i8_avx2(src: &[f32], heads: usize, dst: &mut [i8], scales: &mut [u16]) {
    quantize_i8_portable(src, heads, dst, scales)
}

/// The portable loop of [`quantize_i8`] (lengths checked by the caller).
#[inline(always)]
pub(crate) fn quantize_i8_portable(src: &[f32], heads: usize, dst: &mut [i8], scales: &mut [u16]) {
    let d = src.len() / heads;
    for h in 0..heads {
        let (x, q) = (&src[h * d..(h + 1) * d], &mut dst[h * d..(h + 1) * d]);
        let amax = x.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let bits = f32_to_f16((amax / 127.0).min(65504.0));
        let sc = f16_to_f32(bits);
        if sc > 0.0 {
            scales[h] = bits;
            let inv = 1.0 / sc;
            for (o, &v) in q.iter_mut().zip(x) {
                *o = (v * inv).round_ties_even().clamp(-127.0, 127.0) as i8; // NaN -> 0
            }
        } else {
            q.fill(0);
            scales[h] = 0;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn quantize_i8_16_avx512(src: &[f32], heads: usize, dst: &mut [i8], scales: &mut [u16]) {
    use std::arch::x86_64::*;
    // SAFETY: the caller checked `heads` heads of 16 values in `src` and `dst`, `heads` scales.
    unsafe {
        // hot kernel: `h` also offsets the raw `src`/`dst` pointers, so the head index stays explicit
        #[allow(clippy::needless_range_loop)]
        for h in 0..heads {
            let x = _mm512_loadu_ps(src.as_ptr().add(16 * h));
            // NaN lanes to 0 first (the portable loop's max skips them and stores them as 0)
            let x = _mm512_mask_mov_ps(
                _mm512_setzero_ps(),
                _mm512_cmp_ps_mask::<_CMP_ORD_Q>(x, x),
                x,
            );
            let amax = _mm512_reduce_max_ps(_mm512_abs_ps(x));
            // the scale rounded to a half in registers (`vcvtps2ph`, nearest even: f32_to_f16's bits)
            let half = _mm512_cvtps_ph::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
                _mm512_set1_ps((amax / 127.0).min(65504.0)),
            );
            let bits = _mm256_extract_epi16::<0>(half) as u16;
            let sc = _mm512_cvtph_ps(half);
            let q = if bits != 0 {
                scales[h] = bits;
                let y = _mm512_mul_ps(x, _mm512_div_ps(_mm512_set1_ps(1.0), sc));
                let y = _mm512_min_ps(
                    _mm512_max_ps(y, _mm512_set1_ps(-127.0)),
                    _mm512_set1_ps(127.0),
                );
                let r = _mm512_cvt_roundps_epi32::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
                    y,
                );
                _mm512_cvtsepi32_epi8(r)
            } else {
                scales[h] = 0;
                _mm_setzero_si128()
            };
            _mm_storeu_si128(dst.as_mut_ptr().add(16 * h) as *mut __m128i, q);
        }
    }
}

/// Rounds `src` into IEEE halves `dst` (same length): `vcvtps2ph` (nearest even) on the AVX-512 and
/// AVX2 (F16C) paths, else [`f32_to_f16`] (nearest even too; NaN payloads may differ).
pub fn store_f16(src: &[f32], dst: &mut [u16], path: KernelPath) {
    assert_eq!(src.len(), dst.len(), "store_f16: lengths");
    match path.resolve() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX-512 (the CPU has it); lengths checked above.
        KernelPath::Avx512 => unsafe { store_f16_avx512(src, dst) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX2 (the CPU has AVX2, FMA and F16C); lengths checked above.
        KernelPath::Avx2 => unsafe { store_f16_avx2(src, dst) },
        _ => {
            for (d, &v) in dst.iter_mut().zip(src) {
                *d = f32_to_f16(v);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,f16c")]
unsafe fn store_f16_avx2(src: &[f32], dst: &mut [u16]) {
    // SAFETY: every access below is inside the two slices of equal length (checked by the caller).
    unsafe {
        use std::arch::x86_64::*;
        let mut i = 0;
        while i + 8 <= src.len() {
            // imm 0: round to nearest even (F16C takes 3 rounding bits, no exception-suppress flag)
            let h =
                _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(_mm256_loadu_ps(src.as_ptr().add(i)));
            _mm_storeu_si128(dst.as_mut_ptr().add(i) as *mut __m128i, h);
            i += 8;
        }
        for j in i..src.len() {
            dst[j] = f32_to_f16(src[j]);
        }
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

/// Slot-major bytes `src (cap, E)` with half scales `(heads, cap)` to f32 `dst (cap, E)`:
/// `dst[j, d] = src[j, d] scale[d / (E / heads), j]` ([`quantize_i8`]). A slot-major
/// [`KvStorage::I8`](super::kv_cache::KvStorage::I8) window is read this way before [`attend_cached`](super::attention::attend_cached), as [`load_f16`] widens an F16
/// one.
pub fn dequantize_i8(src: &[i8], scales: &[u16], heads: usize, cap: usize, dst: &mut [f32]) {
    let e = src.len() / cap.max(1);
    assert!(
        heads >= 1
            && e.is_multiple_of(heads)
            && e.checked_mul(cap) == Some(src.len())
            && dst.len() == src.len()
            && super::holds(scales.len(), heads, cap),
        "dequantize_i8: lengths"
    );
    let hd = e / heads;
    for (j, (s, d)) in src.chunks_exact(e).zip(dst.chunks_exact_mut(e)).enumerate() {
        for h in 0..heads {
            let sc = f16_to_f32(scales[h * cap + j]);
            for (o, &v) in d[h * hd..(h + 1) * hd]
                .iter_mut()
                .zip(&s[h * hd..(h + 1) * hd])
            {
                *o = v as f32 * sc;
            }
        }
    }
}

/// Widens IEEE halves `src` into `dst` (same length), exactly: `vcvtph2ps` on the AVX-512 and AVX2
/// (F16C) paths, else [`f16_to_f32`].
pub fn load_f16(src: &[u16], dst: &mut [f32], path: KernelPath) {
    assert_eq!(src.len(), dst.len(), "load_f16: lengths");
    match path.resolve() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX-512 (the CPU has it); lengths checked above.
        KernelPath::Avx512 => unsafe { load_f16_avx512(src, dst) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX2 (the CPU has AVX2, FMA and F16C); lengths checked above.
        KernelPath::Avx2 => unsafe { load_f16_avx2(src, dst) },
        _ => {
            for (d, &h) in dst.iter_mut().zip(src) {
                *d = f16_to_f32(h);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,f16c")]
unsafe fn load_f16_avx2(src: &[u16], dst: &mut [f32]) {
    // SAFETY: every access below is inside the two slices of equal length (checked by the caller).
    unsafe {
        use std::arch::x86_64::*;
        let mut i = 0;
        while i + 8 <= src.len() {
            let h = _mm_loadu_si128(src.as_ptr().add(i) as *const __m128i);
            _mm256_storeu_ps(dst.as_mut_ptr().add(i), _mm256_cvtph_ps(h));
            i += 8;
        }
        for j in i..src.len() {
            dst[j] = f16_to_f32(src[j]);
        }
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
