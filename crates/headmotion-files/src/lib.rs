//! File handling shared by the `headmotion` command-line tool and the viewer (neither depends on the
//! other; both depend on this crate).
//!
//! - [`faces`]: read a reference face (68 landmarks) from json, npy or a landmark npz, and the
//!   built-in [`faces::MEAN_FACE`];
//! - [`assets`]: find the project root, the shipped models and the shipped faces;
//! - [`export`]: write generated streams as `.npy`, `.json`, `.csv`, `.png` (strip) or `.gif` (the
//!   pictures drawn by `headmotion-render`, framed on the model window of `headmotion::face`);
//! - [`npy`]: `.npy` arrays read and written through the `npyz` crate.
//!
//! Coordinates, landmark order and frame rate are those of docs/SPEC.md section 1
//! (`headmotion::landmarks`).

pub mod assets;
pub mod error;
pub mod export;
pub mod faces;
pub mod npy;

pub use error::Error;
