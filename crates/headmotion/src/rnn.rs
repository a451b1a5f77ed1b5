//! SUHMo-RNN (SPEC 4.1), port of `training.models.SuhmoRNN`.
//!
//! ```text
//! init:  [h_0 | c_0] = fc2(ReLU(fc1(X_0)))              (rows, 2D) -> (rows, 2H)
//!        pool_0 = max(h_0[row], h_0[partner])
//! step:  (h', c') = LSTMCell([X_t, pool_t], (h_t, c_t))  (rows, 2D + H) -> (rows, H)
//!        pool' = max(h'[row], h'[partner])
//!        y = LeakyReLU_0.01(LN1(fc1([h', X_t])))         (rows, H + 2D) -> (rows, M)
//!        y = LeakyReLU_0.01(LN2(fc2(y)))                 (rows, M) -> (rows, M)
//!        out = fc3(y)                                    (rows, M) -> (rows, D): velocity or delta
//! ```
//! `D` is the state width (SPEC 9.1): 136 landmark coordinates, or `4 + K` for the semantic state; the
//! start token is `X_0 = [S, V]` (`2D`), a step token `X_t = [S, V, z]` (`2D + L`, `z` the latent of
//! SPEC 9.7, `L = 0` without one).
//! The LSTM gates come from one linear over `[X_t, pool_t, h_t]` with `[W_ih | W_hh]` (see
//! [`lstm`](crate::kernels::lstm)).

use crate::alloc::try_zeroed;
use crate::config::RnnConfig;
use crate::error::Error;
use crate::kernels::activations::{leaky_relu, pair_max, relu};
use crate::kernels::linear::{linear, PackedLinear};
use crate::kernels::lstm::{fuse_weights, lstm_pointwise};
use crate::kernels::norm::{layer_norm, EPS};
use crate::layers::{lin, ln, row_blocks, Tap};
use crate::tensors::TensorSet;

/// LeakyReLU slope of the deep-output MLP.
pub const SLOPE: f32 = 0.01;

/// Validated, packed weights of `training.models.SuhmoRNN`.
#[derive(Clone, Debug)]
pub struct RnnWeights {
    /// Sizes.
    pub config: RnnConfig,
    init_fc1: PackedLinear,
    init_fc2: PackedLinear,
    lstm: PackedLinear,
    out_fc1: PackedLinear,
    ln1: (Vec<f32>, Vec<f32>),
    out_fc2: PackedLinear,
    ln2: (Vec<f32>, Vec<f32>),
    out_fc3: PackedLinear,
}

impl RnnWeights {
    /// Every packed layer, mutably (for [`crate::Model::with_storage`]).
    pub(crate) fn layers_mut(&mut self) -> Vec<&mut PackedLinear> {
        vec![
            &mut self.init_fc1,
            &mut self.init_fc2,
            &mut self.lstm,
            &mut self.out_fc1,
            &mut self.out_fc2,
            &mut self.out_fc3,
        ]
    }

    /// Every packed layer.
    /// The kernel path of the layers (all share it: [`crate::Model::with_kernel_path`]).
    pub(crate) fn path(&self) -> crate::kernels::cpu::KernelPath {
        self.lstm.path()
    }

    pub(crate) fn layers(&self) -> Vec<&PackedLinear> {
        vec![
            &self.init_fc1,
            &self.init_fc2,
            &self.lstm,
            &self.out_fc1,
            &self.out_fc2,
            &self.out_fc3,
        ]
    }

    /// Bytes of the LayerNorm parameters (always f32).
    pub(crate) fn norm_bytes(&self) -> usize {
        4 * (self.ln1.0.len() + self.ln1.1.len() + self.ln2.0.len() + self.ln2.1.len())
    }

    /// Packs tensors already validated against `config.tensor_shapes()`.
    pub(crate) fn from_tensors(config: RnnConfig, t: &TensorSet) -> Self {
        let h = config.hidden;
        let token = 2 * config.state.width() + config.latent.channels;
        let (w, b) = fuse_weights(
            &t["lstm.weight_ih"].1,
            &t["lstm.weight_hh"].1,
            &t["lstm.bias_ih"].1,
            &t["lstm.bias_hh"].1,
            h,
            token + h,
        );
        RnnWeights {
            config,
            init_fc1: lin(t, "init.fc1"),
            init_fc2: lin(t, "init.fc2"),
            lstm: PackedLinear::pack(&w, &b, 4 * h, token + 2 * h),
            out_fc1: lin(t, "out.fc1"),
            ln1: ln(t, "out.ln1"),
            out_fc2: lin(t, "out.fc2"),
            ln2: ln(t, "out.ln2"),
            out_fc3: lin(t, "out.fc3"),
        }
    }
}

