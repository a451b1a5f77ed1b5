//! The versioned weights file format (SPEC 7 and 9): a safetensors file with `format = "headmotion-weights"`,
//! `version = "1"` or `"2"`, the model kind, variant, ablation, the state kind (`state`, version 2:
//! `landmarks` or `semantic`; a version-1 file is `landmarks`), every size (`config` JSON, with
//! `state` and `modes` in version 2), the normalisation constants (`norm` JSON) and free-form provenance
//! (`train` JSON). Network tensors are F32 or F16 and named exactly as the PyTorch state dict of
//! `training.models` (SPEC 4), with the widths of SPEC 9.1 (`D = 136` for landmarks, `4 + K` for the
//! semantic state); a semantic file also holds the six face-model tensors of SPEC 9.2 (`face.mean`,
//! `face.basis`, `face.lambda`, `bound.lo`, `bound.hi`, `bound.margin`), always F32, and optionally the
//! three tensors of a slow layer (SPEC 9.8, [`crate::slow`]: `slow.a`, `slow.chol`, `slow.init`, all or
//! none, always F32) with the config keys `slow_hold` and `slow_gain`. Config keys of semantic
//! models also give the mode origin (`mode_origin`, SPEC 9.5) and the activity envelope
//! (`activity_between`, `activity_within`, `activity_tau`, SPEC 9.9, [`crate::activity`]).
//!
//! [`read`] validates everything once: header, metadata, the exact set of tensor names, every shape and
//! dtype, that every value is finite, and the face model's invariants ([`FaceModel::new`]). [`write()`]
//! produces the same format, version 2 (used by tests, benches and
//! [`Model::random`](crate::Model::random)).

use std::collections::BTreeMap;

use serde_json::Value;

use crate::activity::{self, ActivityConfig};
use crate::config::*;
use crate::error::Error;
use crate::kernels::codec::{f16_to_f32, f32_to_f16, Dtype};
use crate::landmarks::N_POINTS;
use crate::slow::{self, SlowConfig, SlowWeights};
use crate::state::FaceModel;
use crate::tensors::TensorSet;
/// The `format` metadata value.
pub const FORMAT_NAME: &str = "headmotion-weights";
/// The `version` metadata value this crate writes.
pub const FORMAT_VERSION: &str = "2";
pub use crate::limits::READ_VERSIONS;

/// Names of the face-model tensors of a semantic file (SPEC 9.2), in file order.
pub const FACE_TENSORS: [&str; 6] = [
    "face.mean",
    "face.basis",
    "face.lambda",
    "bound.lo",
    "bound.hi",
    "bound.margin",
];

/// True for a face-model tensor name (always F32).
pub fn is_face_tensor(name: &str) -> bool {
    FACE_TENSORS.contains(&name)
}

/// True for a tensor stored as F32 even in an f16 file: the face model's (SPEC 9.2) and the slow
/// layer's (SPEC 9.8).
pub fn is_f32_tensor(name: &str) -> bool {
    is_face_tensor(name) || slow::is_slow_tensor(name)
}

fn meta<'a>(
    m: &'a std::collections::HashMap<String, String>,
    key: &'static str,
) -> Result<&'a str, Error> {
    m.get(key).map(String::as_str).ok_or(Error::BadMetadata {
        key,
        problem: "missing".into(),
    })
}

fn json_usize(v: &Value, key: &str) -> Result<usize, Error> {
    v.get(key)
        .and_then(Value::as_u64)
        .and_then(|x| usize::try_from(x).ok())
        .ok_or_else(|| Error::BadMetadata {
            key: "config",
            problem: format!("`{key}` must be a non-negative integer"),
        })
}

