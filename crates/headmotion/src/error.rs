//! The crate's one error type.

use std::fmt;
use std::path::PathBuf;

/// How to regenerate a weights file; appended to every weights error.
pub(crate) const REGENERATE: &str =
    "re-export it with `python -m training.export` (see `python -m training.export --help`)";

/// Everything that can go wrong in `headmotion`.
///
/// Each variant says when it happens; `Display` is a short lower-case message that names the fix.
/// Kernels and the per-frame path never fail: all checks happen once, when weights are loaded or an
/// animator / crowd is built.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// Reading a file failed (missing, unreadable).
    Io {
        /// The file that could not be read.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The bytes are not a readable safetensors file (truncated, corrupt header, overlapping data).
    Corrupt(String),
    /// The safetensors metadata says this is not a `headmotion-weights` file (or has no metadata).
    WrongFormat {
        /// The `format` value found (empty when absent).
        found: String,
    },
    /// The weights file has a format version this crate does not read.
    WrongVersion {
        /// The `version` value found.
        found: String,
    },
    /// The metadata names a model kind this crate does not know, or the caller asked for another kind.
    WrongKind {
        /// The `kind` value found.
        found: String,
    },
    /// A metadata entry is missing or malformed (`variant`, `config`, `norm`, sizes out of range...).
    BadMetadata {
        /// The metadata key.
        key: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// A tensor the model needs is not in the file.
    MissingTensor {
        /// The PyTorch state-dict name.
        name: String,
    },
    /// The file holds a tensor the model does not define.
    UnexpectedTensor {
        /// The tensor's name.
        name: String,
    },
    /// A tensor has the wrong shape for the sizes in the metadata.
    WrongShape {
        /// The tensor's name.
        name: String,
        /// The shape the metadata implies.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// A tensor is stored in a dtype other than F32 or F16.
    WrongDtype {
        /// The tensor's name.
        name: String,
        /// The dtype found.
        found: String,
    },
    /// A tensor holds NaN or infinity.
    NonFinite {
        /// The tensor's name.
        name: String,
        /// Flat index of the first bad value.
        index: usize,
    },
    /// A face (reference landmarks) cannot be used: non-finite, too large or out of range.
    BadFace(String),
    /// A face's 68 points all (nearly) coincide, for example an all-zero face (a detector that found
    /// no face often writes zeros).
    CoincidentFace {
        /// The larger side of the points' bounding box.
        span: f32,
    },
    /// A face's points lie (nearly) on a line: the spread across its thinnest direction is below
    /// [`crate::face::MIN_FLATNESS`] of the spread along its widest (no real face is that flat; every
    /// frame of it would engage the bound).
    FlatFace {
        /// Standard deviation across the thinnest direction over that along the widest (0 = collinear).
        flatness: f32,
    },
    /// A weights file is larger than [`crate::model::MAX_MODEL_BYTES`] (checked from the file's
    /// metadata before reading).
    FileTooLarge {
        /// The file.
        path: PathBuf,
        /// Its size in bytes.
        bytes: u64,
        /// The largest size read.
        limit: u64,
    },
    /// A weights path names something other than a regular file (a directory, a device such as
    /// `/dev/zero`, a pipe).
    NotAFile {
        /// The path.
        path: PathBuf,
    },
    /// The safetensors header lists more tensors than any model of the format has
    /// ([`crate::weights::MAX_TENSORS`]).
    TooManyTensors {
        /// Entries counted so far (the count stops at the first one past the limit).
        count: usize,
        /// The most any valid file holds.
        max: usize,
    },
    /// The safetensors header names the same tensor twice (the format's reader would keep only the
    /// last one silently).
    DuplicateTensor {
        /// The tensor's name.
        name: String,
    },
    /// The model's roll-out from the mean face is not finite: a NaN or infinity appeared within the
    /// [`crate::model::ROLLOUT_FRAMES`] frames run once at load (finite but extreme weights, such as
    /// every weight 1e30).
    DivergentRollout {
        /// The first frame (1-based) with a non-finite value.
        frame: usize,
        /// The frames of the check.
        frames: usize,
    },
    /// A Transformer's KV cache for this many rows and this context cannot be allocated.
    ContextTooLarge {
        /// The model's context window in tokens.
        context: usize,
        /// Rows (two per character).
        rows: usize,
        /// Bytes one of its four caches needs (saturated at `usize::MAX`).
        bytes: usize,
    },
    /// A crowd was built with no characters.
    EmptyCrowd,
    /// A character index or batch size is out of range, or an input slice has the wrong length.
    BadArgument(String),
    /// The scratch state (for example a long Transformer context for many characters) could not be allocated.
    OutOfMemory {
        /// Bytes requested.
        bytes: usize,
    },
    /// A parity fixture file is malformed.
    BadFixture(String),
    /// A face-model tensor (`face.*`, `bound.*`, SPEC 9.2) or a slow-layer tensor (`slow.*`, SPEC 9.8) is
    /// not stored as F32 (they stay F32 even in an f16 file).
    FaceModelDtype {
        /// The tensor's name.
        name: String,
        /// The dtype found.
        found: String,
    },
    /// `face.basis` is not orthonormal: `max |B^T B - I|` exceeds 1e-3 (SPEC 9.2).
    BasisNotOrthonormal {
        /// The largest deviation from the identity.
        deviation: f32,
        /// The entry `(i, j)` of `B^T B` where it occurs.
        at: (usize, usize),
    },
    /// `face.mean` is not centred (`|sum x|` or `|sum y|` above 1e-3) or is degenerate (all zero).
    BadMeanShape {
        /// Sum of the mean's x coordinates.
        sum_x: f32,
        /// Sum of the mean's y coordinates.
        sum_y: f32,
        /// Sum of squared norms of its points (must be positive).
        norm: f32,
    },
    /// A mode variance in `face.lambda` is not positive.
    BadModeVariance {
        /// The mode.
        index: usize,
        /// Its variance.
        value: f32,
    },
    /// A bound's knees are not ordered (`bound.lo[j] < bound.hi[j]` fails).
    BadBoundKnees {
        /// The state coordinate.
        index: usize,
        /// The lower knee.
        lo: f32,
        /// The upper knee.
        hi: f32,
    },
    /// A bound's softness `bound.margin[j]` is not positive.
    BadBoundMargin {
        /// The state coordinate.
        index: usize,
        /// The margin.
        value: f32,
    },
    /// Only some of the slow layer's three tensors (`slow.a`, `slow.chol`, `slow.init`, SPEC 9.8) are in
    /// the file: a slow layer needs all three, a model without one none.
    SlowLayerIncomplete {
        /// The first of the three that is missing.
        missing: &'static str,
    },
    /// The slow layer's sizes are out of range: the order `P` (first dimension of `slow.a`) must be in
    /// `1..=4` and its width `S` in `1..=D` (the state width), SPEC 9.8.
    SlowLayerSize {
        /// `P`.
        order: usize,
        /// `S`.
        width: usize,
        /// `D`, the model's state width.
        state_width: usize,
    },
    /// A slow-layer coefficient `slow.a` exceeds [`crate::slow::MAX_COEFFICIENT`] in magnitude (no
    /// stable sway layer has one that large; the fit diverged or the file is corrupt).
    SlowCoefficient {
        /// Flat index into `slow.a (P, S, S)`.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The network tensors of a weights file are not all stored in one dtype (some F32, some F16).
    MixedDtype {
        /// The first tensor read (in SPEC order).
        first: String,
        /// Its dtype.
        first_dtype: crate::kernels::codec::Dtype,
        /// The first tensor stored in another dtype.
        name: String,
        /// That tensor's dtype.
        dtype: crate::kernels::codec::Dtype,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io { path, source } => {
                write!(f, "cannot read `{}`: {source}; check the path (weights are written by `python -m training.export`)", path.display())
            }
            Error::Corrupt(why) => write!(f, "not a readable safetensors file ({why}); the file is truncated or corrupt, {REGENERATE}"),
            Error::WrongFormat { found } if found.is_empty() => {
                write!(f, "the safetensors file has no `format` metadata, so it is not a headmotion weights file; {REGENERATE}")
            }
            Error::WrongFormat { found } => {
                write!(f, "the file's format is `{found}`, expected `headmotion-weights`; {REGENERATE}")
            }
            Error::WrongVersion { found } => write!(
                f,
                "weights format version `{found}` is not supported (this crate reads versions {}); {REGENERATE}",
                crate::limits::READ_VERSIONS.join(" and ")
            ),
            Error::WrongKind { found } => write!(
                f,
                "model kind `{found}` is unknown or not the one asked for (expected `suhmo-rnn` or `suhmo-transformer`); {REGENERATE}"
            ),
            Error::BadMetadata { key, problem } => write!(f, "metadata `{key}` is invalid: {problem}; {REGENERATE}"),
            Error::MissingTensor { name } => write!(f, "tensor `{name}` is missing from the weights file; {REGENERATE}"),
            Error::UnexpectedTensor { name } => {
                write!(f, "the weights file holds tensor `{name}` that the model does not define; {REGENERATE}")
            }
            Error::WrongShape { name, expected, found } => write!(
                f,
                "tensor `{name}` has shape {found:?} but the metadata sizes need {expected:?}; {REGENERATE}"
            ),
            Error::WrongDtype { name, found } => {
                write!(f, "tensor `{name}` is stored as {found}, only F32 and F16 are supported; {REGENERATE}")
            }
            Error::NonFinite { name, index } => write!(
                f,
                "tensor `{name}` holds a NaN or infinite value at flat index {index}; the training diverged or the file is corrupt, {REGENERATE} from a finite checkpoint"
            ),
            Error::BadFace(why) => write!(f, "unusable face: {why}"),
            Error::CoincidentFace { span } => write!(
                f,
                "unusable face: all 68 points coincide (they span {span:e} units; an all-zero face means no face was found); pass the 68 landmarks of a real face"
            ),
            Error::FlatFace { flatness } => write!(
                f,
                "unusable face: the 68 points lie on a line (thinnest spread / widest = {flatness:.1e}, at least {} needed); pass the 68 (x, y) landmarks of a real face in iBUG order, not one coordinate twice",
                crate::limits::MIN_FLATNESS
            ),
            Error::FileTooLarge { path, bytes, limit } => write!(
                f,
                "`{}` is {bytes} bytes, larger than the {limit} bytes a weights file may have; check the path (weights are written by `python -m training.export`)",
                path.display()
            ),
            Error::NotAFile { path } => write!(
                f,
                "`{}` is not a regular file (a directory or a device); pass the path of a `.safetensors` weights file",
                path.display()
            ),
            Error::TooManyTensors { count, max } => write!(
                f,
                "the safetensors header lists {count} or more tensors, but a headmotion model has at most {max}; the file is corrupt or not a headmotion weights file, {REGENERATE}"
            ),
            Error::DuplicateTensor { name } => write!(
                f,
                "the safetensors header names tensor `{name}` twice; the file is corrupt, {REGENERATE}"
            ),
            Error::DivergentRollout { frame, frames } => write!(
                f,
                "the model's {frames}-frame roll-out from the mean face is not finite (NaN or infinity at frame {frame}): the weights are finite but extreme or the training diverged; {REGENERATE} from a checkpoint whose roll-outs are finite"
            ),
            Error::ContextTooLarge { context, rows, bytes } => write!(
                f,
                "cannot allocate the Transformer's KV cache: context {context} tokens x {rows} rows needs {bytes} bytes per cache (four caches); use a model with a shorter `context` or fewer characters"
            ),
            Error::EmptyCrowd => write!(f, "a crowd needs at least one character; pass a non-empty list of `CharacterSpec`"),
            Error::BadArgument(why) => write!(f, "bad argument: {why}"),
            Error::OutOfMemory { bytes } => write!(
                f,
                "cannot allocate {bytes} bytes of generator state; use fewer characters or a model with a shorter context"
            ),
            Error::MixedDtype { first, first_dtype, name, dtype } => write!(
                f,
                "the weights file mixes dtypes: tensor `{first}` is {first_dtype:?} but `{name}` is {dtype:?}; \
                 every network tensor must be F32, or every one F16; {REGENERATE} (all f32, or all f16 with `--f16`)"
            ),
            Error::BadFixture(why) => write!(
                f,
                "bad parity fixture: {why}; regenerate the fixtures with `python -m training.fixtures`"
            ),
            Error::FaceModelDtype { name, found } => write!(
                f,
                "tensor `{name}` is stored as {found}, but face, bound and slow-layer tensors must be F32 even in an f16 file; {REGENERATE}"
            ),
            Error::SlowLayerIncomplete { missing } => write!(
                f,
                "the slow layer is incomplete: `{missing}` is missing (a slow layer needs all three of `slow.a`, `slow.chol`, `slow.init`, or none); {REGENERATE}, or remove the `slow.*` tensors to drop the layer"
            ),
            Error::SlowLayerSize { order, width, state_width } => write!(
                f,
                "the slow layer's sizes are out of range: order P = {order} (1..=4 allowed) and width S = {width} (1..={state_width}, the state width, allowed) from `slow.a (P, S, S)`; refit the slow layer (`training.slow`) with a smaller order or width and {REGENERATE}"
            ),
            Error::SlowCoefficient { index, value } => write!(
                f,
                "slow-layer coefficient `slow.a` at flat index {index} is {value}, above the {} a stable sway layer can have; the fit diverged or the file is corrupt, refit the slow layer (`training.slow`) and {REGENERATE}",
                crate::limits::MAX_COEFFICIENT
            ),
            Error::BasisNotOrthonormal { deviation, at } => write!(
                f,
                "the expression basis `face.basis` is not orthonormal: |B^T B - I| = {deviation:.2e} at {at:?} (at most 1e-3 allowed); the face model fit or the export is broken, {REGENERATE}"
            ),
            Error::BadMeanShape { sum_x, sum_y, norm } => write!(
                f,
                "the mean shape `face.mean` must be centred with a positive size (sum x {sum_x:.2e}, sum y {sum_y:.2e}, at most 1e-3; sum |m_i|^2 {norm:.2e}); {REGENERATE}"
            ),
            Error::BadModeVariance { index, value } => write!(
                f,
                "mode variance `face.lambda[{index}]` = {value} is not a positive variance; refit the face model (`training.state`) and {REGENERATE}"
            ),
            Error::BadBoundKnees { index, lo, hi } => write!(
                f,
                "bound knees of state coordinate {index} are not ordered (`bound.lo` {lo} >= `bound.hi` {hi}); {REGENERATE}"
            ),
            Error::BadBoundMargin { index, value } => write!(
                f,
                "bound softness `bound.margin[{index}]` = {value} is not positive; {REGENERATE}"
            ),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl From<crate::alloc::OutOfMemory> for Error {
    fn from(e: crate::alloc::OutOfMemory) -> Error {
        Error::OutOfMemory { bytes: e.bytes }
    }
}
