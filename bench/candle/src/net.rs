//! The SUHMo generators (docs/SPEC.md section 4) written with candle ops, as a candle user would: the
//! PyTorch state_dict names of the weights file, `candle_nn::Linear` (`y = x W^T + b`), the fused
//! `candle_nn::ops` layer norm / softmax / activations, tensors allocated by every op.
//!
//! Ports `training.models.SuhmoRNN.step` and `training.models.SuhmoTransformer.step` (the KV-cached
//! step, self q/k/v and cross k/v projections fused into one matmul each as the Python step does).
//! Rows `2i, 2i+1` are partners. A landmark model's step ([`Net::step`]) maps the tokens
//! `x (R, 272) = [P, V]` to the next tokens `[P + V', V']` (velocity head) and updates the state; a
//! semantic (v2) model's step is [`Semantic::step`]: the same graphs ([`Net::head`]) on `[S, V, z]`,
//! the activity gain, the update, the slow layer's offset (and its knot advance every `slow_hold`
//! frames), the bound and the decode to landmarks.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Module, Result, Tensor, D};
use candle_nn::ops::{layer_norm, leaky_relu, sigmoid, softmax_last_dim};
use candle_nn::Linear;
use headmotion::{ModelConfig, OutputHead, RnnConfig, StateKind, TransformerConfig};

const FRAME: usize = 136;
/// Pose coordinates at the start of a semantic state.
const POSE: usize = 4;

/// Loads every tensor of a safetensors file as f32 on the CPU, and its `__metadata__` strings.
fn load(path: &Path) -> Result<(HashMap<String, Tensor>, HashMap<String, String>)> {
    let bytes = std::fs::read(path)?;
    let mut t = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
    for v in t.values_mut() {
        *v = v.to_dtype(DType::F32)?;
    }
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| candle_core::Error::Msg(format!("{}: {e}", path.display())))?;
    Ok((t, header.metadata().clone().unwrap_or_default()))
}

fn get(t: &HashMap<String, Tensor>, name: &str) -> Result<Tensor> {
    t.get(name).cloned().ok_or_else(|| {
        candle_core::Error::Msg(format!("tensor `{name}` missing: re-export the weights"))
    })
}

fn linear(t: &HashMap<String, Tensor>, name: &str) -> Result<Linear> {
    Ok(Linear::new(
        get(t, &format!("{name}.weight"))?,
        Some(get(t, &format!("{name}.bias"))?),
    ))
}

/// LayerNorm weights (`eps = 1e-5`).
struct Norm {
    w: Tensor,
    b: Tensor,
}

