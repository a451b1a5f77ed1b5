//! Animated GIF export: a streaming [`GifEncoder`] (push frames, then finish) and
//! [`write_gif`] for a whole sequence.
//!
//! Three palette modes ([`GifPalette`]):
//! - [`GifPalette::Fixed`]: one global palette chosen up front, e.g. [`Palette::from_style`]
//!   (the background, each style colour and anti-aliasing ramps between them). Each pixel maps to
//!   its nearest palette entry through a lazily filled 18-bit (6 bits per channel) lookup table,
//!   so a frame costs a table lookup per pixel. Fast, and colours never flicker.
//! - [`GifPalette::FirstFrame`] (the default): the first frame's colours (exact when it has at
//!   most 256, NeuQuant otherwise) become the fixed global palette of the whole animation.
//! - [`GifPalette::PerFrame`]: every frame gets its own palette (exact or NeuQuant at the given
//!   speed), as `image::codecs::gif::GifEncoder` does; best for arbitrary pictures, several times
//!   slower (see the benchmark).
//!
//! GIF has no partial alpha: every pixel is composited over the opaque [`GifOptions::matte`]
//! first. Delays are whole centiseconds: 25 fps gives 4 cs per frame exactly; other rates are
//! rounded (`round(100 / fps)`, at least 1).

use std::borrow::Borrow;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use tiny_skia::{Pixmap, PixmapRef};

use crate::{Error, Part, Style};

/// The project's frame rate (SPEC.md section 1).
pub const DEFAULT_FPS: u32 = 25;

/// A GIF palette of 1 to 256 opaque RGB colours.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Palette {
    colors: Vec<[u8; 3]>,
}

fn opaque_over(c: tiny_skia::Color, matte: [u8; 3]) -> [u8; 3] {
    let c = c.to_color_u8();
    let a = c.alpha() as u32;
    let mix = |v: u8, m: u8| ((v as u32 * a + m as u32 * (255 - a) + 127) / 255) as u8;
    [
        mix(c.red(), matte[0]),
        mix(c.green(), matte[1]),
        mix(c.blue(), matte[2]),
    ]
}

impl Palette {
    /// A palette of these colours (duplicates are kept).
    ///
    /// # Errors
    /// [`Error::InvalidPalette`] for no colours or more than 256.
    pub fn new(colors: &[[u8; 3]]) -> Result<Palette, Error> {
        if colors.is_empty() || colors.len() > 256 {
            return Err(Error::InvalidPalette { len: colors.len() });
        }
        Ok(Palette {
            colors: colors.to_vec(),
        })
    }

    /// The palette for frames drawn with `style` on its background: entry 0 is the
    /// background, then for every distinct ink colour (the five parts and the markers when
    /// shown) a ramp of `N` steps from the background to that colour, `N = min(32, 255 / inks)`.
    /// Anti-aliased edges are blends of ink and background, so they land on the ramps.
    pub fn from_style(style: &Style) -> Palette {
        let bg = opaque_over(style.background, [0, 0, 0]);
        let mut inks: Vec<[u8; 3]> = Vec::new();
        let mut all: Vec<tiny_skia::Color> = Part::ALL.iter().map(|&p| style.color(p)).collect();
        if style.markers.is_some_and(|r| r > 0.0) {
            all.push(style.marker_color);
        }
        if let Some(p) = &style.portrait {
            all.extend([
                p.skin,
                p.eye_white,
                p.iris,
                p.pupil,
                p.lips,
                p.mouth,
                p.brows,
            ]);
        }
        for c in all {
            let c = opaque_over(c, bg);
            if c != bg && !inks.contains(&c) {
                inks.push(c);
            }
        }
        let mut colors = vec![bg];
        if !inks.is_empty() {
            let steps = (255 / inks.len()).min(32);
            for ink in &inks {
                for k in 1..=steps {
                    let t = k as f32 / steps as f32;
                    let mix = |b: u8, i: u8| (b as f32 + (i as f32 - b as f32) * t).round() as u8;
                    let c = [mix(bg[0], ink[0]), mix(bg[1], ink[1]), mix(bg[2], ink[2])];
                    if !colors.contains(&c) {
                        colors.push(c);
                    }
                }
            }
        }
        Palette { colors }
    }

    /// The colours.
    pub fn colors(&self) -> &[[u8; 3]] {
        &self.colors
    }

