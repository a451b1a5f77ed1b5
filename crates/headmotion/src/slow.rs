//! The slow layer (SPEC 9.8), port of `training.slow.SlowLayer`: sway at periods of 2-10 s added to a
//! semantic model's state before the bound.
//!
//! Each row runs a VAR(P) process on `S` state coordinates (`0..S`: the pose, then the leading
//! expression modes) with one knot every `H_s` frames (`slow_hold`, 5 = 5 knots per second):
//!
//! ```text
//! start:    [z_0; z_-1; ..; z_-(P-1)] = L0 u,        u = n(mix(k_s + 1), 0)   (P S channels)
//! knot j:   z_j = sum_{p=1..P} A_p z_{j-p} + L n(k_s, j)                      (S channels, j >= 1)
//! offset:   o_t = a g_0 (z_j + w (z_{j+1} - z_j) - z_0),  j = t / H_s,  w = (t mod H_s) / H_s
//! ```
//!
//! `n(key, j)` are the counter-based normals of [`latent_normals`] (SPEC 9.7), `k_s = mix(k ^
//! 0x510E_1A7E_D0C5_0001)` the row's slow key ([`slow_key`]) from its latent key `k` (default
//! [`latent_key`](crate::latent::latent_key)`(0, row)`, also for models without a latent), `L` the
//! lower Cholesky factor of the innovation covariance (`slow.chol (S, S)`), `L0` that of the stationary
//! covariance of the stacked state (`slow.init (P S, P S)`), `A_p` the coefficients (`slow.a (P, S,
//! S)`), `g_0` the file's gain (`slow_gain`) and `a` the noise setting `slow` (0 = off). `o_0 = 0`, so
//! frame 0 is the reference face. Arithmetic is f32 (the factor `a g_0` is their product in f64,
//! rounded once); a knot is accumulated as `training.slow.SlowStream` does it, `L n + A_1 z_{j-1} +
//! .. + A_P z_{j-P}`, each matrix-vector product a sum in index order; the matrices are used in full
//! (the upper triangles of `L` and `L0` are zero in an exported file).
//!
//! The generator ([`Generator`](crate::Generator)) adds `o_{t+1}` to the pre-bound state `R` of SPEC
//! 9.5 and shows `T = C + bound(R + o_{t+1} - C)`; the token keeps `S_{t+1} = T - o_{t+1}`.
//!
//! Config / Weights / State: [`SlowConfig`] (metadata keys `slow_hold`, `slow_gain`), [`SlowWeights`]
//! (the three tensors, validated once), [`SlowState`] (every row's knot history, allocated once, so a
//! step allocates nothing).

use crate::error::Error;
use crate::latent::{latent_normals, splitmix64};
use crate::tensors::TensorSet;

/// The tensor names, in file order: `slow.a (P, S, S)`, `slow.chol (S, S)`, `slow.init (P S, P S)`.
pub const TENSORS: [&str; 3] = ["slow.a", "slow.chol", "slow.init"];

/// The largest VAR order `P`.
pub const MAX_ORDER: usize = 4;

pub use crate::limits::MAX_COEFFICIENT;

/// Frames per knot when the config has no `slow_hold` (5 knots per second at 25 fps).
pub const DEFAULT_HOLD: usize = 5;

/// The largest `slow_hold`.
pub const MAX_HOLD: usize = 1000;

/// The largest gain `g_0` (`slow_gain`) and the largest amplitude `a` (the noise setting `slow`).
pub const MAX_GAIN: f32 = 4.0;

/// What a row's latent key is XORed with before hashing into its slow key ([`slow_key`]).
pub const KEY_SALT: u64 = 0x510E_1A7E_D0C5_0001;

/// True for one of the slow layer's tensors ([`TENSORS`]; F32 even in an f16 file).
pub fn is_slow_tensor(name: &str) -> bool {
    TENSORS.contains(&name)
}

/// The slow key `k_s = mix(k ^ KEY_SALT)` of a row with latent key `k`.
#[inline]
pub fn slow_key(latent_key: u64) -> u64 {
    splitmix64(latent_key ^ KEY_SALT)
}

/// The config keys of the slow layer (SPEC 9.8); they only matter when the file has the tensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlowConfig {
    /// `H_s`, frames per knot (`slow_hold`, 1..=1000, absent = 5).
    pub hold: usize,
    /// `g_0`, the file's amplitude (`slow_gain`, in `[0, 4]`, absent = 1).
    pub gain: f32,
}

