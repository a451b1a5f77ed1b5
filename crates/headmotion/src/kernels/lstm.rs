//! LSTM cell, as `torch.nn.LSTMCell` (gate order i, f, g, o; two biases).
//!
//! ```text
//! gates = x W_ih^T + b_ih + h W_hh^T + b_hh          (rows, 4H) = [i | f | g | o]
//! i = sigmoid(gates_i)  f = sigmoid(gates_f)  g = tanh(gates_g)  o = sigmoid(gates_o)
//! c' = f * c + i * g      h' = o * tanh(c')
//! ```
//! The models compute the gate pre-activations with one [`super::linear`] call over the concatenated
//! input `[x, h]` and weights `[W_ih | W_hh]` (bias `b_ih + b_hh`), then [`lstm_pointwise`].

use super::activations::{sigmoid, tanh_fast};
use super::cpu::KernelPath;

/// Concatenates PyTorch's `weight_ih (4H, I)` and `weight_hh (4H, H)` into `(4H, I + H)` and sums the
/// biases, so one linear over `[x, h]` gives the gate pre-activations.
pub fn fuse_weights(
    w_ih: &[f32],
    w_hh: &[f32],
    b_ih: &[f32],
    b_hh: &[f32],
    hidden: usize,
    inputs: usize,
) -> (Vec<f32>, Vec<f32>) {
    let g = 4 * hidden;
    let mut w = vec![0.0; g * (inputs + hidden)];
    for o in 0..g {
        let row = &mut w[o * (inputs + hidden)..(o + 1) * (inputs + hidden)];
        row[..inputs].copy_from_slice(&w_ih[o * inputs..(o + 1) * inputs]);
        row[inputs..].copy_from_slice(&w_hh[o * hidden..(o + 1) * hidden]);
    }
    let b = b_ih.iter().zip(b_hh).map(|(a, c)| a + c).collect();
    (w, b)
}

