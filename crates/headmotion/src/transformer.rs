//! SUHMo-Transformer (SPEC 4.2), port of `training.models.SuhmoTransformer`, stepped one token at a
//! time with a KV cache.
//!
//! ```text
//! x = embed(X_t)                                          (rows, 2D) -> (rows, E), no positional encoding
//! per block l (post-LN):
//!   x = ln1(x + self_attn(x))                   q, k, v from the row's own tokens t-W+1 ..= t
//!   x = ln2(x + cross_attn(x, x_partner))       q from the row, k, v from the partner's ln1 output
//!   x = ln3(x + ff2(LeakyReLU_0.2(ff1(x))))     (rows, E) -> (rows, F) -> (rows, E)
//! out = fc2(LeakyReLU_0.2(ln(fc1(x))))          (rows, E) -> (rows, M) -> (rows, D)
//! ```
//! `D` is the state width (SPEC 9.1): 136 landmark coordinates, or `4 + K` for the semantic state.
//! Per row and block the cache holds the self-attention keys/values of the row's last `W` block inputs and
//! the cross-attention keys/values computed from its last `W` ln1 outputs (which the partner reads). Every
//! sub-layer is causal and windowed and there is no positional encoding, so stepping with the cache gives
//! the same numbers as recomputing the whole sequence with a banded causal mask (tested against
//! [`full_recompute`]), and a frame costs the same at frame 100 and at frame 10,000.

use crate::alloc::try_zeroed;
use crate::config::TransformerConfig;
use crate::error::Error;
use crate::kernels::activations::leaky_relu;
use crate::kernels::attention::{
    attend_blocked, attend_blocked_i8, attend_cached, attention_naive,
};
use crate::kernels::kv_cache::{blocked_cap, blocked_supported, i8_pair, Ahead, Cache, KvStorage};
use crate::kernels::linear::{linear, linear_naive, KernelPath, PackedLinear};
use crate::kernels::norm::{layer_norm, layer_norm_naive, EPS};
use crate::layers::{lin, ln, row_blocks, Tap};
use crate::tensors::TensorSet;

/// LeakyReLU slope of the feed-forward and head.
pub const SLOPE: f32 = 0.2;

/// One attention module: fused `[q; k; v]` projection `(3E, E)` and the output projection.
#[derive(Clone, Debug)]
struct Attn {
    qkv: PackedLinear,
    out: PackedLinear,
}

#[derive(Clone, Debug)]
struct Block {
    self_attn: Attn,
    cross_attn: Attn,
    ln1: (Vec<f32>, Vec<f32>),
    ln2: (Vec<f32>, Vec<f32>),
    ln3: (Vec<f32>, Vec<f32>),
    ff1: PackedLinear,
    ff2: PackedLinear,
}

/// Validated, packed weights of `training.models.SuhmoTransformer`.
#[derive(Clone, Debug)]
pub struct TransformerWeights {
    /// Sizes.
    pub config: TransformerConfig,
    embed: PackedLinear,
    blocks: Vec<Block>,
    head_fc1: PackedLinear,
    head_ln: (Vec<f32>, Vec<f32>),
    head_fc2: PackedLinear,
}

fn attn(t: &TensorSet, p: &str, e: usize) -> Attn {
    let mut w = Vec::with_capacity(3 * e * e);
    let mut b = Vec::with_capacity(3 * e);
    for k in ["q", "k", "v"] {
        w.extend_from_slice(&t[&format!("{p}.{k}.weight")].1);
        b.extend_from_slice(&t[&format!("{p}.{k}.bias")].1);
    }
    Attn {
        qkv: PackedLinear::pack(&w, &b, 3 * e, e),
        out: lin(t, &format!("{p}.out")),
    }
}

impl TransformerWeights {
    /// Every packed layer, mutably (for [`crate::Model::with_storage`]).
    pub(crate) fn layers_mut(&mut self) -> Vec<&mut PackedLinear> {
        let mut v = vec![&mut self.embed, &mut self.head_fc1, &mut self.head_fc2];
        for b in &mut self.blocks {
            v.extend([
                &mut b.self_attn.qkv,
                &mut b.self_attn.out,
                &mut b.cross_attn.qkv,
                &mut b.cross_attn.out,
                &mut b.ff1,
                &mut b.ff2,
            ]);
        }
        v
    }

