use super::*;
use crate::latent::latent_key;

/// A VAR(2) on 3 coordinates with a broad resonance on coordinate 0 (AR roots of modulus 0.63),
/// weak couplings, correlated innovations and its exact stationary start.
fn layer() -> SlowWeights {
    #[rustfmt::skip]
    let a = vec![
        1.2, 0.05, 0.0,   0.0, 0.9, 0.05,   0.05, 0.0, 0.5,   // A_1
        -0.4, 0.0, 0.0,   0.0, -0.1, 0.0,   0.0, 0.0, 0.2,    // A_2
    ];
    #[rustfmt::skip]
    let chol = vec![
        0.02, 0.0, 0.0,
        0.005, 0.015, 0.0,
        -0.005, 0.005, 0.01,
    ];
    let init = stationary_factor(2, 3, &a, &chol).expect("stable");
    SlowWeights::new(2, 3, a, chol, init, 20).unwrap()
}

#[test]
fn start_and_knots_are_keyed_and_reproducible() {
    let w = layer();
    let mut a = SlowState::new(&w, 5, 3).unwrap();
    let mut b = SlowState::new(&w, 5, 3).unwrap();
    for st in [&mut a, &mut b] {
        st.start(&w, 2, latent_key(9, 0));
    }
    let (mut oa, mut ob) = ([0.0f32; 3], [0.0f32; 3]);
    for t in 0..200 {
        a.offset(&w, 2, t, 1.0, &mut oa);
        b.offset(&w, 2, t, 1.0, &mut ob);
        assert_eq!(oa.map(f32::to_bits), ob.map(f32::to_bits), "frame {t}");
    }
    // rows 0 and 1 have different default keys, hence different processes
    assert_ne!(a.key(0), a.key(1));
    assert_ne!(a.knot(0, 0).unwrap(), a.knot(1, 0).unwrap());
    assert_eq!(a.key(0), slow_key(latent_key(0, 0)));
    assert_eq!(
        slow_key(7),
        splitmix64(7 ^ 0x510E_1A7E_D0C5_0001),
        "SPEC 9.8 key"
    );
}

#[test]
fn offset_is_zero_at_frame_zero_and_linear_between_knots() {
    let w = layer();
    let mut st = SlowState::new(&w, 5, 1).unwrap();
    let mut o = [1.0f32; 3];
    st.offset(&w, 0, 0, 2.5, &mut o);
    assert_eq!(o, [0.0; 3], "o_0 = 0: frame 0 is the reference");
    // the start: z_0 is the first S of L0 u, z_-1 the next S
    let mut u = [0.0f32; 6];
    latent_normals(splitmix64(st.key(0).wrapping_add(1)), 0, &mut u);
    for i in 0..6 {
        let want: f32 = (0..6).fold(0.0, |acc, c| acc + w.init()[i * 6 + c] * u[c]);
        assert_eq!(st.knot(0, -((i / 3) as i64)).unwrap()[i % 3], want);
    }
    // knot 1 by the formula
    let mut n = [0.0f32; 3];
    latent_normals(st.key(0), 1, &mut n);
    let (z0, zm1) = (
        st.knot(0, 0).unwrap().to_vec(),
        st.knot(0, -1).unwrap().to_vec(),
    );
    for i in 0..3 {
        let dot = |m: &[f32], v: &[f32]| (0..3).fold(0.0f32, |acc, c| acc + m[i * 3 + c] * v[c]);
        let want = dot(w.chol(), &n) + dot(w.a(), &z0) + dot(&w.a()[9..], &zm1);
        assert_eq!(st.knot(0, 1).unwrap()[i], want);
    }
    let z1 = st.knot(0, 1).unwrap().to_vec();
    for t in 1..5u64 {
        st.offset(&w, 0, t, 2.0, &mut o);
        let wt = t as f32 / 5.0;
        for i in 0..3 {
            let want = 2.0 * (z0[i] + wt * (z1[i] - z0[i]) - z0[i]);
            assert!((o[i] - want).abs() <= 1e-7, "t {t}: {} vs {want}", o[i]);
        }
    }
    st.offset(&w, 0, 5, 1.0, &mut o);
    for i in 0..3 {
        assert_eq!(
            o[i],
            z1[i] + 0.0 * (st.knot(0, 2).unwrap()[i] - z1[i]) - z0[i]
        );
    }
}

