//! Linear layer over batched rows: `y = x W^T + b`.
//!
//! Shapes: `x (rows, in)`, `W (out, in)` row-major exactly as PyTorch's `nn.Linear.weight`,
//! `b (out)`, `y (rows, out)`; `y[r, o] = b[o] + sum_i x[r, i] * W[o, i]`.
//!
//! The optimised kernels work on weights packed once at load ([`PackedLinear`]): panels of 16 outputs,
//! `panel[p][i][j] = W[16p + j, i]`, zero-padded past `out`. The microkernel keeps a tile of `y` in
//! registers and adds `x[r, i] * panel[i]` for `i = 0, 1, ...` in order, blocked BLIS-style over inputs
//! (`KC`), outputs (`NC`) and rows (`MC`) so a weight sliver is reused across every row of a crowd from
//! L1 while the batch streams through L2. AVX-512 (32 zmm registers): `MR x 32` tiles, 12 rows x 2
//! panels = 24 accumulators; batches of at most [`SMALL_ROWS`] rows (one or two pairs:
//! weight-streaming bound) use a `rows x 64` tile instead, for more independent FMA chains and memory
//! streams. AVX2 + FMA (16 ymm registers): each of those tiles is cut into `6 x 16` tiles (12
//! accumulators, two weight registers and a broadcast: the shape of BLIS's Haswell kernel) or, for at
//! most 3 rows, `3 x 32` ones. Half weights are widened in registers (`vcvtph2ps`; F16C on AVX2).
//!
//! **Bit-identity across batches and SIMD paths.** Every output element is one chain of fused
//! multiply-adds `acc = fma(x[r, i], W[o, i], acc)` for `i = 0..in` starting from `b[o]`, whatever the
//! number of rows, the tile a row falls in or the blocking (partial sums are stored and reloaded as
//! f32, which is exact). So a character's frames do not depend on who else shares the batch, and the
//! AVX-512 and AVX2 paths give the same bits. The portable fallback uses the same order with separate
//! multiply and add, so its bits differ, but it is equally batch-independent.

/// Output lanes per panel (one AVX-512 register of f32, two AVX2 registers).
pub const LANES: usize = 16;
/// Rows per microkernel tile.
pub const MR: usize = 12;
/// Panels per microkernel tile (32 outputs).
pub const NP: usize = 2;
/// Inputs per cache block.
pub const KC: usize = 256;
/// Rows per cache block.
pub const MC: usize = 96;
/// Outputs per cache block (a multiple of `NP_SMALL * LANES`).
pub const NC: usize = 512;
/// Batches of at most this many rows use the wide tile.
pub const SMALL_ROWS: usize = 4;
/// Panels per tile for small batches (64 outputs).
pub const NP_SMALL: usize = 4;

/// Weights and bias of one `nn.Linear`, packed for [`linear`].
///
/// Every field is private: the raw-pointer kernels trust `inputs`, `outputs` and the lengths of the
/// panels and bias, so the only way to build one is [`PackedLinear::pack`] (which checks the lengths)
/// and the copies made by [`PackedLinear::with_storage`] / [`PackedLinear::with_path`]. Read the sizes
/// with [`PackedLinear::inputs`] and [`PackedLinear::outputs`].
///
/// ```compile_fail
/// // safe code cannot grow `inputs` and make `linear` read past the panels
/// let mut p = headmotion::kernels::linear::PackedLinear::pack(&[1.0; 4], &[0.0; 2], 2, 2);
/// p.inputs = 1000;
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct PackedLinear {
    /// Input features.
    inputs: usize,
    /// Output features.
    outputs: usize,
    /// `ceil(outputs / 16)` panels of `inputs * 16` weights, f32 or IEEE half.
    panels: Panels,
    /// Bias padded with zeros to `panels * 16`.
    bias: Vec<f32>,
    /// Which kernel [`linear`] runs on this layer.
    path: KernelPath,
}

pub use super::cpu::{KernelPath, PORTABLE_ENV};