    /// Every packed layer.
    /// The kernel path of the layers (all share it: [`crate::Model::with_kernel_path`]).
    pub(crate) fn path(&self) -> crate::kernels::cpu::KernelPath {
        self.embed.path()
    }

    pub(crate) fn layers(&self) -> Vec<&PackedLinear> {
        let mut v = vec![&self.embed, &self.head_fc1, &self.head_fc2];
        for b in &self.blocks {
            v.extend([
                &b.self_attn.qkv,
                &b.self_attn.out,
                &b.cross_attn.qkv,
                &b.cross_attn.out,
                &b.ff1,
                &b.ff2,
            ]);
        }
        v
    }

    /// Bytes of the LayerNorm parameters (always f32).
    pub(crate) fn norm_bytes(&self) -> usize {
        let ln = |l: &(Vec<f32>, Vec<f32>)| 4 * (l.0.len() + l.1.len());
        ln(&self.head_ln)
            + self
                .blocks
                .iter()
                .map(|b| ln(&b.ln1) + ln(&b.ln2) + ln(&b.ln3))
                .sum::<usize>()
    }

    /// Packs tensors already validated against `config.tensor_shapes()`.
    pub(crate) fn from_tensors(config: TransformerConfig, t: &TensorSet) -> Self {
        let e = config.embed;
        let blocks = (0..config.layers)
            .map(|l| Block {
                self_attn: attn(t, &format!("blocks.{l}.self_attn"), e),
                cross_attn: attn(t, &format!("blocks.{l}.cross_attn"), e),
                ln1: ln(t, &format!("blocks.{l}.ln1")),
                ln2: ln(t, &format!("blocks.{l}.ln2")),
                ln3: ln(t, &format!("blocks.{l}.ln3")),
                ff1: lin(t, &format!("blocks.{l}.ff1")),
                ff2: lin(t, &format!("blocks.{l}.ff2")),
            })
            .collect();
        TransformerWeights {
            config,
            embed: lin(t, "embed"),
            blocks,
            head_fc1: lin(t, "head.fc1"),
            head_ln: ln(t, "head.ln"),
            head_fc2: lin(t, "head.fc2"),
        }
    }
}

/// Rows that one block of [`TransformerState::step`] carries through the whole network (whole pairs:
/// cross attention reads the partner's cache of the same step): [`crate::rnn::BLOCK_ROWS`], for the
/// same reason.
pub const BLOCK_ROWS: usize = crate::layers::BLOCK_ROWS;

/// Per-block activations of a Transformer step.
#[derive(Clone, Debug, Default)]
struct Scratch {
    x: Vec<f32>,
    qkv: Vec<f32>,
    att: Vec<f32>,
    tmp: Vec<f32>,
    ff: Vec<f32>,
    head: Vec<f32>,
}

impl Scratch {
    fn new(c: &TransformerConfig, n: usize) -> Result<Scratch, Error> {
        let e = c.embed;
        Ok(Scratch {
            x: try_zeroed(n * e)?,
            qkv: try_zeroed(n * 3 * e)?,
            att: try_zeroed(n * e)?,
            tmp: try_zeroed(n * e)?,
            ff: try_zeroed(n * c.ff)?,
            head: try_zeroed(n * c.head_hidden)?,
        })
    }
}

/// Preallocated KV caches and scratch for `rows` rows.
#[derive(Clone, Debug)]
pub struct TransformerState {
    rows: usize,
    /// Rows per block of a step.
    block: usize,
    /// Tokens seen per row (the position of the next token).
    len: Vec<u64>,
    /// Keys blocked for the AVX-512 / AVX2 kernel ([`blocked_supported`]), else slot-major.
    blocked: bool,
    /// The kernel path every kernel of a step runs (the weights' path, resolved when the state was
    /// built: it also fixed the cache layout).
    path: KernelPath,
    /// Slots of one row's window: the context `W`, rounded up to whole key blocks when `blocked`.
    cap: usize,
    /// `(L, rows, cap, E)` each (keys blocked within a window when `blocked`).
    self_k: Cache,
    self_v: Cache,
    cross_k: Cache,
    cross_v: Cache,
    /// Activations of one block.
    scratch: Scratch,
    scores: Vec<f32>,
    /// `2 W E` scratch a slot-major f16 or i8 window is widened into (empty otherwise).
    widen: Vec<f32>,
}

