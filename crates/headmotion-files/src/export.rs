//! Writing generated landmark streams by file extension.
//!
//! `streams[k][t]` is frame `t` of character `k`, 68 `[x, y]` points in the face's own
//! coordinates. Formats:
//! - `.npy`: float32 `(N, 68, 2)` for one character, `(K, N, 68, 2)` for several;
//! - `.json`: `{"fps": 25, "landmarks": 68, "characters": K, "frames": N, "streams": [[[[x, y], ...], ...], ...]}`
//!   (`streams` is always K x N x 68 x 2);
//! - `.csv`: a header `character,frame,x0,y0,...,x67,y67`, then one row per character and frame;
//! - `.png`: a strip of frames (character 0, at most [`MAX_STRIP_FRAMES`] evenly spaced frames);
//! - `.gif`: an animation at 25 fps (all characters side by side in a grid).

use std::io::{BufWriter, Write};
use std::path::Path;

use headmotion::face::model_window;
use headmotion::landmarks::{DEFAULT_FACE_SIZE, FPS};
use headmotion_render::{save_strip, Coords, CrowdGif};

use crate::error::{render_err, write_err, Error};
use crate::faces::Points;

/// Most frames drawn in a `.png` strip; longer sequences are subsampled evenly.
pub const MAX_STRIP_FRAMES: usize = 16;

/// An output format picked by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Format {
    /// NumPy array.
    Npy,
    /// JSON document.
    Json,
    /// Comma-separated values.
    Csv,
    /// PNG strip of frames.
    Png,
    /// Animated GIF.
    Gif,
}

/// The extensions [`Format::from_path`] accepts, for messages.
pub const EXTENSIONS: &str = ".npy, .json, .csv, .png or .gif";

impl Format {
    /// The format named by `path`'s extension (case-insensitive).
    ///
    /// # Errors
    /// [`Error::UnknownFormat`] for a missing or other extension.
    pub fn from_path(path: &Path) -> Result<Self, Error> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("npy") => Ok(Format::Npy),
            Some("json") => Ok(Format::Json),
            Some("csv") => Ok(Format::Csv),
            Some("png") => Ok(Format::Png),
            Some("gif") => Ok(Format::Gif),
            _ => Err(Error::UnknownFormat {
                path: path.to_path_buf(),
                expected: EXTENSIONS,
            }),
        }
    }
}

/// The order a [`StreamWriter`] takes frames in ([`StreamWriter::order`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Every frame of character 0, then of character 1, ... (`.npy`, `.json`, `.csv`, `.png`).
    ByCharacter,
    /// Frame 0 of every character, then frame 1 of every character, ... (`.gif`: one picture per frame).
    ByFrame,
}

/// Writes `characters` streams of `frames` frames each to a file as they are generated, so memory
/// stays bounded whatever the length: [`StreamWriter::create`] creates the file (and writes the
/// `.npy` header, the `.json` opening or the `.csv` header), [`StreamWriter::push`] takes the frames
/// one at a time in [`StreamWriter::order`], [`StreamWriter::finish`] completes the file.
///
/// A `.png` strip keeps only the frames it draws; a `.gif` encodes each frame's picture as it comes.
pub struct StreamWriter {
    path: std::path::PathBuf,
    characters: usize,
    frames: usize,
    /// Frames pushed so far, over all characters.
    pushed: usize,
    sink: Sink,
}

enum Sink {
    Npy(npyz::NpyWriter<f32, BufWriter<std::fs::File>>),
    Json(BufWriter<std::fs::File>),
    Csv(BufWriter<std::fs::File>),
    Png {
        style: headmotion_render::Style,
        every: usize,
        kept: Vec<Points>,
    },
    Gif {
        gif: Box<CrowdGif<BufWriter<std::fs::File>>>,
        /// The view, framed on the first frame of character 0.
        coords: Option<Coords>,
        /// The frames of the picture being gathered, one per character.
        step: Vec<Points>,
    },
}

/// The view of a drawn stream: the model's unit square of a face whose reference is `first` (the
/// stream's first frame), at the default face size; the unit square itself when that is degenerate.
fn stream_view(first: &Points) -> Coords {
    Coords::from_square(model_window(first, DEFAULT_FACE_SIZE))
}

