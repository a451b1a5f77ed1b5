//! The `generate` command as a library function: resolve the model and face, run the generator,
//! write the frames.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use headmotion::{CharacterSpec, Crowd, Face, Model, NoiseSettings};

use crate::assets::{self, FaceSource};
use crate::error::Error;
use crate::export::{Order, StreamWriter};
use crate::faces::{self, Points};

/// Most frames per character.
pub const MAX_FRAMES: usize = 1_000_000;
/// Most characters.
pub const MAX_CHARACTERS: usize = 256;
/// Most frames over all characters (544 bytes each in a `.npy`; [`generate_to_file`] holds at most
/// [`BUFFER_FRAMES`] of them in memory).
pub const MAX_TOTAL_FRAMES: usize = 1_000_000;

/// What to generate.
#[derive(Debug, Clone)]
pub struct GenerateOptions {
    /// Model path or shipped name; `None` = the default shipped model.
    pub model: Option<String>,
    /// Face path, shipped name or `mean`; `None` = the first shipped face.
    pub face: Option<String>,
    /// Frame of a sequence face file.
    pub face_frame: Option<usize>,
    /// Seed of character 0; character `k` uses `seed + k` (wrapping).
    pub seed: u64,
    /// Frames per character (at least 1).
    pub frames: usize,
    /// Characters (1 to [`MAX_CHARACTERS`]).
    pub characters: usize,
    /// Augmentation noise of every character.
    pub settings: NoiseSettings,
    /// `--assets DIR`: where the shipped models and faces are (`None`: the lookup of [`crate::assets`]).
    pub assets: Option<PathBuf>,
    /// Drawing style of `.png` and `.gif` output.
    pub style: headmotion_render::Style,
    /// KV cache of a Transformer ([`Model::with_kv_storage`]; RNNs ignore it).
    pub kv: headmotion::KvStorage,
}

/// The model file named by `arg`: an existing path, else the stem of a shipped model; `None`
/// picks the default shipped model.
///
/// # Errors
/// [`Error::NoAssets`] / [`Error::NoModels`] when nothing is shipped, [`Error::NotFound`] for an
/// unknown name.
pub fn resolve_model(arg: Option<&str>) -> Result<PathBuf, Error> {
    resolve_model_in(arg, None)
}