impl TransformerState {
    /// Allocates caches and scratch for `rows` rows (`OutOfMemory` if the context is too long for them),
    /// f32 caches.
    pub fn new(w: &TransformerWeights, rows: usize) -> Result<Self, Error> {
        Self::with_storage(w, rows, KvStorage::F32)
    }

    /// As [`TransformerState::new`] with the KV cache held as `storage`.
    pub fn with_storage(
        w: &TransformerWeights,
        rows: usize,
        storage: KvStorage,
    ) -> Result<Self, Error> {
        Self::with_options(w, rows, storage, BLOCK_ROWS)
    }

    /// As [`TransformerState::with_storage`], stepped in blocks of `block` rows (rounded up to whole
    /// pairs); any block gives the same bits.
    pub fn with_options(
        w: &TransformerWeights,
        rows: usize,
        storage: KvStorage,
        block: usize,
    ) -> Result<Self, Error> {
        let block_rows = block.max(2).next_multiple_of(2);
        let c = &w.config;
        let path = w.embed.path().resolve();
        let blocked = blocked_supported(c.embed, c.heads, path);
        let cap = if blocked {
            blocked_cap(c.context)
        } else {
            c.context
        };
        // a cache holds `rows * layers` windows of `cap` slots: name the context when it does not fit
        let too_large = || Error::ContextTooLarge {
            context: c.context,
            rows,
            bytes: rows
                .saturating_mul(c.layers)
                .saturating_mul(storage.window_bytes(cap, c.embed, c.heads)),
        };
        let windows = rows.checked_mul(c.layers).ok_or_else(too_large)?;
        let cache = || Cache::new(windows, cap, c.embed, c.heads, storage).map_err(|_| too_large());
        let block = rows.min(block_rows);
        Ok(TransformerState {
            rows,
            block: block_rows,
            len: vec![0; rows],
            blocked,
            path,
            cap,
            self_k: cache()?,
            self_v: cache()?,
            cross_k: cache()?,
            cross_v: cache()?,
            scratch: Scratch::new(c, block)?,
            scores: try_zeroed(c.heads * cap)?,
            widen: match (storage, blocked) {
                (KvStorage::F16 | KvStorage::I8, false) => try_zeroed(2 * cap * c.embed)?,
                _ => Vec::new(),
            },
        })
    }

    /// How the KV cache holds its values.
    pub fn kv_storage(&self) -> KvStorage {
        match self.self_k {
            Cache::F32(_) => KvStorage::F32,
            Cache::F16(_) => KvStorage::F16,
            Cache::I8 { .. } => KvStorage::I8,
        }
    }

    /// Empties the caches of rows `row0 .. row0 + n` (a new stream starts at position 0).
    pub fn reset(&mut self, row0: usize, n: usize) {
        self.len[row0..row0 + n].fill(0);
    }

    /// Tokens seen by `row` so far.
    pub fn position(&self, row: usize) -> u64 {
        self.len[row]
    }

    /// The key and value caches of self (`cross` false) or cross attention.
    fn kv(&self, cross: bool) -> (&Cache, &Cache) {
        if cross {
            (&self.cross_k, &self.cross_v)
        } else {
            (&self.self_k, &self.self_v)
        }
    }

    /// Pushes the k, v parts of `qkv` (rows `r0 .. r0 + n`, block-local) into cache `cross` of layer `l`.
    fn push(
        &mut self,
        qkv: &[f32],
        l: usize,
        cfg: &TransformerConfig,
        cross: bool,
        r0: usize,
        n: usize,
    ) {
        let (e, w, cap, heads) = (cfg.embed, cfg.context, self.cap, cfg.heads);
        for i in 0..n {
            let r = r0 + i;
            let slot = (self.len[r] % w as u64) as usize;
            let win = l * self.rows + r;
            let src = &qkv[i * 3 * e..(i + 1) * 3 * e];
            let (kc, vc) = if cross {
                (&mut self.cross_k, &mut self.cross_v)
            } else {
                (&mut self.self_k, &mut self.self_v)
            };
            if self.blocked {
                kc.put_blocked(win, cap, slot, heads, &src[e..2 * e], self.path);
            } else {
                kc.put(win, cap, slot, heads, &src[e..2 * e], self.path);
            }
            vc.put(win, cap, slot, heads, &src[2 * e..], self.path);
        }
    }

