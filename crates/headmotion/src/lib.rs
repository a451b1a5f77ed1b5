//! GPU-free, real-time head motion: SUHMo generators (Airale et al. 2022) on hand-written CPU kernels.
//!
//! From one still face (68 landmarks) the crate generates an endless, natural landmark stream at 25 fps
//! with the LSTM (SUHMo-RNN) or Transformer (SUHMo-Transformer) generator trained by `training/`.
//!
//! With the opt-in feature `bundled` (`headmotion = { ..., features = ["bundled"] }`) the shipped
//! models and faces are compiled in (module `bundled`), so a game needs no file path:
//!
//! ```
//! # #[cfg(feature = "bundled")] {
//! use headmotion::{Animator, Crowd, CharacterSpec, Face, Model, NoiseSettings};
//!
//! let model = Model::bundled(); // the shipped SUHMo-RNN, compiled in (feature `bundled`)
//! let face = Face::bundled("face1")?; // or Face::from_points(&your_68_points_in_pixels)?
//! let mut one = Animator::new(model.clone(), &face, 7, NoiseSettings::default())?;
//! let next: [[f32; 2]; 68] = *one.step(); // every step is 1/25 s
//! let specs = (0..64).map(|seed| CharacterSpec::new(face.clone(), seed)).collect();
//! let mut crowd = Crowd::with_threads(model, specs, 2)?; // both cores, the same frames as one
//! crowd.step();
//! let drawn = crowd.frame_at(63, 0.4); // 40% of the way to the newest frame: render-rate motion
//! assert!(drawn.iter().chain(&next).all(|p| p[0].is_finite()));
//! # }
//! # Ok::<(), headmotion::Error>(())
//! ```
//!
//! **Licence of the weights:** the crate's code is MIT OR Apache-2.0, but the bundled weights and
//! reference faces are derived from third-party research footage and are for research and
//! non-commercial use only. Without the feature (the default) none of them is compiled in, and
//! `Model::load("my-model.safetensors")` reads a weights file of your own.
//!
//! Two state kinds (docs/SPEC.md section 9, [`StateKind`]): version-1 files and `state = "landmarks"`
//! step the 136 normalised coordinates (the paper's graph); `state = "semantic"` (weights format
//! version 2) steps `[dx, dy, dls, droll, a_1 .. a_K]`, the pose relative to the reference face plus
//! `K` expression coefficients of the model's [`FaceModel`] ([`state`]), so the identity (who the
//! face is, its size and shape) is fixed by construction and every coordinate passes a smooth bound
//! at its measured real range. Both return the same landmark frames; semantic models also count how
//! often the bound engaged per character ([`Crowd::bound_engaged`]), which a good model almost never
//! does. A semantic model may also carry a slow sway layer ([`slow`], SPEC 9.8): a small VAR process
//! at 5 knots per second per row, added to the state before the bound, whose amplitude is the noise
//! setting [`NoiseSettings::slow`] (0 = off, frames bit-identical to the model without it), and an
//! activity envelope ([`activity`], SPEC 9.9): a per-row gain on a velocity head's output, so
//! characters differ in liveliness and move in bursts, scaled by [`NoiseSettings::activity`] (0 = off,
//! likewise bit-identical). Frames are also offered as [`glam::Vec2`] points:
//!
//! ```
//! use headmotion::{Animator, Face, Model, ModelConfig, ModelKind, NoiseSettings, StateKind, landmarks};
//!
//! // a random semantic model (K = 16 modes); real ones come from `python -m training.export`
//! let cfg = ModelConfig::cpu(ModelKind::Rnn).with_state(StateKind::Semantic { modes: 16 });
//! let model = Model::random(cfg, 1)?; // a Model, as from Model::load: Animator::new takes it as is
//! assert_eq!(model.config().width(), 4 + 16);
//! let face = Face::from_points(&landmarks::template_face())?;
//! let mut a = Animator::new(model, &face, 7, NoiseSettings::default())?;
//! a.step();
//! let points: [headmotion::glam::Vec2; 68] = a.frame_vec2();
//! assert_eq!([points[30].x, points[30].y], a.frame()[30]);
//! let (state, busy) = (a.state(), a.bound_engaged()); // 20 floats; steps with the bound engaged
//! assert!(state.len() == 20 && busy <= 1);
//! # Ok::<(), headmotion::Error>(())
//! ```
//!
//! Conventions (docs/SPEC.md): points in iBUG/dlib order ([`landmarks`]); frames interleaved
//! `[x0, y0, x1, y1, ...]`; model space puts the reference face's bounding box centre at (0.5, 0.5) with
//! size `face_size` ([`Face`]); rows `2i, 2i+1` of a batch are partners ([`Generator`]).
//!
//! Layers, each importing only those below it (`python scripts/import_graph.py` draws the graph and
//! finds no circle): [`landmarks`], [`limits`], [`latent`] and the allocation helpers at the bottom ->
//! [`kernels`] (free functions over slices, each with a naive reference; the number [`kernels::codec`]s,
//! the [`kernels::kv_cache`] layout, CPU detection in [`kernels::cpu`]) -> [`Error`] -> [`tensors`],
//! [`noise`], [`activity`], [`slow`] and [`state`] (the [`FaceModel`]: alignment, encoding, decoding,
//! bounds) -> [`config`] (what a model is: kinds, sizes, the cost model, [`ModelInfo`]) -> [`format`](mod@format)
//! (the versioned safetensors file, versions 1 and 2; [`weights`] keeps the former combined module)
//! -> [`rnn`], [`transformer`] -> [`Model`] (validated packed weights) -> [`Generator`] (batched
//! model-space stepping in the model's state, teacher forcing, bound counts, taps for parity tests;
//! [`Model::load`] sits above it, since the load runs one roll-out) -> [`Crowd`] / [`Animator`]
//! (faces, seeds, augmentation noise, face coordinates). `bench` (cargo feature `bench`) measures
//! all of it.

pub mod activity;
mod alloc;
pub mod animator;
#[cfg(feature = "bench")]
pub mod bench;
#[cfg(feature = "bundled")]
pub mod bundled;
pub mod config;
pub mod error;
pub mod face;
pub mod format;
pub mod generator;
pub mod kernels;
pub mod landmarks;
pub mod latent;
mod layers;
pub mod limits;
mod load;
pub mod model;
pub mod noise;
mod pool;
pub mod rnn;
pub mod slow;
pub mod state;
pub mod tensors;
pub mod transformer;
pub mod weights;

pub use activity::ActivityConfig;
pub use animator::{Animator, CharacterSpec, Crowd};
pub use config::{
    Latent, ModelConfig, ModelInfo, ModelKind, OutputHead, RnnConfig, StateKind, TransformerConfig,
    Variant,
};
pub use error::Error;
pub use face::Face;
pub use generator::Generator;
/// The glam version the crate's `Vec2` points come from (re-exported so callers use the same one).
pub use glam;
pub use kernels::codec::Dtype;
pub use kernels::kv_cache::KvStorage;
pub use kernels::linear::{KernelPath, WeightStorage};
pub use model::Model;
pub use noise::NoiseSettings;
pub use slow::{SlowConfig, SlowWeights};
pub use state::{FaceModel, Pose};