/// [`resolve_model`] with the shipped models looked up under `--assets DIR` when given.
///
/// # Errors
/// As [`resolve_model`], and [`Error::BadAssets`] for an unusable `assets`.
pub fn resolve_model_in(arg: Option<&str>, assets: Option<&Path>) -> Result<PathBuf, Error> {
    if let Some(a) = arg {
        let p = Path::new(a);
        if p.is_file() || a.ends_with(".safetensors") {
            return Ok(p.to_path_buf());
        }
    }
    let root = assets::find_root_with(assets)?.ok_or(Error::NoAssets)?;
    let catalog = assets::list_models(&root)?;
    match arg {
        None => Ok(catalog.models[0].path.clone()),
        Some(name) => catalog
            .models
            .iter()
            .find(|m| m.name == name)
            .map(|m| m.path.clone())
            .ok_or_else(|| Error::NotFound {
                what: "model",
                name: name.to_string(),
                available: catalog
                    .models
                    .iter()
                    .map(|m| m.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
    }
}

/// The face named by `arg`: an existing path (or one with a face extension), `mean`, or the
/// name of a shipped face; `None` picks the first shipped face (the mean face when none is
/// shipped).
///
/// # Errors
/// As [`faces::load_face`], and [`Error::NotFound`] for an unknown name.
pub fn resolve_face(arg: Option<&str>, frame: Option<usize>) -> Result<Points, Error> {
    resolve_face_in(arg, frame, None)
}

/// [`resolve_face`] with the shipped faces looked up under `--assets DIR` when given.
///
/// # Errors
/// As [`resolve_face`], and [`Error::BadAssets`] for an unusable `assets`.
pub fn resolve_face_in(
    arg: Option<&str>,
    frame: Option<usize>,
    assets: Option<&Path>,
) -> Result<Points, Error> {
    if let Some(a) = arg {
        let p = Path::new(a);
        let has_ext = ["json", "npy", "npz"]
            .iter()
            .any(|e| p.extension().is_some_and(|x| x.eq_ignore_ascii_case(e)));
        if p.is_file() || has_ext {
            return faces::load_face(p, frame);
        }
        if a.eq_ignore_ascii_case("mean") {
            return Ok(faces::MEAN_FACE);
        }
    }
    let list = assets::list_faces(assets::find_root_with(assets)?.as_deref());
    let entry = match arg {
        None => &list[0],
        Some(name) => list
            .iter()
            .find(|f| f.name == name)
            .ok_or_else(|| Error::NotFound {
                what: "face",
                name: name.to_string(),
                available: list
                    .iter()
                    .map(|f| {
                        if f.source == FaceSource::BuiltinMean {
                            "mean"
                        } else {
                            f.name.as_str()
                        }
                    })
                    .collect::<Vec<_>>()
                    .join(", "),
            })?,
    };
    match &entry.source {
        FaceSource::File(p) => faces::load_face(p, frame),
        FaceSource::BuiltinMean => Ok(faces::MEAN_FACE),
    }
}

/// Load a model file.
///
/// # Errors
/// [`Error::Model`] with the generator's reason.
pub fn load_model(path: &Path) -> Result<Arc<Model>, Error> {
    Model::load(path)
        .map(Arc::new)
        .map_err(|source| Error::Model {
            path: path.to_path_buf(),
            source,
        })
}

/// Frames a multi-character run holds in memory at most while writing a file whose order is by
/// character (`.npy`, `.json`, `.csv`, `.png`): 65,536 frames, 36 MB. Characters are generated in
/// groups that fit (a character's frames do not depend on who shares its batch); a group of one
/// writes each frame as it comes.
pub const BUFFER_FRAMES: usize = 1 << 16;

/// What a run counted per character.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counts {
    /// Steps on which the bound of the semantic state engaged (docs/SPEC.md 9.4; 0 for landmark
    /// models), since the character's last restart.
    pub engaged: Vec<u64>,
    /// Restarts after the character's state turned non-finite ([`Crowd::restarts`]).
    pub restarts: Vec<u64>,
}

/// Runs `characters` characters (seed `seed + k`) for `frames` frames each and hands every frame to
/// `sink` in `order`, holding at most [`BUFFER_FRAMES`] frames (`budget` frames in all for
/// [`Order::ByCharacter`]; `ByFrame` holds none).
#[allow(clippy::too_many_arguments)]
fn run_streams(
    model: &Arc<Model>,
    face: &Face,
    seed: u64,
    frames: usize,
    characters: usize,
    settings: NoiseSettings,
    order: Order,
    budget: usize,
    mut sink: impl FnMut(&Points) -> Result<(), Error>,
    wrap: &dyn Fn(headmotion::Error) -> Error,
) -> Result<Counts, Error> {
    let crowd_of = |first: usize, n: usize| {
        let specs = (first..first + n)
            .map(|k| CharacterSpec {
                face: face.clone(),
                seed: seed.wrapping_add(k as u64),
                settings,
            })
            .collect();
        Crowd::new(Arc::clone(model), specs).map_err(wrap)
    };
    let mut counts = Counts::default();
    let mut count = |crowd: &Crowd| {
        for k in 0..crowd.len() {
            counts.engaged.push(crowd.bound_engaged(k));
            counts.restarts.push(crowd.restarts(k));
        }
    };
    let group = match order {
        Order::ByFrame => characters,
        Order::ByCharacter => (budget / frames.max(1)).clamp(1, characters.max(1)),
    };
    for first in (0..characters).step_by(group) {
        let n = group.min(characters - first);
        let mut crowd = crowd_of(first, n)?;
        if order == Order::ByFrame || n == 1 {
            for _ in 0..frames {
                crowd.step();
                for k in 0..n {
                    sink(crowd.frame(k))?;
                }
            }
        } else {
            let mut held = vec![[[0.0f32; 2]; 68]; n * frames];
            for t in 0..frames {
                crowd.step();
                for k in 0..n {
                    held[k * frames + t] = *crowd.frame(k);
                }
            }
            held.iter().try_for_each(&mut sink)?;
        }
        count(&crowd);
    }
    Ok(counts)
}

/// Run `model` on `face` for `frames` frames per character; character `k` has seed
/// `seed + k`. Returns `streams[k][t]` in the face's own coordinates: `t = 0` is the first
/// generated frame (the step after the reference face, which is not included). Every frame is
/// finite (a character whose state turns non-finite restarts from the face, see
/// [`generate_counting`]). Holds every frame in memory: [`generate_to_file`] writes as it goes.
///
/// # Errors
/// [`Error::Generate`] when the face or the characters are refused by the generator.
pub fn generate(
    model: Arc<Model>,
    model_path: &Path,
    face: &Points,
    seed: u64,
    frames: usize,
    characters: usize,
    settings: NoiseSettings,
) -> Result<Vec<Vec<Points>>, Error> {
    generate_counting(model, model_path, face, seed, frames, characters, settings).map(|(s, _)| s)
}

/// [`generate`], also returning what each character counted: steps that engaged the bound of the
/// semantic state and restarts after a non-finite state.
///
/// # Errors
/// As [`generate`].
pub fn generate_counting(
    model: Arc<Model>,
    model_path: &Path,
    face: &Points,
    seed: u64,
    frames: usize,
    characters: usize,
    settings: NoiseSettings,
) -> Result<(Vec<Vec<Points>>, Counts), Error> {
    let wrap = |source| Error::Generate {
        path: model_path.to_path_buf(),
        source,
    };
    let face = Face::from_points(face).map_err(wrap)?;
    let mut all = Vec::with_capacity(frames.saturating_mul(characters).min(BUFFER_FRAMES));
    let counts = run_streams(
        &model,
        &face,
        seed,
        frames,
        characters,
        settings,
        Order::ByCharacter,
        usize::MAX,
        |f| {
            all.push(*f);
            Ok(())
        },
        &wrap,
    )?;
    let streams = all.chunks(frames.max(1)).map(<[Points]>::to_vec).collect();
    Ok((streams, counts))
}

/// What [`generate_to_file`] did.
#[derive(Debug, Clone)]
pub struct Generated {
    /// A one-line summary for the terminal.
    pub summary: String,
    /// The model file used.
    pub model: PathBuf,
    /// What each character counted.
    pub counts: Counts,
}

impl Generated {
    /// [`Error::Restarted`] when some character restarted after a non-finite state (the file was
    /// written; the CLI reports it and exits 1).
    pub fn unstable(&self) -> Option<Error> {
        let restarts: u64 = self.counts.restarts.iter().sum();
        (restarts > 0).then(|| Error::Restarted {
            path: self.model.clone(),
            restarts,
            characters: self.counts.restarts.iter().filter(|&&r| r > 0).count(),
        })
    }
}

/// Everything `headmotion generate` does: resolves and loads the model and face, creates the output
/// (so an unwritable path fails before any generating), then writes the frames as they are generated
/// (memory stays bounded by [`BUFFER_FRAMES`] frames whatever `--frames`). On a failure after the
/// output was created, the incomplete file is removed.
///
/// # Errors
/// Any of [`resolve_model`], [`resolve_face`], [`load_model`], [`generate`],
/// [`crate::export::StreamWriter`].
pub fn generate_to_file(opts: &GenerateOptions, out: &Path) -> Result<Generated, Error> {
    crate::export::Format::from_path(out)?;
    let assets = opts.assets.as_deref();
    let model_path = resolve_model_in(opts.model.as_deref(), assets)?;
    let model = Arc::new(load_model(&model_path)?.with_kv_storage(opts.kv));
    let points = resolve_face_in(opts.face.as_deref(), opts.face_frame, assets)?;
    let wrap = |source| Error::Generate {
        path: model_path.clone(),
        source,
    };
    let face = Face::from_points(&points).map_err(wrap)?;
    let mut writer = StreamWriter::create(out, opts.characters, opts.frames, &opts.style)?;
    let t0 = std::time::Instant::now();
    let semantic = model.state().is_semantic();
    let order = writer.order();
    let counts = run_streams(
        &model,
        &face,
        opts.seed,
        opts.frames,
        opts.characters,
        opts.settings,
        order,
        BUFFER_FRAMES,
        |f| writer.push(f),
        &wrap,
    )
    .and_then(|counts| writer.finish().map(|()| counts));
    let counts = match counts {
        Ok(c) => c,
        Err(e) => {
            let _ = std::fs::remove_file(out); // incomplete
            return Err(e);
        }
    };
    let secs = t0.elapsed().as_secs_f64();
    let steps = (opts.frames * opts.characters) as f64;
    let bound = if semantic {
        let total: u64 = counts.engaged.iter().sum();
        let busiest = counts.engaged.iter().copied().max().unwrap_or(0);
        format!(
            "; bound engaged on {total} of {} character-frames (busiest character {busiest}; 0 is healthy)",
            opts.frames * opts.characters
        )
    } else {
        String::new()
    };
    let restarts: u64 = counts.restarts.iter().sum();
    let summary = format!(
        "wrote {} ({} character(s) x {} frames = {:.1} s at 25 fps) with {}; {:.1} us per character-frame{bound}; {restarts} restart(s) after a non-finite state (0 is healthy)",
        out.display(),
        opts.characters,
        opts.frames,
        opts.frames as f64 / 25.0,
        model_path.display(),
        secs * 1e6 / steps.max(1.0),
    );
    Ok(Generated {
        summary,
        model: model_path,
        counts,
    })
}

/// The `mode origin:` line of [`model_info`] (SPEC 9.5): the share `m` of a face's own start
/// coefficients the model measures the expression modes from, its config key `mode_origin` (what every
/// stream uses unless `--mode-origin` overrides it).
fn mode_origin_line(model: &headmotion::Model) -> String {
    let m = model.info().mode_origin;
    if model.face_model().is_none() {
        "none (landmark model)".to_string()
    } else if m == 0.0 {
        "0 (modes measured from the mean face; --mode-origin overrides it)".to_string()
    } else {
        format!("{m} (of the face's own start coefficients; --mode-origin overrides it)")
    }
}

/// The `activity:` line of [`model_info`] (SPEC 9.9): the envelope's config keys `activity_between`,
/// `activity_within`, `activity_tau`, or `none`.
fn activity_line(model: &headmotion::Model) -> String {
    let a = model.info().activity;
    if !a.is_on() {
        return "none".to_string();
    }
    format!(
        "between {} within {} tau {} s (log-sds of the level between characters and within a stream, \
         its time constant; --activity scales it)",
        a.between, a.within, a.tau
    )
}

/// A multi-line description of a model file's metadata.
///
/// # Errors
/// [`Error::Model`] when the file cannot be loaded.
pub fn model_info(path: &Path) -> Result<String, Error> {
    let model = load_model(path)?;
    let info = model.info();
    let params: usize = info
        .config
        .tensor_shapes()
        .iter()
        .filter(|(n, _)| !headmotion::weights::is_face_tensor(n))
        .map(|(_, s)| s.iter().product::<usize>())
        .sum();
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    let ablation = if info.ablation.is_empty() {
        "none".to_string()
    } else {
        info.ablation.join(",")
    };
    let state = match model.face_model() {
        None => "landmarks (136 normalised coordinates)".to_string(),
        Some(fm) => {
            let (lo, hi) = (fm.bound_lo(), fm.bound_hi());
            let knee = |j: usize| format!("[{:.3}, {:.3}]", lo[j], hi[j]);
            // mode knees in units of each mode's standard deviation
            let sig: Vec<f32> = (0..fm.modes())
                .map(|j| hi[4 + j].max(-lo[4 + j]) / fm.lambda()[j].sqrt())
                .collect();
            let (smin, smax) = sig
                .iter()
                .fold((f32::INFINITY, 0.0f32), |a, v| (a.0.min(*v), a.1.max(*v)));
            format!(
                "semantic, K = {} modes, D = {}\nbounds:      pose change dx {} dy {} dlog-scale {} droll {} rad; \
                 modes at {smin:.1}..{smax:.1} sqrt(lambda)",
                fm.modes(),
                fm.width(),
                knee(0),
                knee(1),
                knee(2),
                knee(3),
            )
        }
    };
    let slow = match model.slow_layer() {
        None => "none".to_string(),
        Some(w) => format!(
            "VAR order P = {}, on the first S = {} state coordinates, one knot every {} frames ({:.1} per second), gain {}",
            w.order(),
            w.width(),
            info.slow.hold,
            25.0 / info.slow.hold as f64,
            info.slow.gain
        ),
    };
    let origin = mode_origin_line(&model);
    let activity = activity_line(&model);
    Ok(format!(
        "file:        {}\nkind:        {}\nvariant:     {}\nablation:    {ablation}\nstate:       {state}\nslow layer:  {slow}\nmode origin: {origin}\nactivity:    {activity}\nconfig:      {}\n\
         face_size:   {}\ndtype:       {:?}\nparameters:  {params} ({bytes} bytes on disk)\n\
         cost:        {} multiply-adds per character-frame (x2 rows)\ntrain:       {}",
        path.display(),
        info.kind.as_str(),
        info.variant.as_str(),
        info.config.to_json(),
        info.face_size,
        info.dtype,
        info.config.macs_per_row_step(),
        info.train,
    ))
}
