//! LayerNorm over the last dimension, as `torch.nn.LayerNorm(n, eps)`.
//!
//! For each row `x (n)`: `mu = mean(x)`, `var = mean((x - mu)^2)` (biased), and
//! `y = (x - mu) / sqrt(var + eps) * w + b`. Shapes: `x, y (rows, n)`, `w, b (n)`.

use super::cpu::KernelPath;

/// PyTorch's default LayerNorm epsilon, used by every norm of both generators.
pub const EPS: f32 = 1e-5;

/// Reference LayerNorm (two passes, plain sums in f64-free f32 order).
pub fn layer_norm_naive(
    x: &[f32],
    rows: usize,
    n: usize,
    w: &[f32],
    b: &[f32],
    eps: f32,
    y: &mut [f32],
) {
    for r in 0..rows {
        let xr = &x[r * n..(r + 1) * n];
        let mean = xr.iter().sum::<f32>() / n as f32;
        let var = xr.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n as f32;
        let inv = 1.0 / (var + eps).sqrt();
        for i in 0..n {
            y[r * n + i] = (xr[i] - mean) * inv * w[i] + b[i];
        }
    }
}

/// Sums with 16 independent partial sums (vectorises), then a fixed pairwise reduction.
#[inline(always)]
fn sum16(v: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let mut chunks = v.chunks_exact(16);
    for c in &mut chunks {
        for j in 0..16 {
            acc[j] += c[j];
        }
    }
    for (j, t) in chunks.remainder().iter().enumerate() {
        acc[j] += t;
    }
    let mut w = 8;
    while w > 0 {
        for j in 0..w {
            acc[j] += acc[j + w];
        }
        w /= 2;
    }
    acc[0]
}

/// LayerNorm in place over `rows` rows of `n`, optionally adding a residual first:
/// `x = LN(x + residual)` (`residual (rows, n)`), as the post-LN Transformer blocks do. Compiled for the
/// instruction set of `path` (resolved); the same IEEE operations, so the same bits, on every path.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm(
    x: &mut [f32],
    residual: Option<&[f32]>,
    rows: usize,
    n: usize,
    w: &[f32],
    b: &[f32],
    eps: f32,
    path: KernelPath,
) {
    assert!(
        super::holds(x.len(), rows, n)
            && residual.is_none_or(|r| super::holds(r.len(), rows, n))
            && w.len() >= n
            && b.len() >= n,
        "layer_norm: slices shorter than rows x n"
    );
    match path.resolve() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX-512, so the CPU has AVX-512F.
        KernelPath::Avx512 => unsafe { layer_norm_avx512(x, residual, rows, n, w, b, eps) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX2, so the CPU has AVX2 and FMA.
        KernelPath::Avx2 => unsafe { layer_norm_avx2(x, residual, rows, n, w, b, eps) },
        _ => layer_norm_impl(x, residual, rows, n, w, b, eps),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn layer_norm_avx512(
    x: &mut [f32],
    residual: Option<&[f32]>,
    rows: usize,
    n: usize,
    w: &[f32],
    b: &[f32],
    eps: f32,
) {
    layer_norm_impl(x, residual, rows, n, w, b, eps)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn layer_norm_avx2(
    x: &mut [f32],
    residual: Option<&[f32]>,
    rows: usize,
    n: usize,
    w: &[f32],
    b: &[f32],
    eps: f32,
) {
    layer_norm_impl(x, residual, rows, n, w, b, eps)
}

#[inline(always)]
fn layer_norm_impl(
    x: &mut [f32],
    residual: Option<&[f32]>,
    rows: usize,
    n: usize,
    w: &[f32],
    b: &[f32],
    eps: f32,
) {
    for r in 0..rows {
        let xr = &mut x[r * n..(r + 1) * n];
        if let Some(res) = residual {
            let rr = &res[r * n..(r + 1) * n];
            for (a, c) in xr.iter_mut().zip(rr) {
                *a += c;
            }
        }
        let mean = sum16(xr) / n as f32;
        let mut acc = [0.0f32; 16];
        let mut chunks = xr.chunks_exact(16);
        for c in &mut chunks {
            for j in 0..16 {
                let d = c[j] - mean;
                acc[j] += d * d;
            }
        }
        for (j, t) in chunks.remainder().iter().enumerate() {
            acc[j] += (t - mean) * (t - mean);
        }
        let var = sum16(&acc) / n as f32;
        let inv = 1.0 / (var + eps).sqrt();
        for i in 0..n {
            xr[i] = (xr[i] - mean) * inv * w[i] + b[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::SplitMix64;

    #[test]
    #[should_panic(expected = "layer_norm: slices shorter")]
    fn overflowing_sizes_are_refused_not_wrapped() {
        layer_norm(
            &mut [],
            None,
            1 << 62,
            8,
            &[0.0; 8],
            &[0.0; 8],
            EPS,
            KernelPath::Auto,
        );
    }

    #[test]
    fn layer_norm_matches_reference_on_random_shapes() {
        let mut rng = SplitMix64::new(11);
        for &(rows, n) in &[(1, 1), (3, 7), (5, 16), (4, 1000), (2, 33)] {
            let x: Vec<f32> = (0..rows * n).map(|_| rng.uniform(-3.0, 5.0)).collect();
            let res: Vec<f32> = (0..rows * n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let w: Vec<f32> = (0..n).map(|_| rng.uniform(0.5, 1.5)).collect();
            let b: Vec<f32> = (0..n).map(|_| rng.uniform(-0.5, 0.5)).collect();
            let sum: Vec<f32> = x.iter().zip(&res).map(|(a, c)| a + c).collect();
            let mut want = vec![0.0; rows * n];
            layer_norm_naive(&sum, rows, n, &w, &b, EPS, &mut want);
            let mut portable = x.clone();
            layer_norm(
                &mut portable,
                Some(&res),
                rows,
                n,
                &w,
                &b,
                EPS,
                KernelPath::Portable,
            );
            for path in KernelPath::supported() {
                let mut got = x.clone();
                layer_norm(&mut got, Some(&res), rows, n, &w, &b, EPS, path);
                for i in 0..want.len() {
                    assert!(
                        (got[i] - want[i]).abs() < 1e-4,
                        "{path} {rows}x{n} at {i}: {} vs {}",
                        got[i],
                        want[i]
                    );
                }
                assert_eq!(got, portable, "{path}: the same bits on every path");
            }
        }
    }
}