/// The state kind from the metadata `state` (may be absent: version 1, or an old writer) and the config
/// JSON's `state` / `modes`; they must agree.
fn parse_state(version: &str, meta_state: Option<&str>, v: &Value) -> Result<StateKind, Error> {
    let bad = |key: &'static str, problem: String| Error::BadMetadata { key, problem };
    let config_state = match v.get("state") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) => Some(s.as_str()),
        Some(other) => {
            return Err(bad(
                "config",
                format!("`state` must be \"landmarks\" or \"semantic\", found {other}"),
            ))
        }
    };
    let name = match (meta_state, config_state) {
        (Some(a), Some(b)) if a != b => {
            return Err(bad(
                "state",
                format!("metadata `state` is `{a}` but the config says `{b}`"),
            ))
        }
        (Some(a), _) => a,
        (None, Some(b)) => b,
        (None, None) => "landmarks",
    };
    let modes = match v.get("modes") {
        None | Some(Value::Null) => None,
        Some(m) => Some(
            m.as_u64()
                .and_then(|x| usize::try_from(x).ok())
                .ok_or_else(|| bad("config", "`modes` must be a non-negative integer".into()))?,
        ),
    };
    match name {
        "landmarks" => {
            if modes.unwrap_or(0) != 0 {
                return Err(bad(
                    "config",
                    format!(
                        "`modes` = {} but the state is `landmarks` (0 modes)",
                        modes.unwrap_or(0)
                    ),
                ));
            }
            Ok(StateKind::Landmarks)
        }
        "semantic" if version == "1" => Err(bad(
            "state",
            "`semantic` needs weights format version 2".into(),
        )),
        "semantic" => {
            let modes = modes
                .ok_or_else(|| bad("config", "the semantic state needs `modes` (K)".into()))?;
            Ok(StateKind::Semantic { modes })
        }
        other => Err(bad(
            "state",
            format!("`{other}` is not one of landmarks, semantic"),
        )),
    }
}

/// The metadata `config`, parsed once for [`parse_config`] and the optional keys after it.
fn config_json(s: &str) -> Result<Value, Error> {
    let v: Value = serde_json::from_str(s).map_err(|e| Error::BadMetadata {
        key: "config",
        problem: format!("not JSON ({e})"),
    })?;
    if !v.is_object() {
        return Err(Error::BadMetadata {
            key: "config",
            problem: "must be a JSON object".into(),
        });
    }
    Ok(v)
}

/// The optional number `key` of the config JSON: `default` when absent, else a finite number in
/// `[lo, hi]` ([`activity::range_error`] otherwise).
fn config_number(v: &Value, key: &str, lo: f64, hi: f64, default: f64) -> Result<f64, Error> {
    match v.get(key) {
        None => Ok(default),
        Some(x) => x
            .as_f64()
            .filter(|n| n.is_finite() && (lo..=hi).contains(n))
            .ok_or_else(|| activity::range_error(key, lo, hi, &x.to_string())),
    }
}

/// The optional integer `key` of the config JSON: `default` when absent, else an integer in
/// `lo..=hi`.
fn config_integer(v: &Value, key: &str, lo: u64, hi: u64, default: u64) -> Result<usize, Error> {
    match v.get(key) {
        None => Ok(default as usize),
        Some(x) => x
            .as_u64()
            .filter(|n| (lo..=hi).contains(n))
            .map(|n| n as usize)
            .ok_or_else(|| Error::BadMetadata {
                key: "config",
                problem: format!("`{key}` must be an integer in {lo}..={hi}, found {x}"),
            }),
    }
}

fn parse_config(
    kind: ModelKind,
    v: &Value,
    version: &str,
    meta_state: Option<&str>,
) -> Result<ModelConfig, Error> {
    let output = match v.get("output").and_then(Value::as_str) {
        Some("velocity") => OutputHead::Velocity,
        Some("delta") => OutputHead::Delta,
        other => {
            return Err(Error::BadMetadata {
                key: "config",
                problem: format!("`output` must be \"velocity\" or \"delta\", found {other:?}"),
            })
        }
    };
    let pair_mixing = v
        .get("pair_mixing")
        .and_then(Value::as_bool)
        .ok_or(Error::BadMetadata {
            key: "config",
            problem: "`pair_mixing` must be true or false".into(),
        })?;
    let state = parse_state(version, meta_state, v)?;
    let latent = parse_latent(v, state)?;
    let c = match kind {
        ModelKind::Rnn => ModelConfig::Rnn(RnnConfig {
            hidden: json_usize(v, "hidden")?,
            mlp: json_usize(v, "mlp")?,
            output,
            pair_mixing,
            state,
            latent,
        }),
        ModelKind::Transformer => ModelConfig::Transformer(TransformerConfig {
            embed: json_usize(v, "embed")?,
            layers: json_usize(v, "layers")?,
            heads: json_usize(v, "heads")?,
            ff: json_usize(v, "ff")?,
            head_hidden: json_usize(v, "head_hidden")?,
            context: json_usize(v, "context")?,
            output,
            pair_mixing,
            state,
            latent,
        }),
    };
    c.validate()?;
    Ok(c)
}