/// How [`PackedLinear`] holds its weights in memory.
#[derive(Clone, Debug, PartialEq)]
enum Panels {
    F32(Vec<f32>),
    /// IEEE half bit patterns; widened to f32 in registers (`vcvtph2ps`, exact), so the arithmetic is
    /// the f32 kernel's on the same values: half the bytes streamed per step.
    F16(Vec<u16>),
}

/// Storage precision of packed weights (the bias and all arithmetic stay f32).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum WeightStorage {
    /// 4 bytes per weight.
    F32,
    /// 2 bytes per weight (IEEE half). Exact for weights that came from an f16 file; for f32 weights
    /// each value is rounded to the nearest half (relative error <= 2^-11).
    F16,
}

impl PackedLinear {
    /// Packs PyTorch-layout weights `w (outputs, inputs)` and bias `b (outputs)`.
    ///
    /// Panics if the slice lengths do not match the sizes (callers validate shapes at load).
    pub fn pack(w: &[f32], b: &[f32], outputs: usize, inputs: usize) -> Self {
        assert_eq!(w.len(), outputs * inputs, "weight length");
        assert_eq!(b.len(), outputs, "bias length");
        let np = outputs.div_ceil(LANES);
        let mut panels = vec![0.0; np * inputs * LANES];
        for o in 0..outputs {
            let (p, j) = (o / LANES, o % LANES);
            for i in 0..inputs {
                panels[(p * inputs + i) * LANES + j] = w[o * inputs + i];
            }
        }
        let mut bias = vec![0.0; np * LANES];
        bias[..outputs].copy_from_slice(b);
        PackedLinear {
            inputs,
            outputs,
            panels: Panels::F32(panels),
            bias,
            path: KernelPath::Auto,
        }
    }

    /// Input features (the `in` of `W (out, in)`).
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// Output features (the `out` of `W (out, in)`).
    pub fn outputs(&self) -> usize {
        self.outputs
    }

    /// The same layer run by the kernel `path` ([`KernelPath::Portable`] forces the portable tile).
    pub fn with_path(&self, path: KernelPath) -> PackedLinear {
        PackedLinear {
            path,
            ..self.clone()
        }
    }

    /// Which kernel [`linear`] runs on this layer.
    pub fn path(&self) -> KernelPath {
        self.path
    }

    /// The same layer with its weights held as `storage` (a copy; rounding to half as documented on
    /// [`WeightStorage::F16`], widening back to f32 is exact).
    pub fn with_storage(&self, storage: WeightStorage) -> PackedLinear {
        let panels = match (&self.panels, storage) {
            (Panels::F32(v), WeightStorage::F16) => {
                Panels::F16(v.iter().map(|&x| super::codec::f32_to_f16(x)).collect())
            }
            (Panels::F16(v), WeightStorage::F32) => {
                Panels::F32(v.iter().map(|&h| super::codec::f16_to_f32(h)).collect())
            }
            (p, _) => p.clone(),
        };
        PackedLinear {
            panels,
            ..self.clone()
        }
    }

    /// How the weights are held.
    pub fn storage(&self) -> WeightStorage {
        match self.panels {
            Panels::F32(_) => WeightStorage::F32,
            Panels::F16(_) => WeightStorage::F16,
        }
    }

    /// Bytes of packed weights and bias.
    pub fn bytes(&self) -> usize {
        let w = match &self.panels {
            Panels::F32(v) => 4 * v.len(),
            Panels::F16(v) => 2 * v.len(),
        };
        w + 4 * self.bias.len()
    }

    /// True when every weight is exactly representable as an IEEE half (then F16 storage is lossless).
    pub fn fits_f16(&self) -> bool {
        match &self.panels {
            Panels::F32(v) => v
                .iter()
                .all(|&x| super::codec::f16_to_f32(super::codec::f32_to_f16(x)) == x),
            Panels::F16(_) => true,
        }
    }

    /// Base pointer of the panels and bytes per weight.
    fn panel_ptr(&self) -> (*const u8, usize) {
        match &self.panels {
            Panels::F32(v) => (v.as_ptr() as *const u8, 4),
            Panels::F16(v) => (v.as_ptr() as *const u8, 2),
        }
    }

