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

use crate::error::{io, Error};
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
/// [`Error::UnknownFormat`], [`Error::Io`] when the file cannot be created or written,
/// [`Error::Render`] when drawing fails, [`Error::BadFile`] for empty input.
pub fn write_streams(path: &Path, streams: &[Vec<Points>]) -> Result<(), Error> {
    write_streams_styled(path, streams, &headmotion_render::Style::default())
}

/// [`write_streams`] with the drawing style of `.png` strips and `.gif` animations (the CLI's
/// `--style`; other formats ignore it).
///
/// # Errors
/// As [`write_streams`].
pub fn write_streams_styled(
    path: &Path,
    streams: &[Vec<Points>],
    style: &headmotion_render::Style,
) -> Result<(), Error> {
    let format = Format::from_path(path)?;
    let n = check(path, streams)?;
    match format {
        Format::Npy => {
            let k = streams.len();
            let data: Vec<f32> = streams
                .iter()
                .flatten()
                .flatten()
                .flatten()
                .copied()
                .collect();
            let shape: Vec<usize> = if k == 1 {
                vec![n, 68, 2]
            } else {
                vec![k, n, 68, 2]
            };
            with_file(path, |w| crate::npy::write_f32(w, &shape, &data))
        }
        Format::Json => {
            let nested: Vec<Vec<&[[f32; 2]]>> = streams
                .iter()
                .map(|s| s.iter().map(|f| f.as_slice()).collect())
                .collect();
            let doc = serde_json::json!({
                "fps": 25,
                "landmarks": 68,
                "characters": streams.len(),
                "frames": n,
                "streams": nested,
            });
            with_file(path, |w| {
                serde_json::to_writer(&mut *w, &doc).map_err(std::io::Error::other)?;
                w.write_all(b"\n")
            })
        }
        Format::Csv => with_file(path, |w| {
            let mut header = String::from("character,frame");
            for i in 0..68 {
                header.push_str(&format!(",x{i},y{i}"));
            }
            writeln!(w, "{header}")?;
            for (k, s) in streams.iter().enumerate() {
                for (t, f) in s.iter().enumerate() {
                    write!(w, "{k},{t}")?;
                    for p in f {
                        write!(w, ",{},{}", p[0], p[1])?;
                    }
                    writeln!(w)?;
                }
            }
            Ok(())
        }),
        Format::Png => crate::draw::write_strip(path, &streams[0], style),
        Format::Gif => crate::draw::write_gif(path, streams, style),
    }
}

fn with_file(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> Result<(), Error> {
    let file = std::fs::File::create(path).map_err(|e| io(path, e))?;
    let mut w = BufWriter::new(file);
    f(&mut w).map_err(|e| io(path, e))?;
    w.flush().map_err(|e| io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faces::MEAN_FACE;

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