/// The optional `latent` / `latent_hold` of the config JSON (SPEC 9.7): `latent` channels in 0..=64
/// (absent = 0, no latent), `latent_hold` frames in 1..=1000 (absent = 20); semantic models only.
fn parse_latent(v: &Value, state: StateKind) -> Result<Latent, Error> {
    let lat = Latent {
        channels: config_integer(v, "latent", 0, 64, 0)?,
        hold: config_integer(v, "latent_hold", 1, 1000, 20)?,
    };
    if lat.channels > 0 && !state.is_semantic() {
        return Err(Error::BadMetadata {
            key: "config",
            problem: "`latent` is for semantic models only (SPEC 9.7): re-export without it".into(),
        });
    }
    Ok(lat)
}

/// The optional `leak` and `leak_scale` of the config JSON (SPEC 9.5): numbers in `[0.5, 1]`, only for a
/// semantic velocity head; `leak` absent means 1 (plain integration), `leak_scale` absent means `None`
/// (the log-scale coordinate uses `leak`).
fn parse_leak(v: &Value, config: &ModelConfig) -> Result<(f32, Option<f32>), Error> {
    let factor = |key: &str| -> Result<Option<f32>, Error> {
        if v.get(key).is_none() {
            return Ok(None);
        }
        let x = config_number(v, key, 0.5, 1.0, 1.0)? as f32;
        if x != 1.0 && (!config.state().is_semantic() || config.output() != OutputHead::Velocity) {
            return Err(Error::BadMetadata {
                key: "config",
                problem: format!(
                    "`{key}` is for semantic velocity heads only: re-export without it"
                ),
            });
        }
        Ok(Some(x))
    };
    Ok((factor("leak")?.unwrap_or(1.0), factor("leak_scale")?))
}

/// The optional `mode_origin` of the config JSON (SPEC 9.5): the trained mode origin `m`, a number in
/// `[0, 1]`, only for a semantic model; absent means 0 (the modes measured from the mean face).
fn parse_mode_origin(v: &Value, config: &ModelConfig) -> Result<f32, Error> {
    let m = config_number(v, "mode_origin", 0.0, 1.0, 0.0)? as f32;
    if m != 0.0 && !config.state().is_semantic() {
        return Err(Error::BadMetadata {
            key: "config",
            problem: "`mode_origin` is for semantic models only (SPEC 9.5): re-export without it"
                .into(),
        });
    }
    Ok(m)
}

/// The optional `activity_between` / `activity_within` / `activity_tau` of the config JSON (SPEC 9.9):
/// numbers in `[0, 2]`, `[0, 2]` (absent = 0) and `[0.04, 600]` (absent = 2); an envelope (either
/// log-sd nonzero) only for a semantic velocity head.
fn parse_activity(v: &Value, config: &ModelConfig) -> Result<ActivityConfig, Error> {
    let a = ActivityConfig {
        between: config_number(v, "activity_between", 0.0, activity::MAX_LOG_SD, 0.0)?,
        within: config_number(v, "activity_within", 0.0, activity::MAX_LOG_SD, 0.0)?,
        tau: config_number(
            v,
            "activity_tau",
            activity::TAU_RANGE.0,
            activity::TAU_RANGE.1,
            activity::DEFAULT_TAU,
        )?,
    };
    check_activity_head(&a, config)?;
    Ok(a)
}

/// An envelope that is on needs a semantic velocity head (SPEC 9.9).
///
/// Errors: [`Error::BadMetadata`] (key `config`) naming the fix.
pub(crate) fn check_activity_head(a: &ActivityConfig, config: &ModelConfig) -> Result<(), Error> {
    if a.is_on() && (!config.state().is_semantic() || config.output() != OutputHead::Velocity) {
        return Err(Error::BadMetadata {
            key: "config",
            problem: "the activity envelope (`activity_between` / `activity_within` > 0, SPEC 9.9) is \
                      for semantic models with a velocity head: set both to 0 (or re-export without them)"
                .into(),
        });
    }
    Ok(())
}