impl Norm {
    fn new(t: &HashMap<String, Tensor>, name: &str) -> Result<Norm> {
        Ok(Norm {
            w: get(t, &format!("{name}.weight"))?,
            b: get(t, &format!("{name}.bias"))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        layer_norm(x, &self.w, &self.b, 1e-5)
    }
}

/// `[P + g, g]` for the velocity head.
fn next_tokens(x: &Tensor, g: &Tensor) -> Result<Tensor> {
    let p = (x.narrow(1, 0, FRAME)? + g)?;
    Tensor::cat(&[&p, g], 1)
}

/// `(rows,)` u32: the partner of each row (`i ^ 1` with pair mixing, else `i`).
pub fn partner(rows: usize, pair_mixing: bool) -> Result<Tensor> {
    let idx: Vec<u32> = (0..rows as u32)
        .map(|i| if pair_mixing { i ^ 1 } else { i })
        .collect();
    Tensor::from_vec(idx, rows, &Device::Cpu)
}

/// Port of `training.models.SuhmoRNN`.
pub struct Rnn {
    c: RnnConfig,
    init1: Linear,
    init2: Linear,
    ih: Linear,
    hh: Linear,
    fc1: Linear,
    ln1: Norm,
    fc2: Linear,
    ln2: Norm,
    fc3: Linear,
}

/// RNN state `(h, c, pool)`, each `(R, H)`.
pub struct RnnState {
    h: Tensor,
    c: Tensor,
    pool: Tensor,
}

impl Rnn {
    fn new(c: RnnConfig, t: &HashMap<String, Tensor>) -> Result<Rnn> {
        let ih = Linear::new(get(t, "lstm.weight_ih")?, Some(get(t, "lstm.bias_ih")?));
        let hh = Linear::new(get(t, "lstm.weight_hh")?, Some(get(t, "lstm.bias_hh")?));
        Ok(Rnn {
            c,
            init1: linear(t, "init.fc1")?,
            init2: linear(t, "init.fc2")?,
            ih,
            hh,
            fc1: linear(t, "out.fc1")?,
            ln1: Norm::new(t, "out.ln1")?,
            fc2: linear(t, "out.fc2")?,
            ln2: Norm::new(t, "out.ln2")?,
            fc3: linear(t, "out.fc3")?,
        })
    }

    /// `init.fc2(relu(init.fc1(x0)))` split into `h_0, c_0`; `pool_0 = max(h_0, h_0[partner])`.
    fn start(&self, x0: &Tensor, partner: &Tensor) -> Result<RnnState> {
        let z = self.init2.forward(&self.init1.forward(x0)?.relu()?)?; // (R, 2H)
        let hd = self.c.hidden;
        let h = z.narrow(1, 0, hd)?.contiguous()?;
        let c = z.narrow(1, hd, hd)?.contiguous()?;
        let pool = h.maximum(&h.index_select(partner, 0)?)?;
        Ok(RnnState { h, c, pool })
    }

    /// One frame: LSTMCell on `[x, pool]` (gates i, f, g, o), pair max-pool, deep-output MLP; returns
    /// the head output `(R, D)`.
    fn head(&self, x: &Tensor, s: &mut RnnState, partner: &Tensor) -> Result<Tensor> {
        let gates = (self.ih.forward(&Tensor::cat(&[x, &s.pool], 1)?)? + self.hh.forward(&s.h)?)?; // (R, 4H)
        let g4 = gates.chunk(4, 1)?;
        let (i, f, g, o) = (
            sigmoid(&g4[0])?,
            sigmoid(&g4[1])?,
            g4[2].tanh()?,
            sigmoid(&g4[3])?,
        );
        let c = ((f * &s.c)? + (i * g)?)?;
        let h = (o * c.tanh()?)?;
        let pool = h.maximum(&h.index_select(partner, 0)?)?;
        let a1 = self.fc1.forward(&Tensor::cat(&[&h, x], 1)?)?;
        let l1 = leaky_relu(&self.ln1.forward(&a1)?, 0.01)?;
        let l2 = leaky_relu(&self.ln2.forward(&self.fc2.forward(&l1)?)?, 0.01)?;
        let out = self.fc3.forward(&l2)?;
        *s = RnnState { h, c, pool };
        Ok(out)
    }
}

/// One attention module: fused projections and the output projection.
struct Block {
    qkv: Linear,
    self_out: Linear,
    ln1: Norm,
    cross_q: Linear,
    cross_kv: Linear,
    cross_out: Linear,
    ln2: Norm,
    ff1: Linear,
    ff2: Linear,
    ln3: Norm,
}

/// Port of `training.models.SuhmoTransformer` (KV-cached step).
pub struct Transformer {
    c: TransformerConfig,
    embed: Linear,
    blocks: Vec<Block>,
    head_fc1: Linear,
    head_ln: Norm,
    head_fc2: Linear,
}

/// Per layer `[sk, sv, ck, cv]`, each `(R, NH, n <= W, hd)` (`None` before the first token).
pub struct TransformerState {
    caches: Vec<Option<[Tensor; 4]>>,
}

fn fused(t: &HashMap<String, Tensor>, prefix: &str, parts: &[&str]) -> Result<Linear> {
    let w: Vec<Tensor> = parts
        .iter()
        .map(|p| get(t, &format!("{prefix}.{p}.weight")))
        .collect::<Result<_>>()?;
    let b: Vec<Tensor> = parts
        .iter()
        .map(|p| get(t, &format!("{prefix}.{p}.bias")))
        .collect::<Result<_>>()?;
    Ok(Linear::new(Tensor::cat(&w, 0)?, Some(Tensor::cat(&b, 0)?)))
}

impl Transformer {
    fn new(c: TransformerConfig, t: &HashMap<String, Tensor>) -> Result<Transformer> {
        let mut blocks = Vec::new();
        for l in 0..c.layers {
            let p = format!("blocks.{l}");
            blocks.push(Block {
                qkv: fused(t, &format!("{p}.self_attn"), &["q", "k", "v"])?,
                self_out: linear(t, &format!("{p}.self_attn.out"))?,
                ln1: Norm::new(t, &format!("{p}.ln1"))?,
                cross_q: linear(t, &format!("{p}.cross_attn.q"))?,
                cross_kv: fused(t, &format!("{p}.cross_attn"), &["k", "v"])?,
                cross_out: linear(t, &format!("{p}.cross_attn.out"))?,
                ln2: Norm::new(t, &format!("{p}.ln2"))?,
                ff1: linear(t, &format!("{p}.ff1"))?,
                ff2: linear(t, &format!("{p}.ff2"))?,
                ln3: Norm::new(t, &format!("{p}.ln3"))?,
            });
        }
        Ok(Transformer {
            c,
            embed: linear(t, "embed")?,
            blocks,
            head_fc1: linear(t, "head.fc1")?,
            head_ln: Norm::new(t, "head.ln")?,
            head_fc2: linear(t, "head.fc2")?,
        })
    }

    /// `(R, E)` -> `(R, NH, 1, hd)`.
    fn split(&self, x: &Tensor) -> Result<Tensor> {
        let (r, _) = x.dims2()?;
        x.reshape((r, self.c.heads, 1, self.c.embed / self.c.heads))
    }

    /// Appends `new (R,NH,1,hd)` to `old` and keeps the last W tokens.
    fn push(&self, old: Option<&Tensor>, new: Tensor) -> Result<Tensor> {
        let full = match old {
            None => new,
            Some(o) => Tensor::cat(&[o, &new], 2)?,
        };
        let n = full.dim(2)?;
        if n > self.c.context {
            full.narrow(2, n - self.c.context, self.c.context)?
                .contiguous()
        } else {
            Ok(full)
        }
    }

    /// `softmax(q k^T / sqrt(hd)) v`, heads concatenated: q `(R,NH,1,hd)`, k, v `(R,NH,n,hd)` -> `(R, E)`.
    fn attend(&self, q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let hd = self.c.embed / self.c.heads;
        let s = (q.matmul(&k.transpose(2, 3)?)? * (1.0 / (hd as f64).sqrt()))?; // (R,NH,1,n)
        let o = softmax_last_dim(&s)?.matmul(v)?; // (R,NH,1,hd)
        o.reshape((q.dim(0)?, self.c.embed))
    }

    /// One token per row; returns the head output `(R, D)`.
    fn head(&self, x: &Tensor, s: &mut TransformerState, partner: &Tensor) -> Result<Tensor> {
        let e = self.c.embed;
        let mut h = self.embed.forward(x)?; // (R, E)
        for (l, b) in self.blocks.iter().enumerate() {
            let old = s.caches[l].as_ref();
            let qkv = b.qkv.forward(&h)?; // (R, 3E)
            let q = self.split(&qkv.narrow(1, 0, e)?.contiguous()?)?;
            let sk = self.push(
                old.map(|c| &c[0]),
                self.split(&qkv.narrow(1, e, e)?.contiguous()?)?,
            )?;
            let sv = self.push(
                old.map(|c| &c[1]),
                self.split(&qkv.narrow(1, 2 * e, e)?.contiguous()?)?,
            )?;
            let a = b.self_out.forward(&self.attend(&q, &sk, &sv)?)?;
            let h1 = b.ln1.forward(&(&h + a)?)?;
            let kv = b.cross_kv.forward(&h1.index_select(partner, 0)?)?; // partner's keys/values (R, 2E)
            let ck = self.push(
                old.map(|c| &c[2]),
                self.split(&kv.narrow(1, 0, e)?.contiguous()?)?,
            )?;
            let cv = self.push(
                old.map(|c| &c[3]),
                self.split(&kv.narrow(1, e, e)?.contiguous()?)?,
            )?;
            let cq = self.split(&b.cross_q.forward(&h1)?)?;
            let c = b.cross_out.forward(&self.attend(&cq, &ck, &cv)?)?;
            let h2 = b.ln2.forward(&(&h1 + c)?)?;
            let f = b.ff2.forward(&leaky_relu(&b.ff1.forward(&h2)?, 0.2)?)?;
            h = b.ln3.forward(&(&h2 + f)?)?;
            s.caches[l] = Some([sk, sv, ck, cv]);
        }
        let n = self.head_ln.forward(&self.head_fc1.forward(&h)?)?;
        self.head_fc2.forward(&leaky_relu(&n, 0.2)?)
    }

    /// Full windows of random values (the steady state of an endless stream; values do not change the
    /// cost), `rows` rows.
    pub fn full_windows(&self, rows: usize) -> Result<TransformerState> {
        let hd = self.c.embed / self.c.heads;
        let shape = (rows, self.c.heads, self.c.context, hd);
        let mut caches = Vec::new();
        for _ in 0..self.c.layers {
            let t = || Tensor::randn(0f32, 0.5, shape, &Device::Cpu);
            caches.push(Some([t()?, t()?, t()?, t()?]));
        }
        Ok(TransformerState { caches })
    }
}

/// Either generator.
pub enum Net {
    /// SUHMo-RNN.
    Rnn(Rnn),
    /// SUHMo-Transformer.
    Transformer(Transformer),
}

/// Either state.
pub enum State {
    /// `(h, c, pool)`.
    Rnn(RnnState),
    /// KV caches.
    Transformer(TransformerState),
}

impl Net {
    /// Loads the weights file (the sizes come from the crate's parse of its metadata; the input widths
    /// from the tensors: `2 D` for the RNN's `init`, the token `2 D + L` for its LSTM and the
    /// Transformer's `embed`).
    pub fn load(path: &Path, config: &ModelConfig) -> Result<Net> {
        let (t, _) = load(path)?;
        match config {
            ModelConfig::Rnn(c) => Ok(Net::Rnn(Rnn::new(*c, &t)?)),
            ModelConfig::Transformer(c) => Ok(Net::Transformer(Transformer::new(*c, &t)?)),
            #[allow(unreachable_patterns)]
            _ => candle_core::bail!("unknown model kind"),
        }
    }

    /// The state at frame 0 for the start tokens `x0 (R, 2 D) = [S, V]` (the Transformer starts empty).
    pub fn start(&self, x0: &Tensor, partner: &Tensor) -> Result<State> {
        match self {
            Net::Rnn(n) => Ok(State::Rnn(n.start(x0, partner)?)),
            Net::Transformer(n) => Ok(State::Transformer(TransformerState {
                caches: (0..n.c.layers).map(|_| None).collect(),
            })),
        }
    }

    /// The network of one frame for every row: the token `x (R, 2 D + L)` (the standardisation is folded
    /// into the weights) to the head output `(R, D)` (the output scale folded too: velocity or delta
    /// units), updating the state.
    pub fn head(&self, x: &Tensor, s: &mut State, partner: &Tensor) -> Result<Tensor> {
        match (self, s) {
            (Net::Rnn(n), State::Rnn(s)) => n.head(x, s, partner),
            (Net::Transformer(n), State::Transformer(s)) => n.head(x, s, partner),
            _ => candle_core::bail!("state of the other kind"),
        }
    }

    /// One frame of a landmark model for every row: the tokens `x (R, 272)` to the next tokens `(R, 272)`.
    pub fn step(&self, x: &Tensor, s: &mut State, partner: &Tensor) -> Result<Tensor> {
        next_tokens(x, &self.head(x, s, partner)?)
    }

    /// The names of the state tensors, in the order of `bench/compare.py` `state_arrays`: the RNN's
    /// `h, c, pool`, the Transformer's `sk{l}, sv{l}, ck{l}, cv{l}` per layer.
    pub fn state_names(&self) -> Vec<String> {
        match self {
            Net::Rnn(_) => ["h", "c", "pool"].map(String::from).to_vec(),
            Net::Transformer(n) => (0..n.c.layers)
                .flat_map(|l| ["sk", "sv", "ck", "cv"].map(|k| format!("{k}{l}")))
                .collect(),
        }
    }

    /// A state from its tensors in [`Net::state_names`] order (RNN `(R, H)` each, Transformer
    /// `(R, NH, n <= W, hd)` each).
    pub fn state_from(&self, t: Vec<Tensor>) -> Result<State> {
        if t.len() != self.state_names().len() {
            candle_core::bail!(
                "{} state tensors given, the model has {}",
                t.len(),
                self.state_names().len()
            );
        }
        let mut t = t.into_iter();
        let mut next = || t.next().expect("length checked");
        Ok(match self {
            Net::Rnn(_) => State::Rnn(RnnState {
                h: next(),
                c: next(),
                pool: next(),
            }),
            Net::Transformer(n) => State::Transformer(TransformerState {
                caches: (0..n.c.layers)
                    .map(|_| Some([next(), next(), next(), next()]))
                    .collect(),
            }),
        })
    }

    /// The context window (0 for the RNN).
    pub fn window(&self) -> usize {
        match self {
            Net::Rnn(_) => 0,
            Net::Transformer(n) => n.c.context,
        }
    }
}

/// What a semantic (v2) model adds around [`Net::head`] (SPEC 9.5, 9.8, 9.9; `bench/semantic_step.py`
/// `SemanticStep`, which is `training.stream.Stream.advance` without teacher forcing; `training/state.py`
/// `bound`, `decode`). A token is `x = [S, V] (R, 2 D)`, `D = 4 + K`: the pose change from the row's
/// reference `(dx, dy, dlog_scale, droll)` and `K` expression coefficients, and its change over the last
/// frame. One step at frame `t`, with the file's standardisation folded into the weights:
///
/// - the slow layer's next knot first when frame `t + 1` starts a knot interval ([`Slow::advance`]);
/// - `g = head([x, z])`, `z (R, L)` the latent of this step, `g (R, D)` in state units;
/// - the activity gain `e` of frame `t + 1` ([`Activity::gain`]), `g <- e g`;
/// - `raw = S_ref + leak (S - S_ref) + g` (`leak` per coordinate: the `config` metadata's `leak`, and
///   `leak_scale` for the log-scale; 1 = `S + g`), or `S_ref + g` for a delta head;
/// - `T = C + bound(raw + o + O - C)`, `o` the slow offset of frame `t + 1` ([`Slow::offset`]), `O` the
///   row's mode origin, `C` the row's frame-0 pose offset with zero modes, `bound` the identity inside
///   `[lo, hi]` and `hi + w tanh((u - hi) / w)` above (mirrored below), per coordinate;
/// - landmarks `pos = T(ref_pose + T_pose) (ident + B a)` with `B = face.basis (136, K)`, `a` the modes
///   of `T`, `T(.)` the similarity (centre, `exp` log-scale, roll);
/// - the next token `[S', S' - S]`, `S' = T - o - O`.
///
/// The noise (the latent, the activity's innovation, the knot's innovations) is given ([`Draws`]), as
/// ONNX Runtime is given it: the crate and PyTorch draw their own.
pub struct Semantic {
    modes: usize,
    output: OutputHead,
    /// Per-coordinate mean reversion `(D,)` (`None`: plain integration).
    leak: Option<Tensor>,
    /// `face.basis^T (K, 136)`.
    basis_t: Tensor,
    lo: Tensor,
    hi: Tensor,
    margin: Tensor,
    slow: Option<Slow>,
    activity: Option<Activity>,
}

/// Each row's constants of a semantic stream (fixed from its start): `s_ref (R, D)` (the frame-0 state),
/// `centre (R, D)` (the bound's centre `C`), `ref_pose (R, 4)` (absolute reference pose), `ident (R, 136)`
/// (the identity shape), and where the model has them the mode origin `origin (R, D)`, the slow layer's
/// `z0 (R, S)` and the activity level `level (R, 1)` (f64).
pub struct Rows {
    /// The frame-0 state.
    pub s_ref: Tensor,
    /// The bound's centre.
    pub centre: Tensor,
    /// The absolute reference pose `(cx, cy, log_scale, roll)`.
    pub ref_pose: Tensor,
    /// The identity shape (aligned, 68 points interleaved).
    pub ident: Tensor,
    /// The mode origin `O` (`mode_origin`).
    pub origin: Option<Tensor>,
    /// The slow layer's first knot `z_0`.
    pub z0: Option<Tensor>,
    /// The activity level `m` (f64).
    pub level: Option<Tensor>,
}

/// `t` repeated `n` times along its first axis (`(R, ..)` -> `(n R, ..)`, pairs kept together).
pub fn tile(t: &Tensor, n: usize) -> Result<Tensor> {
    let mut reps = vec![1; t.rank()];
    reps[0] = n;
    t.repeat(reps)
}

impl Rows {
    /// The rows repeated `n` times.
    pub fn tile(&self, n: usize) -> Result<Rows> {
        let opt = |x: &Option<Tensor>| x.as_ref().map(|x| tile(x, n)).transpose();
        Ok(Rows {
            s_ref: tile(&self.s_ref, n)?,
            centre: tile(&self.centre, n)?,
            ref_pose: tile(&self.ref_pose, n)?,
            ident: tile(&self.ident, n)?,
            origin: opt(&self.origin)?,
            z0: opt(&self.z0)?,
            level: opt(&self.level)?,
        })
    }
}

/// The noise of one step for every row: the latent `z (R, L)`, the activity's innovation `act_n (R, 1)`
/// (f64) of frame `t + 1`, the innovations `slow_n (R, S)` of the knot a step draws when one is due.
pub struct Draws {
    /// The latent of this step.
    pub z: Tensor,
    /// The activity's innovation (models with an envelope).
    pub act_n: Option<Tensor>,
    /// The next knot's innovations (models with a slow layer).
    pub slow_n: Option<Tensor>,
}

impl Draws {
    /// The draws repeated `n` times.
    pub fn tile(&self, n: usize) -> Result<Draws> {
        let opt = |x: &Option<Tensor>| x.as_ref().map(|x| tile(x, n)).transpose();
        Ok(Draws {
            z: tile(&self.z, n)?,
            act_n: opt(&self.act_n)?,
            slow_n: opt(&self.slow_n)?,
        })
    }
}

/// What a semantic stream carries from step to step besides the token and the network state: the frame
/// `t`, the slow layer's newest knots `knots (R, P + 1, S) = [z_{j+1}, z_j, ..]` (`j = t / hold`) and
/// the activity's AR(1) `u (R, 1)` (f64, at frame `t`).
pub struct Carry {
    /// The frame the next step consumes.
    pub t: u64,
    /// The newest knots (models with a slow layer).
    pub knots: Option<Tensor>,
    /// The AR(1) value (models with an envelope).
    pub u: Option<Tensor>,
}

impl Carry {
    /// The carry repeated `n` times (the frame kept).
    pub fn tile(&self, n: usize) -> Result<Carry> {
        let opt = |x: &Option<Tensor>| x.as_ref().map(|x| tile(x, n)).transpose();
        Ok(Carry {
            t: self.t,
            knots: opt(&self.knots)?,
            u: opt(&self.u)?,
        })
    }
}

/// The slow layer (SPEC 9.8, `training.slow_layer.SlowStream`): a VAR(P) over state coordinates `0..S`
/// with a knot every `hold` frames, linearly interpolated; amplitude 1 (the file's gain `g_0`).
pub struct Slow {
    hold: u64,
    gain: f64,
    width: usize,
    order: usize,
    /// `L^T (S, S)`, the innovations' Cholesky factor transposed.
    chol_t: Tensor,
    /// `A_p^T (S, S)` for `p = 1..P`.
    a_t: Vec<Tensor>,
}

impl Slow {
    /// The layer of a weights file's tensors (`slow.a (P, S, S)`, `slow.chol (S, S)`) and its `config`
    /// metadata (`slow_hold`, absent = 5; `slow_gain`, absent = 1); `None` without the tensors.
    fn load(t: &HashMap<String, Tensor>, json: &serde_json::Value) -> Result<Option<Slow>> {
        let (Some(a), Some(chol)) = (t.get("slow.a"), t.get("slow.chol")) else {
            return Ok(None);
        };
        let (order, width, _) = a.dims3()?;
        let a_t = (0..order)
            .map(|p| a.get(p)?.t()?.contiguous())
            .collect::<Result<_>>()?;
        let num = |k: &str, d: f64| json.get(k).and_then(serde_json::Value::as_f64).unwrap_or(d);
        let hold = num("slow_hold", 5.0);
        if !(1.0..=1000.0).contains(&hold) {
            candle_core::bail!("slow_hold {hold} is not in 1..=1000: re-export the weights");
        }
        Ok(Some(Slow {
            hold: hold as u64,
            gain: num("slow_gain", 1.0),
            width,
            order,
            chol_t: chol.t()?.contiguous()?,
            a_t,
        }))
    }

    /// Whether the step of frame `t` draws the next knot first (frame `t + 1` starts an interval).
    pub fn due(&self, t: u64) -> bool {
        (t + 1).is_multiple_of(self.hold)
    }

    /// The next knots: `z_{j+2} = slow_n L^T + z_{j+1} A_1^T + .. + z_{j+2-P} A_P^T` (`SlowStream._draw`'s
    /// order) in front, the oldest dropped.
    pub fn advance(&self, knots: &Tensor, slow_n: &Tensor) -> Result<Tensor> {
        let mut z = slow_n.matmul(&self.chol_t)?;
        for (p, a) in self.a_t.iter().enumerate() {
            z = (z + knots.narrow(1, p, 1)?.squeeze(1)?.contiguous()?.matmul(a)?)?;
        }
        Tensor::cat(&[&z.unsqueeze(1)?, &knots.narrow(1, 0, self.order)?], 1)
    }

    /// The offset `o = g_0 (z_j + w (z_{j+1} - z_j) - z_0)` of frame `t1` (`w = (t1 mod hold) / hold`),
    /// padded with zeros to `(R, d)`.
    pub fn offset(&self, knots: &Tensor, z0: &Tensor, t1: u64, d: usize) -> Result<Tensor> {
        let w = (t1 % self.hold) as f64 / self.hold as f64;
        let (zn, zj) = (
            knots.narrow(1, 0, 1)?.squeeze(1)?,
            knots.narrow(1, 1, 1)?.squeeze(1)?,
        );
        let o = (((&zj + ((zn - &zj)? * w)?)? - z0)? * self.gain)?;
        match d - self.width {
            0 => Ok(o),
            pad => o.pad_with_zeros(1, 0, pad),
        }
    }
}

/// The activity envelope (SPEC 9.9, `training.stream.Activity`), amplitude 1: `u' = rho u + sqrt(1 -
/// rho^2) n`, `e = clamp(exp(s_b m + s_w u' - s_w^2), 0.1, 4)` in f64, rounded to f32.
pub struct Activity {
    rho: f64,
    inn: f64,
    between: f64,
    within: f64,
}

impl Activity {
    /// The envelope of the `config` metadata (`activity_between`, `activity_within`, absent = 0;
    /// `activity_tau`, absent = 2 s); `None` when both log-sds are 0.
    fn load(json: &serde_json::Value) -> Option<Activity> {
        let num = |k: &str, d: f64| json.get(k).and_then(serde_json::Value::as_f64).unwrap_or(d);
        let (between, within, tau) = (
            num("activity_between", 0.0),
            num("activity_within", 0.0),
            num("activity_tau", 2.0),
        );
        if between == 0.0 && within == 0.0 {
            return None;
        }
        let rho = (-1.0 / (tau * 25.0)).exp();
        Some(Activity {
            rho,
            inn: (1.0 - rho * rho).sqrt(),
            between,
            within,
        })
    }

    /// `(e (R, 1) f32, u' (R, 1) f64)`: the AR(1) `u (R, 1)` moved on by the innovation `n` and the gain of
    /// a row with level `m`.
    pub fn gain(&self, u: &Tensor, n: &Tensor, m: &Tensor) -> Result<(Tensor, Tensor)> {
        let u1 = ((u * self.rho)? + (n * self.inn)?)?;
        let log = (((m * self.between)? + (&u1 * self.within)?)? - self.within * self.within)?;
        let e = log.exp()?.clamp(0.1, 4.0)?;
        Ok((e.to_dtype(DType::F32)?, u1))
    }
}

/// `x`, or the error naming what a semantic step of this model needs.
fn need<'a>(x: Option<&'a Tensor>, what: &str) -> Result<&'a Tensor> {
    x.ok_or_else(|| candle_core::Error::Msg(format!("the model's semantic step needs `{what}`; re-run bench/compare.py to rewrite the start file")))
}

