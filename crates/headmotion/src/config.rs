//! What a model is, independent of any file: its kind, variant, state kind, sizes ([`ModelConfig`], with
//! the cost model: MACs, bytes and tensor shapes per step) and everything its metadata says
//! ([`ModelInfo`]). The weights file format ([`crate::format`]) reads and writes these.

use crate::activity::ActivityConfig;
use crate::error::Error;
use crate::kernels::codec::Dtype;
use crate::landmarks::FRAME;
use crate::slow::SlowConfig;
use crate::state::{MAX_MODES, POSE};

/// Most Transformer layers a file may declare (bounds the tensor count before anything is allocated).
pub(crate) const MAX_LAYERS: usize = 64;

/// What a generator's state is (`state` metadata, SPEC 9.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StateKind {
    /// `landmarks`: the 136 normalised coordinates (SPEC 3-6, every version-1 file). Width 136.
    Landmarks,
    /// `semantic`: pose relative to the reference plus `modes` expression coefficients,
    /// `[dx, dy, dls, droll, a_1 .. a_K]`. Width `4 + K`.
    Semantic {
        /// Number of expression modes `K` (0..=132).
        modes: usize,
    },
}

impl StateKind {
    /// The metadata spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            StateKind::Landmarks => "landmarks",
            StateKind::Semantic { .. } => "semantic",
        }
    }

    /// Width `D` of one state (the networks' `136` of SPEC 4): 136, or `4 + K`.
    pub fn width(self) -> usize {
        match self {
            StateKind::Landmarks => FRAME,
            StateKind::Semantic { modes } => POSE + modes,
        }
    }

    /// `K` (0 for landmarks).
    pub fn modes(self) -> usize {
        match self {
            StateKind::Landmarks => 0,
            StateKind::Semantic { modes } => modes,
        }
    }

    /// True for the semantic state.
    pub fn is_semantic(self) -> bool {
        matches!(self, StateKind::Semantic { .. })
    }
}

/// Which generator graph (`kind` metadata).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ModelKind {
    /// `suhmo-rnn`: LSTM generator with pair max-pooling (SPEC 4.1).
    Rnn,
    /// `suhmo-transformer`: post-LN Transformer with batch-cross attention (SPEC 4.2).
    Transformer,
}

impl ModelKind {
    /// The metadata spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::Rnn => "suhmo-rnn",
            ModelKind::Transformer => "suhmo-transformer",
        }
    }

    /// Parses the metadata spelling.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "suhmo-rnn" => Some(ModelKind::Rnn),
            "suhmo-transformer" => Some(ModelKind::Transformer),
            _ => None,
        }
    }
}

/// How the model was trained (`variant` metadata, SPEC 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Variant {
    /// SUHMo: adversarial + MSE.
    Gan,
    /// L2-only baseline: same graph, MSE only.
    L2,
    /// Delta-based baseline: offsets from the reference frame.
    Delta,
}

impl Variant {
    /// The metadata spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Variant::Gan => "gan",
            Variant::L2 => "l2",
            Variant::Delta => "delta",
        }
    }

    pub(crate) fn parse(s: &str) -> Option<Self> {
        match s {
            "gan" => Some(Variant::Gan),
            "l2" => Some(Variant::L2),
            "delta" => Some(Variant::Delta),
            _ => None,
        }
    }
}

/// What the final linear predicts (SPEC 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum OutputHead {
    /// `V_{t+1} = G(.)`, `P_{t+1} = P_t + V_{t+1}`.
    Velocity,
    /// `P_{t+1} = P_ref + G(.)` with `P_ref` the row's frame 0.
    Delta,
}

impl OutputHead {
    /// The config spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            OutputHead::Velocity => "velocity",
            OutputHead::Delta => "delta",
        }
    }
}

/// Sizes of SUHMo-RNN (`config` metadata of `kind = suhmo-rnn`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RnnConfig {
    /// LSTM hidden size `H`.
    pub hidden: usize,
    /// Deep-output MLP width `M`.
    pub mlp: usize,
    /// Velocity or delta head.
    pub output: OutputHead,
    /// Pair max-pooling on (false: ablation "1-sample G").
    pub pair_mixing: bool,
    /// Landmark or semantic state (sets the width `D`).
    pub state: StateKind,
    /// Latent input at head speed (SPEC 9.7; `Latent::NONE` for the paper's autonomous generator).
    pub latent: Latent,
}

/// The latent input of a semantic model (SPEC 9.7, [`crate::latent`]): `channels` values appended to
/// every step token, new knots every `hold` frames. Config keys `latent` and `latent_hold`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Latent {
    /// Latent channels `L` (0 = none).
    pub channels: usize,
    /// Frames between knots (1..=1000).
    pub hold: usize,
}