/// The optional `slow_hold` / `slow_gain` of the config JSON (SPEC 9.8): `slow_hold` an integer in
/// 1..=1000 (absent = 5), `slow_gain` a number in `[0, 4]` (absent = 1).
fn parse_slow(v: &Value) -> Result<SlowConfig, Error> {
    let d = SlowConfig::default();
    Ok(SlowConfig {
        hold: config_integer(v, "slow_hold", 1, slow::MAX_HOLD as u64, d.hold as u64)?,
        gain: config_number(v, "slow_gain", 0.0, slow::MAX_GAIN.into(), d.gain.into())? as f32,
    })
}

/// The most tensors a valid file holds: the deepest Transformer (64 blocks of 26 tensors, the most
/// layers [`ModelConfig::validate`] accepts; the embedding's 2 and the head's 6) plus the face model's
/// 6 and the slow layer's 3 (SPEC 4.2, 9.2, 9.8). [`read`] refuses a header listing more before parsing
/// it ([`Error::TooManyTensors`]).
pub const MAX_TENSORS: usize = 2 + 26 * MAX_LAYERS + 6 + FACE_TENSORS.len() + slow::TENSORS.len();

/// Walks the safetensors header's top-level keys once, holding only the names seen: refuses a name
/// listed twice ([`Error::DuplicateTensor`]; the safetensors reader keeps the last silently) and more
/// than [`MAX_TENSORS`] entries ([`Error::TooManyTensors`], stopping there, so a header of millions of
/// empty tensors costs neither the time nor the memory of parsing it). Anything else wrong with the
/// header is left to the safetensors reader, which names it ([`Error::Corrupt`]).
fn scan_header(bytes: &[u8]) -> Result<(), Error> {
    use serde::de::{Deserializer as _, IgnoredAny, MapAccess, Visitor};
    struct Keys<'a>(&'a mut Option<Error>);
    impl<'de> Visitor<'de> for Keys<'_> {
        type Value = ();
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a JSON object")
        }
        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
            let mut seen = std::collections::HashSet::new();
            while let Some(key) = map.next_key::<String>()? {
                map.next_value::<IgnoredAny>()?;
                if key == "__metadata__" {
                    continue;
                }
                if seen.len() == MAX_TENSORS {
                    *self.0 = Some(Error::TooManyTensors {
                        count: MAX_TENSORS + 1,
                        max: MAX_TENSORS,
                    });
                    return Err(serde::de::Error::custom("too many tensors"));
                }
                if let Some(name) = seen.replace(key) {
                    *self.0 = Some(Error::DuplicateTensor { name });
                    return Err(serde::de::Error::custom("duplicate tensor"));
                }
            }
            Ok(())
        }
    }
    let Some(len) = bytes.first_chunk::<8>().map(|b| u64::from_le_bytes(*b)) else {
        return Ok(());
    };
    let Some(header) = usize::try_from(len)
        .ok()
        .and_then(|n| bytes.get(8..8usize.checked_add(n)?))
    else {
        return Ok(());
    };
    let mut found = None;
    let _ = serde_json::Deserializer::from_slice(header).deserialize_map(Keys(&mut found));
    found.map_or(Ok(()), Err)
}