pub use crate::layers::BLOCK_ROWS;

/// Per-block activations of an RNN step (and of the init MLP).
#[derive(Clone, Debug)]
struct Scratch {
    lstm_in: Vec<f32>,
    gates: Vec<f32>,
    mlp_in: Vec<f32>,
    m1: Vec<f32>,
    m2: Vec<f32>,
    init_a: Vec<f32>,
    init_b: Vec<f32>,
}

impl Scratch {
    /// Scratch for blocks of `n` rows.
    fn new(w: &RnnWeights, n: usize) -> Result<Scratch, Error> {
        let (h, m) = (w.config.hidden, w.config.mlp);
        let token = 2 * w.config.state.width() + w.config.latent.channels;
        Ok(Scratch {
            lstm_in: try_zeroed(n * (token + 2 * h))?,
            gates: try_zeroed(n * 4 * h)?,
            mlp_in: try_zeroed(n * (h + token))?,
            m1: try_zeroed(n * m)?,
            m2: try_zeroed(n * m)?,
            init_a: try_zeroed(n * 2 * h)?,
            init_b: try_zeroed(n * 2 * h)?,
        })
    }
}

/// Preallocated recurrent state and scratch for `rows` rows (scratch for one block of at most
/// [`BLOCK_ROWS`] rows).
#[derive(Clone, Debug)]
pub struct RnnState {
    rows: usize,
    block: usize,
    h: Vec<f32>,
    c: Vec<f32>,
    pool: Vec<f32>,
    scratch: Scratch,
}

impl RnnState {
    /// Allocates everything for `rows` rows, stepped in blocks of [`BLOCK_ROWS`].
    pub fn new(w: &RnnWeights, rows: usize) -> Result<Self, Error> {
        Self::with_block(w, rows, BLOCK_ROWS)
    }

    /// Allocates everything for `rows` rows, stepped in blocks of `block` rows (rounded up to whole
    /// pairs; at least one pair). Any block size gives the same bits.
    pub fn with_block(w: &RnnWeights, rows: usize, block: usize) -> Result<Self, Error> {
        let h = w.config.hidden;
        let block = block.max(2).next_multiple_of(2);
        Ok(RnnState {
            rows,
            block,
            h: try_zeroed(rows * h)?,
            c: try_zeroed(rows * h)?,
            pool: try_zeroed(rows * h)?,
            scratch: Scratch::new(w, rows.min(block))?,
        })
    }

    /// Rows per block of [`RnnState::step`].
    pub fn block_rows(&self) -> usize {
        self.block
    }

    /// Initial state of rows `row0 .. row0 + n` (whole pairs) from their first tokens `x0 (n, 2D)`.
    pub fn init(&mut self, w: &RnnWeights, x0: &[f32], row0: usize, n: usize, tap: &mut Tap<'_>) {
        let hh = w.config.hidden;
        let tw = 2 * w.config.state.width();
        for (r0, nb) in row_blocks(n, self.block) {
            let a = &mut self.scratch.init_a[..nb * 2 * hh];
            linear(&x0[r0 * tw..(r0 + nb) * tw], nb, &w.init_fc1, a);
            relu(a);
            let b = &mut self.scratch.init_b[..nb * 2 * hh];
            linear(a, nb, &w.init_fc2, b);
            for r in 0..nb {
                let (src, g) = (&b[r * 2 * hh..(r + 1) * 2 * hh], row0 + r0 + r);
                self.h[g * hh..(g + 1) * hh].copy_from_slice(&src[..hh]);
                self.c[g * hh..(g + 1) * hh].copy_from_slice(&src[hh..]);
            }
        }
        let range = row0 * hh..(row0 + n) * hh;
        pair_max(
            &self.h[range.clone()],
            n,
            hh,
            w.config.pair_mixing,
            &mut self.pool[range.clone()],
        );
        if let Some(t) = tap {
            t("h0", &self.h[range.clone()]);
            t("c0", &self.c[range.clone()]);
            t("pool0", &self.pool[range]);
        }
    }

