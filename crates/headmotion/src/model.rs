//! [`Model`]: validated weights of one generator, shareable between any number of animators and crowds.

use crate::activity::ActivityConfig;
use crate::config::{
    Latent, ModelConfig, ModelInfo, ModelKind, OutputHead, RnnConfig, StateKind, TransformerConfig,
};
use crate::error::Error;
use crate::format;
use crate::kernels::codec::Dtype;
use crate::kernels::kv_cache::KvStorage;
use crate::kernels::linear::{KernelPath, PackedLinear, WeightStorage};
use crate::rnn::RnnWeights;
use crate::slow::{SlowConfig, SlowWeights};
use crate::state::FaceModel;
use crate::tensors::TensorSet;
use crate::transformer::TransformerWeights;

/// The largest weights file [`Model::load`] reads (256 MiB; the paper-size models are 30-60 MB in f32).
pub const MAX_MODEL_BYTES: u64 = 256 << 20;

/// Frames of the roll-out from the mean face that [`Model::from_bytes`] runs once and requires finite.
pub const ROLLOUT_FRAMES: usize = 200;

/// The packed weights of either generator.
// One per model (shared behind an `Arc`), matched once per step: boxing would only add an indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub(crate) enum Net {
    Rnn(RnnWeights),
    Transformer(TransformerWeights),
}

/// A loaded generator: metadata plus validated, packed weights. Immutable and `Send + Sync`. Built by
/// [`Model::load`], [`Model::from_bytes`], [`Model::random`] (and `Model::bundled` with the feature
/// `bundled`), changed by the `with_*` builders: all return a `Model`. [`Crowd::new`](crate::Crowd::new),
/// [`Animator::new`](crate::Animator::new) and [`Generator::new`](crate::Generator::new) take it as it
/// is (moved in) or as an `Arc<Model>`, to share one copy of the weights between several of them.
#[derive(Clone, Debug)]
pub struct Model {
    info: ModelInfo,
    pub(crate) net: Net,
    /// The face model of a semantic model (SPEC 9.2); `None` for landmark models.
    face: Option<FaceModel>,
    /// The slow layer of a semantic model that has one (SPEC 9.8).
    slow: Option<SlowWeights>,
    /// Rows per block of a step ([`crate::rnn::BLOCK_ROWS`] unless [`Model::with_block_rows`]).
    block_rows: usize,
    /// How a Transformer's KV cache holds its values ([`Model::with_kv_storage`]).
    kv_storage: KvStorage,
}

impl Model {
    /// A model with seeded random weights of the right shapes (benchmarks and tests; it moves, but not
    /// like a head). A semantic config gets a random valid face model ([`FaceModel::random`]). No
    /// roll-out check (a [`Crowd`](crate::Crowd) still restarts a character that turns non-finite).
    pub fn random(config: ModelConfig, seed: u64) -> Result<Model, Error> {
        config.validate()?;
        let tensors = format::random_tensors(&config, seed);
        let face = format::face_model_of(&config, &tensors)?;
        Ok(Model::from_tensors(
            ModelInfo::new(config),
            &tensors,
            face,
            None,
        ))
    }

    /// A copy with the slow layer `slow` (SPEC 9.8; `None` removes it) stepped with `config` (frames
    /// per knot, gain): what a file with the `slow.*` tensors and the config keys `slow_hold` /
    /// `slow_gain` loads as (tests build one with [`SlowWeights::random`]).
    ///
    /// Errors: [`Error::SlowLayerSize`] when the model is not semantic or the layer is wider than its
    /// state; [`Error::BadMetadata`] (key `config`) when `config.hold` is not in 1..=1000 or
    /// `config.gain` not in `[0, 4]`.
    pub fn with_slow_layer(
        &self,
        slow: Option<SlowWeights>,
        config: SlowConfig,
    ) -> Result<Model, Error> {
        if let Some(w) = &slow {
            let d = if self.face.is_some() {
                self.config().width()
            } else {
                0
            };
            if w.width() > d {
                return Err(Error::SlowLayerSize {
                    order: w.order(),
                    width: w.width(),
                    state_width: d,
                });
            }
        }
        if !(1..=crate::slow::MAX_HOLD).contains(&config.hold)
            || !(0.0..=crate::slow::MAX_GAIN).contains(&config.gain)
        {
            return Err(Error::BadMetadata {
                key: "config",
                problem: format!(
                    "`slow_hold` = {} must be in 1..={} and `slow_gain` = {} in [0, {}]",
                    config.hold,
                    crate::slow::MAX_HOLD,
                    config.gain,
                    crate::slow::MAX_GAIN
                ),
            });
        }
        let mut m = self.clone();
        m.slow = slow;
        m.info.slow = config;
        Ok(m)
    }