impl Latent {
    /// No latent input.
    pub const NONE: Latent = Latent {
        channels: 0,
        hold: 20,
    };
}

impl Default for Latent {
    fn default() -> Self {
        Latent::NONE
    }
}

/// Sizes of SUHMo-Transformer (`config` metadata of `kind = suhmo-transformer`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TransformerConfig {
    /// Model width `E`.
    pub embed: usize,
    /// Number of blocks `L`.
    pub layers: usize,
    /// Attention heads `NH` (divides `E`).
    pub heads: usize,
    /// Feed-forward width `F`.
    pub ff: usize,
    /// Head MLP width `M`.
    pub head_hidden: usize,
    /// Context window `W` in tokens: attention sees positions `t-W+1 ..= t`.
    pub context: usize,
    /// Velocity or delta head.
    pub output: OutputHead,
    /// Batch-cross attention to the partner on (false: each row is its own partner).
    pub pair_mixing: bool,
    /// Landmark or semantic state (sets the width `D`).
    pub state: StateKind,
    /// Latent input at head speed (SPEC 9.7).
    pub latent: Latent,
}

/// The sizes of either kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelConfig {
    /// SUHMo-RNN sizes.
    Rnn(RnnConfig),
    /// SUHMo-Transformer sizes.
    Transformer(TransformerConfig),
}

impl ModelConfig {
    /// The kind these sizes belong to.
    pub fn kind(&self) -> ModelKind {
        match self {
            ModelConfig::Rnn(_) => ModelKind::Rnn,
            ModelConfig::Transformer(_) => ModelKind::Transformer,
        }
    }

    /// The output head.
    pub fn output(&self) -> OutputHead {
        match self {
            ModelConfig::Rnn(c) => c.output,
            ModelConfig::Transformer(c) => c.output,
        }
    }

    /// Whether partners mix.
    pub fn pair_mixing(&self) -> bool {
        match self {
            ModelConfig::Rnn(c) => c.pair_mixing,
            ModelConfig::Transformer(c) => c.pair_mixing,
        }
    }

    /// The state kind.
    pub fn state(&self) -> StateKind {
        match self {
            ModelConfig::Rnn(c) => c.state,
            ModelConfig::Transformer(c) => c.state,
        }
    }

    /// Width `D` of one state (136 for landmarks, `4 + K` semantic); a token `[S, V]` is `2 D`.
    pub fn width(&self) -> usize {
        self.state().width()
    }

    /// The latent input (SPEC 9.7).
    pub fn latent(&self) -> Latent {
        match self {
            ModelConfig::Rnn(c) => c.latent,
            ModelConfig::Transformer(c) => c.latent,
        }
    }

    /// Width of a step token `[S, V, z]`: `2 D + L` (the RNN's start token is `[S, V]`, `2 D`).
    pub fn token(&self) -> usize {
        2 * self.width() + self.latent().channels
    }

    /// The same sizes with another state kind (for example `ModelConfig::cpu(kind).with_state(..)`).
    pub fn with_state(mut self, state: StateKind) -> ModelConfig {
        match &mut self {
            ModelConfig::Rnn(c) => c.state = state,
            ModelConfig::Transformer(c) => c.state = state,
        }
        self
    }

    /// The `config` metadata JSON (version 2: with `state` and `modes`).
    pub fn to_json(&self) -> String {
        let (state, modes) = (self.state().as_str(), self.state().modes());
        let mut v = match self {
            ModelConfig::Rnn(c) => serde_json::json!({
                "hidden": c.hidden, "mlp": c.mlp, "output": c.output.as_str(), "pair_mixing": c.pair_mixing,
                "state": state, "modes": modes
            }),
            ModelConfig::Transformer(c) => serde_json::json!({
                "embed": c.embed, "layers": c.layers, "heads": c.heads, "ff": c.ff,
                "head_hidden": c.head_hidden, "context": c.context, "output": c.output.as_str(),
                "pair_mixing": c.pair_mixing, "state": state, "modes": modes
            }),
        };
        let lat = self.latent();
        if lat.channels > 0 {
            v["latent"] = lat.channels.into();
            v["latent_hold"] = lat.hold.into();
        }
        v.to_string()
    }

