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

use super::activations::exp_fast;
use super::cpu::KernelPath;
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
    /// 1 byte per value plus one IEEE-half scale per slot and head ([`quantize_i8`]: symmetric, the
    /// head's largest magnitude maps to 127): 1.125 bytes per value for heads of 16, 0.56x the bytes of
    /// [`KvStorage::F16`]. Each value moves by at most half a step, `max |head| / 254`, far more than
    /// F16's rounding (its effect on frames: `tests/api.rs`, `reports/bench/kv_storage.md`). Where the
    /// blocked kernel does not serve the heads, the window is dequantised to f32 before the slot-major
    /// loop, as F16 is widened.
    I8,
}

impl KvStorage {
    /// Every storage, in order of size.
    pub const ALL: [KvStorage; 3] = [KvStorage::F32, KvStorage::F16, KvStorage::I8];

    /// The name `headmotion bench --kv` takes: `f32`, `f16` or `i8`.
    pub fn as_str(self) -> &'static str {
        match self {
            KvStorage::F32 => "f32",
            KvStorage::F16 => "f16",
            KvStorage::I8 => "i8",
        }
    }

    /// The storage named `name` ([`KvStorage::as_str`]), if any.
    pub fn parse(name: &str) -> Option<KvStorage> {
        KvStorage::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Bytes of one cached window of `slots` keys (or values) of `e` coordinates in `heads` heads,
    /// scales included.
    pub fn window_bytes(self, slots: usize, e: usize, heads: usize) -> usize {
        match self {
            KvStorage::F32 => 4 * slots * e,
            KvStorage::F16 => 2 * slots * e,
            KvStorage::I8 => slots * e + 2 * slots * heads,
        }
    }
}

