//! File handling shared by the `headmotion` command-line tool and the viewer.
//!
//! - [`faces`]: read a reference face (68 landmarks) from json, npy or a landmark npz, and the
//!   built-in [`faces::MEAN_FACE`];
//! - [`assets`]: find the project root, the shipped models and the shipped faces;
//! - [`export`]: write generated streams as `.npy`, `.json`, `.csv`, `.png` (strip) or `.gif`;
//! - [`npy`]: `.npy` arrays read and written through the `npyz` crate;
//! - [`bench`]: the `bench` command (step time through the public API);
//! - [`generate`]: run a model on a face for a number of frames (the `generate` command).
//!
//! Coordinates, landmark order and frame rate are those of docs/SPEC.md section 1.

pub mod assets;
pub mod bench;
pub mod draw;
pub mod error;
pub mod export;
pub mod faces;
pub mod generate;
pub mod npy;

pub use error::Error;