impl StreamWriter {
    /// Creates `path` (truncating an existing file) for `characters` streams of `frames` frames in the
    /// format its extension names; `style` draws `.png` and `.gif` output.
    ///
    /// # Errors
    /// [`Error::UnknownFormat`]; [`Error::Write`] when the file cannot be created (a directory, a
    /// missing folder) or its header not written; [`Error::BadFile`] for zero characters or frames.
    pub fn create(
        path: &Path,
        characters: usize,
        frames: usize,
        style: &headmotion_render::Style,
    ) -> Result<StreamWriter, Error> {
        let format = Format::from_path(path)?;
        if characters == 0 || frames == 0 {
            return Err(crate::error::bad(
                path,
                "nothing to write: the streams are empty or of unequal length",
            ));
        }
        let create = || {
            std::fs::File::create(path)
                .map(BufWriter::new)
                .map_err(|e| write_err(path, e))
        };
        let sink = match format {
            Format::Npy => {
                let shape: Vec<usize> = if characters == 1 {
                    vec![frames, 68, 2]
                } else {
                    vec![characters, frames, 68, 2]
                };
                Sink::Npy(crate::npy::begin_f32(create()?, &shape).map_err(|e| write_err(path, e))?)
            }
            Format::Json => {
                let mut w = create()?;
                write!(
                    w,
                    "{{\"fps\":{FPS},\"landmarks\":68,\"characters\":{characters},\"frames\":{frames},\"streams\":["
                )
                .map_err(|e| write_err(path, e))?;
                Sink::Json(w)
            }
            Format::Csv => {
                let mut w = create()?;
                let mut header = String::from("character,frame");
                for i in 0..68 {
                    header.push_str(&format!(",x{i},y{i}"));
                }
                writeln!(w, "{header}").map_err(|e| write_err(path, e))?;
                Sink::Csv(w)
            }
            Format::Png => {
                create()?; // fails now, not after generating, when the path cannot be written
                Sink::Png {
                    style: style.clone(),
                    every: frames.div_ceil(MAX_STRIP_FRAMES).max(1),
                    kept: Vec::new(),
                }
            }
            Format::Gif => Sink::Gif {
                gif: Box::new(
                    CrowdGif::create(path, characters, style).map_err(|e| render_err(path, e))?,
                ),
                coords: None,
                step: Vec::with_capacity(characters),
            },
        };
        Ok(StreamWriter {
            path: path.to_path_buf(),
            characters,
            frames,
            pushed: 0,
            sink,
        })
    }

    /// The order [`StreamWriter::push`] takes frames in.
    pub fn order(&self) -> Order {
        match self.sink {
            Sink::Gif { .. } => Order::ByFrame,
            _ => Order::ByCharacter,
        }
    }

    /// Appends the next frame (in [`StreamWriter::order`]).
    ///
    /// # Errors
    /// [`Error::Write`] when writing fails, [`Error::Render`] when drawing fails, [`Error::BadFile`]
    /// when more frames are pushed than the file was created for.
    pub fn push(&mut self, frame: &Points) -> Result<(), Error> {
        let (n, total) = (self.frames, self.characters * self.frames);
        if self.pushed == total {
            return Err(crate::error::bad(
                &self.path,
                format!("more frames than the {total} the file was created for"),
            ));
        }
        let (k, t) = match self.order() {
            Order::ByCharacter => (self.pushed / n, self.pushed % n),
            Order::ByFrame => (self.pushed % self.characters, self.pushed / self.characters),
        };
        let path = &self.path;
        match &mut self.sink {
            Sink::Npy(w) => frame
                .iter()
                .flatten()
                .try_for_each(|v| w.push(v))
                .map_err(|e| write_err(path, e))?,
            Sink::Json(w) => {
                let open = match (k, t) {
                    (0, 0) => "[",
                    (_, 0) => ",[",
                    _ => ",",
                };
                w.write_all(open.as_bytes())
                    .and_then(|()| {
                        serde_json::to_writer(&mut *w, frame.as_slice())
                            .map_err(std::io::Error::other)
                    })
                    .and_then(|()| {
                        if t + 1 == n {
                            w.write_all(b"]")
                        } else {
                            Ok(())
                        }
                    })
                    .map_err(|e| write_err(path, e))?;
            }
            Sink::Csv(w) => {
                let mut row = format!("{k},{t}");
                for p in frame {
                    use std::fmt::Write as _;
                    let _ = write!(row, ",{},{}", p[0], p[1]);
                }
                writeln!(w, "{row}").map_err(|e| write_err(path, e))?;
            }
            Sink::Png { every, kept, .. } => {
                if k == 0 && t % *every == 0 {
                    kept.push(*frame);
                }
            }
            Sink::Gif { gif, coords, step } => {
                let coords = *coords.get_or_insert_with(|| stream_view(frame));
                step.push(*frame);
                if step.len() == self.characters {
                    let faces: Vec<&[[f32; 2]]> = step.iter().map(|f| f.as_slice()).collect();
                    gif.push(&faces, coords).map_err(|e| render_err(path, e))?;
                    step.clear();
                }
            }
        }
        self.pushed += 1;
        Ok(())
    }

