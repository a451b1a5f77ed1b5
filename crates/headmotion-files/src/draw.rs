//! Drawing generated streams with `headmotion-render`: the `.png` strip and the `.gif`.

use std::path::Path;

use headmotion_render::{
    render_grid, render_strip, save_png, Coords, GifEncoder, GifOptions, Style,
};

use crate::error::Error;
use crate::faces::Points;

/// Face size in model space (docs/SPEC.md section 2, the metadata default).
pub const MODEL_FACE_SIZE: f32 = 0.45;

/// The model-space unit square expressed in the face's own coordinates: the square of side
/// `size / face_size` centred on the reference face's bounding-box centre (`size` = the box's
/// larger side). Drawing every frame through it shows the motion at the model's scale, the
/// reference face covering `face_size` of the side. Falls back to [`Coords::Normalised`] for a
/// degenerate face.
pub fn model_window(reference: &Points, face_size: f32) -> Coords {
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in reference {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let size = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    let side = size / face_size.max(1e-3);
    if !(side.is_finite() && side > 0.0) {
        return Coords::Normalised;
    }
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    Coords::Source {
        x: cx - side / 2.0,
        y: cy - side / 2.0,
        width: side,
        height: side,
    }
}

/// The renderer's error as this crate's: its I/O error already names the file, so it becomes an
/// [`Error::Write`] (the path said once); the others are worded after `cannot write PATH:`.
fn render_err(path: &Path, e: headmotion_render::Error) -> Error {
    match e {
        headmotion_render::Error::Io { source, .. } => crate::error::write_err(path, source),
        e => Error::Render {
            path: path.to_path_buf(),
            reason: e.to_string(),
        },
    }
}

/// A strip of frames `0, every, 2 every, ...` of `frames`, 128 px cells.
pub(crate) fn write_strip(
    path: &Path,
    frames: &[Points],
    every: usize,
    style: &Style,
) -> Result<(), Error> {
    let coords = model_window(&frames[0], MODEL_FACE_SIZE);
    let refs: Vec<&[[f32; 2]]> = frames.iter().map(|f| f.as_slice()).collect();
    let img =
        render_strip(&refs, (128, 128), every, coords, style).map_err(|e| render_err(path, e))?;
    save_png(img.as_ref(), path).map_err(|e| render_err(path, e))
}

/// Cell side in pixels of a GIF grid with `cols` columns (a 1-character GIF is 256 px).
pub fn gif_cell(cols: usize) -> u32 {
    (512 / cols.max(1) as u32).clamp(48, 256)
}

/// A 25 fps GIF being written: several characters are laid out in a grid, one picture per frame
/// encoded as soon as every character's frame has arrived (the view is framed on the first frame of
/// character 0).
pub(crate) struct GifSink {
    enc: GifEncoder<std::io::BufWriter<std::fs::File>>,
    style: Style,
    cols: usize,
    rows: usize,
    cell: u32,
    coords: Option<Coords>,
    /// The frames of the picture being gathered, one per character.
    step: Vec<Points>,
    characters: usize,
}

impl GifSink {
    /// Creates the file for `characters` characters.
    pub(crate) fn create(path: &Path, characters: usize, style: &Style) -> Result<GifSink, Error> {
        let cols = (characters as f64).sqrt().ceil().max(1.0) as usize;
        let rows = characters.div_ceil(cols);
        let cell = gif_cell(cols);
        let style = if cell < 96 && style.line_width > 1.0 {
            style.clone().with_line_width(1.0) // thick lines would swamp small cells
        } else {
            style.clone()
        };
        let enc = GifEncoder::create(path, &GifOptions::for_style(&style))
            .map_err(|e| render_err(path, e))?;
        Ok(GifSink {
            enc,
            style,
            cols,
            rows,
            cell,
            coords: None,
            step: Vec::with_capacity(characters),
            characters,
        })
    }

    /// The next character's frame (characters in order, frame after frame).
    pub(crate) fn push(&mut self, path: &Path, frame: &Points) -> Result<(), Error> {
        let coords = *self
            .coords
            .get_or_insert_with(|| model_window(frame, MODEL_FACE_SIZE));
        self.step.push(*frame);
        if self.step.len() < self.characters {
            return Ok(());
        }
        let faces: Vec<&[[f32; 2]]> = self.step.iter().map(|f| f.as_slice()).collect();
        let img = render_grid(
            self.cell * self.cols as u32,
            self.cell * self.rows as u32,
            &faces,
            Some(self.cols as u32),
            coords,
            &self.style,
        )
        .map_err(|e| render_err(path, e))?;
        self.enc
            .push(img.as_ref())
            .map_err(|e| render_err(path, e))?;
        self.step.clear();
        Ok(())
    }

    /// Completes the file.
    pub(crate) fn finish(self, path: &Path) -> Result<(), Error> {
        self.enc
            .finish()
            .map(|_| ())
            .map_err(|e| render_err(path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faces::MEAN_FACE;

    #[test]
    fn window_of_a_normalised_face_is_the_unit_square() {
        match model_window(&MEAN_FACE, MODEL_FACE_SIZE) {
            Coords::Source {
                x,
                y,
                width,
                height,
            } => {
                assert!(x.abs() < 2e-3 && y.abs() < 2e-3, "{x} {y}");
                assert!((width - 1.0).abs() < 3e-3 && (height - width).abs() < 1e-6);
            }
            other => panic!("{other:?}"),
        }
        let pixels: Points = MEAN_FACE.map(|p| [p[0] * 256.0 + 10.0, p[1] * 256.0]);
        match model_window(&pixels, MODEL_FACE_SIZE) {
            Coords::Source { width, .. } => assert!((width - 256.0).abs() < 1.0),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            model_window(&[[1.0, 1.0]; 68], MODEL_FACE_SIZE),
            Coords::Normalised
        );
    }
}
