//! The `headmotion` command-line tool as a library (its binary is `src/main.rs`):
//!
//! - [`generate`]: run a model on a face for a number of frames (the `generate` command);
//! - [`mod@bench`]: the `bench` command (step time through the public API);
//! - [`progress`]: the progress line of long `generate` and `render` runs;
//! - [`render`]: the `render` command's reading step (an `.npy` of frames as streams to draw).
//!
//! The file handling it shares with the viewer lives in the `headmotion-files` crate and is
//! re-exported here under its old paths ([`assets`], [`error`], [`export`], [`faces`], [`npy`]), so
//! `headmotion_cli::faces::...` keeps working.

pub mod bench;
pub mod generate;
pub mod progress;
pub mod render;

pub use headmotion_files::{assets, error, export, faces, npy, Error};
