//! The crate's one error type.

use std::fmt;
use std::path::PathBuf;

/// Everything that can go wrong while drawing or exporting.
///
/// Every message is lower-case, says what was wrong and how to fix it. Drawing never panics: bad
/// points (NaN, infinite, far off the canvas) are skipped or clipped instead of being reported;
/// only inputs that leave nothing sensible to draw (a wrong number of points, an empty or huge
/// canvas, an invalid viewport or style) are errors.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A face did not have exactly [`crate::LANDMARKS`] (68) points.
    WrongPointCount {
        /// How many points were given.
        got: usize,
    },
    /// A canvas (or a strip or grid cell) with zero width or height was requested.
    EmptyCanvas {
        /// Requested width in pixels.
        width: u64,
        /// Requested height in pixels.
        height: u64,
    },
    /// A canvas larger than [`crate::MAX_SIDE`] per side or [`crate::MAX_PIXELS`] in all.
    CanvasTooLarge {
        /// Requested width in pixels.
        width: u64,
        /// Requested height in pixels.
        height: u64,
    },
    /// A viewport with a non-finite corner or size, or with no area.
    InvalidViewport {
        /// The viewport as `[x, y, width, height]`.
        rect: [f32; 4],
    },
    /// A [`crate::Coords`] source rectangle or image size that is not finite and positive.
    InvalidCoords {
        /// The source rectangle as `[x, y, width, height]`.
        rect: [f32; 4],
    },
    /// A style field out of its range (line width, marker radius).
    InvalidStyle {
        /// Which field.
        field: &'static str,
        /// Its value.
        value: f32,
    },
    /// A grid with zero columns.
    InvalidGrid,
    /// A strip step (`every`) of zero.
    InvalidStep,
    /// Nothing to draw or encode: an empty frame list, or a GIF finished without frames.
    NoFrames,
    /// An error about one face of a grid, scene or strip.
    Face {
        /// Index of the face in the caller's list.
        index: usize,
        /// What was wrong with it.
        source: Box<Error>,
    },
    /// A GIF frame whose size differs from the first frame's.
    FrameSizeMismatch {
        /// Size of the first frame.
        expected: (u32, u32),
        /// Size of this frame.
        got: (u32, u32),
    },
    /// A GIF frame larger than the format's 65535 x 65535 pixels.
    GifTooLarge {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
    },
    /// A GIF frame rate outside 1..=100 frames per second.
    InvalidFps {
        /// The requested rate.
        fps: u32,
    },
    /// A palette with no colours or more than 256.
    InvalidPalette {
        /// Number of colours given.
        len: usize,
    },
    /// A NeuQuant speed outside 1..=30.
    InvalidSpeed {
        /// The requested speed.
        speed: i32,
    },
    /// A file could not be created or written.
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    Png(image::ImageError),
    /// GIF encoding failed (usually a write error of the underlying writer).
    Gif(gif::EncodingError),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::WrongPointCount { got } => write!(
                f,
                "a face needs 68 landmarks in ibug order but {got} points were given: pass one frame of 68 [x, y] points"
            ),
            Error::EmptyCanvas { width, height } => write!(
                f,
                "canvas size {width}x{height} is empty: use a width and height of at least 1 pixel"
            ),
            Error::CanvasTooLarge { width, height } => write!(
                f,
                "canvas size {width}x{height} is too large (at most {} pixels a side and {} pixels in all): render a smaller canvas or fewer frames",
                crate::MAX_SIDE,
                crate::MAX_PIXELS
            ),
            Error::InvalidViewport { rect } => write!(
                f,
                "viewport {rect:?} (x, y, width, height) is not finite or has no area: use finite numbers and a positive width and height"
            ),
            Error::InvalidCoords { rect } => write!(
                f,
                "source rectangle {rect:?} (x, y, width, height) is not finite or has no area: pass the source image size in pixels, or use Coords::Normalised or Coords::Fit"
            ),
            Error::InvalidStyle { field, value } => write!(
                f,
                "style {field} = {value} is out of range: use a finite value from 0 to {} pixels",
                crate::MAX_STYLE_PX
            ),
            Error::InvalidGrid => write!(
                f,
                "a grid needs at least one column: pass None to choose the columns automatically"
            ),
            Error::InvalidStep => write!(f, "strip step `every` is 0: use 1 to keep every frame"),
            Error::NoFrames => write!(f, "there are no frames: pass at least one frame"),
            Error::Face { index, source } => write!(f, "face {index}: {source}"),
            Error::FrameSizeMismatch { expected, got } => write!(
                f,
                "gif frame is {}x{} but the first frame was {}x{}: render every frame at the same size",
                got.0, got.1, expected.0, expected.1
            ),
            Error::GifTooLarge { width, height } => write!(
                f,
                "gif frames are at most 65535x65535 pixels but this one is {width}x{height}: render smaller frames"
            ),
            Error::InvalidFps { fps } => write!(
                f,
                "gif frame rate {fps} is out of range: use 1 to 100 frames per second (the project runs at 25)"
            ),
            Error::InvalidPalette { len } => {
                write!(f, "a gif palette needs 1 to 256 colours but {len} were given: drop some colours")
            }
            Error::InvalidSpeed { speed } => write!(
                f,
                "quantiser speed {speed} is out of range: use 1 (best quality) to 30 (fastest); 10 is a good compromise"
            ),
            Error::Io { path, source } => write!(
                f,
                "cannot write {}: {source}: check that the folder exists and is writable",
                path.display()
            ),
            Error::Png(e) => write!(f, "png encoding failed: {e}"),
            Error::Gif(e) => write!(f, "gif encoding failed: {e}: check the output is writable"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Face { source, .. } => Some(source.as_ref()),
            Error::Io { source, .. } => Some(source),
            Error::Png(e) => Some(e),
            Error::Gif(e) => Some(e),
            _ => None,
        }
    }
}

impl Error {
    /// Wraps `self` as the error of face `index` of a list.
    pub(crate) fn in_face(self, index: usize) -> Error {
        Error::Face {
            index,
            source: Box::new(self),
        }
    }
}