    /// Index of the entry nearest to `rgb` (squared RGB distance, first wins ties).
    pub fn nearest(&self, rgb: [u8; 3]) -> u8 {
        let mut best = (u32::MAX, 0usize);
        for (i, c) in self.colors.iter().enumerate() {
            let d: u32 = (0..3)
                .map(|k| (c[k] as i32 - rgb[k] as i32).pow(2) as u32)
                .sum();
            if d < best.0 {
                best = (d, i);
            }
        }
        best.1 as u8
    }

    fn flat(&self) -> Vec<u8> {
        self.colors.iter().flatten().copied().collect()
    }
}

/// How GIF colours are chosen; see the module documentation.
#[derive(Clone, Debug, PartialEq)]
pub enum GifPalette {
    /// One palette for all frames, given up front.
    Fixed(Palette),
    /// The first frame's colours, reused for every frame.
    FirstFrame,
    /// A palette per frame; `speed` 1 (best) ..= 30 (fastest) for NeuQuant, 10 is a good
    /// compromise.
    PerFrame {
        /// NeuQuant speed.
        speed: i32,
    },
}

/// Settings of a GIF.
#[derive(Clone, Debug, PartialEq)]
pub struct GifOptions {
    /// Frames per second, 1..=100 (default 25).
    pub fps: u32,
    /// Palette mode (default [`GifPalette::FirstFrame`]).
    pub palette: GifPalette,
    /// Loop forever (default) or play once.
    pub repeat: bool,
    /// Colour that partly transparent pixels are composited over (default black).
    pub matte: [u8; 3],
}

impl Default for GifOptions {
    fn default() -> Self {
        GifOptions {
            fps: DEFAULT_FPS,
            palette: GifPalette::FirstFrame,
            repeat: true,
            matte: [0, 0, 0],
        }
    }
}

impl GifOptions {
    /// 25 fps, looping, the fixed palette of `style` and its background as matte: the fast
    /// path for frames drawn with that style.
    pub fn for_style(style: &Style) -> GifOptions {
        GifOptions {
            palette: GifPalette::Fixed(Palette::from_style(style)),
            matte: opaque_over(style.background, [0, 0, 0]),
            ..GifOptions::default()
        }
    }

    /// Frame delay in centiseconds: `round(100 / fps)`, at least 1.
    ///
    /// # Errors
    /// [`Error::InvalidFps`] outside 1..=100.
    pub fn delay_cs(&self) -> Result<u16, Error> {
        if !(1..=100).contains(&self.fps) {
            return Err(Error::InvalidFps { fps: self.fps });
        }
        Ok(((100 + self.fps / 2) / self.fps).max(1) as u16)
    }
}

/// Maps colours to the nearest palette entry, cached per 6-bit-per-channel cell.
struct Indexer {
    palette: Palette,
    /// `lut[cell]` is the entry index, or `u16::MAX` when not looked up yet.
    lut: Vec<u16>,
}

impl Indexer {
    fn new(palette: Palette) -> Indexer {
        Indexer {
            palette,
            lut: vec![u16::MAX; 1 << 18],
        }
    }

    /// Palette indices of `frame`'s pixels composited over `matte` into `out`. One pass; runs
    /// of equal pixels (the background) skip the lookup.
    fn index(&mut self, frame: PixmapRef<'_>, matte: [u8; 3], out: &mut Vec<u8>) {
        let pixels = frame.pixels();
        out.resize(pixels.len(), 0);
        let mut last: Option<(tiny_skia::PremultipliedColorU8, u8)> = None;
        for (o, &p) in out.iter_mut().zip(pixels) {
            if let Some((lp, li)) = last {
                if lp == p {
                    *o = li;
                    continue;
                }
            }
            let c = over_matte(p, matte);
            let cell =
                ((c[0] as usize >> 2) << 12) | ((c[1] as usize >> 2) << 6) | (c[2] as usize >> 2);
            let i = match self.lut[cell] {
                u16::MAX => {
                    let i = self.palette.nearest(c);
                    self.lut[cell] = i as u16;
                    i
                }
                i => i as u8,
            };
            last = Some((p, i));
            *o = i;
        }
    }
}

