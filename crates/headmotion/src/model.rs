//! [`Model`]: validated weights of one generator, shareable between any number of animators and crowds.

use std::path::Path;

use crate::error::Error;
use crate::rnn::RnnWeights;
use crate::transformer::TransformerWeights;
use crate::weights::{
    self, ModelConfig, ModelInfo, ModelKind, OutputHead, RnnConfig, TransformerConfig,
};

/// The packed weights of either generator.
#[derive(Clone, Debug)]
pub(crate) enum Net {
    Rnn(RnnWeights),
    Transformer(TransformerWeights),
}

/// A loaded generator: metadata plus validated, packed weights. Immutable; share it with `Arc<Model>`
/// (it is `Send + Sync`). Built by [`Model::load`], [`Model::from_bytes`] or [`Model::random`].
#[derive(Clone, Debug)]
pub struct Model {
    info: ModelInfo,
    pub(crate) net: Net,
}

impl Model {
    /// Loads a `headmotion-weights` safetensors file (SPEC 7).
    ///
    /// Errors: [`Error::Io`] if unreadable, then every error of [`Model::from_bytes`].
    pub fn load(path: impl AsRef<Path>) -> Result<Model, Error> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Model::from_bytes(&bytes)
    }

    /// Parses and validates weights held in memory.
    ///
    /// Errors: [`Error::Corrupt`] (not safetensors, truncated), [`Error::WrongFormat`],
    /// [`Error::WrongVersion`], [`Error::WrongKind`], [`Error::BadMetadata`] (variant, config sizes, norm),
    /// [`Error::MissingTensor`], [`Error::UnexpectedTensor`], [`Error::WrongShape`], [`Error::WrongDtype`],
    /// [`Error::NonFinite`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Model, Error> {
        let (info, tensors) = weights::read(bytes)?;
        Ok(Model::from_tensors(info, &tensors))
    }

    /// A model with seeded random weights of the right shapes (benchmarks and tests; it moves, but not
    /// like a head).
    pub fn random(config: ModelConfig, seed: u64) -> Result<Model, Error> {
        config.validate()?;
        let tensors = weights::random_tensors(&config, seed);
        Ok(Model::from_tensors(ModelInfo::new(config), &tensors))
    }

    fn from_tensors(info: ModelInfo, t: &weights::TensorSet) -> Model {
        let net = match info.config {
            ModelConfig::Rnn(c) => Net::Rnn(RnnWeights::from_tensors(c, t)),
            ModelConfig::Transformer(c) => Net::Transformer(TransformerWeights::from_tensors(c, t)),
        };
        Model { info, net }
    }

    /// What the metadata says: kind, variant, ablation, sizes, face size, provenance, dtype.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The model's sizes.
    pub fn config(&self) -> &ModelConfig {
        &self.info.config
    }

    /// Multiply-adds per row per generated frame.
    pub fn macs_per_row_step(&self) -> usize {
        self.info.config.macs_per_row_step()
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
            }),
        }
    }
}
