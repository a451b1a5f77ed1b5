//! The one error type of this crate.

use std::fmt;
use std::path::PathBuf;

/// Everything that can go wrong reading faces, finding assets, loading models or writing output.
///
/// Display messages are lower-case, name the file and say how to fix the problem.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be opened or read.
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// An output file could not be created or written (a missing folder, a directory, no permission, a
    /// full disk).
    Write {
        /// The output file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A file was read but its content is not what was expected.
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        reason: String,
    },
    /// The file extension names no format this tool reads or writes.
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// The extensions that would work, for the message.
        expected: &'static str,
    },
    /// A landmark sequence has no frame where all 68 points were found.
    NoFace {
        /// The file.
        path: PathBuf,
    },
    /// `--face-frame K` points at a frame that does not exist or has no face.
    BadFaceFrame {
        /// The file.
        path: PathBuf,
        /// The requested frame.
        frame: usize,
        /// Why it cannot be used.
        reason: String,
    },
    /// A name given for a model or face matches no file and no shipped asset.
    NotFound {
        /// "model" or "face".
        what: &'static str,
        /// The name given.
        name: String,
        /// The shipped names, for the message.
        available: String,
    },
    /// No folder holding `assets/models/` was found (see [`crate::assets`] for the lookup order).
    NoAssets,
    /// The folder given with `--assets` or `HEADMOTION_ASSETS` holds no `models/` or `faces/`.
    BadAssets {
        /// The folder given.
        path: PathBuf,
        /// Where it was given: `--assets` or `HEADMOTION_ASSETS`.
        what: &'static str,
    },
    /// No model file was found in `assets/models/` nor in `tests/fixtures/`.
    NoModels {
        /// The project root that was searched.
        root: PathBuf,
    },
    /// The generator crate refused a model file.
    Model {
        /// The model file.
        path: PathBuf,
        /// The generator's own error.
        source: headmotion::Error,
    },
    /// A face file is larger than [`crate::faces::MAX_FACE_FILE_BYTES`] (from its metadata, before
    /// reading), or an npz array would decompress to more.
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size (or the array's) in bytes.
        bytes: u64,
        /// The most read.
        limit: u64,
    },
    /// A face path names a directory or a device (a symlink to `/dev/zero`), not a regular file.
    NotAFile {
        /// The path.
        path: PathBuf,
    },
    /// The model loaded but the generator refused the run (the face, or the state of this many
    /// characters, for example a Transformer context too large to allocate).
    Generate {
        /// The model file.
        path: PathBuf,
        /// The generator's own error.
        source: headmotion::Error,
    },
    /// Characters restarted from their reference face because their state turned non-finite (NaN or
    /// infinity): the output holds finite frames, but the model is unstable.
    Restarted {
        /// The model file.
        path: PathBuf,
        /// Restarts over all characters.
        restarts: u64,
        /// Characters that restarted at least once.
        characters: usize,
    },
    /// Drawing or encoding an image failed.
    Render {
        /// The output file.
        path: PathBuf,
        /// The renderer's message.
        reason: String,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io { path, source } => write!(f, "cannot access {}: {source}", path.display()),
            Error::Write { path, source } => {
                write!(f, "cannot write {}: {source}; ", path.display())?;
                let folder = path.parent().filter(|d| !d.as_os_str().is_empty());
                match (source.kind(), folder) {
                    (std::io::ErrorKind::NotFound, Some(d)) => write!(
                        f,
                        "create the folder {} first, or write somewhere else",
                        d.display()
                    ),
                    (std::io::ErrorKind::PermissionDenied, _) => {
                        write!(f, "write to a folder you may write to")
                    }
                    (std::io::ErrorKind::IsADirectory, _) => {
                        write!(f, "a folder has that name: pick another file name")
                    }
                    _ => write!(f, "check that the folder exists, is writable and has free space"),
                }
            }
            Error::BadFile { path, reason } => write!(f, "{}: {reason}", path.display()),
            Error::UnknownFormat { path, expected } => write!(
                f,
                "{}: unsupported file extension; use {expected}",
                path.display()
            ),
            Error::NoFace { path } => write!(
                f,
                "{}: no frame has all 68 landmarks (every frame is NaN); pick another clip or a face file",
                path.display()
            ),
            Error::BadFaceFrame { path, frame, reason } => write!(
                f,
                "{}: cannot use frame {frame} as the face: {reason}; pick another --face-frame or leave it out",
                path.display()
            ),
            Error::NotFound { what, name, available } => write!(
                f,
                "no {what} file or shipped {what} named `{name}`; give a path or one of: {available}"
            ),
            Error::NoAssets => write!(
                f,
                "cannot find a folder holding assets/models (searched the current dir, the executable's \
                 folder and their parents, and the source tree); pass --assets DIR, set HEADMOTION_ASSETS, \
                 or pass the model and face files explicitly"
            ),
            Error::BadAssets { path, what } => write!(
                f,
                "{what} {}: not a folder holding models/ or faces/ (nor assets/models); give the \
                 project folder that holds assets/, or its assets/ folder",
                path.display()
            ),
            Error::NoModels { root } => write!(
                f,
                "no model (*.safetensors) in {0}/assets/models nor {0}/tests/fixtures; put the shipped \
                 models in an assets/models/ folder and pass --assets DIR (or set HEADMOTION_ASSETS), or \
                 pass --model PATH",
                root.display()
            ),
            Error::Model { path, source } => model_message(f, path, source),
            Error::TooLarge { path, bytes, limit } => write!(
                f,
                "{}: {bytes} bytes is larger than the {limit} bytes a face file may hold; pass a face file (68 landmarks, or a clip's landmark sequence)",
                path.display()
            ),
            Error::NotAFile { path } => write!(
                f,
                "{}: not a regular file (a directory or a device); pass a .json, .npy or .npz face file",
                path.display()
            ),
            Error::Generate { path, source } => {
                write!(f, "cannot generate with model {}: {source}", path.display())
            }
            Error::Restarted { path, restarts, characters } => write!(
                f,
                "model {}: {characters} character(s) restarted {restarts} time(s) from the reference face because their state turned non-finite (NaN or infinity); the frames written are finite but jump back at each restart: the model is unstable, use another model or re-export it from a checkpoint whose roll-outs stay finite",
                path.display()
            ),
            Error::Render { path, reason } => write!(f, "cannot write {}: {reason}", path.display()),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } | Error::Write { source, .. } => Some(source),
            Error::Model { source, .. } | Error::Generate { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// The fix the generator crate names for a bad weights file (re-export it with the training code),
/// which a user who did not train the model cannot apply: [`model_message`] replaces it.
const REEXPORT: &str =
    "re-export it with `python -m training.export` (see `python -m training.export --help`)";

/// What [`Error::Model`] says: the path once (the generator's errors that name the file are worded
/// here), and fixes for someone who uses the shipped models rather than trains them.
fn model_message(
    f: &mut fmt::Formatter<'_>,
    path: &std::path::Path,
    source: &headmotion::Error,
) -> fmt::Result {
    let p = path.display();
    const SHIPPED: &str =
        "the shipped models live in assets/models/ (`headmotion list` names them; a name such as \
         `suhmo-rnn` works as well as a path)";
    match source {
        headmotion::Error::Io { source, .. } => {
            write!(f, "cannot load model {p}: {source}; check the path: {SHIPPED}")
        }
        headmotion::Error::NotAFile { .. } => write!(
            f,
            "cannot load model {p}: not a regular file (a directory or a device); pass a .safetensors \
             weights file: {SHIPPED}"
        ),
        headmotion::Error::FileTooLarge { bytes, limit, .. } => write!(
            f,
            "cannot load model {p}: {bytes} bytes is larger than the {limit} bytes a weights file may \
             have, so it is not one; check the path: {SHIPPED}"
        ),
        other => {
            let why = other.to_string().replace(
                REEXPORT,
                "replace the file (copy the shipped one again, or use another model: \
                 `headmotion list`); a model you trained yourself is re-exported with \
                 `python -m training.export`",
            );
            write!(f, "cannot load model {p}: {why}")
        }
    }
}

/// Shorthand for a write error on the output `path`.
pub(crate) fn write_err(path: &std::path::Path, source: std::io::Error) -> Error {
    Error::Write {
        path: path.to_path_buf(),
        source,
    }
}

/// The renderer's error on `path` as this crate's: its I/O error already names the file, so it
/// becomes an [`Error::Write`] (the path said once); the others are worded after `cannot write PATH:`.
pub(crate) fn render_err(path: &std::path::Path, e: headmotion_render::Error) -> Error {
    match e {
        headmotion_render::Error::Io { source, .. } => write_err(path, source),
        e => Error::Render {
            path: path.to_path_buf(),
            reason: e.to_string(),
        },
    }
}

/// Shorthand for an I/O error on `path`.
pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Shorthand for a content error on `path`.
pub(crate) fn bad(path: &std::path::Path, reason: impl Into<String>) -> Error {
    Error::BadFile {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn count(hay: &str, needle: &str) -> usize {
        hay.matches(needle).count()
    }

    #[test]
    fn write_errors_name_the_path_once_and_the_fix() {
        let path = Path::new("/no/such/dir/o.npy");
        let e = write_err(path, std::io::Error::from(std::io::ErrorKind::NotFound)).to_string();
        assert_eq!(count(&e, "/no/such/dir/o.npy"), 1, "{e}");
        assert!(e.starts_with("cannot write /no/such/dir/o.npy: "), "{e}");
        assert!(e.contains("create the folder /no/such/dir first"), "{e}");
        let e = write_err(
            path,
            std::io::Error::from(std::io::ErrorKind::PermissionDenied),
        );
        assert!(e.to_string().contains("a folder you may write to"), "{e}");
        // the renderer's own I/O error already names the file: it is not wrapped in a second one
        let gif = std::env::temp_dir()
            .join(format!("hm-files-{}-none", std::process::id()))
            .join("o.gif");
        let streams = vec![vec![crate::faces::MEAN_FACE; 2]];
        let e = crate::export::write_streams(&gif, &streams)
            .unwrap_err()
            .to_string();
        assert_eq!(count(&e, "o.gif"), 1, "{e}");
        assert_eq!(count(&e, "cannot write"), 1, "{e}");
    }

    #[test]
    fn model_errors_name_the_path_once_and_no_python_for_shipped_users() {
        let missing = Path::new("/no/such/model.safetensors");
        let e = Error::Model {
            path: missing.to_path_buf(),
            source: headmotion::Model::load(missing).unwrap_err(),
        }
        .to_string();
        assert_eq!(count(&e, "model.safetensors"), 1, "{e}");
        assert!(e.contains("assets/models/") && !e.contains("python"), "{e}");
        let dir = std::env::temp_dir();
        let e = Error::Model {
            path: dir.clone(),
            source: headmotion::Model::load(&dir).unwrap_err(),
        }
        .to_string();
        assert_eq!(count(&e, &dir.display().to_string()), 1, "{e}");
        // a corrupt file: the fix for a game developer first, the training command only for a model
        // the user trained (the generator's wording is replaced; this fails if it drifts)
        let e = Error::Model {
            path: "m.safetensors".into(),
            source: headmotion::Model::from_bytes(&[7u8; 100]).unwrap_err(),
        }
        .to_string();
        assert!(e.contains("copy the shipped one again"), "{e}");
        assert_eq!(count(&e, "python"), 1, "{e}");
        assert!(e.contains("a model you trained yourself"), "{e}");
    }
}