    /// One step over all rows: input tokens `x (rows, 2D + L)`, writes the head output `out (rows, D)`.
    /// Rows go through the network in blocks of [`RnnState::block_rows`] (all rows at once when a tap
    /// listens, so it sees whole-batch stages: scratch for every row is allocated for that step).
    pub fn step(&mut self, w: &RnnWeights, x: &[f32], out: &mut [f32], tap: &mut Tap<'_>) {
        let rows = self.rows;
        let d = w.config.state.width();
        let token = 2 * d + w.config.latent.channels;
        if let Some(t) = tap {
            t("pool", &self.pool);
            if rows <= self.block {
                return self.step_block(w, x, out, 0, rows, tap);
            }
            let whole = Scratch::new(w, rows).expect("scratch for a tapped step");
            let block = std::mem::replace(&mut self.scratch, whole);
            self.step_block(w, x, out, 0, rows, tap);
            self.scratch = block;
            return;
        }
        for (r0, nb) in row_blocks(rows, self.block) {
            self.step_block(
                w,
                &x[r0 * token..(r0 + nb) * token],
                &mut out[r0 * d..(r0 + nb) * d],
                r0,
                nb,
                &mut None,
            );
        }
    }

    /// Rows `r0 .. r0 + n` (whole pairs, `n <= block`): tokens `x (n, 2D + L)`, head output `out (n, D)`.
    fn step_block(
        &mut self,
        w: &RnnWeights,
        x: &[f32],
        out: &mut [f32],
        r0: usize,
        n: usize,
        tap: &mut Tap<'_>,
    ) {
        let (hh, m) = (w.config.hidden, w.config.mlp);
        let d = w.config.state.width();
        let token = 2 * d + w.config.latent.channels;
        let li = token + 2 * hh;
        let rs = r0 * hh..(r0 + n) * hh;
        let (h, c, pool) = (
            &mut self.h[rs.clone()],
            &mut self.c[rs.clone()],
            &mut self.pool[rs],
        );
        let sc = &mut self.scratch;
        let lstm_in = &mut sc.lstm_in[..n * li];
        for r in 0..n {
            let dst = &mut lstm_in[r * li..(r + 1) * li];
            dst[..token].copy_from_slice(&x[r * token..(r + 1) * token]);
            dst[token..token + hh].copy_from_slice(&pool[r * hh..(r + 1) * hh]);
            dst[token + hh..].copy_from_slice(&h[r * hh..(r + 1) * hh]);
        }
        let gates = &mut sc.gates[..n * 4 * hh];
        linear(lstm_in, n, &w.lstm, gates);
        lstm_pointwise(gates, n, hh, c, h, w.lstm.path());
        pair_max(h, n, hh, w.config.pair_mixing, pool);
        let mi = hh + token;
        let mlp_in = &mut sc.mlp_in[..n * mi];
        for r in 0..n {
            let dst = &mut mlp_in[r * mi..(r + 1) * mi];
            dst[..hh].copy_from_slice(&h[r * hh..(r + 1) * hh]);
            dst[hh..].copy_from_slice(&x[r * token..(r + 1) * token]);
        }
        let (m1, m2) = (&mut sc.m1[..n * m], &mut sc.m2[..n * m]);
        linear(mlp_in, n, &w.out_fc1, m1);
        if let Some(t) = tap {
            t("h", h);
            t("c", c);
            t("out_fc1", m1);
        }
        layer_norm(m1, None, n, m, &w.ln1.0, &w.ln1.1, EPS, w.out_fc1.path());
        if let Some(t) = tap {
            t("out_ln1", m1);
        }
        leaky_relu(m1, SLOPE);
        linear(m1, n, &w.out_fc2, m2);
        if let Some(t) = tap {
            t("out_fc2", m2);
        }
        layer_norm(m2, None, n, m, &w.ln2.0, &w.ln2.1, EPS, w.out_fc1.path());
        if let Some(t) = tap {
            t("out_ln2", m2);
        }
        leaky_relu(m2, SLOPE);
        linear(m2, n, &w.out_fc3, &mut out[..n * d]);
        if let Some(t) = tap {
            t("head", &out[..n * d]);
        }
    }
}
