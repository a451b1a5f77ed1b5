//! Loading a model: reading a weights file, validating and building it, and the one roll-out that
//! proves it finite before anyone steps it (this module sits above [`crate::generator`], which runs it).

use std::path::Path;
use std::sync::Arc;

use crate::error::Error;
use crate::format;
use crate::generator::Generator;
use crate::landmarks::{template_face, FRAME};
use crate::model::{Model, MAX_MODEL_BYTES, ROLLOUT_FRAMES};
use crate::slow::SlowWeights;

impl Model {
    /// Loads a `headmotion-weights` safetensors file (SPEC 7; version 1 or 2, SPEC 9).
    ///
    /// Errors: [`Error::Io`] if unreadable, [`Error::NotAFile`] for a directory or device (a symlink to
    /// `/dev/zero` included), [`Error::FileTooLarge`] above [`MAX_MODEL_BYTES`] (both from the file's
    /// metadata, before reading), then every error of [`Model::from_bytes`].
    pub fn load(path: impl AsRef<Path>) -> Result<Model, Error> {
        use std::io::Read;
        let path = path.as_ref();
        let io = |source| Error::Io {
            path: path.to_path_buf(),
            source,
        };
        let too_large = |bytes| Error::FileTooLarge {
            path: path.to_path_buf(),
            bytes,
            limit: MAX_MODEL_BYTES,
        };
        let meta = std::fs::metadata(path).map_err(io)?;
        if !meta.is_file() {
            return Err(Error::NotAFile {
                path: path.to_path_buf(),
            });
        }
        if meta.len() > MAX_MODEL_BYTES {
            return Err(too_large(meta.len()));
        }
        // the file may grow after the metadata was read: read at most one byte past the limit
        let mut bytes = Vec::with_capacity(meta.len() as usize);
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_MODEL_BYTES + 1).read_to_end(&mut bytes))
            .map_err(io)?;
        if bytes.len() as u64 > MAX_MODEL_BYTES {
            return Err(too_large(bytes.len() as u64));
        }
        Model::from_bytes(&bytes)
    }

    /// Parses and validates weights held in memory, then runs the model once for [`ROLLOUT_FRAMES`]
    /// frames from the mean face (one character: the face model's mean for semantic models, the
    /// [`template_face`] for landmark models) and requires every
    /// state and frame of it to be finite.
    ///
    /// Weight storage: an f16 file stays in half precision in memory when the CPU has AVX-512
    /// (widened in registers, exactly, so frames are bit-identical to f32 storage at half the bytes
    /// streamed per step); otherwise, and for f32 files, weights are f32. [`Model::with_storage`]
    /// changes it.
    ///
    /// Errors: [`Error::Corrupt`] (not safetensors, truncated), [`Error::TooManyTensors`],
    /// [`Error::DuplicateTensor`], [`Error::WrongFormat`],
    /// [`Error::WrongVersion`], [`Error::WrongKind`], [`Error::BadMetadata`] (variant, config sizes, norm),
    /// [`Error::MissingTensor`], [`Error::UnexpectedTensor`], [`Error::WrongShape`], [`Error::WrongDtype`],
    /// [`Error::NonFinite`]; for semantic files also the face-model errors of [`FaceModel::new`](crate::state::FaceModel::new)
    /// ([`Error::FaceModelDtype`], [`Error::BasisNotOrthonormal`], [`Error::BadMeanShape`],
    /// [`Error::BadModeVariance`], [`Error::BadBoundKnees`], [`Error::BadBoundMargin`]) and the slow
    /// layer's ([`Error::SlowLayerIncomplete`], [`Error::SlowLayerSize`], [`Error::SlowCoefficient`],
    /// [`Error::WrongShape`], [`Error::NonFinite`], [`Error::FaceModelDtype`]); then
    /// [`Error::DivergentRollout`] when the roll-out is not finite, and [`Error::ContextTooLarge`] /
    /// [`Error::OutOfMemory`] when even one character's state cannot be allocated.
    pub fn from_bytes(bytes: &[u8]) -> Result<Model, Error> {
        let (info, tensors, face) = format::read_model(bytes)?;
        let slow = SlowWeights::from_tensors(&tensors, info.config.width())?;
        let model = Arc::new(Model::from_tensors(info, &tensors, face, slow));
        if let Some(frame) = first_nonfinite_frame(&model, ROLLOUT_FRAMES)? {
            return Err(Error::DivergentRollout {
                frame,
                frames: ROLLOUT_FRAMES,
            });
        }
        // the roll-out's generator is gone, so this is the only reference
        Ok(Arc::try_unwrap(model).unwrap_or_else(|shared| (*shared).clone()))
    }
}

/// Runs one pair of `model` for `frames` steps from the mean face (the face model's mean for semantic
/// models, the [`template_face`] for landmark models, both rows at rest) and returns the first frame
/// (1-based) whose state, velocity or landmarks hold a NaN or infinity, `None` when all are finite
/// ([`Model::from_bytes`] refuses the model then).
fn first_nonfinite_frame(model: &Arc<Model>, frames: usize) -> Result<Option<usize>, Error> {
    let points: [[f32; 2]; crate::landmarks::N_POINTS] = match model.face_model() {
        Some(fm) => fm.mean().map(|p| [p.x, p.y]),
        None => template_face(),
    };
    let face = crate::Face::from_points(&points)?.with_face_size(model.info().face_size);
    let start = face.model_frame();
    let mut g = Generator::new(Arc::clone(model), 1)?;
    g.start_pair(
        0,
        [&start, &start],
        [&[0.0; FRAME]; 2],
        [&start, &start],
        None,
    );
    for t in 1..=frames {
        g.step();
        if !(g.row_is_finite(0) && g.row_is_finite(1)) {
            return Ok(Some(t));
        }
    }
    Ok(None)
}