    /// Number of 16-output panels.
    pub fn n_panels(&self) -> usize {
        self.bias.len() / LANES
    }

    /// `W[o, i]` (PyTorch layout) read back from the packing.
    ///
    /// Panics if `o >= outputs` or `i >= inputs`.
    pub fn weight(&self, o: usize, i: usize) -> f32 {
        assert!(
            o < self.outputs && i < self.inputs,
            "weight({o}, {i}) of a {} x {} layer",
            self.outputs,
            self.inputs
        );
        let k = ((o / LANES) * self.inputs + i) * LANES + o % LANES;
        match &self.panels {
            Panels::F32(v) => v[k],
            Panels::F16(v) => super::codec::f16_to_f32(v[k]),
        }
    }

    /// `b[o]`.
    ///
    /// Panics if `o >= outputs`.
    pub fn bias(&self, o: usize) -> f32 {
        assert!(
            o < self.outputs,
            "bias({o}) of a layer with {} outputs",
            self.outputs
        );
        self.bias[o]
    }

    /// Multiply-adds per row (`inputs * outputs`).
    pub fn macs(&self) -> usize {
        self.inputs * self.outputs
    }
}

/// Reference: `y[r, o] = b[o] + sum_i x[r, i] * w[o, i]`, PyTorch layout, plain loops.
///
/// `x (rows, inputs)`, `w (outputs, inputs)`, `b (outputs)`, `y (rows, outputs)`.
pub fn linear_naive(
    x: &[f32],
    rows: usize,
    w: &[f32],
    b: &[f32],
    outputs: usize,
    inputs: usize,
    y: &mut [f32],
) {
    for r in 0..rows {
        for o in 0..outputs {
            let mut acc = b[o];
            for i in 0..inputs {
                acc += x[r * inputs + i] * w[o * inputs + i];
            }
            y[r * outputs + o] = acc;
        }
    }
}

/// `y = x W^T + b` over `rows` rows, `x (rows, w.inputs())`, `y (rows, w.outputs())`, on the layer's
/// [`KernelPath`] (resolved: `Auto` is the process default, a path the CPU lacks steps down).
///
/// Panics if the slices are shorter than the shapes (callers size their scratch once); never reads or
/// writes out of bounds, whatever the arguments.
pub fn linear(x: &[f32], rows: usize, w: &PackedLinear, y: &mut [f32]) {
    check(x, rows, w, y);
    // SAFETY: the path is resolved (the CPU has its instructions); the slice lengths were checked above.
    unsafe { blocked(x, rows, w, y, w.path.resolve()) };
}

/// The portable fallback of [`linear`] (same blocking and summation order, no `std::arch`), whatever the
/// layer's [`KernelPath`].
pub fn linear_portable(x: &[f32], rows: usize, w: &PackedLinear, y: &mut [f32]) {
    check(x, rows, w, y);
    // SAFETY: lengths checked above.
    unsafe { blocked(x, rows, w, y, KernelPath::Portable) };
}

/// True when `Auto` runs the AVX-512 kernels: the CPU has AVX-512F and the environment
/// ([`super::cpu::KERNELS_ENV`], [`PORTABLE_ENV`]) does not choose another path.
pub fn has_avx512() -> bool {
    KernelPath::Auto.resolve() == KernelPath::Avx512
}

fn check(x: &[f32], rows: usize, w: &PackedLinear, y: &[f32]) {
    // checked products: a huge `rows` must not wrap around and pass the length checks
    assert!(
        rows.checked_mul(w.inputs).is_some_and(|n| x.len() >= n),
        "linear: x holds {} floats, needs {rows} x {}",
        x.len(),
        w.inputs
    );
    assert!(
        rows.checked_mul(w.outputs).is_some_and(|n| y.len() >= n),
        "linear: y holds {} floats, needs {rows} x {}",
        y.len(),
        w.outputs
    );
}