/// Straight RGB of a premultiplied pixel composited over `matte`: `c + m (1 - a)`.
#[inline]
fn over_matte(p: tiny_skia::PremultipliedColorU8, matte: [u8; 3]) -> [u8; 3] {
    let a = p.alpha();
    if a == 255 {
        return [p.red(), p.green(), p.blue()];
    }
    let k = 255 - a as u32;
    let mix = |c: u8, m: u8| (c as u32 + (m as u32 * k + 127) / 255).min(255) as u8;
    [
        mix(p.red(), matte[0]),
        mix(p.green(), matte[1]),
        mix(p.blue(), matte[2]),
    ]
}

enum Mode {
    Fixed(Box<Indexer>),
    FirstFrame(Option<Box<Indexer>>),
    PerFrame(i32),
}

/// Streaming GIF writer: [`GifEncoder::push`] frames of one size, then
/// [`GifEncoder::finish`]. The GIF header is written with the first frame, whose size fixes
/// the animation's.
pub struct GifEncoder<W: Write> {
    writer: Option<W>,
    encoder: Option<gif::Encoder<W>>,
    mode: Mode,
    delay: u16,
    repeat: bool,
    matte: [u8; 3],
    size: (u32, u32),
    frames: usize,
    indices: Vec<u8>,
    /// The previous frame's indices.
    prev: Vec<u8>,
    /// The changed rectangle's indices.
    crop: Vec<u8>,
}

impl GifEncoder<BufWriter<File>> {
    /// Creates the file `path` and an encoder writing into it.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be created; as [`GifEncoder::new`].
    pub fn create(path: impl AsRef<Path>, options: &GifOptions) -> Result<Self, Error> {
        let path = path.as_ref();
        options.delay_cs()?;
        let f = File::create(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        GifEncoder::new(BufWriter::new(f), options)
    }
}

impl<W: Write> GifEncoder<W> {
    /// An encoder writing into `writer`.
    ///
    /// # Errors
    /// [`Error::InvalidFps`]; [`Error::InvalidSpeed`] for a `PerFrame` speed outside 1..=30.
    pub fn new(writer: W, options: &GifOptions) -> Result<Self, Error> {
        let delay = options.delay_cs()?;
        let mode = match &options.palette {
            GifPalette::Fixed(p) => Mode::Fixed(Box::new(Indexer::new(p.clone()))),
            GifPalette::FirstFrame => Mode::FirstFrame(None),
            GifPalette::PerFrame { speed } => {
                if !(1..=30).contains(speed) {
                    return Err(Error::InvalidSpeed { speed: *speed });
                }
                Mode::PerFrame(*speed)
            }
        };
        Ok(GifEncoder {
            writer: Some(writer),
            encoder: None,
            mode,
            delay,
            repeat: options.repeat,
            matte: options.matte,
            size: (0, 0),
            frames: 0,
            indices: Vec::new(),
            prev: Vec::new(),
            crop: Vec::new(),
        })
    }