#[test]
fn bad_tensors_are_refused_by_name() {
    let w = layer();
    let mut set = TensorSet::new();
    assert_eq!(SlowWeights::from_tensors(&set, 20).unwrap(), None);
    w.insert_tensors(&mut set);
    assert_eq!(
        SlowWeights::from_tensors(&set, 20).unwrap(),
        Some(w.clone())
    );
    let mut part = set.clone();
    part.remove("slow.init");
    assert!(matches!(
        SlowWeights::from_tensors(&part, 20),
        Err(Error::SlowLayerIncomplete {
            missing: "slow.init"
        })
    ));
    assert!(matches!(
        SlowWeights::from_tensors(&set, 2),
        Err(Error::SlowLayerSize {
            order: 2,
            width: 3,
            state_width: 2
        })
    ));
    let mut big = set.clone();
    big.get_mut("slow.a").unwrap().1[4] = -10.5;
    let e = SlowWeights::from_tensors(&big, 20).unwrap_err();
    assert!(matches!(e, Error::SlowCoefficient { index: 4, .. }), "{e}");
    assert!(e.to_string().contains("training.export"), "{e}");
    let mut nan = set.clone();
    nan.get_mut("slow.chol").unwrap().1[2] = f32::NAN;
    assert!(matches!(
        SlowWeights::from_tensors(&nan, 20),
        Err(Error::NonFinite { index: 2, .. })
    ));
    let mut shape = set.clone();
    shape.get_mut("slow.init").unwrap().0 = vec![3, 12];
    assert!(matches!(
        SlowWeights::from_tensors(&shape, 20),
        Err(Error::WrongShape { .. })
    ));
    let mut flat = set.clone();
    flat.get_mut("slow.a").unwrap().0 = vec![18];
    assert!(matches!(
        SlowWeights::from_tensors(&flat, 20),
        Err(Error::WrongShape { .. })
    ));
    let mut order5 = TensorSet::new();
    order5.insert("slow.a".into(), (vec![5, 1, 1], vec![0.1; 5]));
    order5.insert("slow.chol".into(), (vec![1, 1], vec![0.1]));
    order5.insert("slow.init".into(), (vec![5, 5], vec![0.1; 25]));
    assert!(matches!(
        SlowWeights::from_tensors(&order5, 20),
        Err(Error::SlowLayerSize { order: 5, .. })
    ));
    // an explosive VAR has no stationary start
    assert_eq!(stationary_factor(1, 1, &[1.01], &[0.1]), None);
    assert!(stationary_factor(1, 1, &[0.5], &[0.1]).is_some());
}

#[test]
fn random_layers_are_stable_with_their_stationary_start() {
    for (p, s) in [(1, 1), (2, 4), (4, 3)] {
        let w = SlowWeights::random(p, s, 3);
        assert_eq!((w.order(), w.width()), (p, s));
        let again = SlowWeights::new(
            p,
            s,
            w.a().to_vec(),
            w.chol().to_vec(),
            w.init().to_vec(),
            s,
        );
        assert_eq!(again.unwrap(), w);
    }
}

// ---- statistics of the process against the VAR's analytic moments ----

#[derive(Clone, Copy, Debug)]
struct C(f64, f64);
impl C {
    fn add(self, o: C) -> C {
        C(self.0 + o.0, self.1 + o.1)
    }
    fn sub(self, o: C) -> C {
        C(self.0 - o.0, self.1 - o.1)
    }
    fn mul(self, o: C) -> C {
        C(self.0 * o.0 - self.1 * o.1, self.0 * o.1 + self.1 * o.0)
    }
    fn conj(self) -> C {
        C(self.0, -self.1)
    }
    fn div(self, o: C) -> C {
        let d = o.0 * o.0 + o.1 * o.1;
        self.mul(o.conj()).scale(1.0 / d)
    }
    fn scale(self, k: f64) -> C {
        C(self.0 * k, self.1 * k)
    }
    fn norm2(self) -> f64 {
        self.0 * self.0 + self.1 * self.1
    }
}

