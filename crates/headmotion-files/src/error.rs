//! The one error type of this crate.

use std::fmt;
use std::path::PathBuf;

/// Everything that can go wrong reading faces, finding assets, loading models or writing output.
///
/// Display messages are lower-case, name the file and say how to fix the problem.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be opened, read or written.
    Io {
        /// The file.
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
                "no model (*.safetensors) in {0}/assets/models nor {0}/tests/fixtures; train or export one \
                 (see training/) or pass --model PATH",
                root.display()
            ),
            Error::Model { path, source } => write!(f, "cannot load model {}: {source}", path.display()),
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
            Error::Io { source, .. } => Some(source),
            Error::Model { source, .. } | Error::Generate { source, .. } => Some(source),
            _ => None,
        }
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