/// Parses and validates a weights file held in memory: metadata, tensor names, shapes, dtypes, finiteness.
///
/// The face-model tensors of a semantic file are checked for shape, F32 storage
/// ([`Error::FaceModelDtype`]) and finiteness here; their invariants (orthonormal basis, centred mean,
/// positive variances, ordered knees, positive margins) by [`read_model`] / [`FaceModel::new`].
pub fn read(bytes: &[u8]) -> Result<(ModelInfo, TensorSet), Error> {
    scan_header(bytes)?;
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| Error::Corrupt(e.to_string()))?;
    let st =
        safetensors::SafeTensors::deserialize(bytes).map_err(|e| Error::Corrupt(e.to_string()))?;
    let empty = std::collections::HashMap::new();
    let m = header.metadata().as_ref().unwrap_or(&empty);
    let format = m.get("format").cloned().unwrap_or_default();
    if format != FORMAT_NAME {
        return Err(Error::WrongFormat { found: format });
    }
    let version = m.get("version").cloned().unwrap_or_default();
    if !READ_VERSIONS.contains(&version.as_str()) {
        return Err(Error::WrongVersion { found: version });
    }
    let kind_s = meta(m, "kind")?;
    let kind = ModelKind::parse(kind_s).ok_or_else(|| Error::WrongKind {
        found: kind_s.into(),
    })?;
    let variant_s = meta(m, "variant")?;
    let variant = Variant::parse(variant_s).ok_or_else(|| Error::BadMetadata {
        key: "variant",
        problem: format!("`{variant_s}` is not one of gan, l2, delta"),
    })?;
    check_required_metadata(m)?;
    let ablation = parse_ablation(meta(m, "ablation")?)?;
    let cfg = config_json(meta(m, "config")?)?;
    let config = parse_config(kind, &cfg, &version, m.get("state").map(String::as_str))?;
    check_switches(variant, &ablation, &config)?;
    let norm: Value = serde_json::from_str(meta(m, "norm")?).map_err(|e| Error::BadMetadata {
        key: "norm",
        problem: format!("not JSON ({e})"),
    })?;
    let face_size = norm
        .get("face_size")
        .and_then(Value::as_f64)
        .map(|f| f as f32)
        .filter(|f| f.is_finite() && *f > 0.01 && *f <= 1.0)
        .ok_or(Error::BadMetadata {
            key: "norm",
            problem: "`face_size` must be a number in (0.01, 1]".into(),
        })?;
    if let Some(l) = m.get("landmarks") {
        if l.trim() != N_POINTS.to_string() {
            return Err(Error::BadMetadata {
                key: "landmarks",
                problem: format!("`{l}`, this crate needs 68"),
            });
        }
    }
    if let Some(fps) = m.get("fps") {
        if fps
            .trim()
            .parse::<f32>()
            .map(|f| (f - crate::landmarks::FPS).abs() > 1e-3)
            .unwrap_or(true)
        {
            return Err(Error::BadMetadata {
                key: "fps",
                problem: format!("`{fps}`, the generators run at 25"),
            });
        }
    }
    let train = m.get("train").cloned().unwrap_or_else(|| "{}".into());
    let (leak, leak_scale) = parse_leak(&cfg, &config)?;
    let slow = parse_slow(&cfg)?;
    let mode_origin = parse_mode_origin(&cfg, &config)?;
    let activity = parse_activity(&cfg, &config)?;

    let expected = config.tensor_shapes();
    let wanted: std::collections::HashSet<&str> =
        expected.iter().map(|(n, _)| n.as_str()).collect();
    let mut names: Vec<String> = st.names().into_iter().map(|s| s.to_string()).collect();
    names.sort();
    let semantic = config.state().is_semantic();
    for n in &names {
        let optional = semantic && slow::is_slow_tensor(n);
        if !(wanted.contains(n.as_str()) || optional) {
            return Err(Error::UnexpectedTensor { name: n.clone() });
        }
    }
    let mut dtypes: Vec<(String, Dtype)> = Vec::new();
    let mut set = TensorSet::new();
    for (name, shape) in expected {
        let t = st
            .tensor(&name)
            .map_err(|_| Error::MissingTensor { name: name.clone() })?;
        if t.shape() != shape.as_slice() {
            return Err(Error::WrongShape {
                name,
                expected: shape,
                found: t.shape().to_vec(),
            });
        }
        let data = t.data();
        let face = is_face_tensor(&name);
        if face && t.dtype() != safetensors::Dtype::F32 {
            return Err(Error::FaceModelDtype {
                name,
                found: format!("{:?}", t.dtype()),
            });
        }
        let values: Vec<f32> = match t.dtype() {
            safetensors::Dtype::F32 if face => data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            safetensors::Dtype::F32 => {
                dtypes.push((name.clone(), Dtype::F32));
                data.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect()
            }
            safetensors::Dtype::F16 => {
                dtypes.push((name.clone(), Dtype::F16));
                data.chunks_exact(2)
                    .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                    .collect()
            }
            other => {
                return Err(Error::WrongDtype {
                    name,
                    found: format!("{other:?}"),
                })
            }
        };
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { name, index });
        }
        set.insert(name, (shape, values));
    }
    let dtype = network_dtype(&dtypes)?;
    read_slow_tensors(&st, &mut set)?;
    SlowWeights::from_tensors(&set, config.width())?;
    let info = ModelInfo {
        kind,
        variant,
        ablation,
        config,
        face_size,
        train,
        dtype,
        leak,
        leak_scale,
        slow,
        mode_origin,
        activity,
    };
    Ok((info, set))
}