    /// Every tensor name and shape this config implies, in a fixed order: the network (SPEC 4 with the
    /// widths of SPEC 9.1), then for the semantic state the face-model tensors (SPEC 9.2).
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut v: Vec<(String, Vec<usize>)> = Vec::new();
        let (d, start, token) = (self.width(), 2 * self.width(), self.token());
        let lin = |v: &mut Vec<(String, Vec<usize>)>, name: &str, out: usize, inp: usize| {
            v.push((format!("{name}.weight"), vec![out, inp]));
            v.push((format!("{name}.bias"), vec![out]));
        };
        match self {
            ModelConfig::Rnn(c) => {
                let (h, m) = (c.hidden, c.mlp);
                lin(&mut v, "init.fc1", 2 * h, start);
                lin(&mut v, "init.fc2", 2 * h, 2 * h);
                v.push(("lstm.weight_ih".into(), vec![4 * h, token + h]));
                v.push(("lstm.weight_hh".into(), vec![4 * h, h]));
                v.push(("lstm.bias_ih".into(), vec![4 * h]));
                v.push(("lstm.bias_hh".into(), vec![4 * h]));
                lin(&mut v, "out.fc1", m, h + token);
                v.push(("out.ln1.weight".into(), vec![m]));
                v.push(("out.ln1.bias".into(), vec![m]));
                lin(&mut v, "out.fc2", m, m);
                v.push(("out.ln2.weight".into(), vec![m]));
                v.push(("out.ln2.bias".into(), vec![m]));
                lin(&mut v, "out.fc3", d, m);
            }
            ModelConfig::Transformer(c) => {
                let e = c.embed;
                lin(&mut v, "embed", e, token);
                for l in 0..c.layers {
                    for att in ["self_attn", "cross_attn"] {
                        for p in ["q", "k", "v", "out"] {
                            lin(&mut v, &format!("blocks.{l}.{att}.{p}"), e, e);
                        }
                    }
                    for ln in ["ln1", "ln2", "ln3"] {
                        v.push((format!("blocks.{l}.{ln}.weight"), vec![e]));
                        v.push((format!("blocks.{l}.{ln}.bias"), vec![e]));
                    }
                    lin(&mut v, &format!("blocks.{l}.ff1"), c.ff, e);
                    lin(&mut v, &format!("blocks.{l}.ff2"), e, c.ff);
                }
                lin(&mut v, "head.fc1", c.head_hidden, e);
                v.push(("head.ln.weight".into(), vec![c.head_hidden]));
                v.push(("head.ln.bias".into(), vec![c.head_hidden]));
                lin(&mut v, "head.fc2", d, c.head_hidden);
            }
        }
        if let StateKind::Semantic { modes } = self.state() {
            v.push(("face.mean".into(), vec![FRAME]));
            v.push(("face.basis".into(), vec![FRAME, modes]));
            v.push(("face.lambda".into(), vec![modes]));
            for b in ["bound.lo", "bound.hi", "bound.margin"] {
                v.push((b.into(), vec![d]));
            }
        }
        v
    }

    /// Multiply-adds per row per generated frame (the init MLP of the RNN is not counted).
    /// The semantic state's encode/decode (`136 K` each) is not counted either.
    pub fn macs_per_row_step(&self) -> usize {
        let (d, token) = (self.width(), self.token());
        match self {
            ModelConfig::Rnn(c) => {
                let (h, m) = (c.hidden, c.mlp);
                4 * h * (token + 2 * h) + m * (h + token) + m * m + d * m
            }
            ModelConfig::Transformer(c) => {
                let e = c.embed;
                // projections and feed-forward; attention over a full window counted too (q.k and a.v)
                let per_layer = 8 * e * e + 2 * e * c.ff + 2 * 2 * c.context * e;
                token * e + c.layers * per_layer + e * c.head_hidden + c.head_hidden * d
            }
        }
    }

    /// Steps after which a stream is in its steady state: the Transformer's `context` (its KV windows are
    /// then full, so every later step costs the same), 1 for the RNN. Benchmarks warm up this many.
    pub fn steady_state_steps(&self) -> usize {
        match self {
            ModelConfig::Rnn(_) => 1,
            ModelConfig::Transformer(c) => c.context,
        }
    }

    /// Bytes of per-row state one steady-state step reads and writes, weights excluded (they are shared by
    /// every row of a crowd and stay in cache at the shipped sizes): the roofline's memory traffic per
    /// row. RNN: `h`, `c` and the pool read and written, the token read, the head output written (f32).
    /// Transformer: every layer's self and cross K/V windows read in full (`context` slots of `embed`
    /// f32 each), the new K/V written, the token read and the output written.
    pub fn stream_bytes_per_row_step(&self) -> usize {
        self.stream_bytes_per_row_step_kv(crate::KvStorage::F32)
    }

    /// [`ModelConfig::stream_bytes_per_row_step`] with the KV cache held as `kv` (the window bytes of
    /// [`crate::KvStorage::window_bytes`], scales included).
    pub fn stream_bytes_per_row_step_kv(&self, kv: crate::KvStorage) -> usize {
        let (d, token) = (self.width(), self.token());
        match self {
            ModelConfig::Rnn(c) => 4 * (2 * 3 * c.hidden + token + d),
            ModelConfig::Transformer(c) => {
                let windows = c.layers * 2 * 2; // layers x (self, cross) x (K, V)
                let (e, h) = (c.embed, c.heads);
                windows * (kv.window_bytes(c.context, e, h) + kv.window_bytes(1, e, h))
                    + 4 * (token + d)
            }
        }
    }

    /// Checks that the sizes are in range (positive, `heads` divides `embed`, bounded, `modes` at most
    /// 132 = 136 minus the 4 similarity directions).
    pub fn validate(&self) -> Result<(), Error> {
        if self.state().modes() > MAX_MODES {
            return Err(Error::BadMetadata {
                key: "config",
                problem: format!(
                    "`modes` = {} is above {MAX_MODES} (an aligned 68-point shape has 132 free directions)",
                    self.state().modes()
                ),
            });
        }
        let bad = |problem: String| {
            Err(Error::BadMetadata {
                key: "config",
                problem,
            })
        };
        let check = |name: &str, v: usize, max: usize| -> Result<(), Error> {
            if v == 0 || v > max {
                return bad(format!("`{name}` = {v} is outside 1..={max}"));
            }
            Ok(())
        };
        match self {
            ModelConfig::Rnn(c) => {
                check("hidden", c.hidden, 8192)?;
                check("mlp", c.mlp, 16384)?;
            }
            ModelConfig::Transformer(c) => {
                check("embed", c.embed, 8192)?;
                check("layers", c.layers, MAX_LAYERS)?;
                check("heads", c.heads, 256)?;
                check("ff", c.ff, 65536)?;
                check("head_hidden", c.head_hidden, 65536)?;
                check("context", c.context, 1 << 20)?;
                if c.embed % c.heads != 0 {
                    return bad(format!(
                        "`heads` = {} does not divide `embed` = {}",
                        c.heads, c.embed
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Everything the metadata says about a model.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelInfo {
    /// Generator graph.
    pub kind: ModelKind,
    /// Training variant.
    pub variant: Variant,
    /// Ablation switches (empty for `none`).
    pub ablation: Vec<String>,
    /// Every size.
    pub config: ModelConfig,
    /// Face size in model space (SPEC 2), from `norm`.
    pub face_size: f32,
    /// Provenance JSON (`train` metadata), verbatim.
    pub train: String,
    /// Storage dtype of the file's tensors.
    pub dtype: Dtype,
    /// Mean reversion of a semantic velocity head (SPEC 9.5): `S' = S_ref + leak (S - S_ref) + g`;
    /// `1.0` (the default, and every landmark or delta model) is plain integration. Config key `leak`.
    pub leak: f32,
    /// The log-scale coordinate's own mean reversion (SPEC 9.5, config key `leak_scale`, a number in
    /// `[0.5, 1]`; `None` when absent: the log-scale uses [`leak`](Self::leak) like every coordinate).
    pub leak_scale: Option<f32>,
    /// The slow layer's config keys `slow_hold` and `slow_gain` (SPEC 9.8; defaults when absent). Only
    /// used when the file holds the slow layer's tensors ([`crate::Model::slow_layer`]).
    pub slow: SlowConfig,
    /// The mode origin `m` the model was trained with (SPEC 9.5; config key `mode_origin`, a number
    /// in `[0, 1]`, absent = 0; semantic models only): the origin every stream of the model uses unless
    /// [`NoiseSettings::mode_origin`](crate::NoiseSettings::mode_origin) overrides it.
    pub mode_origin: f32,
    /// The activity envelope's config keys `activity_between`, `activity_within`, `activity_tau` (SPEC
    /// 9.9; [`ActivityConfig::NONE`] when absent, semantic velocity heads only): a per-row gain on the
    /// head output when [`ActivityConfig::is_on`].
    pub activity: ActivityConfig,
}

impl ModelInfo {
    /// The state kind (landmarks or semantic with `K` modes).
    pub fn state(&self) -> StateKind {
        self.config.state()
    }

    /// `K`, the number of expression modes (0 for landmark models).
    pub fn modes(&self) -> usize {
        self.config.state().modes()
    }

    /// Info for a model built in memory (`variant gan`, no ablation, `face_size` [`DEFAULT_FACE_SIZE`](crate::landmarks::DEFAULT_FACE_SIZE)).
    pub fn new(config: ModelConfig) -> Self {
        ModelInfo {
            kind: config.kind(),
            variant: if config.output() == OutputHead::Delta {
                Variant::Delta
            } else {
                Variant::Gan
            },
            ablation: if config.pair_mixing() {
                vec![]
            } else {
                vec!["no-pair-g".into()]
            },
            config,
            face_size: crate::landmarks::DEFAULT_FACE_SIZE,
            train: "{}".into(),
            dtype: Dtype::F32,
            leak: 1.0,
            leak_scale: None,
            slow: SlowConfig::default(),
            mode_origin: 0.0,
            activity: ActivityConfig::NONE,
        }
    }
}
