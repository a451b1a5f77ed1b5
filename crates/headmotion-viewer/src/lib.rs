//! The headmotion viewer: live SUHMo head motion in an egui window.
//!
//! [`ViewerApp`] holds all state and draws one frame per [`ViewerApp::ui`] call, so the UI tests
//! drive it headless with `egui_kittest`; `main.rs` only opens the window.
//!
//! - The animation advances on a fixed 25 fps timestep ([`clock::FixedStep`]), independent of
//!   the display's refresh rate, times the playback speed.
//! - Controls: model picker (every `*.safetensors` in `assets/models/`, baselines included; the
//!   test models of `tests/fixtures/` with a note when none is shipped) and a model-file field;
//!   reference-face picker (the shipped faces, the built-in mean face) and a face-file field
//!   (json, npy or landmark npz); seed and "New seed"; the augmentation-noise sliders of
//!   docs/SPEC.md section 6 (partner flip probability, rescale minimum, translation range,
//!   initial velocity); Play / Pause, Step, Restart, playback speed; crowd mode with 1 to 256
//!   characters and the measured step time; "Show partner"; "Export GIF" of the next N seconds;
//!   a live plot of head speed ([`plot`]).
//! - Errors (a bad file, a model that does not load) are shown in the window; nothing panics.
//! - The command line ([`args::Args`], clap): `--assets`, `--model`, `--face` as in the `headmotion`
//!   CLI, and the starting values of some sliders; a bad name or file is an [`args::Error`] printed
//!   before the window opens.

pub mod app;
pub mod args;
pub mod clock;
pub mod plot;
pub mod sim;

pub use app::ViewerApp;