/// Reads the slow layer's tensors of a semantic file into `set`, those present (F32 only, finite, any
/// shape: [`SlowWeights::from_tensors`] checks the set and the shapes).
fn read_slow_tensors(st: &safetensors::SafeTensors, set: &mut TensorSet) -> Result<(), Error> {
    for name in slow::TENSORS {
        let Ok(t) = st.tensor(name) else { continue };
        if t.dtype() != safetensors::Dtype::F32 {
            return Err(Error::FaceModelDtype {
                name: name.into(),
                found: format!("{:?}", t.dtype()),
            });
        }
        let values: Vec<f32> = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                name: name.into(),
                index,
            });
        }
        set.insert(name.into(), (t.shape().to_vec(), values));
    }
    Ok(())
}

/// [`read`], then the face model of a semantic file built and validated ([`FaceModel::new`]); `None`
/// for landmark models.
pub fn read_model(bytes: &[u8]) -> Result<(ModelInfo, TensorSet, Option<FaceModel>), Error> {
    let (info, set) = read(bytes)?;
    let face = face_model_of(&info.config, &set)?;
    Ok((info, set, face))
}

/// The face model held in `set` for a semantic `config` (validated), `None` for landmarks.
pub(crate) fn face_model_of(
    config: &ModelConfig,
    set: &TensorSet,
) -> Result<Option<FaceModel>, Error> {
    if !config.state().is_semantic() {
        return Ok(None);
    }
    let get = |n: &str| -> Result<&[f32], Error> {
        set.get(n)
            .map(|t| t.1.as_slice())
            .ok_or_else(|| Error::MissingTensor { name: n.into() })
    };
    FaceModel::new(
        get("face.mean")?,
        get("face.basis")?,
        get("face.lambda")?,
        get("bound.lo")?,
        get("bound.hi")?,
        get("bound.margin")?,
    )
    .map(Some)
}

/// Metadata keys SPEC 7 requires beyond `format`, `version`, `kind`, `variant`, `config` and `norm`
/// (which are read where they are parsed).
const REQUIRED_METADATA: [&str; 3] = ["fps", "landmarks", "ablation"];

/// Ablation names SPEC 5 defines (`training.export.ABLATIONS`).
const ABLATIONS: [&str; 3] = ["no-window-d", "no-joint-d", "no-pair-g"];

/// Fails with [`Error::BadMetadata`] naming the first of [`REQUIRED_METADATA`] that is absent.
fn check_required_metadata(m: &std::collections::HashMap<String, String>) -> Result<(), Error> {
    for key in REQUIRED_METADATA {
        meta(m, key)?;
    }
    Ok(())
}

/// `none` or a comma list of [`ABLATIONS`], each at most once.
fn parse_ablation(s: &str) -> Result<Vec<String>, Error> {
    if s.trim() == "none" {
        return Ok(vec![]);
    }
    let mut out: Vec<String> = Vec::new();
    for item in s.split(',').map(str::trim) {
        if !ABLATIONS.contains(&item) {
            return Err(Error::BadMetadata {
                key: "ablation",
                problem: format!(
                    "`{item}` is not `none` or one of {} (comma list)",
                    ABLATIONS.join(", ")
                ),
            });
        }
        if out.iter().any(|a| a == item) {
            return Err(Error::BadMetadata {
                key: "ablation",
                problem: format!("`{item}` is listed twice"),
            });
        }
        out.push(item.to_string());
    }
    Ok(out)
}