impl Semantic {
    /// The face model, bounds, leak, slow layer and activity envelope of a semantic weights file.
    pub fn load(path: &Path, config: &ModelConfig) -> Result<Semantic> {
        let StateKind::Semantic { modes } = config.state() else {
            candle_core::bail!(
                "{} is a landmark model: it has no semantic step",
                path.display()
            );
        };
        let (t, meta) = load(path)?;
        let json: serde_json::Value =
            serde_json::from_str(meta.get("config").map_or("{}", String::as_str))
                .map_err(|e| candle_core::Error::Msg(format!("config metadata: {e}")))?;
        let num = |k: &str| json.get(k).and_then(serde_json::Value::as_f64);
        let leak = num("leak").unwrap_or(1.0);
        let leak_scale = num("leak_scale").unwrap_or(leak);
        let leak = match (config.output(), leak != 1.0 || leak_scale != 1.0) {
            (OutputHead::Velocity, true) => {
                let mut v = vec![leak as f32; POSE + modes];
                v[2] = leak_scale as f32; // the log-scale coordinate
                Some(Tensor::from_vec(v, POSE + modes, &Device::Cpu)?)
            }
            _ => None,
        };
        Ok(Semantic {
            modes,
            output: config.output(),
            leak,
            basis_t: get(&t, "face.basis")?.t()?.contiguous()?,
            lo: get(&t, "bound.lo")?,
            hi: get(&t, "bound.hi")?,
            margin: get(&t, "bound.margin")?,
            slow: Slow::load(&t, &json)?,
            activity: Activity::load(&json),
        })
    }