/// Inverse of an `n x n` complex matrix by Gauss-Jordan with partial pivoting.
fn inverse(mut m: Vec<C>, n: usize) -> Vec<C> {
    let mut inv: Vec<C> = (0..n * n)
        .map(|k| C(if k / n == k % n { 1.0 } else { 0.0 }, 0.0))
        .collect();
    for col in 0..n {
        let piv = (col..n)
            .max_by(|&a, &b| m[a * n + col].norm2().total_cmp(&m[b * n + col].norm2()))
            .unwrap();
        for k in 0..n {
            m.swap(col * n + k, piv * n + k);
            inv.swap(col * n + k, piv * n + k);
        }
        let d = m[col * n + col];
        for k in 0..n {
            m[col * n + k] = m[col * n + k].div(d);
            inv[col * n + k] = inv[col * n + k].div(d);
        }
        for r in 0..n {
            if r != col {
                let f = m[r * n + col];
                for k in 0..n {
                    m[r * n + k] = m[r * n + k].sub(f.mul(m[col * n + k]));
                    inv[r * n + k] = inv[r * n + k].sub(f.mul(inv[col * n + k]));
                }
            }
        }
    }
    inv
}

/// The one-sided spectral density of coordinate `i` at `f` Hz: `2 / rate (H Q H*)_ii` with
/// `H = (I - sum_p A_p e^{-i w p})^{-1}`, `w = 2 pi f / rate`, `Q = L L^T`.
fn var_spectrum(w: &SlowWeights, f: f64, rate: f64) -> Vec<f64> {
    let (p, s) = (w.order(), w.width());
    let om = std::f64::consts::TAU * f / rate;
    let mut m: Vec<C> = (0..s * s)
        .map(|k| C(if k / s == k % s { 1.0 } else { 0.0 }, 0.0))
        .collect();
    for lag in 1..=p {
        let e = C((om * lag as f64).cos(), -(om * lag as f64).sin());
        let a = &w.a()[(lag - 1) * s * s..lag * s * s];
        for (mk, ak) in m.iter_mut().zip(a) {
            *mk = mk.sub(e.scale(*ak as f64));
        }
    }
    let h = inverse(m, s);
    let q = |i: usize, j: usize| -> f64 {
        (0..s)
            .map(|c| w.chol()[i * s + c] as f64 * w.chol()[j * s + c] as f64)
            .sum()
    };
    (0..s)
        .map(|i| {
            let mut acc = C(0.0, 0.0);
            for a in 0..s {
                for b in 0..s {
                    acc = acc.add(h[i * s + a].mul(h[i * s + b].conj()).scale(q(a, b)));
                }
            }
            2.0 / rate * acc.0
        })
        .collect()
}

/// In-place radix-2 FFT (`x.len()` a power of two), `X_k = sum_n x_n e^{-2 pi i k n / N}`.
fn fft(x: &mut [C]) {
    let n = x.len();
    let mut j = 0;
    for i in 1..n {
        let mut bit = n >> 1;
        while j & bit != 0 {
            j ^= bit;
            bit >>= 1;
        }
        j |= bit;
        if i < j {
            x.swap(i, j);
        }
    }
    let mut len = 2;
    while len <= n {
        let ang = -std::f64::consts::TAU / len as f64;
        for start in (0..n).step_by(len) {
            for k in 0..len / 2 {
                let w = C((ang * k as f64).cos(), (ang * k as f64).sin());
                let (a, b) = (x[start + k], x[start + k + len / 2].mul(w));
                x[start + k] = a.add(b);
                x[start + k + len / 2] = a.sub(b);
            }
        }
        len <<= 1;
    }
}

