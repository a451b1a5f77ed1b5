//! `headmotion-render`: draws 68-point face landmarks (iBUG/dlib order, `docs/SPEC.md`
//! section 1) with [tiny-skia](https://docs.rs/tiny-skia) and exports PNG images, PNG strips
//! and animated GIFs. It does not depend on the generator: it takes plain `&[[f32; 2]]` frames
//! of 68 points, so viewers and games can use it alone.
//!
//! ```no_run
//! use headmotion_render::{render_face, save_png, Coords, Style};
//! # fn main() -> Result<(), headmotion_render::Error> {
//! let face: Vec<[f32; 2]> = vec![[0.5, 0.5]; 68]; // normalised landmarks
//! let img = render_face(256, 256, &face, Coords::Normalised, &Style::default())?;
//! save_png(img.as_ref(), "face.png")?;
//! # Ok(()) }
//! ```
//!
//! - Coordinates: x right, y down. [`Coords`] says what the numbers mean (model space, pixels
//!   of a source image, fit the face, or an explicit source rectangle); [`Viewport`] is the target
//!   rectangle; the aspect ratio is always kept (letterboxed).
//! - Crowds: [`Grid`] and [`CrowdLayout`] lay faces out ([`render_grid`], [`render_crowd`]);
//!   [`CrowdGif`] writes a crowd's animation picture by picture, [`save_strip`] a strip of frames.
//! - Regions ([`regions`]): jaw and brows as polylines, nose bridge and base, eyes and lips
//!   as closed loops, one colour per [`Part`] ([`Style`]).
//! - Bad input never panics: non-finite points break their polylines, points far off the
//!   canvas are clipped, wrong counts and impossible sizes are [`Error`]s.

mod clip;
mod draw;
mod error;
mod export;
mod gif;
mod layout;
mod mapping;
mod png;
mod regions;
mod style;

pub use crate::draw::{
    draw_face, new_canvas, render_crowd, render_face, render_grid, render_scene, render_strip,
    MAX_PIXELS, MAX_SIDE,
};
pub use crate::error::Error;
pub use crate::export::{save_strip, CrowdGif, STRIP_CELL};
pub use crate::gif::{
    write_gif, write_gif_with, GifEncoder, GifOptions, GifPalette, Palette, DEFAULT_FPS,
};
pub use crate::layout::{CrowdLayout, Grid};
pub use crate::mapping::{Coords, Viewport, FIT_MARGIN};
pub use crate::png::{save_png, to_rgba8, write_png};
pub use crate::regions::{
    points_from_interleaved, regions, Part, Region, INNER_LIPS_REGION, LANDMARKS, LEFT_EYE_REGION,
    OUTER_LIPS_REGION, RIGHT_EYE_REGION,
};
pub use crate::style::{Portrait, Style, MAX_STYLE_PX};
pub use tiny_skia;