    /// Number of frames pushed so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Appends one frame.
    ///
    /// # Errors
    /// [`Error::GifTooLarge`] for a first frame above 65535 pixels a side;
    /// [`Error::FrameSizeMismatch`] when the size differs from the first frame's;
    /// [`Error::Gif`] when writing fails.
    pub fn push(&mut self, frame: PixmapRef<'_>) -> Result<(), Error> {
        let size = (frame.width(), frame.height());
        if self.frames == 0 {
            if size.0 > u16::MAX as u32 || size.1 > u16::MAX as u32 {
                return Err(Error::GifTooLarge {
                    width: size.0,
                    height: size.1,
                });
            }
            self.size = size;
        } else if size != self.size {
            return Err(Error::FrameSizeMismatch {
                expected: self.size,
                got: size,
            });
        }
        let (w, h) = (size.0 as u16, size.1 as u16);

        let mut local_palette = None;
        let global: Option<Vec<u8>> = match &mut self.mode {
            Mode::Fixed(ix) => {
                ix.index(frame, self.matte, &mut self.indices);
                (self.encoder.is_none()).then(|| ix.palette.flat())
            }
            Mode::FirstFrame(slot) => {
                let ix = match slot {
                    Some(ix) => ix,
                    None => {
                        let mut rgba = opaque_rgba(frame, self.matte);
                        let f = gif::Frame::from_rgba_speed(w, h, &mut rgba, 10);
                        let flat = f.palette.unwrap_or_else(|| vec![0, 0, 0]);
                        let colors: Vec<[u8; 3]> =
                            flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
                        slot.insert(Box::new(Indexer::new(Palette::new(&colors)?)))
                    }
                };
                ix.index(frame, self.matte, &mut self.indices);
                (self.encoder.is_none()).then(|| ix.palette.flat())
            }
            Mode::PerFrame(speed) => {
                let mut rgba = opaque_rgba(frame, self.matte);
                let f = gif::Frame::from_rgba_speed(w, h, &mut rgba, *speed);
                self.indices.clear();
                self.indices.extend_from_slice(&f.buffer);
                local_palette = f.palette;
                (self.encoder.is_none()).then(Vec::new)
            }
        };
        if let Some(global) = global {
            let writer = self.writer.take().ok_or(Error::NoFrames)?;
            let mut enc = gif::Encoder::new(writer, w, h, &global).map_err(Error::Gif)?;
            if self.repeat {
                enc.set_repeat(gif::Repeat::Infinite).map_err(Error::Gif)?;
            }
            self.encoder = Some(enc);
        }
        let Some(enc) = self.encoder.as_mut() else {
            return Err(Error::NoFrames);
        };
        // With one palette for all frames, only the rectangle that changed since the previous
        // frame is written (the rest is kept), which shrinks the LZW work and the file.
        let full = [0, 0, w, h];
        let rect = if local_palette.is_none() && self.prev.len() == self.indices.len() {
            changed_rect(&self.prev, &self.indices, w as usize)
        } else {
            full
        };
        let buffer = if rect == full {
            std::borrow::Cow::Borrowed(self.indices.as_slice())
        } else {
            self.crop.clear();
            let [x, y, cw, ch] = rect.map(usize::from);
            for row in self.indices[y * w as usize..]
                .chunks_exact(w as usize)
                .take(ch)
            {
                self.crop.extend_from_slice(&row[x..x + cw]);
            }
            std::borrow::Cow::Borrowed(self.crop.as_slice())
        };
        let gf = gif::Frame {
            left: rect[0],
            top: rect[1],
            width: rect[2],
            height: rect[3],
            delay: self.delay,
            dispose: gif::DisposalMethod::Keep,
            palette: local_palette,
            buffer,
            ..gif::Frame::default()
        };
        enc.write_frame(&gf).map_err(Error::Gif)?;
        std::mem::swap(&mut self.prev, &mut self.indices);
        self.frames += 1;
        Ok(())
    }