    /// Pushes the k, v parts of `qkv` (rows `r0 .. r0 + n`, block-local) into cache `cross` of layer `l`,
    /// a pair at a time, and attends each row's query over the window of row `source(r)` (the partner's
    /// for cross attention: whole pairs share a block).
    #[allow(clippy::too_many_arguments)]
    fn attend(
        &mut self,
        qkv: &[f32],
        att: &mut [f32],
        l: usize,
        cfg: &TransformerConfig,
        cross: bool,
        r0: usize,
        n_rows: usize,
    ) {
        let (e, w, cap) = (cfg.embed, cfg.context, self.cap);
        // scratch out of `self` while the caches are borrowed (moves, no allocation)
        let (mut scores, mut widen) = (
            std::mem::take(&mut self.scores),
            std::mem::take(&mut self.widen),
        );
        for i in 0..n_rows {
            let r = r0 + i;
            if i % 2 == 0 {
                // a pair's new keys and values enter the cache just before the pair attends (cross
                // attention reads the partner's): their windows were prefetched a pair ahead, so the
                // writes find their lines in cache
                let m = (n_rows - i).min(2);
                self.push(&qkv[i * 3 * e..(i + m) * 3 * e], l, cfg, cross, r, m);
            }
            // the row whose cache row r reads: the partner's for cross attention
            let source = |r: usize| if cross && cfg.pair_mixing { r ^ 1 } else { r };
            let src = source(r);
            let (kc, vc) = self.kv(cross);
            // the window of the row a pair ahead (a few KB, cold in a large crowd) is fetched while this
            // one is computed: a crowd step otherwise waits on DRAM latency, not bandwidth. The blocked
            // kernel spreads those prefetches over its loops; else they go out here.
            let next = (r + 2 < self.rows).then(|| l * self.rows + source(r + 2));
            let ahead = match next {
                Some(nw) if self.blocked => kc.ahead(vc, nw, cap, e, cfg.heads),
                Some(nw) => {
                    kc.prefetch(nw, cap, e, cfg.heads);
                    vc.prefetch(nw, cap, e, cfg.heads);
                    Ahead::NONE
                }
                None => Ahead::NONE,
            };
            let n = (self.len[src] + 1).min(w as u64) as usize;
            let newest = (self.len[src] % w as u64) as usize;
            let wi = l * self.rows + src;
            let win = wi * cap * e..(wi + 1) * cap * e;
            let q = &qkv[i * 3 * e..i * 3 * e + e];
            let out = &mut att[i * e..(i + 1) * e];
            let h = cfg.heads;
            if !self.blocked {
                // f16 and i8 windows widened to f32 first (`widen` is empty for f32 caches)
                let half = widen.len() / 2;
                let (wk, wv) = widen.split_at_mut(half);
                let (k, v) = (
                    kc.window_f32(wi, cap, e, h, wk, self.path),
                    vc.window_f32(wi, cap, e, h, wv, self.path),
                );
                attend_cached(q, k, v, w, n, newest, h, out, &mut scores, self.path);
                continue;
            }
            let sc = &mut scores;
            match (kc, vc) {
                (Cache::F32(k), Cache::F32(v)) => {
                    let (k, v) = (&k[win.clone()], &v[win]);
                    attend_blocked(q, k, v, cap, n, h, out, sc, ahead, self.path)
                }
                (Cache::F16(k), Cache::F16(v)) => {
                    let (k, v) = (&k[win.clone()], &v[win]);
                    attend_blocked(q, k, v, cap, n, h, out, sc, ahead, self.path)
                }
                (kc, vc) => {
                    let (k, ks, v, vs) =
                        i8_pair(kc, vc).expect("the four caches share one storage");
                    let sw = wi * h * cap..(wi + 1) * h * cap;
                    let (k, ks, v, vs) = (&k[win.clone()], &ks[sw.clone()], &v[win], &vs[sw]);
                    attend_blocked_i8(q, k, ks, v, vs, cap, n, h, out, sc, ahead, self.path)
                }
            }
        }
        (self.scores, self.widen) = (scores, widen);
    }