    /// Completes the file.
    ///
    /// # Errors
    /// [`Error::BadFile`] when fewer frames were pushed than the file was created for; [`Error::Write`]
    /// / [`Error::Render`] when writing fails.
    pub fn finish(self) -> Result<(), Error> {
        let total = self.characters * self.frames;
        let path = &self.path;
        if self.pushed != total {
            return Err(crate::error::bad(
                path,
                format!("only {} of the {total} frames were written", self.pushed),
            ));
        }
        match self.sink {
            Sink::Npy(w) => w.finish().map_err(|e| write_err(path, e)),
            Sink::Json(mut w) => w
                .write_all(b"]}\n")
                .and_then(|()| w.flush())
                .map_err(|e| write_err(path, e)),
            Sink::Csv(mut w) => w.flush().map_err(|e| write_err(path, e)),
            Sink::Png { style, kept, .. } => {
                let frames: Vec<&[[f32; 2]]> = kept.iter().map(|f| f.as_slice()).collect();
                save_strip(path, &frames, stream_view(&kept[0]), &style)
                    .map_err(|e| render_err(path, e))
            }
            Sink::Gif { gif, .. } => gif.finish().map(|_| ()).map_err(|e| render_err(path, e)),
        }
    }
}

/// Check that every stream has the same, non-zero length.
fn check(path: &Path, streams: &[Vec<Points>]) -> Result<usize, Error> {
    let n = streams.first().map_or(0, Vec::len);
    if n == 0 || streams.iter().any(|s| s.len() != n) {
        return Err(crate::error::bad(
            path,
            "nothing to write: the streams are empty or of unequal length",
        ));
    }
    Ok(n)
}

/// Write `streams` to `path` in the format its extension names.
///
/// # Errors
/// [`Error::UnknownFormat`], [`Error::Write`] when the file cannot be created or written,
/// [`Error::Render`] when drawing fails, [`Error::BadFile`] for empty input.
pub fn write_streams(path: &Path, streams: &[Vec<Points>]) -> Result<(), Error> {
    write_streams_styled(path, streams, &headmotion_render::Style::default())
}

/// [`write_streams`] with the drawing style of `.png` strips and `.gif` animations (the CLI's
/// `--style`; other formats ignore it). Streams already in memory go through a [`StreamWriter`].
///
/// # Errors
/// As [`write_streams`].
pub fn write_streams_styled(
    path: &Path,
    streams: &[Vec<Points>],
    style: &headmotion_render::Style,
) -> Result<(), Error> {
    Format::from_path(path)?;
    let n = check(path, streams)?;
    let mut w = StreamWriter::create(path, streams.len(), n, style)?;
    match w.order() {
        Order::ByCharacter => {
            for f in streams.iter().flatten() {
                w.push(f)?;
            }
        }
        Order::ByFrame => {
            for t in 0..n {
                for s in streams {
                    w.push(&s[t])?;
                }
            }
        }
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faces::MEAN_FACE;

    #[test]
    fn window_of_a_normalised_face_is_the_unit_square() {
        match stream_view(&MEAN_FACE) {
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
        match stream_view(&pixels) {
            Coords::Source { width, .. } => assert!((width - 256.0).abs() < 1.0),
            other => panic!("{other:?}"),
        }
        assert_eq!(stream_view(&[[1.0, 1.0]; 68]), Coords::Normalised);
    }

    #[test]
    fn format_by_extension() {
        assert_eq!(
            Format::from_path(Path::new("a/b.NPY")).unwrap(),
            Format::Npy
        );
        assert_eq!(Format::from_path(Path::new("x.gif")).unwrap(), Format::Gif);
        assert!(matches!(
            Format::from_path(Path::new("x.mp4")),
            Err(Error::UnknownFormat { .. })
        ));
        assert!(Format::from_path(Path::new("noext")).is_err());
    }

    #[test]
    fn npy_json_csv_roundtrip() {
        let dir = std::env::temp_dir().join(format!("hm-export-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut b = MEAN_FACE;
        b[3][1] = 7.0;
        let streams = vec![vec![MEAN_FACE, b, MEAN_FACE], vec![b, b, MEAN_FACE]];
        let p = dir.join("o.npy");
        write_streams(&p, &streams).unwrap();
        let arr = crate::npy::parse(&std::fs::read(&p).unwrap()).unwrap();
        assert_eq!(arr.shape, vec![2, 3, 68, 2]);
        assert_eq!(arr.data[136 + 7], 7.0);
        write_streams(&p, &streams[..1]).unwrap();
        assert_eq!(
            crate::npy::parse(&std::fs::read(&p).unwrap())
                .unwrap()
                .shape,
            vec![3, 68, 2]
        );

        let p = dir.join("o.json");
        write_streams(&p, &streams).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        assert_eq!(v["frames"], 3);
        assert_eq!(v["streams"][1][0][3][1], 7.0);

        let p = dir.join("o.csv");
        write_streams(&p, &streams).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1 + 6);
        assert_eq!(lines[0].split(',').count(), 2 + 136);
        assert!(lines[4].starts_with("1,0,"));

        assert!(write_streams(&p, &[]).is_err());
        assert!(write_streams(&dir.join("no/such/dir/o.npy"), &streams).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