/// One microkernel call: rows `mr` starting at `a` (row stride `lda`), inputs `k0..k0+kc`, panels
/// `p0..p0+np`, outputs `o0..o0+n` of `c` (row stride `ldc`). `first`: start from the bias, else from `c`.
#[derive(Clone, Copy)]
struct Tile {
    a: *const f32,
    lda: usize,
    /// Panel data of the first panel at input `k0`: f32 or half (see `half`); strides in elements.
    b: *const u8,
    half: bool,
    bstride: usize,
    kc: usize,
    c: *mut f32,
    ldc: usize,
    n: usize,
    bias: *const f32,
    first: bool,
}

/// BLIS-style loops: outputs in blocks of `NC`, inputs in blocks of `KC`, rows in blocks of `MC`, then
/// `NP`-panel by `MR`-row tiles.
///
/// # Safety
/// `x` and `y` must hold `rows * w.inputs` and `rows * w.outputs` floats; `backend` must be a concrete
/// path the CPU supports (resolved).
unsafe fn blocked(x: &[f32], rows: usize, w: &PackedLinear, y: &mut [f32], backend: KernelPath) {
    // SAFETY: the caller upholds this function's contract (see its doc).
    unsafe {
        let (inputs, outputs) = (w.inputs, w.outputs);
        if rows == 0 || outputs == 0 {
            return;
        }
        if inputs == 0 {
            for r in 0..rows {
                y[r * outputs..(r + 1) * outputs].copy_from_slice(&w.bias[..outputs]);
            }
            return;
        }
        let xp = x.as_ptr();
        let yp = y.as_mut_ptr();
        let bstride = inputs * LANES;
        let (bp, esize) = w.panel_ptr();
        let mut oc = 0;
        while oc < outputs {
            let oc_end = (oc + NC).min(outputs);
            let mut kb = 0;
            while kb < inputs {
                let kc = KC.min(inputs - kb);
                let mut rb = 0;
                while rb < rows {
                    let rb_end = (rb + MC).min(rows);
                    // few rows (weight-streaming bound): 4 panels per tile for more independent FMA chains
                    // and load streams; many rows: MR x 2 panels. Per-element arithmetic is the same either way.
                    let tile_out = if rows <= SMALL_ROWS {
                        NP_SMALL * LANES
                    } else {
                        NP * LANES
                    };
                    let mut o = oc;
                    while o < oc_end {
                        let n = tile_out.min(oc_end - o);
                        let p = o / LANES;
                        let mut r = rb;
                        while r < rb_end {
                            let mr = MR.min(rb_end - r);
                            let t = Tile {
                                a: xp.add(r * inputs + kb),
                                lda: inputs,
                                b: bp.add((p * bstride + kb * LANES) * esize),
                                half: esize == 2,
                                bstride,
                                kc,
                                c: yp.add(r * outputs + o),
                                ldc: outputs,
                                n,
                                bias: w.bias.as_ptr().add(o),
                                first: kb == 0,
                            };
                            dispatch(t, mr, backend);
                            r += mr;
                        }
                        o += n;
                    }
                    rb = rb_end;
                }
                kb += kc;
            }
            oc = oc_end;
        }
    }
}