/// The switches that SPEC 5 ties together: `no-pair-g` in `ablation` is exactly `pair_mixing = false`,
/// and `variant = delta` is exactly `output = "delta"`.
fn check_switches(
    variant: Variant,
    ablation: &[String],
    config: &ModelConfig,
) -> Result<(), Error> {
    let no_pair = ablation.iter().any(|a| a == "no-pair-g");
    if no_pair == config.pair_mixing() {
        return Err(Error::BadMetadata {
            key: "ablation",
            problem: format!(
                "`{}` disagrees with config `pair_mixing` = {} (`no-pair-g` is exactly pair_mixing = false)",
                if ablation.is_empty() { "none".to_string() } else { ablation.join(",") },
                config.pair_mixing()
            ),
        });
    }
    if (variant == Variant::Delta) != (config.output() == OutputHead::Delta) {
        return Err(Error::BadMetadata {
            key: "variant",
            problem: format!(
                "`{}` disagrees with config `output` = \"{}\" (variant delta is exactly the delta head)",
                variant.as_str(),
                config.output().as_str()
            ),
        });
    }
    Ok(())
}

/// The one storage dtype of the network tensors, or [`Error::MixedDtype`] naming the first tensor stored
/// otherwise (a mixed file would have its f32 weights silently rounded when held as half).
fn network_dtype(dtypes: &[(String, Dtype)]) -> Result<Dtype, Error> {
    let Some((first_name, first)) = dtypes.first() else {
        return Ok(Dtype::F32);
    };
    if let Some((name, other)) = dtypes.iter().find(|(_, d)| d != first) {
        return Err(Error::MixedDtype {
            first: first_name.clone(),
            first_dtype: *first,
            name: name.clone(),
            dtype: *other,
        });
    }
    Ok(*first)
}

/// Serialises `tensors` with `info` as a version-2 `headmotion-weights` safetensors file, storing the
/// network tensors as `dtype` and the face-model and slow-layer tensors as F32. The config JSON gets
/// `leak` when it is not 1, `mode_origin` when it is not 0, `slow_hold` / `slow_gain` when `tensors`
/// hold a slow layer or `info.slow` is not the default, and `activity_between` / `activity_within` /
/// `activity_tau` when the envelope is on ([`ActivityConfig::is_on`]).
///
/// Tensors are written in name order; no validation (so tests can write deliberately broken files).
pub fn write(info: &ModelInfo, tensors: &TensorSet, dtype: Dtype) -> Vec<u8> {
    let mut meta = BTreeMap::new();
    meta.insert("format", FORMAT_NAME.to_string());
    meta.insert("version", FORMAT_VERSION.to_string());
    meta.insert("state", info.config.state().as_str().to_string());
    meta.insert("kind", info.kind.as_str().to_string());
    meta.insert("variant", info.variant.as_str().to_string());
    meta.insert(
        "ablation",
        if info.ablation.is_empty() {
            "none".into()
        } else {
            info.ablation.join(",")
        },
    );
    let mut config: Value =
        serde_json::from_str(&info.config.to_json()).unwrap_or_else(|_| serde_json::json!({}));
    if info.leak != 1.0 {
        config["leak"] = serde_json::json!(info.leak);
    }
    if let Some(ls) = info.leak_scale {
        config["leak_scale"] = serde_json::json!(ls);
    }
    if info.mode_origin != 0.0 {
        config["mode_origin"] = serde_json::json!(info.mode_origin);
    }
    if info.slow != SlowConfig::default() || tensors.keys().any(|n| slow::is_slow_tensor(n)) {
        config["slow_hold"] = info.slow.hold.into();
        config["slow_gain"] = serde_json::json!(info.slow.gain);
    }
    if info.activity.is_on() {
        config["activity_between"] = serde_json::json!(info.activity.between);
        config["activity_within"] = serde_json::json!(info.activity.within);
        config["activity_tau"] = serde_json::json!(info.activity.tau);
    }
    meta.insert("config", config.to_string());
    meta.insert(
        "norm",
        serde_json::json!({ "face_size": info.face_size }).to_string(),
    );
    meta.insert("fps", crate::landmarks::FPS.to_string());
    meta.insert("landmarks", "68".into());
    meta.insert("train", info.train.clone());
    write_raw(
        &meta.into_iter().map(|(k, v)| (k.to_string(), v)).collect(),
        tensors,
        dtype,
    )
}

