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

/// Logistic sigmoid, `1 / (1 + exp(-x))` with the standard library's `exp` (reference).
#[inline]
pub fn sigmoid_naive(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `exp(x)` without library calls, so loops over it vectorise: `x = n ln2 + r`, `|r| <= ln2 / 2`,
/// `e^r` by the degree-6 minimax polynomial of Cephes `expf`, times `2^n` built from bits. Input clamped
/// to `[-87, 88]` (the result stays a normal f32); max relative error about 2e-7. NaN gives NaN.
#[inline(always)]
#[allow(clippy::excessive_precision)] // Cephes coefficients as published
pub fn exp_fast(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding and subtracting rounds to an integer
    let x = x.clamp(-87.0, 88.0);
    let t = x * LOG2E + ROUND; // n sits in the low mantissa bits of t (|n| <= 127 < 2^22)
    let n = t - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 5.000_000_1e-1;
    let er = p * (r * r) + r + 1.0;
    // 2^n from the integer in t's bits: no float-to-int conversion, whose saturating semantics in Rust
    // kept LLVM from vectorising loops over this function (per-lane scalar code, 24% of a crowd step)
    let ni = t.to_bits().wrapping_sub(ROUND.to_bits()) as i32;
    let scale = f32::from_bits((ni.wrapping_add(127) as u32) << 23);
    er * scale
}

/// Logistic sigmoid on [`exp_fast`]: `1 / (1 + exp(-x))`; exact limits 0 and 1 within 1e-38.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp_fast(-x))
}

/// `tanh(x)` without library calls: the Cephes `tanhf` odd polynomial for `|x| < 0.625`, else
/// `sign(x) (1 - 2 / (exp(2|x|) + 1))`. Max absolute error about 2e-7.
#[inline(always)]
#[allow(clippy::excessive_precision)] // Cephes coefficients as published
pub fn tanh_fast(x: f32) -> f32 {
    let a = x.abs();
    let z = x * x;
    let mut p = -5.704_988_7e-3f32;
    p = p * z + 2.063_908_9e-2;
    p = p * z - 5.373_971_6e-2;
    p = p * z + 1.333_144_2e-1;
    p = p * z - 3.333_328_2e-1;
    let small = p * z * x + x;
    let big = 1.0 - 2.0 / (exp_fast(2.0 * a) + 1.0);
    let big = if x < 0.0 { -big } else { big };
    if a < 0.625 {
        small
    } else {
        big
    }
}

/// Pair max-pool ("batch-pool") of SUHMo-RNN: rows `2i` and `2i+1` are partners and both receive
/// `pool = max(h[2i], h[2i+1])` elementwise. With `pair_mixing = false` each row is its own partner
/// (`pool = h`). `h, pool (rows, n)`, `rows` even when mixing.
pub fn pair_max(h: &[f32], rows: usize, n: usize, pair_mixing: bool, pool: &mut [f32]) {
    assert!(
        super::holds(h.len(), rows, n) && super::holds(pool.len(), rows, n),
        "pair_max: slices shorter than rows x n"
    );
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
            pool[r * n + i] = if h[r * n + i] >= h[p * n + i] {
                h[r * n + i]
            } else {
                h[p * n + i]
            };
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
        assert!(sigmoid(f32::NEG_INFINITY) < 1e-37);
        assert!((sigmoid(0.3) - 0.574_442_5).abs() < 1e-6);
        assert_eq!(tanh_fast(f32::INFINITY), 1.0);
        assert_eq!(tanh_fast(f32::NEG_INFINITY), -1.0);
        // any finite value must not pass for NaN: NaN stays NaN, as the doc says
        assert!(exp_fast(f32::NAN).is_nan());
        assert!(exp_fast(-f32::NAN).is_nan());
        assert!(sigmoid(f32::NAN).is_nan());
        assert!(tanh_fast(f32::NAN).is_nan());
        let mut v = [0.5f32; 37];
        v[20] = f32::NAN;
        let e: Vec<f32> = v.iter().map(|&x| exp_fast(x)).collect(); // the vectorised loop
        assert!(e[20].is_nan() && e[19].is_finite());
    }

    #[test]
    fn fast_transcendentals_match_std_on_a_dense_grid() {
        let (mut e_exp, mut e_sig, mut e_tanh) = (0.0f32, 0.0f32, 0.0f32);
        let mut x = -30.0f32;
        while x < 30.0 {
            e_exp = e_exp.max((exp_fast(x) - x.exp()).abs() / x.exp());
            e_sig = e_sig.max((sigmoid(x) - sigmoid_naive(x)).abs());
            e_tanh = e_tanh.max((tanh_fast(x) - x.tanh()).abs());
            x += 0.000_731;
        }
        assert!(
            e_exp < 4e-7 && e_sig < 2e-7 && e_tanh < 3e-7,
            "exp {e_exp:e} sigmoid {e_sig:e} tanh {e_tanh:e}"
        );
    }
}
