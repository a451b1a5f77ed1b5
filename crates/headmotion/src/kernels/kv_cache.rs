//! The KV cache of the Transformer's attention: how it stores keys and values ([`KvStorage`]), the
//! blocked key layout the blocked kernel reads ([`KEY_BLOCK`], [`blocked_key_index`]), and the
//! prefetch of the next row's window ([`Ahead`]).

use super::codec::{dequantize_i8, load_f16, quantize_i8, store_f16};
use super::cpu::KernelPath;
use crate::alloc::{try_zeroed, OutOfMemory};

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

/// Slots per key block of the blocked key layout (one AVX-512 register of f32 scores).
pub const KEY_BLOCK: usize = 16;

/// Whether the blocked kernel ([`attend_blocked`](super::attention::attend_blocked)) serves `e`-wide queries of `heads` heads on `path`
/// (resolved): AVX-512 or AVX2, and heads of 16 dimensions, 1, 2, 4 or 8 of them (the shipped
/// SUHMo-Transformer: E 64, 4 heads). A cache for it holds its keys blocked ([`blocked_key_index`]);
/// any other cache is slot-major for [`attend_cached`](super::attention::attend_cached).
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
    pub(crate) keys: (*const u8, usize),
    pub(crate) values: (*const u8, usize),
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
pub(crate) struct Fetch {
    p: *const u8,
    left: usize,
    per: usize,
}

#[cfg(target_arch = "x86_64")]
impl Fetch {
    /// `(p, bytes)` spread over `calls` calls of [`Fetch::next`].
    pub(crate) fn new((p, bytes): (*const u8, usize), calls: usize) -> Fetch {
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
    pub(crate) fn next(&mut self) {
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

/// One KV cache array of `(L, rows)` windows of `cap` slots of `E` values (layer-major: one attention
/// pass over all rows streams one contiguous block; keys blocked within a window for the AVX-512
/// kernel, see [`crate::kernels::attention`]), in its storage precision ([`KvStorage`]). Window `w`
/// (`l rows + r`) holds elements `w cap E ..`; an I8 cache also its half scales `(heads, cap)` at
/// `w heads cap ..`.
#[derive(Clone, Debug)]
pub(crate) enum Cache {
    F32(Vec<f32>),
    F16(Vec<u16>),
    /// Bytes, their scales, and one slot's quantised values and scales (scratch of a push).
    I8 {
        data: Vec<i8>,
        scales: Vec<u16>,
        q: Vec<i8>,
        qs: Vec<u16>,
    },
}

impl Cache {
    pub(crate) fn new(
        windows: usize,
        cap: usize,
        e: usize,
        heads: usize,
        storage: KvStorage,
    ) -> Result<Cache, OutOfMemory> {
        let len = windows
            .checked_mul(cap)
            .and_then(|v| v.checked_mul(e))
            .ok_or(OutOfMemory { bytes: usize::MAX })?;
        Ok(match storage {
            KvStorage::F32 => Cache::F32(try_zeroed(len)?),
            KvStorage::F16 => Cache::F16(try_zeroed(len)?),
            KvStorage::I8 => Cache::I8 {
                data: try_zeroed(len)?,
                scales: try_zeroed(windows * cap * heads)?,
                q: try_zeroed(e)?,
                qs: try_zeroed(heads)?,
            },
        })
    }

    /// Hints the CPU to bring window `w` (of `cap` slots of `e` values, and its scales) into the L2
    /// cache (no effect off x86-64).
    pub(crate) fn prefetch(&self, w: usize, cap: usize, e: usize, heads: usize) {
        let n = cap * e;
        let (ptr, bytes, scales) = match self {
            Cache::F32(v) => (v[w * n..(w + 1) * n].as_ptr() as *const u8, 4 * n, None),
            Cache::F16(v) => (v[w * n..(w + 1) * n].as_ptr() as *const u8, 2 * n, None),
            Cache::I8 { data, scales, .. } => {
                let sc = &scales[w * heads * cap..(w + 1) * heads * cap];
                (data[w * n..(w + 1) * n].as_ptr() as *const u8, n, Some(sc))
            }
        };
        prefetch_bytes(ptr, bytes);
        if let Some(sc) = scales {
            prefetch_bytes(sc.as_ptr() as *const u8, 2 * sc.len());
        }
    }

    /// The blocked kernel's [`Ahead`] for window `w` of this key cache and of the value cache `v` (an I8
    /// cache's scales, a few lines, are prefetched here).
    pub(crate) fn ahead(&self, v: &Cache, w: usize, cap: usize, e: usize, heads: usize) -> Ahead {
        let n = cap * e;
        let win = w * n..(w + 1) * n;
        match (self, v) {
            (Cache::F32(k), Cache::F32(v)) => Ahead::of(&k[win.clone()], &v[win]),
            (Cache::F16(k), Cache::F16(v)) => Ahead::of(&k[win.clone()], &v[win]),
            (k, v) => {
                let (k, ks, v, vs) = i8_pair(k, v).expect("the four caches share one storage");
                let sw = w * heads * cap..(w + 1) * heads * cap;
                for s in [&ks[sw.clone()], &vs[sw]] {
                    prefetch_bytes(s.as_ptr() as *const u8, 2 * s.len());
                }
                Ahead::of(&k[win.clone()], &v[win])
            }
        }
    }

    /// Window `w` of a slot-major cache as f32 (`cap` slots of `e` values): the cache itself for F32,
    /// else widened (F16) or dequantised (I8) into `scratch (cap e)`.
    pub(crate) fn window_f32<'a>(
        &'a self,
        w: usize,
        cap: usize,
        e: usize,
        heads: usize,
        scratch: &'a mut [f32],
        path: KernelPath,
    ) -> &'a [f32] {
        let win = w * cap * e..(w + 1) * cap * e;
        match self {
            Cache::F32(v) => &v[win],
            Cache::F16(v) => {
                load_f16(&v[win], scratch, path);
                scratch
            }
            Cache::I8 { data, scales, .. } => {
                let sc = &scales[w * heads * cap..(w + 1) * heads * cap];
                dequantize_i8(&data[win], sc, heads, cap, scratch);
                scratch
            }
        }
    }

    /// Writes `src (E)` into `slot` of window `w`, slot-major (values; keys of an unblocked cache).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn put(
        &mut self,
        w: usize,
        cap: usize,
        slot: usize,
        heads: usize,
        src: &[f32],
        path: KernelPath,
    ) {
        let e = src.len();
        let at = (w * cap + slot) * e;
        match self {
            Cache::F32(v) => v[at..at + e].copy_from_slice(src),
            Cache::F16(v) => store_f16(src, &mut v[at..at + e], path),
            Cache::I8 {
                data, scales, qs, ..
            } => {
                quantize_i8(src, heads, &mut data[at..at + e], qs, path);
                scatter_scales(qs, scales, w, cap, slot);
            }
        }
    }

