//! GPU-free, real-time head motion: SUHMo generators (Airale et al. 2022) on hand-written CPU kernels.
//!
//! From one still face (68 landmarks) the crate generates an endless, natural landmark stream at 25 fps
//! with the LSTM (SUHMo-RNN) or Transformer (SUHMo-Transformer) generator trained by `training/`.
//!
//! ```
//! use std::sync::Arc;
//! use headmotion::{Animator, Crowd, CharacterSpec, Face, Model, NoiseSettings, landmarks};
//!
//! let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/models/suhmo-rnn.safetensors");
//! let model = Arc::new(Model::load(path)?);
//! let face = Face::from_points(&landmarks::template_face())?;
//! let mut one = Animator::new(model.clone(), &face, 7, NoiseSettings::default())?;
//! let next: [[f32; 2]; 68] = *one.step();
//! let specs = (0..64).map(|seed| CharacterSpec::new(face.clone(), seed)).collect();
//! let mut crowd = Crowd::new(model, specs)?;
//! crowd.step();
//! assert!(crowd.frame(63).iter().chain(&next).all(|p| p[0].is_finite()));
//! # Ok::<(), headmotion::Error>(())
//! ```
//!
//! Conventions (docs/SPEC.md): points in iBUG/dlib order ([`landmarks`]); frames interleaved
//! `[x0, y0, x1, y1, ...]`; model space puts the reference face's bounding box centre at (0.5, 0.5) with
//! size `face_size` ([`Face`]); rows `2i, 2i+1` of a batch are partners ([`Generator`]).
//!
//! Layers: [`kernels`] (free functions over slices, each with a naive reference) -> [`weights`] (the
//! versioned safetensors format) -> [`Model`] (validated packed weights; [`rnn`], [`transformer`]) ->
//! [`Generator`] (batched model-space stepping, teacher forcing, taps for parity tests) -> [`Crowd`] /
//! [`Animator`] (faces, seeds, augmentation noise, face coordinates). [`bench`] measures all of it.

pub mod animator;
pub mod bench;
pub mod error;
pub mod face;
pub mod generator;
pub mod kernels;
pub mod landmarks;
pub mod model;
pub mod noise;
pub mod rnn;
pub mod transformer;
pub mod weights;

pub use animator::{Animator, CharacterSpec, Crowd};
pub use error::Error;
pub use face::Face;
pub use generator::Generator;
pub use kernels::linear::{KernelPath, WeightStorage};
pub use model::Model;
pub use noise::NoiseSettings;
pub use weights::{
    Dtype, ModelConfig, ModelInfo, ModelKind, OutputHead, RnnConfig, TransformerConfig, Variant,
};
