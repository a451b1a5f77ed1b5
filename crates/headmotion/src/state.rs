//! The semantic state (SPEC 9): a face model (mean shape, expression basis, mode variances, bounds) that
//! turns 68 landmarks into a pose relative to a reference plus `K` expression coefficients and back.
//! Port of `training.state`.
//!
//! All in normalised model space, f32, with [`glam::Vec2`] points. For a frame `x` (68 points `x_i`) and
//! the mean shape `m` (68 points `m_i`, centroid 0):
//! ```text
//! align:     c = mean_i x_i,  z_i = x_i - c,  n = sum_i |m_i|^2
//!            p = sum_i z_i . m_i,  q = sum_i (m_i.x z_i.y - m_i.y z_i.x)
//!            pose P(x) = (c.x, c.y, ls, th),  ls = ln(sqrt(p^2 + q^2) / n),  th = atan2(q, p)
//!            aligned shape y_i = R(-th) z_i / exp(ls)
//! coefficients  a = B^T (y - m)                                  (B: 136 x K, orthonormal columns)
//! encode     s(x; P_r) = [c.x - cx_r, c.y - cy_r, ls - ls_r, wrap(th - th_r), a]   (D = 4 + K)
//! identity   I = y_0 - B a_0                                     (from the row's frame 0)
//! decode     y = I + B a,  k = exp(ls_r + dls),  t = th_r + dth,  x_i = (cx_r + dx, cy_r + dy) + k R(t) y_i
//! bound      v in [lo, hi]: v;  v > hi: hi + w tanh((v - hi) / w);  v < lo: lo - w tanh((lo - v) / w)
//!            applied to S - C, C = [S_0[0..4], 0, .., 0] (the row's frame-0 pose offset): S <- C + bound(S - C)
//! ```
//! `R(t) = [[cos t, -sin t], [sin t, cos t]]`, `wrap` maps into `(-pi, pi]`. A row's frame 0 decodes to
//! itself (up to rounding) and no state changes its identity `I`, i.e. who the face is.
//!
//! Every function works on caller-owned arrays and stack scratch: nothing allocates per step.

use glam::Vec2;

use crate::error::Error;
use crate::kernels::cpu::KernelPath;
use crate::landmarks::{FRAME, N_POINTS};
use crate::tensors::TensorSet;

/// Pose coordinates at the front of a semantic state: `dx, dy, dls, droll`.
pub const POSE: usize = 4;
/// The most expression modes a face model can hold: 136 coordinates minus the 4 similarity directions
/// (translation x, y, scale, roll) that alignment removes.
pub const MAX_MODES: usize = FRAME - POSE;
/// Tolerance of the loader's checks `max |B^T B - I|` and `|sum of m's x|`, `|sum of y|` (SPEC 9.2).
pub const FACE_MODEL_TOL: f32 = 1e-3;

/// A similarity pose of a frame relative to the mean shape (SPEC 9.3): centroid, log-scale, roll.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Centroid of the 68 points (model units).
    pub centre: Vec2,
    /// `ls = ln(size / size of the mean)`.
    pub log_scale: f32,
    /// In-plane rotation `th` in radians, in `(-pi, pi]` (x right, y down: positive turns x towards y).
    pub roll: f32,
}

impl Pose {
    /// `[cx, cy, ls, th]`, the layout of the fixtures' `encode.ref_pose`.
    pub fn to_array(self) -> [f32; 4] {
        [self.centre.x, self.centre.y, self.log_scale, self.roll]
    }

    /// The inverse of [`Pose::to_array`].
    pub fn from_array(a: [f32; 4]) -> Pose {
        Pose {
            centre: Vec2::new(a[0], a[1]),
            log_scale: a[2],
            roll: a[3],
        }
    }
}

/// `a` wrapped into `(-pi, pi]` (unchanged when already inside, so small angles are exact).
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    if a > -PI && a <= PI {
        return a;
    }
    let w = a - TAU * (a / TAU).round();
    if w <= -PI {
        w + TAU
    } else if w > PI {
        w - TAU
    } else {
        w
    }
}

/// The smooth bound of one coordinate (SPEC 9.4): identity inside `[lo, hi]`, then a tanh knee that
/// approaches `hi + w` (or `lo - w`) with slope 1 at the knee, so it is continuous with a continuous
/// first derivative. Returns the bounded value and whether `v` lay outside the knees.
#[inline]
pub fn bound_value(v: f32, lo: f32, hi: f32, w: f32) -> (f32, bool) {
    if v > hi {
        (hi + w * ((v - hi) / w).tanh(), true)
    } else if v < lo {
        (lo - w * ((lo - v) / w).tanh(), true)
    } else {
        (v, false)
    }
}

