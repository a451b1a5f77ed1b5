//! The viewer's command line ([`Args`], parsed by clap like the `headmotion` CLI, with the same
//! `--assets`, `--model` and `--face`) and the start-up it asks for ([`Args::open`]).

use std::fmt;
use std::path::{Path, PathBuf};

use clap::Parser;
use headmotion::landmarks::MAX_CHARACTERS;
use headmotion_files::assets;

use crate::ViewerApp;

const EXAMPLES: &str = "\
Examples:
  viewer
  viewer --model suhmo-transformer --face face2 --characters 16
  viewer --face my_face.json --slow 2 --activity 0
  viewer --assets path/to/assets --model my-model.safetensors

exit codes: 0 ok, 1 a model or face failed to load or no window could open, 2 bad arguments.";

/// headmotion viewer: live head motion from one still face, with sliders for every setting
///
/// Opens a window on the default shipped model and the mean face; the options pick others and set
/// the sliders' starting values (for demos and screenshots).
#[derive(Parser, Debug, Clone, PartialEq)]
#[command(name = "viewer", version, after_help = EXAMPLES)]
pub struct Args {
    /// Folder of the shipped models and faces: a project folder holding assets/models, or that
    /// assets/ folder itself (default: $HEADMOTION_ASSETS, else the nearest ancestor of the current
    /// dir or of the executable that holds assets/models, else the source tree)
    // `--root` is the old name, kept (hidden) so scripts keep working
    #[arg(long, alias = "root", value_name = "DIR")]
    pub assets: Option<PathBuf>,
    /// Model to open: the name of a shipped model (see `headmotion list`) or a .safetensors file
    /// (default: the default shipped model)
    #[arg(long, value_name = "NAME|PATH")]
    pub model: Option<String>,
    /// Reference face to open: the name of a shipped face (`mean`, `face1`, ...) or a face file
    /// (.json, .npy, landmark .npz) (default: the mean face)
    #[arg(long, value_name = "NAME|PATH")]
    pub face: Option<String>,
    /// Starting slow-sway amplitude, 0 to 4 (the "Slow sway" slider; default 1, 0 = off)
    #[arg(long, value_name = "A", value_parser = amplitude, allow_negative_numbers = true)]
    pub slow: Option<f32>,
    /// Starting activity amplitude, 0 to 4 (the "Activity" slider; default 1, 0 = off)
    #[arg(long, value_name = "A", value_parser = amplitude, allow_negative_numbers = true)]
    pub activity: Option<f32>,
    /// Starting crowd size, 1 to 256 (the "Characters" slider; default 1)
    #[arg(long, value_name = "N", value_parser = characters, allow_negative_numbers = true)]
    pub characters: Option<usize>,
}

fn amplitude(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(x) if (0.0..=4.0).contains(&x) => Ok(x),
        _ => Err(format!("give a number from 0 to 4, not {s:?}")),
    }
}

fn characters(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=MAX_CHARACTERS).contains(&n) => Ok(n),
        _ => Err(format!(
            "give a whole number from 1 to {MAX_CHARACTERS}, not {s:?}"
        )),
    }
}

/// Why the viewer cannot start as asked (printed before any window opens).
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum Error {
    /// `--assets` (or `$HEADMOTION_ASSETS`) is not a folder of models or faces.
    Assets(String),
    /// `--model NAME` names no model of the asset folder.
    UnknownModel {
        /// The name given.
        name: String,
        /// The names that exist, comma-separated.
        available: String,
    },
    /// `--face NAME` names no face of the asset folder.
    UnknownFace {
        /// The name given.
        name: String,
        /// The names that exist, comma-separated.
        available: String,
    },
    /// The model file does not load (the loader's reason).
    Model(String),
    /// The face file does not load or is not a usable face (the reason).
    Face(String),
}

impl Error {
    /// The process exit code: 2 for arguments that name nothing, 1 for files that do not load (as
    /// the `headmotion` CLI).
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Assets(_) | Error::UnknownModel { .. } | Error::UnknownFace { .. } => 2,
            Error::Model(_) | Error::Face(_) => 1,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Assets(why) => write!(f, "{why}"),
            Error::UnknownModel { name, available } => write!(
                f,
                "no model named {name:?}; pass one of: {available}, or the path of a .safetensors file"
            ),
            Error::UnknownFace { name, available } => write!(
                f,
                "no face named {name:?}; pass one of: {available}, or the path of a face file \
                 (.json, .npy or .npz)"
            ),
            Error::Model(why) => write!(
                f,
                "{why}; pass another --model (a shipped name or a headmotion .safetensors file)"
            ),
            Error::Face(why) => write!(
                f,
                "{why}; pass another --face (a shipped name or a file of 68 [x, y] points)"
            ),
        }
    }
}

impl std::error::Error for Error {}

/// A face argument that names a file rather than a shipped face.
fn is_face_path(arg: &str) -> bool {
    let p = Path::new(arg);
    p.is_file()
        || ["json", "npy", "npz"]
            .iter()
            .any(|e| p.extension().is_some_and(|x| x.eq_ignore_ascii_case(e)))
}

impl Args {
    /// The viewer these arguments ask for: the asset folder, model, face and starting slider values.
    /// Nothing here panics; a problem is an [`Error`] that names the fix.
    ///
    /// # Errors
    /// [`Error::Assets`] for a bad `--assets`, [`Error::UnknownModel`] / [`Error::UnknownFace`] for a
    /// name that is not in the asset folder, [`Error::Model`] / [`Error::Face`] for a file that does
    /// not load.
    pub fn open(&self) -> Result<ViewerApp, Error> {
        let root = assets::find_root_with(self.assets.as_deref())
            .map_err(|e| Error::Assets(e.to_string()))?;
        let mut app = ViewerApp::new(root);
        if let Some(name) = self.model.as_deref() {
            let names = app.model_names();
            let ok = match names.iter().position(|m| m == name) {
                Some(i) => app.select_model(i),
                None if Path::new(name).is_file() || name.ends_with(".safetensors") => {
                    app.load_model_file(name)
                }
                None => {
                    return Err(Error::UnknownModel {
                        name: name.into(),
                        available: names.join(", "),
                    })
                }
            };
            if !ok {
                let why = app.error().unwrap_or("the model does not load").to_string();
                return Err(Error::Model(why));
            }
        }
        if let Some(name) = self.face.as_deref() {
            let names = app.face_names();
            let wanted = |f: &String| {
                f == name
                    || (name.eq_ignore_ascii_case("mean")
                        && f.to_ascii_lowercase().contains("mean"))
            };
            let ok = match names.iter().position(wanted) {
                Some(i) => app.select_face(i),
                None if is_face_path(name) => app.load_face_file(name),
                None => {
                    return Err(Error::UnknownFace {
                        name: name.into(),
                        available: names.join(", "),
                    })
                }
            };
            if !ok {
                let why = app.error().unwrap_or("the face does not load").to_string();
                return Err(Error::Face(why));
            }
        }
        if self.slow.is_some() || self.activity.is_some() {
            let mut s = app.settings();
            s.slow = self.slow.unwrap_or(s.slow);
            s.activity = self.activity.unwrap_or(s.activity);
            app.set_settings(s);
        }
        if let Some(n) = self.characters {
            app.set_characters(n);
        }
        Ok(app)
    }
}
