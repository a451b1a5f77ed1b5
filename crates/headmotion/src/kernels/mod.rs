//! Hand-written f32 CPU kernels: free functions over slices, no allocation inside, each with a naive
//! reference beside it (`*_naive`) that the tests compare against on random shapes.
//!
//! | module | kernel | shapes |
//! |---|---|---|
//! | [`cpu`] | which instruction set runs: [`cpu::KernelPath`] (AVX-512, AVX2 + FMA, portable), detected at run time | - |
//! | [`linear`] | `y = x W^T + b` over batched rows (AVX-512, AVX2 + FMA and portable tiles) | `x (rows, in)`, `W (out, in)` |
//! | [`lstm`] | LSTM cell, PyTorch gate order i, f, g, o | `gates (rows, 4H)`, `h, c (rows, H)` |
//! | [`attention`] | multi-head attention over a causal windowed KV cache | `q (E)`, cache `(W, E)` |
//! | [`kv_cache`] | the KV cache: storage (f32, f16, i8), the blocked key layout, prefetch of the next window | `(L rows, cap, E)` |
//! | [`codec`] | IEEE half <-> f32 (scalar, F16C, AVX-512), the i8 form of a cache entry, tensor dtypes | any |
//! | [`norm`] | LayerNorm (optionally fused with a residual add) | `x (rows, n)` |
//! | [`activations`] | ReLU, LeakyReLU, sigmoid, pair max-pool | any |
//! | [`fpenv`] | flush-to-zero guard for a step (subnormals are slow on x86) | - |

pub mod activations;
pub mod attention;
pub mod codec;
pub mod cpu;
pub mod fpenv;
pub mod kv_cache;
pub mod linear;
pub mod lstm;
pub mod norm;

/// Whether a slice of `len` elements holds `a * b` of them; a product that overflows `usize` holds in
/// no slice (kernel preconditions use this, so huge sizes cannot wrap around to a short length).
#[inline]
pub(crate) fn holds(len: usize, a: usize, b: usize) -> bool {
    a.checked_mul(b).is_some_and(|n| len >= n)
}