/// The pointwise part of the cell: from `gates (rows, 4H)` and `c (rows, H)` (updated in place) writes
/// `h (rows, H)`. Uses the library-free [`sigmoid`] and [`tanh_fast`], compiled for the instruction set
/// of `path` (resolved; the same IEEE operations on every path, so the same bits).
pub fn lstm_pointwise(
    gates: &[f32],
    rows: usize,
    hidden: usize,
    c: &mut [f32],
    h: &mut [f32],
    path: KernelPath,
) {
    assert!(
        hidden
            .checked_mul(4)
            .is_some_and(|g| super::holds(gates.len(), rows, g))
            && super::holds(c.len(), rows, hidden)
            && super::holds(h.len(), rows, hidden),
        "lstm_pointwise: short slices"
    );
    match path.resolve() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX-512, so the CPU has AVX-512F.
        KernelPath::Avx512 => unsafe { pointwise_avx512(gates, rows, hidden, c, h) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path resolved to AVX2, so the CPU has AVX2 and FMA.
        KernelPath::Avx2 => unsafe { pointwise_avx2(gates, rows, hidden, c, h) },
        _ => pointwise_impl(gates, rows, hidden, c, h),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn pointwise_avx512(
    gates: &[f32],
    rows: usize,
    hidden: usize,
    c: &mut [f32],
    h: &mut [f32],
) {
    pointwise_impl(gates, rows, hidden, c, h);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn pointwise_avx2(gates: &[f32], rows: usize, hidden: usize, c: &mut [f32], h: &mut [f32]) {
    pointwise_impl(gates, rows, hidden, c, h);
}

#[inline(always)]
fn pointwise_impl(gates: &[f32], rows: usize, hidden: usize, c: &mut [f32], h: &mut [f32]) {
    let hh = hidden;
    for ((g, cr), hr) in gates
        .chunks_exact(4 * hh)
        .zip(c.chunks_exact_mut(hh))
        .zip(h.chunks_exact_mut(hh))
        .take(rows)
    {
        let (gi, rest) = g.split_at(hh);
        let (gf, rest) = rest.split_at(hh);
        let (gg, go) = rest.split_at(hh);
        for ((((cv, hv), &i), &f), (&g, &o)) in cr
            .iter_mut()
            .zip(hr.iter_mut())
            .zip(gi)
            .zip(gf)
            .zip(gg.iter().zip(go))
        {
            let cn = sigmoid(f) * *cv + sigmoid(i) * tanh_fast(g);
            *cv = cn;
            *hv = sigmoid(o) * tanh_fast(cn);
        }
    }
}

/// Reference LSTM cell straight from PyTorch's tensors: `x (rows, I)`, `h, c (rows, H)` updated in place.
#[allow(clippy::too_many_arguments)]
pub fn lstm_cell_naive(
    x: &[f32],
    rows: usize,
    inputs: usize,
    hidden: usize,
    w_ih: &[f32],
    w_hh: &[f32],
    b_ih: &[f32],
    b_hh: &[f32],
    h: &mut [f32],
    c: &mut [f32],
) {
    let g4 = 4 * hidden;
    let mut gates = vec![0.0f32; g4];
    for r in 0..rows {
        for (o, gv) in gates.iter_mut().enumerate() {
            let mut acc = b_ih[o] + b_hh[o];
            for i in 0..inputs {
                acc += w_ih[o * inputs + i] * x[r * inputs + i];
            }
            for i in 0..hidden {
                acc += w_hh[o * hidden + i] * h[r * hidden + i];
            }
            *gv = acc;
        }
        for j in 0..hidden {
            let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
            let (i, f, g, o) = (
                sig(gates[j]),
                sig(gates[hidden + j]),
                gates[2 * hidden + j].tanh(),
                sig(gates[3 * hidden + j]),
            );
            let cn = f * c[r * hidden + j] + i * g;
            c[r * hidden + j] = cn;
            h[r * hidden + j] = o * cn.tanh();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::linear::{linear, PackedLinear};
    use crate::noise::SplitMix64;

    #[test]
    #[should_panic(expected = "lstm_pointwise: short slices")]
    fn overflowing_sizes_are_refused_not_wrapped() {
        let (mut c, mut h) = (vec![], vec![]);
        lstm_pointwise(&[], 1 << 62, 4, &mut c, &mut h, KernelPath::Auto);
    }

    #[test]
    fn fused_lstm_matches_the_reference_cell() {
        let mut rng = SplitMix64::new(9);
        for &(rows, inputs, hidden) in &[(1, 3, 2), (4, 20, 17), (6, 272, 40)] {
            let mut r = |n: usize| (0..n).map(|_| rng.uniform(-0.5, 0.5)).collect::<Vec<f32>>();
            let (w_ih, w_hh, b_ih, b_hh) = (
                r(4 * hidden * inputs),
                r(4 * hidden * hidden),
                r(4 * hidden),
                r(4 * hidden),
            );
            let x = r(rows * inputs);
            let h0 = r(rows * hidden);
            let c0 = r(rows * hidden);
            let (mut h_ref, mut c_ref) = (h0.clone(), c0.clone());
            lstm_cell_naive(
                &x, rows, inputs, hidden, &w_ih, &w_hh, &b_ih, &b_hh, &mut h_ref, &mut c_ref,
            );
            let (w, b) = fuse_weights(&w_ih, &w_hh, &b_ih, &b_hh, hidden, inputs);
            let p = PackedLinear::pack(&w, &b, 4 * hidden, inputs + hidden);
            let mut xin = vec![0.0; rows * (inputs + hidden)];
            for rr in 0..rows {
                xin[rr * (inputs + hidden)..rr * (inputs + hidden) + inputs]
                    .copy_from_slice(&x[rr * inputs..(rr + 1) * inputs]);
                xin[rr * (inputs + hidden) + inputs..(rr + 1) * (inputs + hidden)]
                    .copy_from_slice(&h0[rr * hidden..(rr + 1) * hidden]);
            }
            let mut first: Option<(Vec<f32>, Vec<f32>)> = None;
            for path in KernelPath::supported() {
                let p = p.with_path(path);
                let mut gates = vec![0.0; rows * 4 * hidden];
                linear(&xin, rows, &p, &mut gates);
                let (mut h, mut c) = (vec![0.0; rows * hidden], c0.clone());
                lstm_pointwise(&gates, rows, hidden, &mut c, &mut h, path);
                for i in 0..h.len() {
                    assert!(
                        (h[i] - h_ref[i]).abs() < 1e-5 && (c[i] - c_ref[i]).abs() < 1e-5,
                        "{path}: {rows},{inputs},{hidden} at {i}"
                    );
                }
                // the pointwise part gives the same bits on every path (same gates in)
                let (mut h2, mut c2) = (vec![0.0; rows * hidden], c0.clone());
                lstm_pointwise(&gates, rows, hidden, &mut c2, &mut h2, KernelPath::Portable);
                assert_eq!(
                    (&h, &c),
                    (&h2, &c2),
                    "{path}: pointwise bits differ from portable"
                );
                first.get_or_insert((h, c));
            }
        }
    }
}