    /// Writes key `src (E)` into `slot` of the blocked window `w`
    /// ([`crate::kernels::attention::blocked_key_index`]). A blocked f16 window has `E <= 128`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn put_blocked(
        &mut self,
        w: usize,
        cap: usize,
        slot: usize,
        heads: usize,
        src: &[f32],
        path: KernelPath,
    ) {
        let e = src.len();
        let win = w * cap * e..(w + 1) * cap * e;
        match self {
            Cache::F32(v) => put_blocked_key(src, slot, &mut v[win]),
            Cache::F16(v) => {
                // rounded 16 at a time first (`store_f16`)
                let mut h = [0u16; 128];
                store_f16(src, &mut h[..e], path);
                put_blocked_key(&h[..e], slot, &mut v[win])
            }
            Cache::I8 {
                data,
                scales,
                q,
                qs,
            } => {
                quantize_i8(src, heads, q, qs, path);
                put_blocked_key(q, slot, &mut data[win]);
                scatter_scales(qs, scales, w, cap, slot);
            }
        }
    }
}

/// Key bytes, key scales, value bytes and value scales of an I8 key and value cache.
pub(crate) type I8Pair<'a> = (&'a [i8], &'a [u16], &'a [i8], &'a [u16]);

/// The bytes and scales of a key and a value cache when both are I8.
pub(crate) fn i8_pair<'a>(k: &'a Cache, v: &'a Cache) -> Option<I8Pair<'a>> {
    match (k, v) {
        (
            Cache::I8 {
                data: k,
                scales: ks,
                ..
            },
            Cache::I8 {
                data: v,
                scales: vs,
                ..
            },
        ) => Some((k, ks, v, vs)),
        _ => None,
    }
}

/// Stores the per-head scales of one slot into window `w`'s `(heads, cap)` scales.
pub(crate) fn scatter_scales(sc: &[u16], scales: &mut [u16], w: usize, cap: usize, slot: usize) {
    let base = w * sc.len() * cap;
    for (h, &v) in sc.iter().enumerate() {
        scales[base + h * cap + slot] = v;
    }
}

/// Hints the CPU to bring `bytes` bytes from `ptr` into the L2 cache, a line at a time (no effect off
/// x86-64); `ptr .. ptr + bytes` lies inside one live slice.
pub(crate) fn prefetch_bytes(ptr: *const u8, bytes: usize) {
    #[cfg(target_arch = "x86_64")]
    for off in (0..bytes).step_by(64) {
        // SAFETY: a prefetch never faults and reads nothing architecturally; the address lies inside
        // the caller's slice.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T1 }>(
                ptr.wrapping_add(off) as *const i8,
            )
        };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (ptr, bytes);
}