    /// Writes the trailer and returns the writer (flushed).
    ///
    /// # Errors
    /// [`Error::NoFrames`] when no frame was pushed (nothing has been written then);
    /// [`Error::Gif`] when writing fails.
    pub fn finish(mut self) -> Result<W, Error> {
        let enc = self.encoder.take().ok_or(Error::NoFrames)?;
        let mut w = enc.into_inner().map_err(Error::Gif)?;
        w.flush().map_err(|e| Error::Gif(e.into()))?;
        Ok(w)
    }
}

/// `[left, top, width, height]` of the smallest rectangle holding every index that differs
/// between `a` and `b` (rows of `w`); a 1x1 rectangle at the origin when nothing changed (a
/// frame still has to be written for its delay).
fn changed_rect(a: &[u8], b: &[u8], w: usize) -> [u16; 4] {
    let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
    for (y, (ra, rb)) in a.chunks_exact(w).zip(b.chunks_exact(w)).enumerate() {
        if ra == rb {
            continue;
        }
        let first = ra.iter().zip(rb).position(|(p, q)| p != q).unwrap_or(0);
        let last = w
            - 1
            - ra.iter()
                .rev()
                .zip(rb.iter().rev())
                .position(|(p, q)| p != q)
                .unwrap_or(0);
        x0 = x0.min(first);
        x1 = x1.max(last);
        y0 = y0.min(y);
        y1 = y;
    }
    if y0 == usize::MAX {
        return [0, 0, 1, 1];
    }
    [
        x0 as u16,
        y0 as u16,
        (x1 - x0 + 1) as u16,
        (y1 - y0 + 1) as u16,
    ]
}

/// Opaque straight RGBA of `frame` composited over `matte`.
fn opaque_rgba(frame: PixmapRef<'_>, matte: [u8; 3]) -> Vec<u8> {
    let mut v = Vec::with_capacity(frame.pixels().len() * 4);
    for &p in frame.pixels() {
        let [r, g, b] = over_matte(p, matte);
        v.extend_from_slice(&[r, g, b, 255]);
    }
    v
}

/// Writes `frames` (owned [`Pixmap`]s or references) as a looping GIF at `fps` with the
/// [`GifPalette::FirstFrame`] palette. For frames drawn with one [`Style`], [`write_gif_with`]
/// and [`GifOptions::for_style`] are faster and exact on every frame.
///
/// # Errors
/// As [`write_gif_with`].
pub fn write_gif<I>(frames: I, path: impl AsRef<Path>, fps: u32) -> Result<(), Error>
where
    I: IntoIterator,
    I::Item: Borrow<Pixmap>,
{
    write_gif_with(
        frames,
        path,
        &GifOptions {
            fps,
            ..GifOptions::default()
        },
    )
}

/// Writes `frames` as a GIF with explicit options.
///
/// # Errors
/// As [`GifEncoder::create`], [`GifEncoder::push`] and [`GifEncoder::finish`] (so no frames is
/// [`Error::NoFrames`]). Settings are checked before the file is created.
pub fn write_gif_with<I>(
    frames: I,
    path: impl AsRef<Path>,
    options: &GifOptions,
) -> Result<(), Error>
where
    I: IntoIterator,
    I::Item: Borrow<Pixmap>,
{
    let mut frames = frames.into_iter().peekable();
    if frames.peek().is_none() {
        return Err(Error::NoFrames);
    }
    if let GifPalette::PerFrame { speed } = options.palette {
        if !(1..=30).contains(&speed) {
            return Err(Error::InvalidSpeed { speed });
        }
    }
    let mut enc = GifEncoder::create(path, options)?;
    for f in frames {
        enc.push(f.borrow().as_ref())?;
    }
    enc.finish().map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dist(a: [u8; 3], b: [u8; 3]) -> f64 {
        (0..3)
            .map(|k| (a[k] as f64 - b[k] as f64).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// The changed rectangle against a naive scan of every pixel.
    #[test]
    fn changed_rect_is_the_bounding_box_of_differences() {
        let (w, h) = (13usize, 7usize);
        let a = vec![3u8; w * h];
        assert_eq!(changed_rect(&a, &a, w), [0, 0, 1, 1]);
        let mut state = 99u64;
        for _ in 0..200 {
            let mut b = a.clone();
            for _ in 0..(state % 4 + 1) {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                b[(state >> 33) as usize % (w * h)] = 9;
            }
            let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
            for i in 0..w * h {
                if a[i] != b[i] {
                    let (x, y) = (i % w, i / w);
                    (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
                }
            }
            let want = [
                x0 as u16,
                y0 as u16,
                (x1 - x0 + 1) as u16,
                (y1 - y0 + 1) as u16,
            ];
            assert_eq!(changed_rect(&a, &b, w), want);
        }
    }

    /// The cached indexer against the naive nearest search: a colour shares its 6-bit cell
    /// with colours at most 3 away per channel, so its entry is at most `2 sqrt(27)` farther
    /// than the true nearest.
    #[test]
    fn indexer_is_near_the_naive_nearest() {
        let palette = Palette::from_style(&Style::debug());
        let mut ix = Indexer::new(palette.clone());
        let mut state = 12345u64;
        let mut rgba = Vec::new();
        for _ in 0..20000 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            rgba.extend_from_slice(&(state >> 40).to_le_bytes()[..3]);
            rgba.push(255);
        }
        let size = tiny_skia::IntSize::from_wh(100, 200).unwrap();
        let pix = Pixmap::from_vec(rgba.clone(), size).unwrap();
        // palette colours themselves, first in a fresh indexer, are exact
        let mut exact = Indexer::new(palette.clone());
        let c0 = palette.colors()[0];
        let one = Pixmap::from_vec(
            vec![c0[0], c0[1], c0[2], 255],
            tiny_skia::IntSize::from_wh(1, 1).unwrap(),
        )
        .unwrap();
        let mut out = Vec::new();
        exact.index(one.as_ref(), [0; 3], &mut out);
        assert_eq!(out, [0]);
        ix.index(pix.as_ref(), [0; 3], &mut out);
        let bound = 2.0 * 27f64.sqrt() + 1e-9;
        for (px, &i) in rgba.chunks_exact(4).zip(&out) {
            let c = [px[0], px[1], px[2]];
            let best = palette.colors()[palette.nearest(c) as usize];
            let got = palette.colors()[i as usize];
            assert!(
                dist(c, got) <= dist(c, best) + bound,
                "{c:?}: got {got:?}, nearest {best:?}"
            );
        }
    }
}