    /// One frame for every row: the token `x (R, 2 D)` and the step's draws to the next token `[S', S'
    /// - S] (R, 2 D)` and the landmarks `(R, 136)`; `carry` moves one frame on.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &self,
        net: &Net,
        x: &Tensor,
        draws: &Draws,
        rows: &Rows,
        carry: &mut Carry,
        s: &mut State,
        partner: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let d = POSE + self.modes;
        if let Some(sl) = self.slow.as_ref().filter(|sl| sl.due(carry.t)) {
            carry.knots = Some(sl.advance(
                need(carry.knots.as_ref(), "knots")?,
                need(draws.slow_n.as_ref(), "slow_n")?,
            )?);
        }
        let z = &draws.z;
        let token = if z.dim(1)? > 0 {
            Tensor::cat(&[x, z], 1)?
        } else {
            x.clone()
        };
        let mut g = net.head(&token, s, partner)?;
        if let Some(act) = &self.activity {
            let (e, u1) = act.gain(
                need(carry.u.as_ref(), "u")?,
                need(draws.act_n.as_ref(), "act_n")?,
                need(rows.level.as_ref(), "level")?,
            )?;
            g = g.broadcast_mul(&e)?;
            carry.u = Some(u1);
        }
        let s0 = x.narrow(1, 0, d)?;
        let raw = match (self.output, &self.leak) {
            (OutputHead::Delta, _) => (&rows.s_ref + g)?,
            (OutputHead::Velocity, Some(l)) => {
                ((&rows.s_ref + (&s0 - &rows.s_ref)?.broadcast_mul(l)?)? + g)?
            }
            (OutputHead::Velocity, None) => (&s0 + g)?,
        };
        let o = match &self.slow {
            Some(sl) => Some(sl.offset(
                need(carry.knots.as_ref(), "knots")?,
                need(rows.z0.as_ref(), "z0")?,
                carry.t + 1,
                d,
            )?),
            None => None,
        };
        let add = |a: Tensor, b: &Option<Tensor>| b.as_ref().map_or(Ok(a.clone()), |b| &a + b);
        let sub = |a: Tensor, b: &Option<Tensor>| b.as_ref().map_or(Ok(a.clone()), |b| &a - b);
        let tot = add(add(raw, &o)?, &rows.origin)?;
        let shown = (self.bound(&(tot - &rows.centre)?)? + &rows.centre)?;
        let pos = self.decode(&shown, &rows.ref_pose, &rows.ident)?;
        let s1 = sub(sub(shown, &o)?, &rows.origin)?;
        let v1 = (&s1 - &s0)?;
        carry.t += 1;
        Ok((Tensor::cat(&[&s1, &v1], 1)?, pos))
    }

    /// The smooth bound of `u (R, D)` at the knees `lo, hi` with softness `margin`.
    fn bound(&self, u: &Tensor) -> Result<Tensor> {
        let soft = |v: Tensor| {
            v.broadcast_div(&self.margin)?
                .tanh()?
                .broadcast_mul(&self.margin)
        };
        let up = self.hi.broadcast_add(&soft(u.broadcast_sub(&self.hi)?)?)?;
        let down = self.lo.broadcast_sub(&soft(self.lo.broadcast_sub(u)?)?)?;
        let inside = u.broadcast_lt(&self.lo)?.where_cond(&down, u)?;
        u.broadcast_gt(&self.hi)?.where_cond(&up, &inside)
    }

    /// Landmarks `(R, 136)` of states `s (R, D)`.
    fn decode(&self, s: &Tensor, ref_pose: &Tensor, ident: &Tensor) -> Result<Tensor> {
        let r = s.dim(0)?;
        let y = (ident + s.narrow(1, POSE, self.modes)?.matmul(&self.basis_t)?)?.reshape((
            r,
            FRAME / 2,
            2,
        ))?;
        let (yx, yy) = (
            y.narrow(2, 0, 1)?.squeeze(2)?,
            y.narrow(2, 1, 1)?.squeeze(2)?,
        ); // (R, 68)
        let p = (ref_pose + s.narrow(1, 0, POSE)?)?; // absolute pose (R, 4)
        let col = |i: usize| p.narrow(1, i, 1); // (R, 1)
        let (k, th) = (col(2)?.exp()?, col(3)?);
        let (cos, sin) = (th.cos()?, th.sin()?);
        let px = col(0)?.broadcast_add(
            &k.broadcast_mul(&(yx.broadcast_mul(&cos)? - yy.broadcast_mul(&sin)?)?)?,
        )?;
        let py = col(1)?.broadcast_add(
            &k.broadcast_mul(&(yx.broadcast_mul(&sin)? + yy.broadcast_mul(&cos)?)?)?,
        )?;
        Tensor::stack(&[px, py], 2)?.reshape((r, FRAME))
    }
}

/// Rows `0..2` of `t (R, 272)`'s positions, flattened.
pub fn positions(t: &Tensor, rows: usize) -> Result<Vec<f32>> {
    t.narrow(0, 0, rows)?
        .narrow(D::Minus1, 0, FRAME)?
        .flatten_all()?
        .to_vec1()
}