/// Quantises one key or value `src (E)` of `heads` heads for [`KvStorage::I8`]: per head, the scale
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
fn quantize_i8_portable(src: &[f32], heads: usize, dst: &mut [i8], scales: &mut [u16]) {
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
/// [`KvStorage::I8`] window is read this way before [`attend_cached`], as [`load_f16`] widens an F16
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

/// Slots per key block of the blocked key layout (one AVX-512 register of f32 scores).
pub const KEY_BLOCK: usize = 16;

/// Whether the blocked kernel ([`attend_blocked`]) serves `e`-wide queries of `heads` heads on `path`
/// (resolved): AVX-512 or AVX2, and heads of 16 dimensions, 1, 2, 4 or 8 of them (the shipped
/// SUHMo-Transformer: E 64, 4 heads). A cache for it holds its keys blocked ([`blocked_key_index`]);
/// any other cache is slot-major for [`attend_cached`].
pub fn blocked_supported(e: usize, heads: usize, path: KernelPath) -> bool {
    matches!(path.resolve(), KernelPath::Avx512 | KernelPath::Avx2)
        && e == 16 * heads
        && matches!(heads, 1 | 2 | 4 | 8)
}

/// Slots of a blocked window of `context` tokens: `context` rounded up to whole key blocks.
pub fn blocked_cap(context: usize) -> usize {
    context.next_multiple_of(KEY_BLOCK)
}

/// Element of coordinate `d` of the key in `slot` in a blocked key window of `e`-wide keys: blocks of
/// [`KEY_BLOCK`] slots, each `(e, KEY_BLOCK)` (coordinate-major), so the scores of 16 slots are 16 lanes
/// of one register, accumulated by FMAs without a horizontal sum per key.
#[inline]
pub fn blocked_key_index(slot: usize, d: usize, e: usize) -> usize {
    ((slot / KEY_BLOCK) * e + d) * KEY_BLOCK + slot % KEY_BLOCK
}

/// Writes key `k (E)` (f32, or already rounded to halves) into `slot` of a blocked key window `keys`
/// (see [`blocked_key_index`]).
pub fn put_blocked_key<T: Copy>(k: &[T], slot: usize, keys: &mut [T]) {
    let e = k.len();
    for (d, &v) in k.iter().enumerate() {
        keys[blocked_key_index(slot, d, e)] = v;
    }
}

/// The next row's window, which the blocked kernel brings into L2 while it computes this one: its
/// prefetches go out a few lines per loop iteration instead of in one burst, so the core keeps computing
/// while they wait on DRAM. [`Ahead::NONE`] for none.
#[derive(Clone, Copy, Debug)]
pub struct Ahead {
    keys: (*const u8, usize),
    values: (*const u8, usize),
}

impl Ahead {
    /// Nothing to fetch.
    pub const NONE: Ahead = Ahead {
        keys: (std::ptr::null(), 0),
        values: (std::ptr::null(), 0),
    };

    /// The windows `keys` and `values` (any element type).
    pub fn of<T>(keys: &[T], values: &[T]) -> Ahead {
        Ahead {
            keys: (keys.as_ptr() as *const u8, std::mem::size_of_val(keys)),
            values: (values.as_ptr() as *const u8, std::mem::size_of_val(values)),
        }
    }
}

/// A prefetch cursor over `bytes` from `p`, `per` bytes (whole lines) a call.
#[cfg(target_arch = "x86_64")]
struct Fetch {
    p: *const u8,
    left: usize,
    per: usize,
}

#[cfg(target_arch = "x86_64")]
impl Fetch {
    /// `(p, bytes)` spread over `calls` calls of [`Fetch::next`].
    fn new((p, bytes): (*const u8, usize), calls: usize) -> Fetch {
        let per = bytes.div_ceil(calls.max(1)).next_multiple_of(64);
        Fetch {
            p,
            left: bytes,
            per,
        }
    }

    /// Prefetches the next `per` bytes into L2 (a prefetch never faults; the addresses stay inside the
    /// window [`Ahead::of`] was given).
    #[inline(always)]
    fn next(&mut self) {
        let mut k = 0;
        while k < self.per && self.left > 0 {
            // SAFETY: prefetching reads nothing architecturally and never faults.
            unsafe {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T1 }>(
                    self.p as *const i8,
                )
            };
            let step = self.left.min(64);
            self.p = self.p.wrapping_add(step);
            self.left -= step;
            k += 64;
        }
    }
}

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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_blocked_f32_avx512(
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_blocked_f16_avx512(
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_blocked_i8_avx512(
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
#[cfg(target_arch = "x86_64")]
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
#[cfg(target_arch = "x86_64")]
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_blocked_f32_avx2(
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_blocked_f16_avx2(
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
#[allow(clippy::too_many_arguments)]
unsafe fn attend_blocked_i8_avx2(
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
#[cfg(target_arch = "x86_64")]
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
#[cfg(target_arch = "x86_64")]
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
                let mut first = None;
                for path in KernelPath::supported() {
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
                        path,
                    );
                    for i in 0..e {
                        assert!(
                            (out[i] - want[t * e + i]).abs() < 1e-5,
                            "{path} T{t_len} E{e} W{window} t{t} i{i}"
                        );
                    }
                    // one portable loop compiled per path: the same bits on every path
                    assert_eq!(first.get_or_insert_with(|| out.clone()), &out, "{path}");
                }
            }
        }
    }

    /// Replaces the tokens `x (T, E)` by what a `storage` cache holds of them (F16: rounded to halves,
    /// I8: quantised and read back); returns the I8 bytes and half scales `(T, heads)` (empty else).
    fn as_cached(storage: KvStorage, x: &mut [f32], e: usize, heads: usize) -> (Vec<i8>, Vec<u16>) {
        let t_len = x.len() / e;
        let (mut x8, mut s8) = (Vec::new(), Vec::new());
        match storage {
            KvStorage::F32 => {}
            KvStorage::F16 => x.iter_mut().for_each(|v| *v = f16_to_f32(f32_to_f16(*v))),
            KvStorage::I8 => {
                (x8, s8) = (vec![0i8; t_len * e], vec![0u16; t_len * heads]);
                for t in 0..t_len {
                    let (row, sc) = (
                        &mut x8[t * e..(t + 1) * e],
                        &mut s8[t * heads..(t + 1) * heads],
                    );
                    quantize_i8(&x[t * e..(t + 1) * e], heads, row, sc, KernelPath::Auto);
                    for i in 0..e {
                        x[t * e + i] = row[i] as f32 * f16_to_f32(sc[i / (e / heads)]);
                    }
                }
            }
        }
        (x8, s8)
    }

    /// Rolls a ring cache of `t_len` tokens through `attend` (f32 or f16 storage) and compares every
    /// step with the naive recomputation over the stored (for f16: rounded) keys and values.
    #[allow(clippy::too_many_arguments)]
    fn check_ring(
        storage: KvStorage,
        path: KernelPath,
        t_len: usize,
        e: usize,
        heads: usize,
        window: usize,
        seed: u64,
    ) {
        let mut rng = SplitMix64::new(seed);
        let mut r = |n: usize| (0..n).map(|_| rng.uniform(-2.0, 2.0)).collect::<Vec<f32>>();
        let (q, mut k, mut v) = (r(t_len * e), r(t_len * e), r(t_len * e));
        let (k8, ks8) = as_cached(storage, &mut k, e, heads);
        let (v8, vs8) = as_cached(storage, &mut v, e, heads);
        let mut want = vec![0.0; t_len * e];
        attention_naive(&q, &k, &v, t_len, e, heads, window, &mut want);
        let cap = window;
        let (mut ki, mut vi) = (vec![0i8; cap * e], vec![0i8; cap * e]);
        let (mut kis, mut vis) = (vec![0u16; heads * cap], vec![0u16; heads * cap]);
        let (mut kc, mut vc) = (vec![0.0f32; cap * e], vec![0.0f32; cap * e]);
        let (mut kh, mut vh) = (vec![0u16; cap * e], vec![0u16; cap * e]);
        let mut scores = vec![0.0; heads * cap];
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
                    attend_cached(
                        qt,
                        &kc,
                        &vc,
                        cap,
                        n,
                        slot,
                        heads,
                        &mut out,
                        &mut scores,
                        path,
                    );
                }
                KvStorage::F16 => {
                    store_f16(ks, &mut kh[slot * e..(slot + 1) * e], path);
                    store_f16(vs, &mut vh[slot * e..(slot + 1) * e], path);
                    let (wk, wv) = widen.split_at_mut(cap * e);
                    load_f16(&kh, wk, path);
                    load_f16(&vh, wv, path);
                    attend_cached(qt, wk, wv, cap, n, slot, heads, &mut out, &mut scores, path);
                }
                KvStorage::I8 => {
                    ki[slot * e..(slot + 1) * e].copy_from_slice(&k8[t * e..(t + 1) * e]);
                    vi[slot * e..(slot + 1) * e].copy_from_slice(&v8[t * e..(t + 1) * e]);
                    for h in 0..heads {
                        kis[h * cap + slot] = ks8[t * heads + h];
                        vis[h * cap + slot] = vs8[t * heads + h];
                    }
                    let (wk, wv) = widen.split_at_mut(cap * e);
                    dequantize_i8(&ki, &kis, heads, cap, wk);
                    dequantize_i8(&vi, &vis, heads, cap, wv);
                    attend_cached(qt, wk, wv, cap, n, slot, heads, &mut out, &mut scores, path);
                }
            }
            for i in 0..e {
                assert!(
                    (out[i] - want[t * e + i]).abs() < 2e-5,
                    "{storage:?} {path} T{t_len} E{e} H{heads} W{window} t{t} i{i}: {} vs {}",
                    out[i],
                    want[t * e + i]
                );
            }
        }
    }

    #[test]
    fn slot_major_ring_and_f16_and_i8_caches_match_the_recomputation() {
        // the slot-major layout and its portable loop (compiled for AVX-512 where the CPU has it), f16
        // widened and i8 dequantised first; the ring wraps in every case with t_len > window
        for storage in KvStorage::ALL {
            for &(t_len, e, heads, window) in &[
                (70, 64, 4, 64), // the shipped Transformer's sizes
                (10, 32, 2, 8),
                (5, 16, 1, 3),
                (40, 128, 8, 16),
                (12, 48, 3, 5), // 3 heads of 16: no const-head kernel, the portable loop
                (9, 12, 3, 4),  // heads of 4: portable (f16: widened to f32 first)
            ] {
                for path in KernelPath::supported() {
                    check_ring(storage, path, t_len, e, heads, window, 7 + t_len as u64);
                }
            }
        }
    }

    /// As [`check_ring`] for the blocked layout: the ring puts position `t` in slot `t % window` of a
    /// window of [`blocked_cap`] slots, keys blocked; `path` `None` runs the portable loop itself,
    /// else [`attend_blocked`] on that path (the AVX-512 or AVX2 kernel where [`blocked_supported`]).
    /// Returns every step's output.
    fn check_blocked_ring(
        storage: KvStorage,
        path: Option<KernelPath>,
        (t_len, e, heads, window): (usize, usize, usize, usize),
        seed: u64,
    ) -> Vec<f32> {
        let portable = path.is_none();
        let path = path.unwrap_or(KernelPath::Portable);
        let mut outs = Vec::with_capacity(t_len * e);
        let mut rng = SplitMix64::new(seed);
        let mut r = |n: usize| (0..n).map(|_| rng.uniform(-2.0, 2.0)).collect::<Vec<f32>>();
        let (q, mut k, mut v) = (r(t_len * e), r(t_len * e), r(t_len * e));
        let (k8, ks8) = as_cached(storage, &mut k, e, heads);
        let (v8, vs8) = as_cached(storage, &mut v, e, heads);
        let mut want = vec![0.0; t_len * e];
        attention_naive(&q, &k, &v, t_len, e, heads, window, &mut want);
        let cap = blocked_cap(window);
        let (mut ki, mut vi) = (vec![0x55i8; cap * e], vec![0x55i8; cap * e]);
        let (mut kis, mut vis) = (vec![0x7e00u16; heads * cap], vec![0x7e00u16; heads * cap]);
        // stale values in every slot: the kernel must read only slots 0 .. n
        let (mut kc, mut vc) = (vec![f32::NAN; cap * e], vec![f32::NAN; cap * e]);
        let (mut kh, mut vh) = (vec![0x7e00u16; cap * e], vec![0x7e00u16; cap * e]);
        let mut scores = vec![0.0; heads * cap];
        let mut out = vec![0.0; e];
        for t in 0..t_len {
            let slot = t % window;
            let (ks, vs) = (&k[t * e..(t + 1) * e], &v[t * e..(t + 1) * e]);
            let n = (t + 1).min(window);
            let qt = &q[t * e..(t + 1) * e];
            match storage {
                KvStorage::F32 => {
                    put_blocked_key(ks, slot, &mut kc);
                    vc[slot * e..(slot + 1) * e].copy_from_slice(vs);
                    if portable {
                        let kk = |j, d| kc[blocked_key_index(j, d, e)];
                        let vv = |j, d| vc[j * e + d];
                        blocked_portable(qt, cap, n, heads, &mut out, &mut scores, kk, vv);
                    } else {
                        attend_blocked(
                            qt,
                            &kc,
                            &vc,
                            cap,
                            n,
                            heads,
                            &mut out,
                            &mut scores,
                            Ahead::NONE,
                            path,
                        );
                    }
                }
                KvStorage::F16 => {
                    let mut h = vec![0u16; e];
                    store_f16(ks, &mut h, path);
                    put_blocked_key(&h, slot, &mut kh);
                    store_f16(vs, &mut vh[slot * e..(slot + 1) * e], path);
                    if portable {
                        let kk = |j, d| f16_to_f32(kh[blocked_key_index(j, d, e)]);
                        let vv = |j, d| f16_to_f32(vh[j * e + d]);
                        blocked_portable(qt, cap, n, heads, &mut out, &mut scores, kk, vv);
                    } else {
                        attend_blocked(
                            qt,
                            &kh,
                            &vh,
                            cap,
                            n,
                            heads,
                            &mut out,
                            &mut scores,
                            Ahead::NONE,
                            path,
                        );
                    }
                }
                KvStorage::I8 => {
                    put_blocked_key(&k8[t * e..(t + 1) * e], slot, &mut ki);
                    vi[slot * e..(slot + 1) * e].copy_from_slice(&v8[t * e..(t + 1) * e]);
                    for h in 0..heads {
                        kis[h * cap + slot] = ks8[t * heads + h];
                        vis[h * cap + slot] = vs8[t * heads + h];
                    }
                    if portable {
                        let hd = e / heads;
                        let kk = |j, d| {
                            ki[blocked_key_index(j, d, e)] as f32
                                * f16_to_f32(kis[(d / hd) * cap + j])
                        };
                        let vv = |j, d| vi[j * e + d] as f32 * f16_to_f32(vis[(d / hd) * cap + j]);
                        blocked_portable(qt, cap, n, heads, &mut out, &mut scores, kk, vv);
                    } else {
                        attend_blocked_i8(
                            qt,
                            &ki,
                            &kis,
                            &vi,
                            &vis,
                            cap,
                            n,
                            heads,
                            &mut out,
                            &mut scores,
                            Ahead::NONE,
                            path,
                        );
                    }
                }
            }
            for i in 0..e {
                assert!(
                    (out[i] - want[t * e + i]).abs() < 2e-5,
                    "{storage:?} portable {portable} {path} T{t_len} E{e} H{heads} W{window} t{t} i{i}: {} vs {}",
                    out[i],
                    want[t * e + i]
                );
            }
            outs.extend_from_slice(&out);
        }
        outs
    }

    #[test]
    fn blocked_kernel_matches_the_recomputation() {
        // the AVX-512 and AVX2 kernels (1, 2, 4, 8 heads of 16 where the CPU has them) and the
        // portable loop over the same layout; windows that are and are not whole key blocks, every
        // ring wrapping. The two SIMD kernels give the same bits.
        let paths: Vec<Option<KernelPath>> = KernelPath::supported()
            .into_iter()
            .map(Some)
            .chain([None])
            .collect();
        for storage in KvStorage::ALL {
            for (i, &case) in [
                (70, 64, 4, 64), // the shipped Transformer's sizes
                (45, 64, 4, 20), // 2 blocks, the second partly used
                (10, 32, 2, 8),
                (5, 16, 1, 3),
                (40, 128, 8, 16),
                (9, 12, 3, 4), // heads of 4: the portable loop always
            ]
            .iter()
            .enumerate()
            {
                let mut simd: Option<Vec<f32>> = None;
                for &path in &paths {
                    let out = check_blocked_ring(storage, path, case, 40 + i as u64);
                    if path.is_some_and(|p| blocked_supported(case.1, case.2, p)) {
                        let first = simd.get_or_insert_with(|| out.clone());
                        assert!(
                            first
                                .iter()
                                .zip(&out)
                                .all(|(a, b)| a.to_bits() == b.to_bits()),
                            "{storage:?} {case:?}: {path:?} bits differ from the other SIMD kernel"
                        );
                    }
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "attend_blocked: window")]
    fn a_blocked_window_whose_sizes_overflow_is_refused_not_wrapped() {
        // heads 2 x cap 2^63 wraps to 0 in release builds: empty slices must not pass
        let cap = 1usize << 63;
        let (mut out, mut scores) = (vec![0.0f32; 32], vec![]);
        attend_blocked::<f32>(
            &[0.0; 32],
            &[],
            &[],
            cap,
            1,
            2,
            &mut out,
            &mut scores,
            Ahead::NONE,
            KernelPath::Auto,
        );
    }

    #[test]
    fn overflowing_sizes_are_refused_on_every_path_and_storage() {
        let cap = 1usize << 63;
        for path in KernelPath::supported() {
            let f32_case = std::panic::catch_unwind(|| {
                let (mut out, mut scores) = (vec![0.0f32; 32], vec![]);
                attend_blocked::<f32>(
                    &[0.0; 32],
                    &[],
                    &[],
                    cap,
                    1,
                    2,
                    &mut out,
                    &mut scores,
                    Ahead::NONE,
                    path,
                );
            });
            let f16_case = std::panic::catch_unwind(|| {
                let (mut out, mut scores) = (vec![0.0f32; 32], vec![]);
                attend_blocked::<u16>(
                    &[0.0; 32],
                    &[],
                    &[],
                    cap,
                    1,
                    2,
                    &mut out,
                    &mut scores,
                    Ahead::NONE,
                    path,
                );
            });
            let i8_case = std::panic::catch_unwind(|| {
                let (mut out, mut scores) = (vec![0.0f32; 32], vec![0.0f32; 64]);
                // windows long enough for a 16-slot cap, scales claimed for 2^63 slots
                let (k, v) = (vec![0i8; 16 * 32], vec![0i8; 16 * 32]);
                attend_blocked_i8(
                    &[0.0; 32],
                    &k,
                    &[],
                    &v,
                    &[],
                    cap,
                    1,
                    2,
                    &mut out,
                    &mut scores,
                    Ahead::NONE,
                    path,
                );
            });
            let cached = std::panic::catch_unwind(|| {
                let (mut out, mut scores) = (vec![0.0f32; 32], vec![0.0f32; 4]);
                attend_cached(
                    &[0.0; 32],
                    &[],
                    &[],
                    1 << 60,
                    1,
                    0,
                    2,
                    &mut out,
                    &mut scores,
                    path,
                );
            });
            let deq = std::panic::catch_unwind(|| {
                let mut dst = vec![0.0f32; 32];
                dequantize_i8(&[0i8; 32], &[], 2, 1 << 63, &mut dst);
            });
            for (what, r) in [
                ("f32", f32_case),
                ("f16", f16_case),
                ("i8", i8_case),
                ("cached", cached),
                ("dequantize", deq),
            ] {
                assert!(r.is_err(), "{path} {what}: overflowing sizes were accepted");
            }
        }
    }

    #[test]
    fn i8_quantisation_rounds_within_half_a_step_and_both_paths_agree() {
        let mut rng = SplitMix64::new(9);
        for &(e, heads) in &[(64, 4), (16, 1), (128, 8), (12, 3)] {
            for case in 0..40 {
                let mag = 10f32.powi(case % 13 - 8); // 1e-8 .. 1e4
                let mut x: Vec<f32> = (0..e).map(|_| rng.uniform(-1.0, 1.0) * mag).collect();
                match case {
                    0 => x.fill(0.0),
                    1 => x[3] = f32::NAN,
                    2 => x[0] = 3e7, // beyond a half scale's range: saturates
                    _ => {}
                }
                let (mut a, mut sa) = (vec![0i8; e], vec![0u16; heads]);
                let (mut b, mut sb) = (vec![0i8; e], vec![0u16; heads]);
                quantize_i8_portable(&x, heads, &mut b, &mut sb);
                for path in KernelPath::supported() {
                    quantize_i8(&x, heads, &mut a, &mut sa, path);
                    assert_eq!(
                        (&a, &sa),
                        (&b, &sb),
                        "{path} e {e} heads {heads} case {case}"
                    );
                }
                let d = e / heads;
                for h in 0..heads {
                    let s = f16_to_f32(sa[h]);
                    let xh = &x[h * d..(h + 1) * d];
                    let amax = xh.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                    for (i, &v) in xh.iter().enumerate() {
                        let got = a[h * d + i] as f32 * s;
                        if v.is_nan() {
                            assert_eq!(a[h * d + i], 0);
                        } else if case != 2 && amax / 127.0 > 6.2e-5 {
                            // normal half scales: off by at most half a step (and the scale's rounding)
                            assert!((got - v).abs() <= 0.5 * s + amax * 1e-3, "{v} -> {got}");
                        } else {
                            assert_ne!(a[h * d + i], i8::MIN); // the clamp keeps -127 ..= 127
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn blocked_key_index_is_a_bijection_of_the_window() {
        for &(cap, e) in &[(16, 16), (64, 64), (32, 12)] {
            let mut seen = vec![false; cap * e];
            for slot in 0..cap {
                for d in 0..e {
                    let i = blocked_key_index(slot, d, e);
                    assert!(!seen[i], "cap {cap} e {e}: slot {slot} d {d} collides");
                    seen[i] = true;
                }
            }
        }
    }

    #[test]
    fn load_f16_widens_like_the_scalar_conversion() {
        let src: Vec<u16> = (0..77u16).map(|i| i.wrapping_mul(851)).collect();
        for path in KernelPath::supported() {
            let mut got = vec![0.0f32; src.len()];
            load_f16(&src, &mut got, path);
            for (g, &h) in got.iter().zip(&src) {
                let want = f16_to_f32(h);
                assert!(
                    g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan()),
                    "{path} {h:#x}"
                );
            }
        }
    }

    #[test]
    fn store_f16_rounds_like_the_scalar_conversion() {
        let mut rng = SplitMix64::new(3);
        let src: Vec<f32> = (0..77)
            .map(|i| rng.uniform(-1.0, 1.0) * 10f32.powi(i % 9 - 4))
            .collect();
        for path in KernelPath::supported() {
            let mut got = vec![0u16; src.len()];
            store_f16(&src, &mut got, path);
            for (g, &x) in got.iter().zip(&src) {
                assert_eq!(*g, f32_to_f16(x), "{path} {x}");
            }
        }
    }
}