#[test]
fn covariance_and_band_power_match_the_var() {
    const ROWS: usize = 64;
    const KNOTS: usize = 4000;
    const HOLD: usize = 5;
    let rate = 25.0 / HOLD as f64; // knots per second
    let w = layer();
    let s = w.width();
    let mut st = SlowState::new(&w, HOLD, ROWS).unwrap();
    // z_0 .. z_{KNOTS-1} of every row
    let mut z = vec![vec![0.0f64; KNOTS * s]; ROWS];
    for (r, zr) in z.iter_mut().enumerate() {
        st.start(&w, r, latent_key(2026, r as u64));
        for j in 0..KNOTS {
            while st.newest(r) < j as i64 {
                st.advance(&w, r);
            }
            for (i, v) in st.knot(r, j as i64).unwrap().iter().enumerate() {
                zr[j * s + i] = *v as f64;
            }
        }
    }
    // (a) the sample covariance is the stationary covariance L0 L0^T (its first S x S block)
    let ps = w.order() * s;
    let sigma = |i: usize, j: usize| -> f64 {
        (0..ps)
            .map(|c| w.init()[i * ps + c] as f64 * w.init()[j * ps + c] as f64)
            .sum()
    };
    let n = (ROWS * KNOTS) as f64;
    for i in 0..s {
        for j in 0..s {
            let c: f64 = z
                .iter()
                .map(|zr| {
                    (0..KNOTS)
                        .map(|t| zr[t * s + i] * zr[t * s + j])
                        .sum::<f64>()
                })
                .sum::<f64>()
                / n;
            let scale = (sigma(i, i) * sigma(j, j)).sqrt();
            let err = (c - sigma(i, j)).abs() / scale;
            assert!(
                err < 0.03,
                "covariance ({i}, {j}): sample {c:.3e}, stationary {:.3e} ({:.1}% of scale)",
                sigma(i, j),
                100.0 * err
            );
        }
    }
    // (b) Welch (Hann, 256 knots, half overlap): power in 0.1-0.5 Hz against the VAR spectrum
    const SEG: usize = 256;
    let hann: Vec<f64> = (0..SEG)
        .map(|k| 0.5 - 0.5 * (std::f64::consts::TAU * k as f64 / SEG as f64).cos())
        .collect();
    let u: f64 = hann.iter().map(|h| h * h).sum();
    let df = rate / SEG as f64;
    let (k_lo, k_hi) = ((0.1 / df).ceil() as usize, (0.5 / df).floor() as usize);
    for i in 0..s {
        let (mut est, mut segs) = (0.0f64, 0usize);
        for zr in &z {
            let mut start = 0;
            while start + SEG <= KNOTS {
                let mut x: Vec<C> = (0..SEG)
                    .map(|k| C(hann[k] * zr[(start + k) * s + i], 0.0))
                    .collect();
                fft(&mut x);
                est += (k_lo..=k_hi)
                    .map(|k| 2.0 * x[k].norm2() / (rate * u))
                    .sum::<f64>();
                segs += 1;
                start += SEG / 2;
            }
        }
        let est = est / segs as f64 * df;
        let want: f64 = (k_lo..=k_hi)
            .map(|k| var_spectrum(&w, k as f64 * df, rate)[i])
            .sum::<f64>()
            * df;
        // the analytic spectrum integrates to the variance over 0..rate/2
        let total: f64 = (0..20000)
            .map(|k| var_spectrum(&w, (k as f64 + 0.5) * rate / 40000.0, rate)[i])
            .sum::<f64>()
            * rate
            / 40000.0;
        assert!(
            (total - sigma(i, i)).abs() < 1e-3 * sigma(i, i),
            "coordinate {i}: spectrum integrates to {total:.4e}, variance {:.4e}",
            sigma(i, i)
        );
        let rel = (est - want).abs() / want;
        assert!(
            rel < 0.10,
            "coordinate {i}: 0.1-0.5 Hz power {est:.3e} (Welch), {want:.3e} (VAR), {:.1}% apart",
            100.0 * rel
        );
        eprintln!(
            "coordinate {i}: 0.1-0.5 Hz power {est:.4e} (Welch) vs {want:.4e} (VAR): {:.2}% apart; {:.0}% of the variance",
            100.0 * rel,
            100.0 * want / sigma(i, i)
        );
    }
}