/// Runs one tile on `backend`.
///
/// # Safety
/// The pointers of `t` must address an `mr x t.kc` block of `a` (stride `lda`), `ceil(t.n / 16)` panels
/// of `t.kc` weights, `t.n` bias values and an `mr x t.n` block of `c` (stride `ldc`); the backend must be
/// supported. Tiles wider than `NP` panels exist only for batches of at most `SMALL_ROWS` rows.
unsafe fn dispatch(t: Tile, mr: usize, backend: KernelPath) {
    // The 3- and 4-panel (wide) tiles are instantiated for at most SMALL_ROWS rows: a wider tile with more
    // rows would silently compute only the first SMALL_ROWS of them. `blocked` only makes wide tiles when
    // the whole batch has <= SMALL_ROWS rows.
    debug_assert!(
        (1..=MR).contains(&mr) && (t.n <= NP * LANES || mr <= SMALL_ROWS),
        "tile invariant broken: {mr} rows x {} outputs (wide tiles take at most {SMALL_ROWS} rows)",
        t.n
    );
    debug_assert!(
        t.n >= 1 && t.n <= NP_SMALL * LANES,
        "tile of {} outputs",
        t.n
    );
    // SAFETY: the caller upholds this function's contract (see its doc).
    unsafe {
        macro_rules! go {
            ($f:ident) => {
                match mr {
                    1 => $f::<1>(t),
                    2 => $f::<2>(t),
                    3 => $f::<3>(t),
                    4 => $f::<4>(t),
                    5 => $f::<5>(t),
                    6 => $f::<6>(t),
                    7 => $f::<7>(t),
                    8 => $f::<8>(t),
                    9 => $f::<9>(t),
                    10 => $f::<10>(t),
                    11 => $f::<11>(t),
                    _ => $f::<12>(t),
                }
            };
        }
        // AVX-512: the tile with as many panels as the outputs need (3 and 4 panels exist for <= 4 rows,
        // the small-batch tiles); one set of tiles per weight storage
        #[cfg(target_arch = "x86_64")]
        macro_rules! by_panels {
            ($p1:ident, $p2:ident, $p3:ident, $p4:ident) => {
                match t.n.div_ceil(LANES) {
                    1 => go!($p1),
                    2 => go!($p2),
                    3 => match mr {
                        1 => $p3::<1>(t),
                        2 => $p3::<2>(t),
                        3 => $p3::<3>(t),
                        _ => $p3::<4>(t),
                    },
                    _ => match mr {
                        1 => $p4::<1>(t),
                        2 => $p4::<2>(t),
                        3 => $p4::<3>(t),
                        _ => $p4::<4>(t),
                    },
                }
            };
        }
        match backend {
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 if !t.half => {
                by_panels!(tile_avx512_1, tile_avx512_2, tile_avx512_3, tile_avx512_4)
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => by_panels!(
                tile_avx512h_1,
                tile_avx512h_2,
                tile_avx512h_3,
                tile_avx512h_4
            ),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => dispatch_avx2(t, mr),
            _ => go!(tile_portable),
        }
    }
}

/// Portable tile: `R` rows x up to 32 outputs, accumulators in `[f32; 16]` arrays.
unsafe fn tile_portable<const R: usize>(t: Tile) {
    // SAFETY: the caller upholds this function's contract (see its doc).
    unsafe {
        let np = t.n.div_ceil(LANES);
        let mut acc = [[[0.0f32; LANES]; NP_SMALL]; R];
        for (r, accr) in acc.iter_mut().enumerate() {
            for (p, accp) in accr.iter_mut().enumerate().take(np) {
                for (j, a) in accp.iter_mut().enumerate() {
                    let o = p * LANES + j;
                    if o < t.n {
                        *a = if t.first {
                            *t.bias.add(o)
                        } else {
                            *t.c.add(r * t.ldc + o)
                        };
                    }
                }
            }
        }
        let mut bv = [0.0f32; LANES];
        for k in 0..t.kc {
            for p in 0..np {
                let off = p * t.bstride + k * LANES;
                if t.half {
                    let h = std::slice::from_raw_parts((t.b as *const u16).add(off), LANES);
                    for j in 0..LANES {
                        bv[j] = super::codec::f16_to_f32(h[j]);
                    }
                } else {
                    bv.copy_from_slice(std::slice::from_raw_parts(
                        (t.b as *const f32).add(off),
                        LANES,
                    ));
                }
                for (r, accr) in acc.iter_mut().enumerate() {
                    let xv = *t.a.add(r * t.lda + k);
                    for j in 0..LANES {
                        accr[p][j] += xv * bv[j];
                    }
                }
            }
        }
        for (r, accr) in acc.iter().enumerate() {
            for (p, accp) in accr.iter().enumerate().take(np) {
                for (j, a) in accp.iter().enumerate() {
                    let o = p * LANES + j;
                    if o < t.n {
                        *t.c.add(r * t.ldc + o) = *a;
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
macro_rules! avx512_tile {
    ($name:ident, $np:expr, $half:expr) => {
        /// AVX-512 tile: `R` rows x `$np` panels held in zmm registers (weights f32, or half widened
        /// with `vcvtph2ps` when `$half`).
        #[target_feature(enable = "avx512f")]
        unsafe fn $name<const R: usize>(t: Tile) {
            // SAFETY: the caller upholds this function's contract (see its doc).
            unsafe {
                use std::arch::x86_64::*;
                const P: usize = $np;
                // masks of valid outputs per panel
                let mut mask = [0u16; P];
                for (p, m) in mask.iter_mut().enumerate() {
                    let valid = t.n.saturating_sub(p * LANES).min(LANES);
                    *m = if valid == LANES {
                        0xFFFF
                    } else {
                        ((1u32 << valid) - 1) as u16
                    };
                }
                let mut acc = [[_mm512_setzero_ps(); P]; R];
                for r in 0..R {
                    for p in 0..P {
                        acc[r][p] = if t.first {
                            _mm512_maskz_loadu_ps(mask[p], t.bias.add(p * LANES))
                        } else {
                            _mm512_maskz_loadu_ps(mask[p], t.c.add(r * t.ldc + p * LANES))
                        };
                    }
                }
                let mut a = t.a;
                let mut b = t.b as *const f32;
                let mut bh = t.b as *const u16;
                for _ in 0..t.kc {
                    let mut bv = [_mm512_setzero_ps(); P];
                    for p in 0..P {
                        bv[p] = if $half {
                            _mm512_cvtph_ps(_mm256_loadu_si256(
                                bh.add(p * t.bstride) as *const __m256i
                            ))
                        } else {
                            _mm512_loadu_ps(b.add(p * t.bstride))
                        };
                    }
                    for r in 0..R {
                        let xv = _mm512_set1_ps(*a.add(r * t.lda));
                        for p in 0..P {
                            acc[r][p] = _mm512_fmadd_ps(xv, bv[p], acc[r][p]);
                        }
                    }
                    a = a.add(1);
                    b = b.add(LANES);
                    bh = bh.add(LANES);
                }
                for r in 0..R {
                    for p in 0..P {
                        _mm512_mask_storeu_ps(t.c.add(r * t.ldc + p * LANES), mask[p], acc[r][p]);
                    }
                }
            }
        }
    };
}

#[cfg(target_arch = "x86_64")]
avx512_tile!(tile_avx512_1, 1, false);
#[cfg(target_arch = "x86_64")]
avx512_tile!(tile_avx512_2, 2, false);
#[cfg(target_arch = "x86_64")]
avx512_tile!(tile_avx512_3, 3, false);
#[cfg(target_arch = "x86_64")]
avx512_tile!(tile_avx512_4, 4, false);
#[cfg(target_arch = "x86_64")]
avx512_tile!(tile_avx512h_1, 1, true);
#[cfg(target_arch = "x86_64")]
avx512_tile!(tile_avx512h_2, 2, true);
#[cfg(target_arch = "x86_64")]
avx512_tile!(tile_avx512h_3, 3, true);
#[cfg(target_arch = "x86_64")]
avx512_tile!(tile_avx512h_4, 4, true);

/// AVX2 tiles of a [`dispatch`] tile: 16 ymm registers hold a `6 x 16` tile (12 accumulators, two
/// weight registers and a broadcast: the BLIS Haswell shape) or, for at most 3 rows, `3 x 32`.
/// The tile `t` is cut into those along rows and panels; every output keeps its one FMA chain over
/// the inputs in order, so the bits equal the AVX-512 tiles' (same `fma(x, w, acc)` per input).
///
/// # Safety
/// As [`dispatch`], and the CPU has AVX2 and FMA (and F16C for half weights).
#[cfg(target_arch = "x86_64")]
unsafe fn dispatch_avx2(t: Tile, mr: usize) {
    // SAFETY: each sub-tile addresses a part of `t`'s blocks (rows `r0 .. r0 + rows`, panels
    // `p .. p + np`), so the caller's contract covers it.
    unsafe {
        let esize = if t.half { 2 } else { 4 };
        let panels = t.n.div_ceil(LANES);
        let sub = |r0: usize, p: usize, np: usize| Tile {
            a: t.a.add(r0 * t.lda),
            b: t.b.add(p * t.bstride * esize),
            c: t.c.add(r0 * t.ldc + p * LANES),
            n: (t.n - p * LANES).min(np * LANES),
            bias: t.bias.add(p * LANES),
            ..t
        };
        macro_rules! rows6 {
            ($f:ident, $t:expr, $r:expr) => {
                match $r {
                    1 => $f::<1>($t),
                    2 => $f::<2>($t),
                    3 => $f::<3>($t),
                    4 => $f::<4>($t),
                    5 => $f::<5>($t),
                    _ => $f::<6>($t),
                }
            };
        }
        macro_rules! rows3 {
            ($f:ident, $t:expr, $r:expr) => {
                match $r {
                    1 => $f::<1>($t),
                    2 => $f::<2>($t),
                    _ => $f::<3>($t),
                }
            };
        }
        if mr <= 3 && panels >= 2 {
            let mut p = 0;
            while p < panels {
                let st = sub(0, p, 2);
                if p + 1 < panels {
                    if t.half {
                        rows3!(tile_avx2h_2, st, mr)
                    } else {
                        rows3!(tile_avx2_2, st, mr)
                    }
                } else if t.half {
                    rows3!(tile_avx2h_1, st, mr)
                } else {
                    rows3!(tile_avx2_1, st, mr)
                }
                p += 2;
            }
            return;
        }
        for p in 0..panels {
            let mut r0 = 0;
            while r0 < mr {
                let r = (mr - r0).min(6);
                let st = sub(r0, p, 1);
                if t.half {
                    rows6!(tile_avx2h_1, st, r)
                } else {
                    rows6!(tile_avx2_1, st, r)
                }
                r0 += r;
            }
        }
    }
}

/// Lane mask of the first `valid` of 8 lanes (for `vmaskmovps`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn mask8(valid: usize) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::*;
    let v = valid.min(8) as i32;
    // lane j is active (all ones) when j < v
    _mm256_cmpgt_epi32(
        _mm256_set1_epi32(v),
        _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
    )
}

#[cfg(target_arch = "x86_64")]
macro_rules! avx2_tile {
    ($name:ident, $np:expr, $half:expr) => {
        /// AVX2 tile: `R` rows x `$np` panels (two ymm registers per panel), weights f32 or half
        /// widened with `vcvtph2ps` (F16C) when `$half`.
        #[target_feature(enable = "avx2,fma,f16c")]
        unsafe fn $name<const R: usize>(t: Tile) {
            // SAFETY: the caller upholds this function's contract (see `dispatch_avx2`).
            unsafe {
                use std::arch::x86_64::*;
                const P: usize = $np;
                const V: usize = 2 * P; // ymm registers per row
                let mut mask = [_mm256_setzero_si256(); V];
                let mut full = [false; V];
                for (v, m) in mask.iter_mut().enumerate() {
                    let valid = t.n.saturating_sub(v * 8).min(8);
                    *m = mask8(valid);
                    full[v] = valid == 8;
                }
                let load = |p: *const f32, v: usize| {
                    if full[v] {
                        _mm256_loadu_ps(p)
                    } else {
                        _mm256_maskload_ps(p, mask[v])
                    }
                };
                let mut acc = [[_mm256_setzero_ps(); V]; R];
                for r in 0..R {
                    for v in 0..V {
                        acc[r][v] = if t.first {
                            load(t.bias.add(v * 8), v)
                        } else {
                            load(t.c.add(r * t.ldc + v * 8), v)
                        };
                    }
                }
                let mut a = t.a;
                let mut b = t.b as *const f32;
                let mut bh = t.b as *const u16;
                for _ in 0..t.kc {
                    let mut bv = [_mm256_setzero_ps(); V];
                    for p in 0..P {
                        if $half {
                            let h = bh.add(p * t.bstride);
                            bv[2 * p] = _mm256_cvtph_ps(_mm_loadu_si128(h as *const __m128i));
                            bv[2 * p + 1] =
                                _mm256_cvtph_ps(_mm_loadu_si128(h.add(8) as *const __m128i));
                        } else {
                            bv[2 * p] = _mm256_loadu_ps(b.add(p * t.bstride));
                            bv[2 * p + 1] = _mm256_loadu_ps(b.add(p * t.bstride + 8));
                        }
                    }
                    for r in 0..R {
                        let xv = _mm256_broadcast_ss(&*a.add(r * t.lda));
                        for v in 0..V {
                            acc[r][v] = _mm256_fmadd_ps(xv, bv[v], acc[r][v]);
                        }
                    }
                    a = a.add(1);
                    b = b.add(LANES);
                    bh = bh.add(LANES);
                }
                for r in 0..R {
                    for v in 0..V {
                        let p = t.c.add(r * t.ldc + v * 8);
                        if full[v] {
                            _mm256_storeu_ps(p, acc[r][v]);
                        } else {
                            _mm256_maskstore_ps(p, mask[v], acc[r][v]);
                        }
                    }
                }
            }
        }
    };
}

#[cfg(target_arch = "x86_64")]
avx2_tile!(tile_avx2_1, 1, false);
#[cfg(target_arch = "x86_64")]
avx2_tile!(tile_avx2_2, 2, false);
#[cfg(target_arch = "x86_64")]
avx2_tile!(tile_avx2h_1, 1, true);
#[cfg(target_arch = "x86_64")]
avx2_tile!(tile_avx2h_2, 2, true);

/// Measures a single-core f32 FMA peak of the GEMM microkernel on `path` with a documented method: the
/// `MR x 32` tile of [`linear`] (AVX-512: 12 rows x 2 panels = 24 independent FMA chains; AVX2: four
/// 6 x 16 tiles of 12 chains each; else the portable tile) on
/// L1-resident data (`MR x KC` inputs, `32 x KC` weights), 2,000 tile calls per run, `reps` runs (at
/// least 3), each run timed by `start()` / `elapsed(&started)` seconds (the benchmarks pass their
/// thread-CPU clock, `bench::Clock`; the kernels themselves time nothing). Returns GFLOP/s (2 flops per
/// multiply-add) of the **fastest** run:
/// the peak is the best the kernel reached, so a noisy run (another process, a frequency dip) lowers
/// nothing, and timings of real layers measured against it stay at or below 100% unless the machine
/// itself got faster between the two measurements (benchmarks measure it before and after and keep
/// the larger).
pub fn sgemm_peak_gflops<T>(
    path: KernelPath,
    reps: usize,
    start: impl Fn() -> T,
    elapsed: impl Fn(&T) -> f64,
) -> f64 {
    let kc = KC;
    let a = vec![0.5f32; MR * kc];
    let vals: Vec<f32> = (0..32 * kc).map(|i| 1e-3 * (i % 7) as f32).collect();
    let w = PackedLinear::pack(&vals, &[0.0; 32], 32, kc);
    let (bp, _) = w.panel_ptr();
    let mut c = vec![0.0f32; MR * 32];
    let backend = path.resolve();
    let inner = 2000;
    let mut times = Vec::with_capacity(reps.max(3));
    for _ in 0..reps.max(3) {
        let t0 = start();
        for it in 0..inner {
            let t = Tile {
                a: a.as_ptr(),
                lda: kc,
                b: bp,
                half: false,
                bstride: kc * LANES,
                kc,
                c: c.as_mut_ptr(),
                ldc: 32,
                n: 32,
                bias: w.bias.as_ptr(),
                first: it == 0,
            };
            // SAFETY: every pointer addresses buffers sized for an MR x 32 x kc tile.
            unsafe { dispatch(t, MR, backend) };
        }
        times.push(elapsed(&t0));
        std::hint::black_box(&c);
    }
    let t = times
        .into_iter()
        .filter(|t| *t > 0.0)
        .fold(f64::INFINITY, f64::min);
    (inner * MR * 32 * kc * 2) as f64 / t / 1e9
}

#[cfg(test)]
mod tests;