/// Points of an interleaved frame.
#[inline]
fn point(x: &[f32; FRAME], i: usize) -> Vec2 {
    Vec2::new(x[2 * i], x[2 * i + 1])
}

/// The face model of a semantic generator (SPEC 9.2): mean aligned shape `m`, orthonormal expression
/// basis `B (136, K)`, mode variances `lambda (K)` and the bounds of every state coordinate
/// (`lo, hi, margin`, each `D = 4 + K`). Immutable; validated once by [`FaceModel::new`].
#[derive(Clone, Debug, PartialEq)]
pub struct FaceModel {
    mean: [Vec2; N_POINTS],
    /// `n = sum_i |m_i|^2`.
    mean_norm: f32,
    /// `(136, K)` row-major, as in the file.
    basis: Vec<f32>,
    /// `(K, 136)`: the transpose, so `B^T v` reads contiguous rows.
    basis_t: Vec<f32>,
    lambda: Vec<f32>,
    lo: Vec<f32>,
    hi: Vec<f32>,
    margin: Vec<f32>,
    modes: usize,
}

impl FaceModel {
    /// Builds and validates a face model from the file's tensors (SPEC 9.2): `mean (136)`,
    /// `basis (136 * K, row-major)`, `lambda (K)`, `lo, hi, margin (4 + K)`; `K` is `lambda.len()`.
    ///
    /// Errors (checked in this order): [`Error::WrongShape`] if a length disagrees with `K` or
    /// `K > 132`; [`Error::NonFinite`]; [`Error::BadMeanShape`] if `|sum of the mean's x|` or
    /// `|sum of y|` exceeds 1e-3 or the mean is (nearly) zero; [`Error::BasisNotOrthonormal`] if
    /// `max |B^T B - I| > 1e-3`; [`Error::BadModeVariance`] for `lambda <= 0`; [`Error::BadBoundKnees`]
    /// unless `lo < hi`; [`Error::BadBoundMargin`] for `margin <= 0`.
    pub fn new(
        mean: &[f32],
        basis: &[f32],
        lambda: &[f32],
        lo: &[f32],
        hi: &[f32],
        margin: &[f32],
    ) -> Result<FaceModel, Error> {
        let k = lambda.len();
        let d = POSE + k;
        let shape = |name: &str, got: usize, want: usize, dims: Vec<usize>| {
            if got != want || k > MAX_MODES {
                Err(Error::WrongShape {
                    name: name.into(),
                    expected: dims,
                    found: vec![got],
                })
            } else {
                Ok(())
            }
        };
        shape("face.mean", mean.len(), FRAME, vec![FRAME])?;
        shape("face.basis", basis.len(), FRAME * k, vec![FRAME, k])?;
        shape("bound.lo", lo.len(), d, vec![d])?;
        shape("bound.hi", hi.len(), d, vec![d])?;
        shape("bound.margin", margin.len(), d, vec![d])?;
        for (name, v) in [
            ("face.mean", mean),
            ("face.basis", basis),
            ("face.lambda", lambda),
            ("bound.lo", lo),
            ("bound.hi", hi),
            ("bound.margin", margin),
        ] {
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFinite {
                    name: name.into(),
                    index,
                });
            }
        }
        let m: [Vec2; N_POINTS] = std::array::from_fn(|i| Vec2::new(mean[2 * i], mean[2 * i + 1]));
        let sum = m.iter().fold(Vec2::ZERO, |a, p| a + *p);
        let norm: f32 = m.iter().map(|p| p.length_squared()).sum();
        if sum.x.abs() > FACE_MODEL_TOL || sum.y.abs() > FACE_MODEL_TOL || norm <= 1e-12 {
            return Err(Error::BadMeanShape {
                sum_x: sum.x,
                sum_y: sum.y,
                norm,
            });
        }
        let mut worst = (0.0f32, (0, 0));
        for i in 0..k {
            for j in i..k {
                let dot: f64 = (0..FRAME)
                    .map(|r| basis[r * k + i] as f64 * basis[r * k + j] as f64)
                    .sum();
                let dev = (dot - if i == j { 1.0 } else { 0.0 }).abs() as f32;
                if dev > worst.0 {
                    worst = (dev, (i, j));
                }
            }
        }
        if worst.0 > FACE_MODEL_TOL {
            return Err(Error::BasisNotOrthonormal {
                deviation: worst.0,
                at: worst.1,
            });
        }
        if let Some(index) = lambda.iter().position(|v| *v <= 0.0) {
            return Err(Error::BadModeVariance {
                index,
                value: lambda[index],
            });
        }
        if let Some(index) = (0..d).find(|&j| lo[j] >= hi[j]) {
            return Err(Error::BadBoundKnees {
                index,
                lo: lo[index],
                hi: hi[index],
            });
        }
        if let Some(index) = margin.iter().position(|v| *v <= 0.0) {
            return Err(Error::BadBoundMargin {
                index,
                value: margin[index],
            });
        }
        let mut basis_t = vec![0.0; FRAME * k];
        for r in 0..FRAME {
            for j in 0..k {
                basis_t[j * FRAME + r] = basis[r * k + j];
            }
        }
        Ok(FaceModel {
            mean: m,
            mean_norm: norm,
            basis: basis.to_vec(),
            basis_t,
            lambda: lambda.to_vec(),
            lo: lo.to_vec(),
            hi: hi.to_vec(),
            margin: margin.to_vec(),
            modes: k,
        })
    }

    /// A seeded, valid random face model with `modes` modes (tests and benchmarks): the mean is the
    /// centred [`template_face`](crate::landmarks::template_face); the basis is random, orthogonal to the
    /// 4 similarity directions of the mean (translation x, y, scale, roll) and orthonormalised, so
    /// encoding a decoded state gives the state back; `lambda_j = 1e-3 * 0.6^j`; knees at
    /// `+-0.25` (translation), `+-0.4` (log-scale), `+-0.5` (roll) and `+-4.5 sqrt(lambda)` (modes),
    /// margins a fifth of the knee. `modes` is clamped to 132.
    pub fn random(modes: usize, seed: u64) -> FaceModel {
        let k = modes.min(MAX_MODES);
        let t = crate::landmarks::template_face();
        let (mut cx, mut cy) = (0.0f64, 0.0f64);
        for p in &t {
            cx += p[0] as f64 / N_POINTS as f64;
            cy += p[1] as f64 / N_POINTS as f64;
        }
        let mean: Vec<f64> = t
            .iter()
            .flat_map(|p| [p[0] as f64 - cx, p[1] as f64 - cy])
            .collect();
        // directions to stay orthogonal to: x translation, y translation, the mean (scale), its perp (roll)
        let mut fixed: Vec<Vec<f64>> = vec![
            (0..FRAME)
                .map(|r| if r % 2 == 0 { 1.0 } else { 0.0 })
                .collect(),
            (0..FRAME)
                .map(|r| if r % 2 == 1 { 1.0 } else { 0.0 })
                .collect(),
            mean.clone(),
            (0..N_POINTS)
                .flat_map(|i| [-mean[2 * i + 1], mean[2 * i]])
                .collect(),
        ];
        let mut rng = crate::noise::SplitMix64::new(seed);
        let mut cols: Vec<Vec<f64>> = Vec::with_capacity(k);
        let unit = |v: &mut Vec<f64>| {
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter_mut().for_each(|x| *x /= n);
        };
        for f in fixed.iter_mut() {
            unit(f);
        }
        // Gram-Schmidt (twice, for f64 orthogonality at the 1e-15 level)
        let orthogonalise = |f: &[Vec<f64>], v: &mut Vec<f64>| {
            for _ in 0..2 {
                for u in f {
                    let d: f64 = u.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
                    v.iter_mut().zip(u).for_each(|(x, a)| *x -= d * a);
                }
            }
        };
        for _ in 0..k {
            let mut v: Vec<f64> = (0..FRAME).map(|_| rng.uniform(-1.0, 1.0) as f64).collect();
            orthogonalise(&fixed, &mut v);
            orthogonalise(&cols, &mut v);
            unit(&mut v);
            cols.push(v);
        }
        let mut basis = vec![0.0f32; FRAME * k];
        for (j, c) in cols.iter().enumerate() {
            for r in 0..FRAME {
                basis[r * k + j] = c[r] as f32;
            }
        }
        let lambda: Vec<f32> = (0..k).map(|j| 1e-3 * 0.6f32.powi(j as i32)).collect();
        let mut hi = vec![0.25, 0.25, 0.4, 0.5];
        hi.extend(lambda.iter().map(|l| 4.5 * l.sqrt()));
        let lo: Vec<f32> = hi.iter().map(|h| -h).collect();
        let margin: Vec<f32> = hi.iter().map(|h| h / 5.0).collect();
        let mean32: Vec<f32> = mean.iter().map(|v| *v as f32).collect();
        FaceModel::new(&mean32, &basis, &lambda, &lo, &hi, &margin)
            .expect("the random face model is valid by construction")
    }

    /// Adds the six tensors of SPEC 9.2 to `set` (the inverse of [`FaceModel::new`]).
    pub fn insert_tensors(&self, set: &mut TensorSet) {
        let d = self.width();
        let mean: Vec<f32> = self.mean.iter().flat_map(|p| [p.x, p.y]).collect();
        set.insert("face.mean".into(), (vec![FRAME], mean));
        set.insert(
            "face.basis".into(),
            (vec![FRAME, self.modes], self.basis.clone()),
        );
        set.insert(
            "face.lambda".into(),
            (vec![self.modes], self.lambda.clone()),
        );
        set.insert("bound.lo".into(), (vec![d], self.lo.clone()));
        set.insert("bound.hi".into(), (vec![d], self.hi.clone()));
        set.insert("bound.margin".into(), (vec![d], self.margin.clone()));
    }

    /// `K`, the number of expression modes.
    pub fn modes(&self) -> usize {
        self.modes
    }

    /// `D = 4 + K`, the width of a state.
    pub fn width(&self) -> usize {
        POSE + self.modes
    }

    /// The mean aligned shape `m` (centroid 0, model units).
    pub fn mean(&self) -> &[Vec2; N_POINTS] {
        &self.mean
    }

    /// The basis `B`, `(136, K)` row-major: column `j` is mode `j` (interleaved x, y).
    pub fn basis(&self) -> &[f32] {
        &self.basis
    }

    /// Mode `j` as 68 point displacements (a column of `B`). Panics if `j >= K`.
    pub fn mode(&self, j: usize) -> [Vec2; N_POINTS] {
        let b = &self.basis_t[j * FRAME..(j + 1) * FRAME];
        std::array::from_fn(|i| Vec2::new(b[2 * i], b[2 * i + 1]))
    }

    /// Variance of each mode on the train split.
    pub fn lambda(&self) -> &[f32] {
        &self.lambda
    }

    /// Lower knees of the bounds (`D`).
    pub fn bound_lo(&self) -> &[f32] {
        &self.lo
    }

    /// Upper knees of the bounds (`D`).
    pub fn bound_hi(&self) -> &[f32] {
        &self.hi
    }

    /// Softness of each bound (`D`).
    pub fn bound_margin(&self) -> &[f32] {
        &self.margin
    }

    /// Alignment (SPEC 9.3): the pose `P(x) = (c, ls, th)` of frame `x` and its aligned shape
    /// `y_i = R(-th) (x_i - c) / exp(ls)`, written to `y` (interleaved). Computed without trigonometry as
    /// `y_i = n (p, -q) * z_i / (p^2 + q^2)` (complex product), which is the same similarity.
    /// A frame whose points all coincide has no pose (NaN).
    pub fn align(&self, x: &[f32; FRAME], y: &mut [f32; FRAME]) -> Pose {
        let mut c = Vec2::ZERO;
        for i in 0..N_POINTS {
            c += point(x, i);
        }
        c /= N_POINTS as f32;
        let (mut p, mut q) = (0.0f32, 0.0f32);
        for (i, m) in self.mean.iter().enumerate() {
            let z = point(x, i) - c;
            p += z.dot(*m);
            q += m.perp_dot(z);
        }
        let r2 = p * p + q * q;
        let rot = Vec2::new(p, -q) * (self.mean_norm / r2);
        for i in 0..N_POINTS {
            let v = rot.rotate(point(x, i) - c);
            y[2 * i] = v.x;
            y[2 * i + 1] = v.y;
        }
        Pose {
            centre: c,
            log_scale: (r2.sqrt() / self.mean_norm).ln(),
            roll: q.atan2(p),
        }
    }

    /// The pose `P(x)` alone (see [`FaceModel::align`]).
    pub fn pose(&self, x: &[f32; FRAME]) -> Pose {
        let mut y = [0.0; FRAME];
        self.align(x, &mut y)
    }

    /// Mode coefficients of an aligned shape: `a = B^T (y - m)`, written to `a` (`K` floats).
    /// Panics if `a.len() != K`.
    pub fn coefficients(&self, y: &[f32; FRAME], a: &mut [f32]) {
        assert_eq!(a.len(), self.modes, "coefficients: a holds K floats");
        let mut dy = [0.0f32; FRAME];
        for (i, m) in self.mean.iter().enumerate() {
            dy[2 * i] = y[2 * i] - m.x;
            dy[2 * i + 1] = y[2 * i + 1] - m.y;
        }
        for (j, aj) in a.iter_mut().enumerate() {
            let b = &self.basis_t[j * FRAME..(j + 1) * FRAME];
            *aj = b.iter().zip(&dy).map(|(u, v)| u * v).sum();
        }
    }

    /// The state of frame `x` relative to the reference pose `reference` (SPEC 9.3), written to `s`
    /// (`D` floats): `[c.x - cx_r, c.y - cy_r, ls - ls_r, wrap(th - th_r), B^T (y - m)]`.
    /// Panics if `s.len() != D`.
    pub fn encode(&self, x: &[f32; FRAME], reference: &Pose, s: &mut [f32]) {
        assert_eq!(s.len(), self.width(), "encode: s holds D = 4 + K floats");
        let mut y = [0.0; FRAME];
        let pose = self.align(x, &mut y);
        s[0] = pose.centre.x - reference.centre.x;
        s[1] = pose.centre.y - reference.centre.y;
        s[2] = pose.log_scale - reference.log_scale;
        s[3] = wrap_angle(pose.roll - reference.roll);
        self.coefficients(&y, &mut s[POSE..]);
    }

    /// The identity of a row from its frame 0 (SPEC 9.3): `I = y_0 - B a_0`, written to `identity`.
    /// `y_0` is the aligned frame and `a_0 = B^T (y_0 - m)`, so `I - m` has no component along any mode.
    pub fn identity(&self, x0: &[f32; FRAME], identity: &mut [f32; FRAME]) {
        let mut y = [0.0; FRAME];
        self.align(x0, &mut y);
        let mut a = [0.0f32; MAX_MODES];
        let a = &mut a[..self.modes];
        self.coefficients(&y, a);
        for (r, out) in identity.iter_mut().enumerate() {
            let b = &self.basis[r * self.modes..(r + 1) * self.modes];
            *out = y[r] - b.iter().zip(a.iter()).map(|(u, v)| u * v).sum::<f32>();
        }
    }

    /// Decodes a state `s = [dx, dy, dls, dth, a]` of a row with reference pose `reference` and
    /// identity `identity` (SPEC 9.3) into the frame `x`: `y = I + B a`, `k = exp(ls_r + dls)`,
    /// `t = th_r + dth`, `x_i = (cx_r + dx, cy_r + dy) + k R(t) y_i`. Panics if `s.len() != D`. On the
    /// process default kernel path ([`FaceModel::decode_on`] for another).
    pub fn decode(
        &self,
        s: &[f32],
        reference: &Pose,
        identity: &[f32; FRAME],
        x: &mut [f32; FRAME],
    ) {
        self.decode_on(s, reference, identity, x, KernelPath::Auto)
    }

    /// [`FaceModel::decode`] compiled for the instruction set of `path` (the same IEEE operations on
    /// every path, so the same bits: Rust never fuses a multiply and an add on its own).
    pub fn decode_on(
        &self,
        s: &[f32],
        reference: &Pose,
        identity: &[f32; FRAME],
        x: &mut [f32; FRAME],
        path: KernelPath,
    ) {
        assert_eq!(s.len(), self.width(), "decode: s holds D = 4 + K floats");
        match path.resolve() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path resolved to AVX-512, so the CPU has AVX-512F.
            KernelPath::Avx512 => unsafe { self.decode_avx512(s, reference, identity, x) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path resolved to AVX2, so the CPU has AVX2 and FMA.
            KernelPath::Avx2 => unsafe { self.decode_avx2(s, reference, identity, x) },
            _ => self.decode_impl(s, reference, identity, x),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn decode_avx512(
        &self,
        s: &[f32],
        reference: &Pose,
        identity: &[f32; FRAME],
        x: &mut [f32; FRAME],
    ) {
        self.decode_impl(s, reference, identity, x);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn decode_avx2(
        &self,
        s: &[f32],
        reference: &Pose,
        identity: &[f32; FRAME],
        x: &mut [f32; FRAME],
    ) {
        self.decode_impl(s, reference, identity, x);
    }

    #[inline(always)]
    fn decode_impl(
        &self,
        s: &[f32],
        reference: &Pose,
        identity: &[f32; FRAME],
        x: &mut [f32; FRAME],
    ) {
        let a = &s[POSE..];
        let c = reference.centre + Vec2::new(s[0], s[1]);
        let rot = Vec2::from_angle(reference.roll + s[3]) * (reference.log_scale + s[2]).exp();
        // B a over the transposed basis, a mode at a time across all 136 coordinates (vectorises), in
        // the same order per coordinate as the dot product `sum_j B[r, j] a_j` from 0: the same bits
        let mut acc = [-0.0f32; FRAME]; // f32 `sum` folds from -0.0
        for (j, &aj) in a.iter().enumerate() {
            let b = &self.basis_t[j * FRAME..(j + 1) * FRAME];
            for (v, &u) in acc.iter_mut().zip(b) {
                *v += u * aj;
            }
        }
        for i in 0..N_POINTS {
            let y = Vec2::new(
                identity[2 * i] + acc[2 * i],
                identity[2 * i + 1] + acc[2 * i + 1],
            );
            let v = c + rot.rotate(y);
            x[2 * i] = v.x;
            x[2 * i + 1] = v.y;
        }
    }

    /// Applies the bound of SPEC 9.4 ([`bound_value`]) to every coordinate of the state `s` in place;
    /// returns whether it engaged (some coordinate lay outside its knees). Panics if `s.len() != D`.
    pub fn bound(&self, s: &mut [f32]) -> bool {
        self.bound_about(s, &[0.0; POSE])
    }

    /// The bound of a row's state about its frame-0 pose offset `start = S_0[0..4]` (SPEC 9.4):
    /// `S <- C + bound(S - C)` with `C = [start, 0, .., 0]`, so the pose knees bound the pose change
    /// from the row's own start and the mode knees the coefficients. Returns whether it engaged (some
    /// coordinate of `S - C` lay outside its knees). Panics if `s.len() != D`.
    pub fn bound_about(&self, s: &mut [f32], start: &[f32; POSE]) -> bool {
        assert_eq!(s.len(), self.width(), "bound: s holds D = 4 + K floats");
        let mut engaged = false;
        for (j, v) in s.iter_mut().enumerate() {
            let c = if j < POSE { start[j] } else { 0.0 };
            let (b, e) = if j < POSE {
                let (b, e) = bound_value(*v - c, self.lo[j], self.hi[j], self.margin[j]);
                (b + c, e)
            } else {
                bound_value(*v, self.lo[j], self.hi[j], self.margin[j])
            };
            *v = b;
            engaged |= e;
        }
        engaged
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::landmarks::template_face;
    use crate::noise::SplitMix64;

    fn frame_of(p: &[[f32; 2]; N_POINTS]) -> [f32; FRAME] {
        std::array::from_fn(|r| p[r / 2][r % 2])
    }

    /// A test frame: the template face moved by a similarity and a small random deformation.
    fn frame(seed: u64, scale: f32, roll: f32, shift: [f32; 2]) -> [f32; FRAME] {
        let mut rng = SplitMix64::new(seed);
        let t = template_face();
        let rot = Vec2::from_angle(roll) * scale;
        std::array::from_fn(|r| {
            let i = r / 2;
            let p = Vec2::new(t[i][0] - 0.5, t[i][1] - 0.5);
            let v = rot.rotate(p) + Vec2::new(0.5 + shift[0], 0.5 + shift[1]);
            [v.x, v.y][r % 2] + rng.uniform(-0.004, 0.004)
        })
    }

    fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= tol, "{what}: max abs diff {worst:e} > {tol:e}");
    }

    /// Naive alignment in f64: the least-squares similarity `x_i ~ c + A m_i` with `A = [[a, -b], [b, a]]`
    /// solved by the normal equations (the textbook Procrustes), then pose = (c, ln|A|, arg A).
    fn align_naive(fm: &FaceModel, x: &[f32; FRAME]) -> ([f64; 4], Vec<f64>) {
        let n = N_POINTS as f64;
        let xs: Vec<(f64, f64)> = (0..N_POINTS)
            .map(|i| (x[2 * i] as f64, x[2 * i + 1] as f64))
            .collect();
        let ms: Vec<(f64, f64)> = fm.mean.iter().map(|m| (m.x as f64, m.y as f64)).collect();
        let c = xs
            .iter()
            .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
        let (mut sa, mut sb, mut sm) = (0.0, 0.0, 0.0);
        for (p, m) in xs.iter().zip(&ms) {
            let z = (p.0 - c.0, p.1 - c.1);
            sa += z.0 * m.0 + z.1 * m.1;
            sb += m.0 * z.1 - m.1 * z.0;
            sm += m.0 * m.0 + m.1 * m.1;
        }
        let (a, b) = (sa / sm, sb / sm);
        let k = (a * a + b * b).sqrt();
        let th = b.atan2(a);
        let y: Vec<f64> = xs
            .iter()
            .flat_map(|p| {
                let z = (p.0 - c.0, p.1 - c.1);
                let (co, si) = (th.cos(), th.sin());
                [(co * z.0 + si * z.1) / k, (-si * z.0 + co * z.1) / k]
            })
            .collect();
        ([c.0, c.1, k.ln(), th], y)
    }

    #[test]
    fn align_matches_the_naive_least_squares_similarity_and_recovers_a_known_pose() {
        let fm = FaceModel::random(12, 1);
        for (seed, scale, roll, shift) in [
            (1, 1.0, 0.0, [0.0, 0.0]),
            (2, 1.3, 0.4, [0.05, -0.02]),
            (3, 0.7, -2.9, [-0.1, 0.1]),
        ] {
            let x = frame(seed, scale, roll, shift);
            let mut y = [0.0; FRAME];
            let pose = fm.align(&x, &mut y);
            let (want, want_y) = align_naive(&fm, &x);
            close(&pose.to_array(), &want.map(|v| v as f32), 2e-5, "pose");
            close(
                &y,
                &want_y.iter().map(|v| *v as f32).collect::<Vec<_>>(),
                2e-6,
                "y",
            );
            // the template is centred at 0.5 and the mean is the centred template: pose ~ the similarity
            assert!((pose.roll - roll).abs() < 0.02, "{} vs {roll}", pose.roll);
            assert!((pose.log_scale - scale.ln()).abs() < 0.02);
        }
    }

    #[test]
    fn a_frame_decodes_to_itself_and_the_identity_is_the_same_for_every_frame_of_a_face() {
        let fm = FaceModel::random(20, 2);
        let r = frame(10, 1.0, 0.1, [0.0, 0.0]);
        let reference = fm.pose(&r);
        for x0 in [r, frame(11, 0.9, -0.3, [0.03, 0.01])] {
            let mut id = [0.0; FRAME];
            fm.identity(&x0, &mut id);
            let mut s = vec![0.0; fm.width()];
            fm.encode(&x0, &reference, &mut s);
            let mut back = [0.0; FRAME];
            fm.decode(&s, &reference, &id, &mut back);
            close(&back, &x0, 2e-6, "frame 0 decodes to itself");
            // the identity has no component along the modes: its coefficients are 0
            let mut a = vec![0.0; fm.modes()];
            fm.coefficients(&id, &mut a);
            close(&a, &vec![0.0; fm.modes()], 1e-6, "B^T (I - m) = 0");
        }
    }

    #[test]
    fn encode_of_decode_gives_the_state_back() {
        let fm = FaceModel::random(16, 3);
        let x0 = frame(20, 1.1, 0.2, [0.02, -0.03]);
        let reference = fm.pose(&frame(21, 1.0, 0.0, [0.0, 0.0]));
        let mut id = [0.0; FRAME];
        fm.identity(&x0, &mut id);
        let mut rng = SplitMix64::new(4);
        for _ in 0..50 {
            let s: Vec<f32> = (0..fm.width())
                .map(|j| {
                    let h = fm.bound_hi()[j];
                    rng.uniform(-h, h)
                })
                .collect();
            let mut x = [0.0; FRAME];
            fm.decode(&s, &reference, &id, &mut x);
            let mut back = vec![0.0; fm.width()];
            fm.encode(&x, &reference, &mut back);
            close(&back, &s, 3e-6, "encode(decode(s))");
        }
    }

    #[test]
    fn decode_matches_the_formula_with_trigonometry_in_f64() {
        let fm = FaceModel::random(5, 5);
        let x0 = frame(30, 1.0, 0.0, [0.0, 0.0]);
        let mut id = [0.0; FRAME];
        fm.identity(&x0, &mut id);
        let reference = Pose {
            centre: Vec2::new(0.48, 0.52),
            log_scale: 0.1,
            roll: 3.0,
        };
        let s = [0.01, -0.02, 0.05, 0.3, 0.02, -0.01, 0.005, 0.0, 0.01];
        let mut x = [0.0; FRAME];
        fm.decode(&s, &reference, &id, &mut x);
        let (k, t) = ((0.1f64 + 0.05).exp(), 3.0f64 + 0.3);
        let want: Vec<f32> = (0..N_POINTS)
            .flat_map(|i| {
                let yx = id[2 * i] as f64
                    + (0..5)
                        .map(|j| fm.basis[2 * i * 5 + j] as f64 * s[4 + j] as f64)
                        .sum::<f64>();
                let yy = id[2 * i + 1] as f64
                    + (0..5)
                        .map(|j| fm.basis[(2 * i + 1) * 5 + j] as f64 * s[4 + j] as f64)
                        .sum::<f64>();
                [
                    (0.48 + 0.01 + k * (t.cos() * yx - t.sin() * yy)) as f32,
                    (0.52 - 0.02 + k * (t.sin() * yx + t.cos() * yy)) as f32,
                ]
            })
            .collect();
        close(&x, &want, 2e-6, "decode");
    }

    #[test]
    fn bounds_are_the_identity_inside_continuous_at_the_knees_and_saturate() {
        let (lo, hi, w) = (-1.0f32, 2.0f32, 0.5f32);
        for v in [-1.0f32, -0.3, 0.0, 1.9, 2.0] {
            assert_eq!(bound_value(v, lo, hi, w), (v, false));
        }
        for (a, b) in [(2.0f32, 2.0 + 1e-4), (-1.0, -1.0 - 1e-4)] {
            let (fa, fb) = (bound_value(a, lo, hi, w).0, bound_value(b, lo, hi, w).0);
            assert!((fb - fa - (b - a)).abs() < 1e-6, "slope 1 at the knee");
        }
        assert!(bound_value(2.0 + 1e-3, lo, hi, w).1);
        let far = bound_value(1e6, lo, hi, w).0;
        assert!(far <= hi + w && far > hi + w - 1e-6);
        let far = bound_value(-1e6, lo, hi, w).0;
        assert!(far >= lo - w && far < lo - w + 1e-6);
        // naive formula
        for v in [2.3f32, 5.0, -1.7, -40.0] {
            let want = if v > hi {
                hi as f64 + w as f64 * ((v as f64 - hi as f64) / w as f64).tanh()
            } else {
                lo as f64 - w as f64 * ((lo as f64 - v as f64) / w as f64).tanh()
            };
            assert!((bound_value(v, lo, hi, w).0 as f64 - want).abs() < 1e-6);
        }
        let fm = FaceModel::random(3, 6);
        let mut inside = vec![0.1, -0.1, 0.2, 0.0, 0.01, 0.0, -0.01];
        let copy = inside.clone();
        assert!(!fm.bound(&mut inside));
        assert_eq!(inside, copy);
        let mut out = copy.clone();
        out[5] = 10.0;
        assert!(fm.bound(&mut out));
        assert!(out[5] <= fm.bound_hi()[5] + fm.bound_margin()[5]);
        assert_eq!(out[..5], copy[..5]);
        // about a start offset: the pose knees move with the row's start, the mode knees do not
        let start = [0.3f32, -0.2, 0.35, 0.45];
        let mut s: Vec<f32> = start.iter().chain(&[0.0; 3]).copied().collect();
        assert!(
            !fm.bound_about(&mut s, &start),
            "the start itself is inside"
        );
        s[0] += 0.2; // a change of 0.2 < 0.25
        assert!(!fm.bound_about(&mut s, &start));
        s[0] += 0.1; // 0.3 > 0.25 from the start
        assert!(fm.bound_about(&mut s, &start));
        assert!(s[0] < start[0] + fm.bound_hi()[0] + fm.bound_margin()[0]);
        let mut plain = s.clone();
        plain[0] = start[0] + 0.2;
        assert!(
            fm.bound(&mut plain),
            "without the start 0.5 is outside the knee 0.25"
        );
    }

    #[test]
    fn wrap_angle_maps_into_the_half_open_interval() {
        use std::f32::consts::PI;
        assert_eq!(wrap_angle(0.25), 0.25);
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-6);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-6);
        assert!((wrap_angle(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-6);
        assert!((wrap_angle(100.0) - (100.0f64).sin().atan2((100.0f64).cos()) as f32).abs() < 1e-5);
    }

    #[test]
    fn the_random_model_is_valid_and_bad_models_are_named_errors() {
        let fm = FaceModel::random(8, 7);
        let mut set = TensorSet::new();
        fm.insert_tensors(&mut set);
        let get = |s: &TensorSet, n: &str| s[n].1.clone();
        let build = |s: &TensorSet| {
            FaceModel::new(
                &get(s, "face.mean"),
                &get(s, "face.basis"),
                &get(s, "face.lambda"),
                &get(s, "bound.lo"),
                &get(s, "bound.hi"),
                &get(s, "bound.margin"),
            )
        };
        assert_eq!(build(&set).unwrap(), fm);
        let with = |name: &str, f: &dyn Fn(&mut Vec<f32>)| {
            let mut s = set.clone();
            f(&mut s.get_mut(name).unwrap().1);
            build(&s).unwrap_err()
        };
        assert!(matches!(
            with("face.basis", &|b| b[3] += 0.01),
            Error::BasisNotOrthonormal { .. }
        ));
        assert!(matches!(
            with("face.mean", &|m| m[0] += 0.01),
            Error::BadMeanShape { .. }
        ));
        assert!(matches!(
            with("face.mean", &|m| m.fill(0.0)),
            Error::BadMeanShape { .. }
        ));
        assert!(matches!(
            with("face.lambda", &|l| l[2] = 0.0),
            Error::BadModeVariance { index: 2, .. }
        ));
        assert!(matches!(
            with("bound.lo", &|l| l[5] = 1.0),
            Error::BadBoundKnees { index: 5, .. }
        ));
        assert!(matches!(
            with("bound.margin", &|m| m[0] = -1.0),
            Error::BadBoundMargin { index: 0, .. }
        ));
        assert!(matches!(
            with("bound.hi", &|m| m[1] = f32::NAN),
            Error::NonFinite { .. }
        ));
        assert!(matches!(
            with("bound.hi", &|m| {
                m.pop();
            }),
            Error::WrongShape { .. }
        ));
        // the basis is orthogonal to the similarity directions, so modes never move the pose
        let t = fm.mode(0);
        let sum = t.iter().fold(Vec2::ZERO, |a, p| a + *p);
        let (p, q) = t.iter().zip(fm.mean()).fold((0.0, 0.0), |a, (b, m)| {
            (a.0 + b.dot(*m), a.1 + m.perp_dot(*b))
        });
        assert!(sum.length() < 1e-5 && f32::abs(p) < 1e-5 && f32::abs(q) < 1e-5);
        let _ = frame_of(&template_face());
    }
}