    /// One token per row: input tokens `x (rows, 2D + L)` (`L` latent channels, SPEC 9.7), writes the
    /// head output `out (rows, D)`. Rows go through the network in blocks of [`BLOCK_ROWS`] whole pairs
    /// (all rows at once when a tap listens), so a block's activations stay in cache; every row's bits
    /// are the same either way.
    pub fn step(&mut self, w: &TransformerWeights, x: &[f32], out: &mut [f32], tap: &mut Tap<'_>) {
        let cfg = w.config;
        let (rows, d) = (self.rows, cfg.state.width());
        let tw = x.len() / rows.max(1);
        if tap.is_some() {
            // a tap sees whole-batch stages: every row in one block, with scratch for it
            if rows <= self.block {
                self.step_block(w, x, out, 0, rows, tap);
            } else {
                let whole = Scratch::new(&cfg, rows).expect("scratch for a tapped step");
                let block = std::mem::replace(&mut self.scratch, whole);
                self.step_block(w, x, out, 0, rows, tap);
                self.scratch = block;
            }
        } else {
            for (r0, nb) in row_blocks(rows, self.block) {
                self.step_block(
                    w,
                    &x[r0 * tw..(r0 + nb) * tw],
                    &mut out[r0 * d..(r0 + nb) * d],
                    r0,
                    nb,
                    &mut None,
                );
            }
        }
        for v in self.len.iter_mut() {
            *v += 1;
        }
    }

    /// Rows `r0 .. r0 + n` (whole pairs, `n <= block`): tokens `x (n, 2D + L)`, head output `out (n, D)`.
    fn step_block(
        &mut self,
        w: &TransformerWeights,
        x: &[f32],
        out: &mut [f32],
        r0: usize,
        rows: usize,
        tap: &mut Tap<'_>,
    ) {
        let cfg = w.config;
        let (e, d) = (cfg.embed, cfg.state.width());
        let mut sc = std::mem::take(&mut self.scratch);
        let xs = &mut sc.x[..rows * e];
        linear(x, rows, &w.embed, xs);
        if let Some(t) = tap {
            t("embed", xs);
        }
        for (l, b) in w.blocks.iter().enumerate() {
            let (qkv, att) = (&mut sc.qkv[..rows * 3 * e], &mut sc.att[..rows * e]);
            linear(xs, rows, &b.self_attn.qkv, qkv);
            self.attend(qkv, att, l, &cfg, false, r0, rows);
            let tmp = &mut sc.tmp[..rows * e];
            linear(att, rows, &b.self_attn.out, tmp);
            if let Some(t) = tap {
                t(&format!("block{l}.self_attn"), tmp);
            }
            layer_norm(xs, Some(tmp), rows, e, &b.ln1.0, &b.ln1.1, EPS, self.path);
            linear(xs, rows, &b.cross_attn.qkv, qkv);
            self.attend(qkv, att, l, &cfg, true, r0, rows);
            linear(att, rows, &b.cross_attn.out, tmp);
            if let Some(t) = tap {
                t(&format!("block{l}.ln1"), xs);
                t(&format!("block{l}.cross_attn"), tmp);
            }
            layer_norm(xs, Some(tmp), rows, e, &b.ln2.0, &b.ln2.1, EPS, self.path);
            let ff = &mut sc.ff[..rows * cfg.ff];
            linear(xs, rows, &b.ff1, ff);
            if let Some(t) = tap {
                t(&format!("block{l}.ln2"), xs);
                t(&format!("block{l}.ff1"), ff);
            }
            leaky_relu(ff, SLOPE);
            linear(ff, rows, &b.ff2, tmp);
            if let Some(t) = tap {
                t(&format!("block{l}.ff2"), tmp);
            }
            layer_norm(xs, Some(tmp), rows, e, &b.ln3.0, &b.ln3.1, EPS, self.path);
            if let Some(t) = tap {
                t(&format!("block{l}.ln3"), xs);
            }
        }
        let m = cfg.head_hidden;
        let head = &mut sc.head[..rows * m];
        linear(xs, rows, &w.head_fc1, head);
        if let Some(t) = tap {
            t("head_fc1", head);
        }
        layer_norm(
            head,
            None,
            rows,
            m,
            &w.head_ln.0,
            &w.head_ln.1,
            EPS,
            self.path,
        );
        if let Some(t) = tap {
            t("head_ln", head);
        }
        leaky_relu(head, SLOPE);
        linear(head, rows, &w.head_fc2, &mut out[..rows * d]);
        if let Some(t) = tap {
            t("head", &out[..rows * d]);
        }
        self.scratch = sc;
    }
}

