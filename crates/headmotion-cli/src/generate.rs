//! The `generate` command as a library function: resolve the model and face, run the generator,
//! write the frames.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use headmotion::landmarks::FPS;
use headmotion::{CharacterSpec, Crowd, Face, Model, NoiseSettings};

use crate::assets::{self, FaceSource};
use crate::error::Error;
use crate::export::{Order, StreamWriter};
use crate::faces::{self, Points};

/// Most frames per character.
pub const MAX_FRAMES: usize = 1_000_000;
/// Most characters (the viewer's limit too).
pub use headmotion::landmarks::MAX_CHARACTERS;
/// Most frames over all characters (544 bytes each in a `.npy`; [`generate_to_file`] holds at most
/// [`BUFFER_FRAMES`] of them in memory).
pub const MAX_TOTAL_FRAMES: usize = 1_000_000;

/// What to generate.
#[derive(Debug, Clone)]
pub struct GenerateOptions {
    /// Model path or shipped name; `None` = the default shipped model.
    pub model: Option<String>,
    /// Face path, shipped name or `mean`; `None` = `mean`, the average face (the shipped
    /// `assets/faces/mean.json`, else the built-in copy).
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
/// name of a shipped face; `None` picks `mean`, the average face (a shipped `mean*` face, else the
/// built-in [`faces::MEAN_FACE`]).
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
pub fn load_model(path: &Path) -> Result<Model, Error> {
    Model::load(path).map_err(|source| Error::Model {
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
    generate_to_file_with_progress(opts, out, &mut |_| {})
}

/// [`generate_to_file`], calling `progress(n)` as each `n` more frames (of `frames x characters`)
/// are written: the CLI's progress line ([`crate::progress`]).
///
/// # Errors
/// As [`generate_to_file`].
pub fn generate_to_file_with_progress(
    opts: &GenerateOptions,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<Generated, Error> {
    crate::export::Format::from_path(out)?;
    let assets = opts.assets.as_deref();
    let model_path = resolve_model_in(opts.model.as_deref(), assets)?;
    // shared by the groups of characters run_streams builds (one copy of the weights)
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
        |f| {
            writer.push(f)?;
            progress(1);
            Ok(())
        },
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
        opts.frames as f64 / FPS as f64,
        model_path.display(),
        secs * 1e6 / steps.max(1.0),
    );
    Ok(Generated {
        summary,
        model: model_path,
        counts,
    })
}

/// The licence line of [`model_info`] for the shipped models (their cards in `assets/models/*.md` say
/// it).
pub const RESEARCH_LICENCE: &str =
    "weights trained on third-party research footage: research and non-commercial use only";

/// The licence of a model file: [`RESEARCH_LICENCE`] when the model card beside it (`NAME.md`) says
/// non-commercial, or when its `train` metadata names training data (`data`: a model trained on the
/// project's footage); `None` otherwise (the random-init test fixtures).
fn licence(path: &Path, train: Option<&serde_json::Value>) -> Option<&'static str> {
    let card = path.with_extension("md");
    let card_says = std::fs::metadata(&card).is_ok_and(|m| m.is_file() && m.len() < 1 << 20)
        && std::fs::read_to_string(&card)
            .is_ok_and(|t| t.to_ascii_lowercase().contains("non-commercial"));
    let trained = train.and_then(|t| t.get("data")).is_some();
    (card_says || trained).then_some(RESEARCH_LICENCE)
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

/// The network sizes of [`model_info`]'s `sizes:` line.
fn network_sizes(config: &headmotion::ModelConfig) -> String {
    match config {
        headmotion::ModelConfig::Rnn(c) => format!("LSTM hidden {}, MLP {}", c.hidden, c.mlp),
        headmotion::ModelConfig::Transformer(c) => format!(
            "{} layers of width {}, {} heads, feed-forward {}, head MLP {}, context {} frames",
            c.layers, c.embed, c.heads, c.ff, c.head_hidden, c.context
        ),
    }
}

/// Bytes as `1.2 MB`, `494 kB` or `812 bytes`.
fn size_on_disk(bytes: u64) -> String {
    match bytes {
        b if b >= 1_000_000 => format!("{:.1} MB", b as f64 / 1e6),
        b if b >= 1_000 => format!("{:.0} kB", b as f64 / 1e3),
        b => format!("{b} bytes"),
    }
}

/// An f32 as JSON, by its shortest decimal (`0.6`, not `0.6000000238418579`); `null` when not finite.
fn num(v: f32) -> serde_json::Value {
    format!("{v}")
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .map_or(serde_json::Value::Null, serde_json::Value::from)
}

/// What [`model_info`] and [`model_info_json`] read from a model file.
struct Described {
    model: Model,
    path: PathBuf,
    bytes: u64,
    params: usize,
    train: Option<serde_json::Value>,
}

fn describe(path: &Path) -> Result<Described, Error> {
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
    let train = (!info.train.trim().is_empty()).then(|| {
        serde_json::from_str(&info.train)
            .unwrap_or_else(|_| serde_json::Value::String(info.train.clone()))
    });
    Ok(Described {
        model,
        path: path.to_path_buf(),
        bytes,
        params,
        train,
    })
}

/// A short description of a model file for a person (`headmotion info`): file, kind, sizes, state,
/// slow layer, mode origin, activity envelope, latent, dtype and licence; [`model_info_json`] has
/// everything.
///
/// # Errors
/// [`Error::Model`] when the file cannot be loaded.
pub fn model_info(path: &Path) -> Result<String, Error> {
    let d = describe(path)?;
    let (model, info) = (&d.model, d.model.info());
    let ablation = if info.ablation.is_empty() {
        "none".to_string()
    } else {
        info.ablation.join(",")
    };
    let state = match model.face_model() {
        None => "landmarks (136 normalised coordinates)".to_string(),
        Some(fm) => format!(
            "semantic, K = {} modes, D = {} (pose and expression modes, bounded)",
            fm.modes(),
            fm.width()
        ),
    };
    let slow = match model.slow_layer() {
        None => "none".to_string(),
        Some(w) => format!(
            "VAR order P = {}, on the first S = {} state coordinates, one knot every {} frames ({:.1} per second), gain {}; --slow scales it",
            w.order(),
            w.width(),
            info.slow.hold,
            FPS as f64 / info.slow.hold as f64,
            info.slow.gain
        ),
    };
    let lat = info.config.latent();
    let latent = if lat.channels == 0 {
        "none".to_string()
    } else {
        format!(
            "{} channels, a new knot every {} frames ({:.1} s); --latent scales it",
            lat.channels,
            lat.hold,
            lat.hold as f64 / FPS as f64
        )
    };
    let mut lines = vec![
        (
            "file",
            format!("{} ({})", path.display(), size_on_disk(d.bytes)),
        ),
        (
            "kind",
            format!(
                "{}, variant {}, ablation {ablation}, {} head",
                info.kind.as_str(),
                info.variant.as_str(),
                info.config.output().as_str()
            ),
        ),
        (
            "sizes",
            format!(
                "{}; {} parameters, {} multiply-adds per character-frame",
                network_sizes(&info.config),
                crate::progress::grouped(d.params as u64),
                crate::progress::grouped(info.config.macs_per_row_step() as u64)
            ),
        ),
        ("state", state),
        ("slow layer", slow),
        ("mode origin", mode_origin_line(model)),
        ("activity", activity_line(model)),
        ("latent", latent),
        ("dtype", format!("{:?}", info.dtype)),
    ];
    match licence(path, d.train.as_ref()) {
        Some(l) => lines.push(("licence", l.to_string())),
        None => {
            if let Some(p) = d.train.as_ref().and_then(|t| t.get("purpose")?.as_str()) {
                lines.push(("note", p.to_string()));
            }
        }
    }
    lines.push((
        "more",
        "`headmotion info --json` prints everything (state bounds, config, training provenance)"
            .to_string(),
    ));
    Ok(lines
        .iter()
        .map(|(k, v)| format!("{:<13}{v}", format!("{k}:")))
        .collect::<Vec<_>>()
        .join("\n"))
}

/// Everything a model file says, as one JSON object (`headmotion info --json`): the summary's facts
/// as numbers, the state bounds, the `config` and `train` metadata (parsed; `train` verbatim as a
/// string when it is not JSON, `null` when absent) and the licence (`null` when none is stated).
///
/// # Errors
/// [`Error::Model`] when the file cannot be loaded.
pub fn model_info_json(path: &Path) -> Result<serde_json::Value, Error> {
    use serde_json::{json, Value};
    let d = describe(path)?;
    let (model, info) = (&d.model, d.model.info());
    let state = match model.face_model() {
        None => json!({"kind": "landmarks", "width": 136}),
        Some(fm) => {
            let (lo, hi) = (fm.bound_lo(), fm.bound_hi());
            // mode knees in units of each mode's standard deviation
            let sig: Vec<Value> = (0..fm.modes())
                .map(|j| num(hi[4 + j].max(-lo[4 + j]) / fm.lambda()[j].sqrt()))
                .collect();
            json!({
                "kind": "semantic",
                "modes": fm.modes(),
                "width": fm.width(),
                "bounds": {
                    "coordinates": ["dx", "dy", "dlog_scale", "droll", "modes..."],
                    "lo": lo.iter().copied().map(num).collect::<Vec<_>>(),
                    "hi": hi.iter().copied().map(num).collect::<Vec<_>>(),
                    "mode_knees_in_sd": sig,
                },
            })
        }
    };
    let slow = model.slow_layer().map_or(Value::Null, |w| {
        json!({"order": w.order(), "width": w.width(), "hold": info.slow.hold, "gain": num(info.slow.gain)})
    });
    let a = info.activity;
    let activity = if a.is_on() {
        json!({"between": a.between, "within": a.within, "tau": a.tau})
    } else {
        Value::Null
    };
    let lat = info.config.latent();
    let latent = if lat.channels == 0 {
        Value::Null
    } else {
        json!({"channels": lat.channels, "hold": lat.hold})
    };
    let config: Value = serde_json::from_str(&info.config.to_json())
        .unwrap_or_else(|_| Value::String(info.config.to_json()));
    Ok(json!({
        "file": path.display().to_string(),
        "bytes": d.bytes,
        "kind": info.kind.as_str(),
        "variant": info.variant.as_str(),
        "ablation": info.ablation,
        "output": info.config.output().as_str(),
        "state": state,
        "slow_layer": slow,
        "mode_origin": model.face_model().map_or(Value::Null, |_| num(info.mode_origin)),
        "activity": activity,
        "latent": latent,
        "leak": num(info.leak),
        "leak_scale": info.leak_scale.map_or(Value::Null, num),
        "config": config,
        "face_size": num(info.face_size),
        "dtype": format!("{:?}", info.dtype),
        "parameters": d.params,
        "multiply_adds_per_character_frame": info.config.macs_per_row_step(),
        "licence": licence(&d.path, d.train.as_ref()),
        "train": d.train.clone().unwrap_or(Value::Null),
    }))
}