impl Default for SlowConfig {
    fn default() -> Self {
        SlowConfig {
            hold: DEFAULT_HOLD,
            gain: 1.0,
        }
    }
}

/// The validated tensors of a slow layer: order `P`, width `S`, `A (P, S, S)`, `L (S, S)`, `L0 (P S, P S)`.
#[derive(Clone, Debug, PartialEq)]
pub struct SlowWeights {
    order: usize,
    width: usize,
    a: Vec<f32>,
    chol: Vec<f32>,
    init: Vec<f32>,
}

impl SlowWeights {
    /// Checks and keeps the tensors of a slow layer for a state of width `state_width` (`D`):
    /// `a` holds `P S S` floats (`A_1` first, each row-major), `chol` `S S`, `init` `(P S)^2`.
    ///
    /// Errors: [`Error::SlowLayerSize`] when `P` is not in `1..=4` or `S` not in `1..=D`;
    /// [`Error::WrongShape`] when a slice has the wrong length; [`Error::NonFinite`] for a NaN or
    /// infinity; [`Error::SlowCoefficient`] when some `|A_p[i, c]| > 10`.
    pub fn new(
        order: usize,
        width: usize,
        a: Vec<f32>,
        chol: Vec<f32>,
        init: Vec<f32>,
        state_width: usize,
    ) -> Result<SlowWeights, Error> {
        if !(1..=MAX_ORDER).contains(&order) || width == 0 || width > state_width {
            return Err(Error::SlowLayerSize {
                order,
                width,
                state_width,
            });
        }
        let (p, s) = (order, width);
        for (name, v, shape) in [
            ("slow.a", &a, vec![p, s, s]),
            ("slow.chol", &chol, vec![s, s]),
            ("slow.init", &init, vec![p * s, p * s]),
        ] {
            let n: usize = shape.iter().product();
            if v.len() != n {
                return Err(Error::WrongShape {
                    name: name.into(),
                    expected: shape,
                    found: vec![v.len()],
                });
            }
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFinite {
                    name: name.into(),
                    index,
                });
            }
        }
        if let Some(index) = a.iter().position(|x| x.abs() > MAX_COEFFICIENT) {
            return Err(Error::SlowCoefficient {
                index,
                value: a[index],
            });
        }
        Ok(SlowWeights {
            order,
            width,
            a,
            chol,
            init,
        })
    }

    /// The slow layer held in `set` (`None` when it has none of [`TENSORS`]) for a state of width `D`.
    ///
    /// Errors: [`Error::SlowLayerIncomplete`] when only some of the three are present;
    /// [`Error::WrongShape`] when `slow.a` is not 3-D `(P, S, S)` or the others do not match it; then
    /// those of [`SlowWeights::new`].
    pub fn from_tensors(set: &TensorSet, state_width: usize) -> Result<Option<SlowWeights>, Error> {
        let got: Vec<Option<&(Vec<usize>, Vec<f32>)>> =
            TENSORS.iter().map(|n| set.get(*n)).collect();
        if got.iter().all(Option::is_none) {
            return Ok(None);
        }
        if let Some(i) = got.iter().position(Option::is_none) {
            return Err(Error::SlowLayerIncomplete {
                missing: TENSORS[i],
            });
        }
        let (a, chol, init) = (got[0].unwrap(), got[1].unwrap(), got[2].unwrap());
        let [p, s, s2] = a.0[..] else {
            return Err(Error::WrongShape {
                name: "slow.a".into(),
                expected: vec![1, 1, 1],
                found: a.0.clone(),
            });
        };
        if s2 != s || !(1..=MAX_ORDER).contains(&p) || s == 0 || s > state_width {
            if s2 == s {
                return Err(Error::SlowLayerSize {
                    order: p,
                    width: s,
                    state_width,
                });
            }
            return Err(Error::WrongShape {
                name: "slow.a".into(),
                expected: vec![p, s, s],
                found: a.0.clone(),
            });
        }
        for (name, t, shape) in [
            ("slow.chol", chol, vec![s, s]),
            ("slow.init", init, vec![p * s, p * s]),
        ] {
            if t.0 != shape {
                return Err(Error::WrongShape {
                    name: name.into(),
                    expected: shape,
                    found: t.0.clone(),
                });
            }
        }
        SlowWeights::new(
            p,
            s,
            a.1.clone(),
            chol.1.clone(),
            init.1.clone(),
            state_width,
        )
        .map(Some)
    }

    /// Writes the three tensors into `set` (the inverse of [`SlowWeights::from_tensors`]).
    pub fn insert_tensors(&self, set: &mut TensorSet) {
        let (p, s) = (self.order, self.width);
        set.insert("slow.a".into(), (vec![p, s, s], self.a.clone()));
        set.insert("slow.chol".into(), (vec![s, s], self.chol.clone()));
        set.insert("slow.init".into(), (vec![p * s, p * s], self.init.clone()));
    }

    /// A seeded random stable layer of order `order` (clamped to `1..=4`) on `width` coordinates (at
    /// least 1), for tests and benches: `A_1 = 0.5 I + E_1`, `A_p = E_p` (`p >= 2`), entries of `E_p`
    /// uniform in `+-0.2 / (P S)` (so `sum_p |A_p|_inf < 1`: stable); `L` lower triangular with a
    /// diagonal in `[0.01, 0.02]` and entries below it in `+-0.003`; `L0` the exact stationary factor
    /// ([`stationary_factor`]). Costs `O((P S)^3)`: keep `P S` small.
    pub fn random(order: usize, width: usize, seed: u64) -> SlowWeights {
        let (p, s) = (order.clamp(1, MAX_ORDER), width.max(1));
        let mut rng = crate::noise::SplitMix64::new(seed ^ 0x5eed_510e);
        let e = 0.2 / (p * s) as f32;
        let mut a = vec![0.0f32; p * s * s];
        for (k, v) in a.iter_mut().enumerate() {
            let (lag, i, c) = (k / (s * s), (k / s) % s, k % s);
            *v = rng.uniform(-e, e) + if lag == 0 && i == c { 0.5 } else { 0.0 };
        }
        let mut chol = vec![0.0f32; s * s];
        for i in 0..s {
            for c in 0..=i {
                chol[i * s + c] = if i == c {
                    rng.uniform(0.01, 0.02)
                } else {
                    rng.uniform(-0.003, 0.003)
                };
            }
        }
        let init = stationary_factor(p, s, &a, &chol).expect("a stable random VAR");
        SlowWeights {
            order: p,
            width: s,
            a,
            chol,
            init,
        }
    }

    /// `P`, the VAR order.
    pub fn order(&self) -> usize {
        self.order
    }

    /// `S`, the coordinates moved (`0..S`).
    pub fn width(&self) -> usize {
        self.width
    }

    /// `A (P, S, S)`, `A_1` first.
    pub fn a(&self) -> &[f32] {
        &self.a
    }

    /// `L (S, S)`, the innovations' Cholesky factor.
    pub fn chol(&self) -> &[f32] {
        &self.chol
    }

    /// `L0 (P S, P S)`, the stacked state's stationary Cholesky factor.
    pub fn init(&self) -> &[f32] {
        &self.init
    }
}

