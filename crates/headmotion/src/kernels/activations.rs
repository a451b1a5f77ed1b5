//! Pointwise activations (in place over any slice) and the pair max-pool ("batch-pool").
//!
//! `relu(x) = max(x, 0)`; `leaky_relu(x) = x if x >= 0 else slope * x` (SUHMo-RNN slope 0.01,
//! Transformer 0.2); `sigmoid(x) = 1 / (1 + e^-x)`; `tanh`.

/// `x = max(x, 0)` in place.
pub fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// `x = x >= 0 ? x : slope * x` in place (as `torch.nn.LeakyReLU(slope)`).
pub fn leaky_relu(x: &mut [f32], slope: f32) {
    for v in x {
        *v = if *v >= 0.0 { *v } else { slope * *v };
    }
}

/// Reference leaky ReLU (scalar).
pub fn leaky_relu_naive(v: f32, slope: f32) -> f32 {
    if v > 0.0 {
        v
    } else {
        v * slope
    }
}

/// Logistic sigmoid, `1 / (1 + exp(-x))`, safe for any finite or infinite input.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Pair max-pool ("batch-pool") of SUHMo-RNN: rows `2i` and `2i+1` are partners and both receive
/// `pool = max(h[2i], h[2i+1])` elementwise. With `pair_mixing = false` each row is its own partner
/// (`pool = h`). `h, pool (rows, n)`, `rows` even when mixing.
pub fn pair_max(h: &[f32], rows: usize, n: usize, pair_mixing: bool, pool: &mut [f32]) {
    if !pair_mixing {
        pool[..rows * n].copy_from_slice(&h[..rows * n]);
        return;
    }
    for pair in 0..rows / 2 {
        let (a, b) = (2 * pair * n, (2 * pair + 1) * n);
        for i in 0..n {
            let m = h[a + i].max(h[b + i]);
            pool[a + i] = m;
            pool[b + i] = m;
        }
    }
}

/// Reference pair max-pool: `pool[r] = max(h[r], h[r ^ 1])` (or `h[r]` without mixing).
pub fn pair_max_naive(h: &[f32], rows: usize, n: usize, pair_mixing: bool, pool: &mut [f32]) {
    for r in 0..rows {
        let p = if pair_mixing { r ^ 1 } else { r };
        for i in 0..n {
            pool[r * n + i] = if h[r * n + i] >= h[p * n + i] { h[r * n + i] } else { h[p * n + i] };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::SplitMix64;

    #[test]
    fn activations_and_pool_match_references() {
        let mut rng = SplitMix64::new(5);
        let x: Vec<f32> = (0..6 * 37).map(|_| rng.uniform(-2.0, 2.0)).collect();
        let mut y = x.clone();
        leaky_relu(&mut y, 0.2);
        for (a, b) in x.iter().zip(&y) {
            assert_eq!(*b, leaky_relu_naive(*a, 0.2));
        }
        let mut r = x.clone();
        relu(&mut r);
        assert!(r.iter().zip(&x).all(|(a, b)| *a == b.max(0.0)));
        for mixing in [true, false] {
            let (mut p1, mut p2) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            pair_max(&x, 6, 37, mixing, &mut p1);
            pair_max_naive(&x, 6, 37, mixing, &mut p2);
            assert_eq!(p1, p2);
        }
        assert_eq!(sigmoid(f32::INFINITY), 1.0);
        assert_eq!(sigmoid(f32::NEG_INFINITY), 0.0);
        assert!((sigmoid(0.3) - 0.574_442_5).abs() < 1e-6);
    }
}