/// Serialises tensors with arbitrary string metadata (the safetensors layout: 8-byte little-endian header
/// length, JSON header padded with spaces to 8 bytes, then the data). Network tensors are stored as
/// `dtype`, face-model and slow-layer tensors ([`is_f32_tensor`]) as F32.
pub fn write_raw(meta: &BTreeMap<String, String>, tensors: &TensorSet, dtype: Dtype) -> Vec<u8> {
    write_raw_with(meta, tensors, &|name| {
        if is_f32_tensor(name) {
            Dtype::F32
        } else {
            dtype
        }
    })
}

/// [`write_raw`] with the dtype of every tensor chosen by `dtype_of(name)` (tests write F16 face
/// tensors with it).
pub fn write_raw_with(
    meta: &BTreeMap<String, String>,
    tensors: &TensorSet,
    dtype_of: &dyn Fn(&str) -> Dtype,
) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    header.insert(
        "__metadata__".into(),
        serde_json::to_value(meta).unwrap_or(Value::Null),
    );
    let mut data = Vec::new();
    for (name, (shape, values)) in tensors {
        let start = data.len();
        let dtype = dtype_of(name);
        match dtype {
            Dtype::F32 => values
                .iter()
                .for_each(|v| data.extend_from_slice(&v.to_le_bytes())),
            Dtype::F16 => values
                .iter()
                .for_each(|v| data.extend_from_slice(&f32_to_f16(*v).to_le_bytes())),
        }
        header.insert(
            name.clone(),
            serde_json::json!({
                "dtype": if dtype == Dtype::F32 { "F32" } else { "F16" },
                "shape": shape,
                "data_offsets": [start, data.len()],
            }),
        );
    }
    let mut h = Value::Object(header).to_string().into_bytes();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + h.len() + data.len());
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(&data);
    out
}

/// Random tensors of the right shapes for `config`, seeded: linears uniform in `+-1/sqrt(in)` (PyTorch's
/// default init), LayerNorm weights in `[0.8, 1.2]` and biases in `+-0.1`; for the semantic state a
/// valid random face model ([`FaceModel::random`]).
pub fn random_tensors(config: &ModelConfig, seed: u64) -> TensorSet {
    let mut rng = crate::noise::SplitMix64::new(seed);
    let shapes: Vec<_> = config
        .tensor_shapes()
        .into_iter()
        .filter(|(n, _)| !is_face_tensor(n))
        .collect();
    let mut set = TensorSet::new();
    // fan-in of each tensor: the weight's second dim; biases take their weight's fan-in
    let mut fan_in = BTreeMap::new();
    for (n, s) in &shapes {
        if s.len() == 2 {
            fan_in.insert(
                n.rsplit_once('.')
                    .map(|x| x.0.to_string())
                    .unwrap_or_default(),
                s[1],
            );
        }
    }
    for (name, shape) in shapes {
        let n: usize = shape.iter().product();
        let prefix = name
            .rsplit_once('.')
            .map(|x| x.0.to_string())
            .unwrap_or_default();
        let is_ln = prefix.ends_with("ln")
            || prefix.ends_with("ln1")
            || prefix.ends_with("ln2")
            || prefix.ends_with("ln3");
        let values: Vec<f32> = if is_ln && name.ends_with("weight") {
            (0..n).map(|_| rng.uniform(0.8, 1.2)).collect()
        } else if is_ln {
            (0..n).map(|_| rng.uniform(-0.1, 0.1)).collect()
        } else {
            let fi = if name.starts_with("lstm.") {
                config_hidden(config)
            } else {
                *fan_in.get(&prefix).unwrap_or(&1)
            };
            let a = 1.0 / (fi as f32).sqrt();
            (0..n).map(|_| rng.uniform(-a, a)).collect()
        };
        set.insert(name, (shape, values));
    }
    if let StateKind::Semantic { modes } = config.state() {
        FaceModel::random(modes, seed ^ 0x5eed_face).insert_tensors(&mut set);
    }
    set
}

fn config_hidden(c: &ModelConfig) -> usize {
    match c {
        ModelConfig::Rnn(r) => r.hidden,
        ModelConfig::Transformer(t) => t.embed,
    }
}

#[cfg(test)]
mod tests;