/// The lower Cholesky factor `L0` (f32, `(P S, P S)`) of the stationary covariance `Sigma` of the stacked
/// state `[z_j; ..; z_{j-P+1}]` of the VAR with coefficients `a (P, S, S)` and innovation factor
/// `chol (S, S)`: `Sigma = F Sigma F^T + G L L^T G^T` (`F` the companion matrix, `G = [I; 0]`), solved
/// in f64 by doubling. `None` when the process is not stable (the doubling does not converge) or
/// `Sigma` is not positive definite.
pub fn stationary_factor(order: usize, width: usize, a: &[f32], chol: &[f32]) -> Option<Vec<f32>> {
    let (s, n) = (width, order * width);
    let mut f = vec![0.0f64; n * n];
    for p in 0..order {
        for i in 0..s {
            for c in 0..s {
                f[i * n + p * s + c] = a[(p * s + i) * s + c] as f64;
            }
        }
    }
    for i in s..n {
        f[i * n + i - s] = 1.0;
    }
    let mut sigma = vec![0.0f64; n * n];
    for i in 0..s {
        for j in 0..s {
            sigma[i * n + j] = (0..s)
                .map(|c| chol[i * s + c] as f64 * chol[j * s + c] as f64)
                .sum();
        }
    }
    let mul = |x: &[f64], y: &[f64], yt: bool| -> Vec<f64> {
        let mut out = vec![0.0f64; n * n];
        for i in 0..n {
            for k in 0..n {
                let xik = x[i * n + k];
                if xik == 0.0 {
                    continue;
                }
                for j in 0..n {
                    out[i * n + j] += xik * if yt { y[j * n + k] } else { y[k * n + j] };
                }
            }
        }
        out
    };
    // Sigma_{k+1} = Sigma_k + F_k Sigma_k F_k^T, F_{k+1} = F_k^2: Sigma_k sums 2^k terms of the series
    let mut converged = false;
    for _ in 0..64 {
        let fs = mul(&f, &sigma, false);
        let add = mul(&fs, &f, true);
        let (mut big, mut size) = (0.0f64, 0.0f64);
        for (x, d) in sigma.iter_mut().zip(&add) {
            *x += d;
            big = big.max(d.abs());
            size = size.max(x.abs());
        }
        if !big.is_finite() || !size.is_finite() {
            return None;
        }
        if big <= 1e-15 * size {
            converged = true;
            break;
        }
        f = mul(&f, &f, false);
    }
    if !converged {
        return None;
    }
    // Cholesky, lower
    let mut l = vec![0.0f64; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut v = sigma[i * n + j];
            for k in 0..j {
                v -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if v <= 0.0 {
                    return None;
                }
                l[i * n + i] = v.sqrt();
            } else {
                l[i * n + j] = v / l[j * n + j];
            }
        }
    }
    Some(l.into_iter().map(|x| x as f32).collect())
}

