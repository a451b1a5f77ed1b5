//! PNG export through the `image` crate.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use tiny_skia::PixmapRef;

use crate::Error;

/// The pixmap's pixels as straight (not premultiplied) RGBA8, row-major.
pub fn to_rgba8(pixmap: PixmapRef<'_>) -> Vec<u8> {
    let mut out = Vec::with_capacity(pixmap.data().len());
    for p in pixmap.pixels() {
        let c = p.demultiply();
        out.extend_from_slice(&[c.red(), c.green(), c.blue(), c.alpha()]);
    }
    out
}

/// Encodes the pixmap as an RGBA PNG into `w`.
///
/// # Errors
/// [`Error::Png`] when encoding or writing fails.
pub fn write_png<W: Write>(pixmap: PixmapRef<'_>, w: W) -> Result<(), Error> {
    let rgba = to_rgba8(pixmap);
    PngEncoder::new_with_quality(w, CompressionType::Default, FilterType::Adaptive)
        .write_image(
            &rgba,
            pixmap.width(),
            pixmap.height(),
            ExtendedColorType::Rgba8,
        )
        .map_err(Error::Png)
}

/// Saves the pixmap as an RGBA PNG file (use `pixmap.as_ref()` for an owned
/// [`tiny_skia::Pixmap`]).
///
/// # Errors
/// [`Error::Io`] when the file cannot be created or written; [`Error::Png`] when encoding fails.
pub fn save_png(pixmap: PixmapRef<'_>, path: impl AsRef<Path>) -> Result<(), Error> {
    let path = path.as_ref();
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut w = BufWriter::new(File::create(path).map_err(io)?);
    write_png(pixmap, &mut w).map_err(|e| match e {
        Error::Png(image::ImageError::IoError(source)) => io(source),
        e => e,
    })?;
    w.flush().map_err(io)
}
