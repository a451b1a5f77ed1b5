//! Frames written as pictures: a crowd's animation, one grid picture per frame ([`CrowdGif`]), and
//! a strip of one character's frames ([`save_strip`]).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::draw::{render_grid, render_strip};
use crate::gif::{GifEncoder, GifOptions};
use crate::layout::Grid;
use crate::mapping::Coords;
use crate::png::save_png;
use crate::{Error, Style};

/// Cell side in pixels of a [`save_strip`] strip.
pub const STRIP_CELL: u32 = 128;

/// Frames side by side in [`STRIP_CELL`]-pixel cells, mapped with `coords`, saved as a PNG.
///
/// # Errors
/// As [`render_strip`] and [`save_png`].
pub fn save_strip(
    path: impl AsRef<Path>,
    frames: &[&[[f32; 2]]],
    coords: Coords,
    style: &Style,
) -> Result<(), Error> {
    let img = render_strip(frames, (STRIP_CELL, STRIP_CELL), 1, coords, style)?;
    save_png(img.as_ref(), path)
}

/// Cell side in pixels of a [`CrowdGif`] with `cols` columns: 512 px across in all, each cell 48 to
/// 256 px (a 1-character GIF is 256 px).
fn gif_cell(cols: usize) -> u32 {
    (512 / cols.max(1) as u32).clamp(48, 256)
}

/// A GIF of a crowd being written, one picture per [`CrowdGif::push`]: the faces in a
/// [`Grid::square`] of cells 512 / cols pixels wide (48 to 256 px), at 25 fps with the style's fixed palette
/// ([`GifOptions::for_style`]), lines thinned for small cells ([`Style::for_cell`]).
pub struct CrowdGif<W: Write> {
    enc: GifEncoder<W>,
    style: Style,
    grid: Grid,
    cell: u32,
}

impl CrowdGif<BufWriter<File>> {
    /// Creates the file `path` for pictures of `faces` faces.
    ///
    /// # Errors
    /// As [`GifEncoder::create`].
    pub fn create(path: impl AsRef<Path>, faces: usize, style: &Style) -> Result<Self, Error> {
        let grid = Grid::square(faces);
        let cell = gif_cell(grid.cols);
        let style = style.for_cell(cell);
        let enc = GifEncoder::create(path, &GifOptions::for_style(&style))?;
        Ok(CrowdGif {
            enc,
            style,
            grid,
            cell,
        })
    }
}

impl<W: Write> CrowdGif<W> {
    /// Draws the next picture, `faces` in grid order mapped with `coords`, and encodes it.
    ///
    /// # Errors
    /// As [`render_grid`] and [`GifEncoder::push`].
    pub fn push(&mut self, faces: &[&[[f32; 2]]], coords: Coords) -> Result<(), Error> {
        let img = render_grid(
            self.cell * self.grid.cols as u32,
            self.cell * self.grid.rows as u32,
            faces,
            Some(self.grid.cols as u32),
            coords,
            &self.style,
        )?;
        self.enc.push(img.as_ref())
    }

    /// Completes the file and returns the writer.
    ///
    /// # Errors
    /// As [`GifEncoder::finish`].
    pub fn finish(self) -> Result<W, Error> {
        self.enc.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gif_cells_span_512_pixels_within_48_to_256() {
        assert_eq!([gif_cell(1), gif_cell(3), gif_cell(16)], [256, 170, 48]);
    }
}