    /// A copy with the activity envelope `config` (SPEC 9.9; [`ActivityConfig::NONE`] removes it): what a
    /// file with the config keys `activity_between` / `activity_within` / `activity_tau` loads as.
    ///
    /// Errors: [`Error::BadMetadata`] (key `config`) when a value is out of its range or the envelope is
    /// on for a landmark model or a delta head.
    pub fn with_activity(&self, config: ActivityConfig) -> Result<Model, Error> {
        config.validate()?;
        format::check_activity_head(&config, &self.info.config)?;
        let mut m = self.clone();
        m.info.activity = config;
        Ok(m)
    }

    pub(crate) fn from_tensors(
        info: ModelInfo,
        t: &TensorSet,
        face: Option<FaceModel>,
        slow: Option<SlowWeights>,
    ) -> Model {
        let net = match info.config {
            ModelConfig::Rnn(c) => Net::Rnn(RnnWeights::from_tensors(c, t)),
            ModelConfig::Transformer(c) => Net::Transformer(TransformerWeights::from_tensors(c, t)),
        };
        let model = Model {
            info,
            net,
            face,
            slow,
            block_rows: crate::rnn::BLOCK_ROWS,
            kv_storage: KvStorage::F32,
        };
        if model.info.dtype == Dtype::F16
            && matches!(
                KernelPath::Auto.resolve(),
                KernelPath::Avx512 | KernelPath::Avx2
            )
        {
            model.with_storage(WeightStorage::F16)
        } else {
            model
        }
    }

    fn layers(&self) -> Vec<&PackedLinear> {
        match &self.net {
            Net::Rnn(w) => w.layers(),
            Net::Transformer(w) => w.layers(),
        }
    }

    /// A copy whose weight matrices are held as `storage` (biases, LayerNorms and all arithmetic stay
    /// f32). `F16` halves the bytes streamed per step, which is what bounds one or two characters of
    /// the paper sizes; it is exact for weights loaded from an f16 file and rounds f32 weights to the
    /// nearest half otherwise. On the portable path half weights are widened in software (slower).
    pub fn with_storage(&self, storage: WeightStorage) -> Model {
        let mut m = self.clone();
        let layers = match &mut m.net {
            Net::Rnn(w) => w.layers_mut(),
            Net::Transformer(w) => w.layers_mut(),
        };
        for l in layers {
            *l = l.with_storage(storage);
        }
        m
    }

    /// A copy whose kernels all run on `path` (linear layers, LSTM cell, LayerNorm, attention, decode):
    /// [`KernelPath::Portable`] forces the portable code whatever the CPU (the reference of the other
    /// paths; the parity tests run every fixture through every path the CPU has), and an AVX-512
    /// machine can run (and time) the AVX2 path. A path the CPU lacks steps down to the best one
    /// below it ([`KernelPath::resolve`]). The environment variable
    /// [`crate::kernels::cpu::KERNELS_ENV`] (`HEADMOTION_KERNELS=avx512|avx2|portable`) sets what
    /// [`KernelPath::Auto`] means for every model of a process.
    pub fn with_kernel_path(&self, path: KernelPath) -> Model {
        let mut m = self.clone();
        let layers = match &mut m.net {
            Net::Rnn(w) => w.layers_mut(),
            Net::Transformer(w) => w.layers_mut(),
        };
        for l in layers {
            *l = l.with_path(path);
        }
        m
    }

    /// This model with generator steps run in blocks of `rows` rows (rounded up to whole pairs, at least
    /// one pair; the default is [`crate::rnn::BLOCK_ROWS`] = [`crate::transformer::BLOCK_ROWS`]): a block
    /// goes through the whole network before the next starts, so its activations stay in cache. Frames
    /// are bit-identical for every block size; only speed changes (`headmotion bench --block-rows`).
    pub fn with_block_rows(&self, rows: usize) -> Model {
        let mut m = self.clone();
        m.block_rows = rows.max(2).next_multiple_of(2);
        m
    }

    /// Rows per block of a generator step (see [`Model::with_block_rows`]).
    pub fn block_rows(&self) -> usize {
        self.block_rows
    }

    /// This model with a Transformer's KV cache held as `storage` by every generator built from it.
    /// The bytes a crowd step streams bound large crowds: [`KvStorage::F16`] halves them (131 KB to
    /// 65 KB per row of the shipped model), [`KvStorage::I8`] takes 37 KB (bytes and a half scale per
    /// slot and head; read by the AVX-512 kernel with heads of 16, else dequantised to f32 a window at
    /// a time). Each cached key and
    /// value is rounded (F16) or quantised (I8), so frames move away from f32's: `tests/api.rs` bounds 60
    /// frames under 0.5 px (F16) and 1 px (I8) on 700-px faces, and over 10 minutes of 64 characters the
    /// motion statistics change by 0.7% (F16) and 0.8% (I8), against 8.3% for re-drawing the seeds
    /// (`reports/bench/kv_storage.md`). Speed: `reports/bench/v2/compare.md`, columns `crate-f16kv`,
    /// `crate-i8kv`. The PyTorch parity holds only for the default [`KvStorage::F32`]. No effect on RNNs.
    pub fn with_kv_storage(&self, storage: KvStorage) -> Model {
        let mut m = self.clone();
        m.kv_storage = storage;
        m
    }

