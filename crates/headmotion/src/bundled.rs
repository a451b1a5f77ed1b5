//! The shipped models and reference faces compiled into the crate (cargo feature `bundled`, off by
//! default), so a game needs no file path: [`Model::bundled`] is the default shipped generator,
//! [`Model::bundled_named`] any bundled one, [`Face::bundled`] a shipped reference face.
//!
//! **Licence:** the crate's code is MIT OR Apache-2.0, but these weights and faces are derived from
//! third-party research footage (YouTube-derived research datasets, MEAD, LRS2/3, GRID, FGNet) and are
//! for research and non-commercial use only. Turn the feature on to try the crate
//! (`headmotion = { ..., features = ["bundled"] }`); a game that ships commercially leaves it off and
//! loads weights of its own with [`Model::load`].
//!
//! The bytes are copies of `assets/models/*.safetensors` and `assets/faces/*.json` kept inside this
//! crate's folder (`bundled/`), so `cargo package -p headmotion` carries them; `training/ship.py`
//! refreshes them when it ships a bundled model, and a test checks they equal the shipped files
//! whenever the repository is around. Weights are the shipped dtype, f32 for both (their f16 copies
//! drift past the 200-frame rule of SPEC 7): SUHMo-RNN 1.2 MB, SUHMo-Transformer 0.5 MB.

use std::sync::OnceLock;

use crate::error::Error;
use crate::face::Face;
use crate::landmarks::N_POINTS;
use crate::model::Model;

/// The model [`Model::bundled`] returns (also the viewer's and the CLI's default).
pub const DEFAULT_MODEL: &str = "suhmo-rnn";

/// `(name, safetensors bytes)` of every bundled model.
pub const MODELS: &[(&str, &[u8])] = &[
    (
        "suhmo-rnn",
        include_bytes!("../bundled/models/suhmo-rnn.safetensors"),
    ),
    (
        "suhmo-transformer",
        include_bytes!("../bundled/models/suhmo-transformer.safetensors"),
    ),
];

/// `(name, json)` of every bundled reference face (`{"points": [[x, y] x 68]}` in `[0, 1]`).
pub const FACES: &[(&str, &str)] = &[
    ("face1", include_str!("../bundled/faces/face1.json")),
    ("face2", include_str!("../bundled/faces/face2.json")),
    ("face3", include_str!("../bundled/faces/face3.json")),
    ("face4", include_str!("../bundled/faces/face4.json")),
    ("mean", include_str!("../bundled/faces/mean.json")),
];

/// Each bundled model parsed (and its roll-out checked) once per process; callers get clones.
static CACHE: [OnceLock<Result<Model, String>>; 2] = [OnceLock::new(), OnceLock::new()];

/// Names of the bundled models.
pub fn model_names() -> Vec<&'static str> {
    MODELS.iter().map(|m| m.0).collect()
}

/// Names of the bundled faces.
pub fn face_names() -> Vec<&'static str> {
    FACES.iter().map(|f| f.0).collect()
}

fn model_at(i: usize) -> Result<Model, Error> {
    CACHE[i]
        .get_or_init(|| Model::from_bytes(MODELS[i].1).map_err(|e| e.to_string()))
        .clone()
        .map_err(|why| {
            Error::BadArgument(format!(
                "the bundled model {} does not load ({why}): rebuild the crate from a clean checkout",
                MODELS[i].0
            ))
        })
}

#[derive(serde::Deserialize)]
struct FaceFile {
    points: Vec<[f32; 2]>,
}

impl Model {
    /// The default shipped generator ([`DEFAULT_MODEL`]): a [`Model`] like [`Model::load`]'s, parsed
    /// once per process (later calls copy the parsed weights, 1.2 MB, instead of parsing again).
    /// Research and non-commercial use only (see the [module docs](self)).
    ///
    /// The bytes are fixed at compile time and checked by the crate's tests, so this cannot fail on a
    /// build of this crate; it panics only if the bundled file itself was replaced by a broken one.
    pub fn bundled() -> Model {
        match Model::bundled_named(DEFAULT_MODEL) {
            Ok(m) => m,
            Err(e) => panic!("{e}"),
        }
    }

    /// A bundled model by name ([`model_names`]), parsed once per process like [`Model::bundled`].
    ///
    /// Errors: [`Error::BadArgument`] naming the bundled models when `name` is not one of them.
    pub fn bundled_named(name: &str) -> Result<Model, Error> {
        match MODELS.iter().position(|m| m.0 == name) {
            Some(i) => model_at(i),
            None => Err(Error::BadArgument(format!(
                "no bundled model {name:?}: the bundled ones are {}; load other files with Model::load",
                model_names().join(", ")
            ))),
        }
    }
}

impl Face {
    /// A bundled reference face by name ([`face_names`]: `face1` to `face4` and the `mean` face), in
    /// model space (every point in `[0, 1]`, [`Face::normalised`]).
    ///
    /// Errors: [`Error::BadArgument`] naming the bundled faces when `name` is not one of them.
    pub fn bundled(name: &str) -> Result<Face, Error> {
        let Some((_, text)) = FACES.iter().find(|f| f.0 == name) else {
            return Err(Error::BadArgument(format!(
                "no bundled face {name:?}: the bundled ones are {}; other faces come from \
                 Face::from_points",
                face_names().join(", ")
            )));
        };
        let file: FaceFile = serde_json::from_str(text)
            .map_err(|e| Error::BadFace(format!("the bundled face {name} is not valid ({e})")))?;
        let points: [[f32; 2]; N_POINTS] = file.points.try_into().map_err(|p: Vec<_>| {
            Error::BadFace(format!(
                "the bundled face {name} has {} points, not {N_POINTS}",
                p.len()
            ))
        })?;
        Face::normalised(&points)
    }
}