/// Every row's slow process: the last `P + 1` knots (a ring), `z_0`, the newest knot's index and the
/// row's slow key. Built once for a generator's rows; nothing allocates afterwards.
#[derive(Clone, Debug)]
pub struct SlowState {
    order: usize,
    width: usize,
    hold: u64,
    /// `(rows, P + 1, S)`: knot `j` in slot `j mod (P + 1)` (Euclidean, so `z_-1` is slot `P`).
    ring: Vec<f32>,
    /// `(rows, S)`: each row's `z_0`.
    z0: Vec<f32>,
    /// Index of each row's newest knot.
    newest: Vec<i64>,
    /// Each row's slow key `k_s`.
    key: Vec<u64>,
    /// Scratch: the start draws `u` and then `L0 u` (`P S`), the innovation draws (`S`).
    draws: Vec<f32>,
    stacked: Vec<f32>,
    innov: Vec<f32>,
}

impl SlowState {
    /// State for `rows` rows of the layer `w` with `hold` frames per knot (at least 1); every row starts
    /// with the key of `latent_key(0, row)` ([`SlowState::start`] with another key re-draws it).
    ///
    /// Errors: [`Error::OutOfMemory`] when the rows' knots do not fit.
    pub fn new(w: &SlowWeights, hold: usize, rows: usize) -> Result<SlowState, Error> {
        let (p, s) = (w.order, w.width);
        let mut st = SlowState {
            order: p,
            width: s,
            hold: hold.max(1) as u64,
            ring: crate::alloc::try_zeroed(rows.saturating_mul((p + 1) * s))?,
            z0: crate::alloc::try_zeroed(rows.saturating_mul(s))?,
            newest: vec![0; rows],
            key: vec![0; rows],
            draws: vec![0.0; p * s],
            stacked: vec![0.0; p * s],
            innov: vec![0.0; s],
        };
        for r in 0..rows {
            st.start(w, r, crate::latent::latent_key(0, r as u64));
        }
        Ok(st)
    }

    /// Starts row `r` with latent key `latent_key`: `k_s = mix(k ^ KEY_SALT)`, `[z_0; ..; z_-(P-1)] =
    /// L0 u` with `u = n(mix(k_s + 1), 0)`, then `z_1`.
    pub fn start(&mut self, w: &SlowWeights, r: usize, latent_key: u64) {
        let (p, s) = (self.order, self.width);
        let n = p * s;
        self.key[r] = slow_key(latent_key);
        latent_normals(splitmix64(self.key[r].wrapping_add(1)), 0, &mut self.draws);
        for i in 0..n {
            let row = &w.init[i * n..(i + 1) * n];
            let mut acc = 0.0f32;
            for (l, u) in row.iter().zip(&self.draws) {
                acc += l * u;
            }
            self.stacked[i] = acc;
        }
        let base = r * (p + 1) * s;
        for lag in 0..p {
            // z_{-lag}
            let dst = base + self.slot(-(lag as i64)) * s;
            self.ring[dst..dst + s].copy_from_slice(&self.stacked[lag * s..(lag + 1) * s]);
        }
        self.z0[r * s..(r + 1) * s].copy_from_slice(&self.stacked[..s]);
        self.newest[r] = 0;
        self.advance(w, r);
    }