    /// How a Transformer's KV cache holds its values (see [`Model::with_kv_storage`]).
    pub fn kv_storage(&self) -> KvStorage {
        self.kv_storage
    }

    /// The kernel path this model was given ([`Model::with_kernel_path`]; `Auto` by default). What runs
    /// is its [`KernelPath::resolve`].
    pub fn kernel_path(&self) -> KernelPath {
        // one layer's path (`with_kernel_path` sets them all); no allocation: the step reads it
        match &self.net {
            Net::Rnn(w) => w.path(),
            Net::Transformer(w) => w.path(),
        }
    }

    /// How the weight matrices are held in memory (the storage of the first layer; all layers share it).
    pub fn storage(&self) -> WeightStorage {
        self.layers()
            .first()
            .map(|l| l.storage())
            .unwrap_or(WeightStorage::F32)
    }

    /// Bytes held by the packed weights, biases and LayerNorm parameters.
    pub fn weight_bytes(&self) -> usize {
        let norms = match &self.net {
            Net::Rnn(w) => w.norm_bytes(),
            Net::Transformer(w) => w.norm_bytes(),
        };
        self.layers().iter().map(|l| l.bytes()).sum::<usize>() + norms
    }

    /// What the metadata says: kind, variant, ablation, sizes, face size, provenance, dtype.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The model's sizes.
    pub fn config(&self) -> &ModelConfig {
        &self.info.config
    }

    /// The state kind (landmarks or semantic with `K` modes, SPEC 9.1).
    pub fn state(&self) -> StateKind {
        self.info.config.state()
    }

    /// The face model (mean, basis, variances, bounds) of a semantic model; `None` for landmarks.
    pub fn face_model(&self) -> Option<&FaceModel> {
        self.face.as_ref()
    }

    /// The slow layer (SPEC 9.8) of a semantic model that has one; its frames per knot and gain are
    /// [`ModelInfo::slow`].
    pub fn slow_layer(&self) -> Option<&SlowWeights> {
        self.slow.as_ref()
    }

    /// Multiply-adds per row per generated frame.
    pub fn macs_per_row_step(&self) -> usize {
        self.info.config.macs_per_row_step()
    }

    /// Bytes of per-row state a step streams with this model's KV storage (see
    /// [`ModelConfig::stream_bytes_per_row_step`]).
    pub fn stream_bytes_per_row_step(&self) -> usize {
        self.info
            .config
            .stream_bytes_per_row_step_kv(self.kv_storage)
    }
}

/// Named size presets (mirrors `training.models.PRESETS`).
impl ModelConfig {
    /// Paper sizes: RNN `H = M = 1024`; Transformer `E 272, L 6, NH 8, F 1024, M 1024`, context 128.
    pub fn paper(kind: ModelKind) -> ModelConfig {
        match kind {
            ModelKind::Rnn => ModelConfig::Rnn(RnnConfig {
                hidden: 1024,
                mlp: 1024,
                output: OutputHead::Velocity,
                pair_mixing: true,
                state: StateKind::Landmarks,
                latent: Latent::NONE,
            }),
            ModelKind::Transformer => ModelConfig::Transformer(TransformerConfig {
                embed: 272,
                layers: 6,
                heads: 8,
                ff: 1024,
                head_hidden: 1024,
                context: 128,
                output: OutputHead::Velocity,
                pair_mixing: true,
                state: StateKind::Landmarks,
                latent: Latent::NONE,
            }),
        }
    }

    /// The small CPU preset (the shipped size): RNN `H = M = 128`; Transformer `E 64, L 2, NH 4, F 128,
    /// M 128`, context 64.
    pub fn cpu(kind: ModelKind) -> ModelConfig {
        match kind {
            ModelKind::Rnn => ModelConfig::Rnn(RnnConfig {
                hidden: 128,
                mlp: 128,
                output: OutputHead::Velocity,
                pair_mixing: true,
                state: StateKind::Landmarks,
                latent: Latent::NONE,
            }),
            ModelKind::Transformer => ModelConfig::Transformer(TransformerConfig {
                embed: 64,
                layers: 2,
                heads: 4,
                ff: 128,
                head_hidden: 128,
                context: 64,
                output: OutputHead::Velocity,
                pair_mixing: true,
                state: StateKind::Landmarks,
                latent: Latent::NONE,
            }),
        }
    }
}