/// Reference: the whole graph recomputed over full sequences with naive kernels and a banded causal mask.
///
/// `tokens (rows, T, 2D + L)` for `rows` rows (pairs `2i, 2i+1`); returns the head outputs `(rows, T, D)`.
/// Allocates; for tests only.
pub fn full_recompute(
    w: &TransformerWeights,
    tokens: &[f32],
    rows: usize,
    t_len: usize,
) -> Vec<f32> {
    let c = w.config;
    let e = c.embed;
    let naive = |p: &PackedLinear, x: &[f32], n: usize| {
        let (inputs, outputs) = (p.inputs(), p.outputs());
        let mut wt = vec![0.0; outputs * inputs];
        let mut bs = vec![0.0; outputs];
        for o in 0..outputs {
            bs[o] = p.bias(o);
            for i in 0..inputs {
                wt[o * inputs + i] = p.weight(o, i);
            }
        }
        let mut y = vec![0.0; n * outputs];
        linear_naive(x, n, &wt, &bs, outputs, inputs, &mut y);
        y
    };
    let n = rows * t_len;
    let lnorm = |x: &[f32], add: &[f32], p: &(Vec<f32>, Vec<f32>), d: usize| {
        let s: Vec<f32> = x.iter().zip(add).map(|(a, b)| a + b).collect();
        let mut y = vec![0.0; s.len()];
        layer_norm_naive(&s, s.len() / d, d, &p.0, &p.1, EPS, &mut y);
        y
    };
    // attention per row over its own sequence (or the partner's for cross)
    let attend = |qkv_q: &[f32], qkv_kv: &[f32], src_of: &dyn Fn(usize) -> usize| {
        let mut out = vec![0.0; n * e];
        for r in 0..rows {
            let s = src_of(r);
            let pick = |buf: &[f32], row: usize, part: usize| -> Vec<f32> {
                (0..t_len)
                    .flat_map(|t| {
                        buf[(row * t_len + t) * 3 * e + part * e
                            ..(row * t_len + t) * 3 * e + (part + 1) * e]
                            .to_vec()
                    })
                    .collect()
            };
            let (q, k, v) = (pick(qkv_q, r, 0), pick(qkv_kv, s, 1), pick(qkv_kv, s, 2));
            attention_naive(
                &q,
                &k,
                &v,
                t_len,
                e,
                c.heads,
                c.context,
                &mut out[r * t_len * e..(r + 1) * t_len * e],
            );
        }
        out
    };
    let mut x = naive(&w.embed, tokens, n);
    for b in &w.blocks {
        let qkv = naive(&b.self_attn.qkv, &x, n);
        let a = attend(&qkv, &qkv, &|r| r);
        let o = naive(&b.self_attn.out, &a, n);
        x = lnorm(&x, &o, &b.ln1, e);
        let qkv = naive(&b.cross_attn.qkv, &x, n);
        let a = attend(&qkv, &qkv, &|r| if c.pair_mixing { r ^ 1 } else { r });
        let o = naive(&b.cross_attn.out, &a, n);
        x = lnorm(&x, &o, &b.ln2, e);
        let mut f = naive(&b.ff1, &x, n);
        f.iter_mut()
            .for_each(|v| *v = if *v > 0.0 { *v } else { *v * SLOPE });
        let o = naive(&b.ff2, &f, n);
        x = lnorm(&x, &o, &b.ln3, e);
    }
    let h = naive(&w.head_fc1, &x, n);
    let mut h = lnorm(&h, &vec![0.0; h.len()], &w.head_ln, c.head_hidden);
    h.iter_mut()
        .for_each(|v| *v = if *v > 0.0 { *v } else { *v * SLOPE });
    naive(&w.head_fc2, &h, n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ModelConfig, OutputHead};
    use crate::generator::Generator;
    use crate::landmarks::{FRAME, TOKEN};
    use crate::model::{Model, Net};
    use std::sync::Arc;

    /// A random Transformer of `heads` heads of `embed / heads` dimensions.
    fn model(context: usize, pair_mixing: bool, embed: usize, heads: usize) -> Arc<Model> {
        let cfg = TransformerConfig {
            embed,
            layers: 2,
            heads,
            ff: 20,
            head_hidden: 16,
            context,
            output: OutputHead::Velocity,
            pair_mixing,
            state: crate::config::StateKind::Landmarks,
            latent: crate::config::Latent::NONE,
        };
        Arc::new(Model::random(ModelConfig::Transformer(cfg), 17).unwrap())
    }

    /// Steps 2 pairs with the KV cache, teacher-forcing a fixed random token sequence, and compares every
    /// head output with the full banded recomputation, inside and beyond the window. Heads of 4 take
    /// the slot-major cache; heads of 16 the blocked one where the CPU has AVX-512 (windows of whole key
    /// blocks and not), the slot-major one elsewhere; I8 is always blocked. F16 and I8 within their
    /// rounding (measured worst: 2.9e-4 and 5.7e-3 relative; the bounds leave 5-7x).
    #[test]
    fn kv_cache_equals_full_recomputation() {
        for (context, mixing, embed, heads) in [
            (64, true, 12, 3),
            (5, true, 12, 3),
            (5, false, 12, 3),
            (16, true, 32, 2),
            (20, true, 32, 2),
            (7, false, 64, 4),
        ] {
            for (kv, tol) in [
                (KvStorage::F32, 2e-5),
                (KvStorage::F16, 2e-3),
                (KvStorage::I8, 3e-2),
            ] {
                let m = Arc::new(model(context, mixing, embed, heads).with_kv_storage(kv));
                let Net::Transformer(w) = &m.net else {
                    unreachable!()
                };
                let (rows, t_len) = (4, 23);
                let mut rng = crate::noise::SplitMix64::new(3);
                let pos: Vec<f32> = (0..rows * t_len * FRAME)
                    .map(|_| rng.uniform(0.3, 0.7))
                    .collect();
                let vel0: Vec<f32> = (0..rows * FRAME)
                    .map(|_| rng.uniform(-0.01, 0.01))
                    .collect();
                // tokens [P_t, V_t] with V_t = P_t - P_{t-1}, V_0 = vel0
                let mut tokens = vec![0.0; rows * t_len * TOKEN];
                for r in 0..rows {
                    for t in 0..t_len {
                        let p = &pos[(r * t_len + t) * FRAME..(r * t_len + t + 1) * FRAME];
                        let dst = &mut tokens[(r * t_len + t) * TOKEN..(r * t_len + t + 1) * TOKEN];
                        dst[..FRAME].copy_from_slice(p);
                        for i in 0..FRAME {
                            dst[FRAME + i] = if t == 0 {
                                vel0[r * FRAME + i]
                            } else {
                                p[i] - pos[(r * t_len + t - 1) * FRAME + i]
                            };
                        }
                    }
                }
                let want = full_recompute(w, &tokens, rows, t_len);
                let mut g = Generator::new(m.clone(), rows / 2).unwrap();
                for pair in 0..rows / 2 {
                    let f = |r: usize| -> [f32; FRAME] {
                        pos[r * t_len * FRAME..(r * t_len + 1) * FRAME]
                            .try_into()
                            .unwrap()
                    };
                    let v = |r: usize| -> [f32; FRAME] {
                        vel0[r * FRAME..(r + 1) * FRAME].try_into().unwrap()
                    };
                    g.start_pair(
                        pair,
                        [&f(2 * pair), &f(2 * pair + 1)],
                        [&v(2 * pair), &v(2 * pair + 1)],
                        [&f(2 * pair), &f(2 * pair)],
                        None,
                    );
                }
                for t in 0..t_len {
                    let mut heads = vec![0.0f32; rows * FRAME];
                    {
                        let mut tap = |stage: &str, v: &[f32]| {
                            if stage == "head" {
                                heads.copy_from_slice(v);
                            }
                        };
                        g.step_tapped(Some(&mut tap));
                    }
                    for r in 0..rows {
                        for i in 0..FRAME {
                            let (a, b) = (heads[r * FRAME + i], want[(r * t_len + t) * FRAME + i]);
                            assert!(
                            (a - b).abs() <= tol * (1.0 + b.abs()),
                            "{kv:?} W{context} mix {mixing} E{embed} row {r} t {t} i {i}: {a} vs {b}"
                        );
                        }
                    }
                    if t + 1 < t_len {
                        let real: Vec<f32> = (0..rows)
                            .flat_map(|r| {
                                pos[(r * t_len + t + 1) * FRAME..(r * t_len + t + 2) * FRAME]
                                    .to_vec()
                            })
                            .collect();
                        g.teacher_force(&real).unwrap();
                    }
                }
            }
        }
    }
}