    /// Gives row `r` a new latent key without restarting it: knots drawn from now on (the ones after
    /// the newest, which is always the one after the current frame's) use the new slow key.
    pub fn rekey(&mut self, r: usize, latent_key: u64) {
        self.key[r] = slow_key(latent_key);
    }

    /// Row `r`'s slow key `k_s`.
    pub fn key(&self, r: usize) -> u64 {
        self.key[r]
    }

    /// Frames per knot.
    pub fn hold(&self) -> u64 {
        self.hold
    }

    /// Writes the offset `o_t = scale (z_j + w (z_{j+1} - z_j) - z_0)` of row `r`'s frame `t` into
    /// `out[..S]` (`scale = a g_0`), drawing the knots up to `j + 1` first. `t` must not go back by
    /// more than `P - 1` knots from the largest `t` since the row's start (the generator only moves on).
    pub fn offset(&mut self, w: &SlowWeights, r: usize, t: u64, scale: f32, out: &mut [f32]) {
        let s = self.width;
        let j = (t / self.hold) as i64;
        while self.newest[r] < j + 1 {
            self.advance(w, r);
        }
        let wt = ((t % self.hold) as f64 / self.hold as f64) as f32;
        let (s0, s1) = (self.slot(j), self.slot(j + 1));
        let base = r * (self.order + 1) * s;
        let (k0, k1) = (
            &self.ring[base + s0 * s..base + (s0 + 1) * s],
            &self.ring[base + s1 * s..base + (s1 + 1) * s],
        );
        let z0 = &self.z0[r * s..(r + 1) * s];
        for i in 0..s {
            out[i] = scale * (k0[i] + wt * (k1[i] - k0[i]) - z0[i]);
        }
    }

    /// Knot `z_j` of row `r` (`S` floats) while it is held: one of the newest `P + 1` knots, and not
    /// before `z_-(P-1)`; `None` otherwise.
    pub fn knot(&self, r: usize, j: i64) -> Option<&[f32]> {
        let n = self.newest[r];
        if j > n || j < n - self.order as i64 || j < -(self.order as i64 - 1) {
            return None;
        }
        let s = self.width;
        let base = r * (self.order + 1) * s + self.slot(j) * s;
        Some(&self.ring[base..base + s])
    }

    /// Index of row `r`'s newest knot.
    pub fn newest(&self, r: usize) -> i64 {
        self.newest[r]
    }

    /// Draws row `r`'s next knot: `z_j = L n(k_s, j) + A_1 z_{j-1} + .. + A_P z_{j-P}` (in that order).
    pub fn advance(&mut self, w: &SlowWeights, r: usize) {
        let (p, s) = (self.order, self.width);
        let j = self.newest[r] + 1;
        latent_normals(self.key[r], j as u64, &mut self.innov);
        let base = r * (p + 1) * s;
        // (the slot of z_j holds z_{j-P-1}, which no sum reads; the scratch keeps the loop simple)
        for i in 0..s {
            let lr = &w.chol[i * s..(i + 1) * s];
            let mut z = 0.0f32;
            for (lv, nv) in lr.iter().zip(&self.innov) {
                z += lv * nv;
            }
            for lag in 1..=p {
                let src = base + self.slot(j - lag as i64) * s;
                let ar = &w.a[((lag - 1) * s + i) * s..((lag - 1) * s + i + 1) * s];
                let mut acc = 0.0f32;
                for (c, av) in ar.iter().enumerate() {
                    acc += av * self.ring[src + c];
                }
                z += acc;
            }
            self.stacked[i] = z;
        }
        let dst = base + self.slot(j) * s;
        self.ring[dst..dst + s].copy_from_slice(&self.stacked[..s]);
        self.newest[r] = j;
    }

    fn slot(&self, j: i64) -> usize {
        j.rem_euclid(self.order as i64 + 1) as usize
    }
}

#[cfg(test)]
mod tests;
