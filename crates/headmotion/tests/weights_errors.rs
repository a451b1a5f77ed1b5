//! Every bad weights file gives a named error (never a panic): files are written by the test into a temp
//! dir, mutated (truncated, corrupt, wrong version/kind/format, missing/extra/mis-shaped tensors, NaN,
//! unsupported dtype, bad config), and loaded.

use std::collections::BTreeMap;
use std::path::PathBuf;

use headmotion::weights::{random_tensors, write, write_raw, write_raw_with, TensorSet};
use headmotion::{Dtype, Error, Model, ModelConfig, ModelInfo, ModelKind, RnnConfig};

fn tiny_rnn() -> (ModelInfo, TensorSet) {
    let cfg = ModelConfig::Rnn(RnnConfig {
        hidden: 6,
        mlp: 10,
        output: headmotion::OutputHead::Velocity,
        pair_mixing: true,
        state: headmotion::StateKind::Landmarks,
        latent: headmotion::Latent::NONE,
    });
    (ModelInfo::new(cfg), random_tensors(&cfg, 3))
}

fn tiny_transformer() -> (ModelInfo, TensorSet) {
    let mut cfg = ModelConfig::cpu(ModelKind::Transformer);
    if let ModelConfig::Transformer(t) = &mut cfg {
        t.embed = 8;
        t.heads = 2;
        t.layers = 1;
        t.ff = 12;
        t.head_hidden = 10;
        t.context = 4;
    }
    (ModelInfo::new(cfg), random_tensors(&cfg, 4))
}

fn temp_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("headmotion-weights-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn load_written(name: &str, bytes: &[u8]) -> Result<Model, Error> {
    let path = temp_dir().join(name);
    std::fs::write(&path, bytes).unwrap();
    let r = Model::load(&path);
    let _ = std::fs::remove_file(&path);
    r
}

fn meta_of(info: &ModelInfo) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    for (k, v) in [
        ("format", "headmotion-weights".to_string()),
        ("version", "1".into()),
        ("kind", info.kind.as_str().into()),
        ("variant", "gan".into()),
        ("ablation", "none".into()),
        ("config", info.config.to_json()),
        ("norm", r#"{"face_size": 0.45}"#.into()),
        ("fps", "25".into()),
        ("landmarks", "68".into()),
        ("train", "{}".into()),
    ] {
        m.insert(k.to_string(), v);
    }
    m
}

#[test]
fn valid_files_load_in_f32_and_f16_and_report_their_info() {
    for (info, t) in [tiny_rnn(), tiny_transformer()] {
        let m = load_written("ok32.safetensors", &write(&info, &t, Dtype::F32)).unwrap();
        assert_eq!(m.info().config, info.config);
        assert_eq!(m.info().dtype, Dtype::F32);
        let m16 = load_written("ok16.safetensors", &write(&info, &t, Dtype::F16)).unwrap();
        assert_eq!(m16.info().dtype, Dtype::F16);
    }
}

#[test]
fn missing_file_is_an_io_error_naming_the_path() {
    let e = Model::load("/nonexistent/dir/w.safetensors").unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e:?}");
    assert!(
        e.to_string().contains("/nonexistent/dir/w.safetensors"),
        "{e}"
    );
}

#[test]
fn truncated_and_corrupt_files_are_errors_at_every_length() {
    let (info, t) = tiny_rnn();
    let bytes = write(&info, &t, Dtype::F32);
    for cut in [0, 1, 7, 8, 9, 100, bytes.len() / 2, bytes.len() - 1] {
        let e = Model::from_bytes(&bytes[..cut]).unwrap_err();
        assert!(matches!(e, Error::Corrupt(_)), "cut {cut}: {e:?}");
        assert!(e.to_string().contains("training.export"), "{e}");
    }
    // a header length pointing past the end, garbage, a JSON header that is not an object
    let mut huge = bytes.clone();
    huge[..8].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
    assert!(matches!(Model::from_bytes(&huge), Err(Error::Corrupt(_))));
    let garbage: Vec<u8> = (0..5000u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    assert!(Model::from_bytes(&garbage).is_err());
    let mut not_json = 8u64.to_le_bytes().to_vec();
    not_json.extend_from_slice(b"[1,2,3] ");
    assert!(matches!(
        Model::from_bytes(&not_json),
        Err(Error::Corrupt(_))
    ));
    // flipping bytes anywhere never panics
    for i in (0..bytes.len()).step_by(97) {
        let mut b = bytes.clone();
        b[i] ^= 0x5a;
        let _ = Model::from_bytes(&b);
    }
}

#[test]
fn wrong_format_version_kind_are_named() {
    let (info, t) = tiny_rnn();
    let mut m = meta_of(&info);
    m.insert("version".into(), "3".into());
    let e = Model::from_bytes(&write_raw(&m, &t, Dtype::F32)).unwrap_err();
    assert!(
        matches!(&e, Error::WrongVersion { found } if found == "3"),
        "{e:?}"
    );
    assert!(
        e.to_string().contains("version `3`") && e.to_string().contains("training.export"),
        "{e}"
    );

    let mut m = meta_of(&info);
    m.insert("format".into(), "something-else".into());
    assert!(matches!(
        Model::from_bytes(&write_raw(&m, &t, Dtype::F32)),
        Err(Error::WrongFormat { .. })
    ));

    let e = Model::from_bytes(&write_raw(&BTreeMap::new(), &t, Dtype::F32)).unwrap_err();
    assert!(
        matches!(&e, Error::WrongFormat { found } if found.is_empty()),
        "{e:?}"
    );

    let mut m = meta_of(&info);
    m.insert("kind".into(), "suhmo-gru".into());
    assert!(matches!(
        Model::from_bytes(&write_raw(&m, &t, Dtype::F32)),
        Err(Error::WrongKind { .. })
    ));

    // RNN tensors under a transformer kind: the config no longer parses
    let mut m = meta_of(&info);
    m.insert("kind".into(), "suhmo-transformer".into());
    assert!(matches!(
        Model::from_bytes(&write_raw(&m, &t, Dtype::F32)),
        Err(Error::BadMetadata { key: "config", .. })
    ));
}

#[test]
fn bad_metadata_values_are_named() {
    let (info, t) = tiny_transformer();
    let cases: Vec<(&str, &str, &str)> = vec![
        ("config", "not json", "config"),
        (
            "config",
            r#"{"embed": 8, "layers": 1, "heads": 3, "ff": 12, "head_hidden": 10, "context": 4, "output": "velocity", "pair_mixing": true}"#,
            "config",
        ),
        (
            "config",
            r#"{"embed": 8, "layers": 1, "heads": 2, "ff": 12, "head_hidden": 10, "context": 0, "output": "velocity", "pair_mixing": true}"#,
            "config",
        ),
        (
            "config",
            r#"{"embed": 8, "layers": 1, "heads": 2, "ff": 12, "head_hidden": 10, "context": 4, "output": "position", "pair_mixing": true}"#,
            "config",
        ),
        (
            "config",
            r#"{"embed": -8, "layers": 1, "heads": 2, "ff": 12, "head_hidden": 10, "context": 4, "output": "velocity", "pair_mixing": true}"#,
            "config",
        ),
        ("variant", "adversarial", "variant"),
        ("norm", r#"{"face_size": -1}"#, "norm"),
        ("norm", r#"{}"#, "norm"),
        ("landmarks", "98", "landmarks"),
        ("fps", "30", "fps"),
    ];
    for (key, value, want) in cases {
        let mut m = meta_of(&info);
        m.insert(key.into(), value.into());
        match Model::from_bytes(&write_raw(&m, &t, Dtype::F32)) {
            Err(Error::BadMetadata { key: k, .. }) => assert_eq!(k, want, "{key}={value}"),
            other => panic!("{key}={value}: {other:?}"),
        }
    }
}

#[test]
fn missing_extra_misshaped_and_non_finite_tensors_are_named() {
    let (info, t) = tiny_rnn();
    let mut missing = t.clone();
    missing.remove("lstm.bias_hh");
    let e = Model::from_bytes(&write(&info, &missing, Dtype::F32)).unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name == "lstm.bias_hh"),
        "{e:?}"
    );

    let mut extra = t.clone();
    extra.insert("out.fc4.weight".into(), (vec![2], vec![0.0, 1.0]));
    let e = Model::from_bytes(&write(&info, &extra, Dtype::F32)).unwrap_err();
    assert!(
        matches!(&e, Error::UnexpectedTensor { name } if name == "out.fc4.weight"),
        "{e:?}"
    );

    let mut shaped = t.clone();
    shaped.insert("out.fc2.weight".into(), (vec![10, 9], vec![0.0; 90]));
    let e = Model::from_bytes(&write(&info, &shaped, Dtype::F32)).unwrap_err();
    assert!(
        matches!(&e, Error::WrongShape { name, expected, found } if name == "out.fc2.weight" && expected == &vec![10, 10] && found == &vec![10, 9]),
        "{e:?}"
    );
    assert!(e.to_string().contains("[10, 9]"), "{e}");

    for (dtype, bad) in [
        (Dtype::F32, f32::NAN),
        (Dtype::F16, f32::INFINITY),
        (Dtype::F16, 1e6),
    ] {
        let mut nan = t.clone();
        nan.get_mut("init.fc2.bias").unwrap().1[3] = bad;
        let e = Model::from_bytes(&write(&info, &nan, dtype)).unwrap_err();
        assert!(
            matches!(&e, Error::NonFinite { name, index: 3 } if name == "init.fc2.bias"),
            "{dtype:?} {bad}: {e:?}"
        );
    }
}

#[test]
fn unsupported_dtype_is_named() {
    let (info, t) = tiny_rnn();
    let bytes = write(&info, &t, Dtype::F32);
    // rewrite one tensor's dtype in the header from F32 to I32 (same size, so offsets stay valid)
    let hlen = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = String::from_utf8(bytes[8..8 + hlen].to_vec()).unwrap();
    let at = header
        .find("\"init.fc1.bias\":{\"data_offsets\"")
        .or_else(|| header.find("\"init.fc1.bias\""))
        .unwrap();
    let rel = header[at..].find("\"F32\"").unwrap();
    let mut h = header.clone();
    h.replace_range(at + rel..at + rel + 5, "\"I32\"");
    let mut b = bytes[..8].to_vec();
    b.extend_from_slice(h.as_bytes());
    b.extend_from_slice(&bytes[8 + hlen..]);
    let e = Model::from_bytes(&b).unwrap_err();
    assert!(
        matches!(&e, Error::WrongDtype { name, .. } if name == "init.fc1.bias"),
        "{e:?}"
    );
}

#[test]
fn error_messages_are_lower_case_and_name_a_fix() {
    let errors = vec![
        Error::Corrupt("x".into()),
        Error::WrongFormat {
            found: String::new(),
        },
        Error::WrongVersion { found: "9".into() },
        Error::WrongKind { found: "k".into() },
        Error::MissingTensor { name: "a".into() },
        Error::NonFinite {
            name: "a".into(),
            index: 0,
        },
        Error::EmptyCrowd,
        Error::OutOfMemory { bytes: 10 },
    ];
    for e in errors {
        let s = e.to_string();
        assert!(s.chars().next().unwrap().is_lowercase(), "{s}");
        assert!(
            s.contains("re-export") || s.contains("use ") || s.contains("pass "),
            "no fix named: {s}"
        );
    }
}

/// A safetensors file whose tensors named in `f16` are stored as F16 and the others as F32.
fn write_mixed(meta: &BTreeMap<String, String>, tensors: &TensorSet, f16: &[&str]) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    header.insert("__metadata__".into(), serde_json::to_value(meta).unwrap());
    let mut data = Vec::new();
    for (name, (shape, values)) in tensors {
        let start = data.len();
        let half = f16.contains(&name.as_str());
        for v in values {
            if half {
                data.extend_from_slice(&headmotion::weights::f32_to_f16(*v).to_le_bytes());
            } else {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": if half { "F16" } else { "F32" }, "shape": shape,
                               "data_offsets": [start, data.len()]}),
        );
    }
    let mut h = serde_json::Value::Object(header).to_string().into_bytes();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(&data);
    out
}

#[test]
fn files_that_mix_f32_and_f16_tensors_are_refused_by_name() {
    // a mixed file is refused (loading it would round its f32 weights to half in memory)
    let (info, t) = tiny_rnn();
    let m = meta_of(&info);
    assert!(Model::from_bytes(&write_mixed(&m, &t, &[])).is_ok());
    let all: Vec<&str> = t.keys().map(String::as_str).collect();
    assert_eq!(
        Model::from_bytes(&write_mixed(&m, &t, &all))
            .unwrap()
            .info()
            .dtype,
        Dtype::F16
    );
    let e = Model::from_bytes(&write_mixed(&m, &t, &["out.fc3.weight"])).unwrap_err();
    assert!(
        matches!(&e, Error::MixedDtype { name, dtype: Dtype::F16, first_dtype: Dtype::F32, .. } if name == "out.fc3.weight"),
        "{e:?}"
    );
    assert!(
        e.to_string().contains("out.fc3.weight") && e.to_string().contains("re-export"),
        "{e}"
    );
    // the other way round: an F32 tensor among F16 ones
    let mostly_half: Vec<&str> = all
        .iter()
        .copied()
        .filter(|n| *n != "lstm.bias_hh")
        .collect();
    let e = Model::from_bytes(&write_mixed(&m, &t, &mostly_half)).unwrap_err();
    assert!(
        matches!(&e, Error::MixedDtype { name, dtype: Dtype::F32, .. } if name == "lstm.bias_hh"),
        "{e:?}"
    );
}

#[test]
fn required_metadata_fps_landmarks_ablation_must_be_present() {
    // SPEC 7 marks these as required
    let (info, t) = tiny_rnn();
    for key in ["fps", "landmarks", "ablation"] {
        let mut m = meta_of(&info);
        m.remove(key);
        match Model::from_bytes(&write_raw(&m, &t, Dtype::F32)) {
            Err(e @ Error::BadMetadata { .. }) => {
                assert!(matches!(e, Error::BadMetadata { key: k, .. } if k == key));
                assert!(e.to_string().contains("missing"), "{e}");
            }
            other => panic!("without {key}: {other:?}"),
        }
    }
}

#[test]
fn ablation_must_agree_with_pair_mixing_and_variant_with_output() {
    let (info, t) = tiny_rnn();
    let bad = |key: &str, value: &str, want: &str, info: &ModelInfo, t: &TensorSet| {
        let mut m = meta_of(info);
        m.insert(key.into(), value.into());
        match Model::from_bytes(&write_raw(&m, t, Dtype::F32)) {
            Err(Error::BadMetadata { key: k, .. }) => assert_eq!(k, want, "{key}={value}"),
            other => panic!("{key}={value}: {other:?}"),
        }
    };
    // pair_mixing = true: `no-pair-g` contradicts it, unknown and repeated names are refused
    bad("ablation", "no-pair-g", "ablation", &info, &t);
    bad("ablation", "no-window-d,no-pair-g", "ablation", &info, &t);
    bad("ablation", "no-such-thing", "ablation", &info, &t);
    bad("ablation", "no-joint-d,no-joint-d", "ablation", &info, &t);
    bad("ablation", "", "ablation", &info, &t);
    // a velocity head cannot be the delta baseline
    bad("variant", "delta", "variant", &info, &t);
    let mut m = meta_of(&info);
    m.insert("ablation".into(), "no-window-d,no-joint-d".into());
    let ok = Model::from_bytes(&write_raw(&m, &t, Dtype::F32)).unwrap();
    assert_eq!(ok.info().ablation, ["no-window-d", "no-joint-d"]);

    // pair_mixing = false needs `no-pair-g`
    let nomix = ModelConfig::Rnn(RnnConfig {
        hidden: 6,
        mlp: 10,
        output: headmotion::OutputHead::Velocity,
        pair_mixing: false,
        state: headmotion::StateKind::Landmarks,
        latent: headmotion::Latent::NONE,
    });
    let ni = ModelInfo::new(nomix);
    bad("ablation", "none", "ablation", &ni, &t);
    let mut m = meta_of(&ni);
    m.insert("ablation".into(), "no-pair-g".into());
    assert!(!Model::from_bytes(&write_raw(&m, &t, Dtype::F32))
        .unwrap()
        .config()
        .pair_mixing());

    // a delta head must say variant delta
    let delta = ModelConfig::Rnn(RnnConfig {
        hidden: 6,
        mlp: 10,
        output: headmotion::OutputHead::Delta,
        pair_mixing: true,
        state: headmotion::StateKind::Landmarks,
        latent: headmotion::Latent::NONE,
    });
    let di = ModelInfo::new(delta);
    bad("variant", "gan", "variant", &di, &t);
    bad("variant", "l2", "variant", &di, &t);
    let mut m = meta_of(&di);
    m.insert("variant".into(), "delta".into());
    assert!(Model::from_bytes(&write_raw(&m, &t, Dtype::F32)).is_ok());
}

fn tiny_semantic(kind: ModelKind) -> (ModelInfo, TensorSet) {
    let cfg = match kind {
        ModelKind::Rnn => tiny_rnn().0.config,
        ModelKind::Transformer => tiny_transformer().0.config,
    }
    .with_state(headmotion::StateKind::Semantic { modes: 10 });
    (ModelInfo::new(cfg), random_tensors(&cfg, 5))
}

#[test]
fn semantic_files_load_in_f32_and_f16_with_f32_face_tensors() {
    for kind in [ModelKind::Rnn, ModelKind::Transformer] {
        let (info, t) = tiny_semantic(kind);
        for dtype in [Dtype::F32, Dtype::F16] {
            let bytes = write(&info, &t, dtype);
            let m = load_written("sem.safetensors", &bytes).unwrap();
            assert_eq!(
                m.info().state(),
                headmotion::StateKind::Semantic { modes: 10 }
            );
            assert_eq!(m.info().modes(), 10);
            assert_eq!(m.info().dtype, dtype, "the dtype is the network's");
            let fm = m.face_model().expect("a semantic model has a face model");
            // face tensors are written and read as F32 even in an f16 file: exact
            assert_eq!(fm.basis(), t["face.basis"].1.as_slice());
            assert_eq!(fm.bound_lo(), t["bound.lo"].1.as_slice());
        }
        // a version-1 landmark file still loads
        let (info1, t1) = tiny_rnn();
        let mut m1 = meta_of(&info1);
        m1.insert(
            "config".into(),
            r#"{"hidden": 6, "mlp": 10, "output": "velocity", "pair_mixing": true}"#.into(),
        );
        let m = Model::from_bytes(&write_raw(&m1, &t1, Dtype::F32)).unwrap();
        assert_eq!(m.state(), headmotion::StateKind::Landmarks);
        assert!(m.face_model().is_none());
    }
}

#[test]
fn bad_face_models_are_named_errors_that_name_the_fix() {
    let (info, t) = tiny_semantic(ModelKind::Rnn);
    let load = |t: &TensorSet| Model::from_bytes(&write(&info, t, Dtype::F32)).unwrap_err();
    let with = |name: &str, f: &dyn Fn(&mut Vec<f32>)| {
        let mut t = t.clone();
        f(&mut t.get_mut(name).unwrap().1);
        load(&t)
    };
    let cases: Vec<(Error, &str)> = vec![
        (with("face.basis", &|b| b[0] += 0.05), "BasisNotOrthonormal"),
        (with("face.mean", &|m| m[4] += 0.01), "BadMeanShape"),
        (with("face.lambda", &|l| l[1] = -1.0), "BadModeVariance"),
        (with("bound.hi", &|h| h[2] = -10.0), "BadBoundKnees"),
        (with("bound.margin", &|m| m[7] = 0.0), "BadBoundMargin"),
        (with("bound.lo", &|l| l[0] = f32::NAN), "NonFinite"),
    ];
    for (e, want) in cases {
        assert!(format!("{e:?}").starts_with(want), "{want}: {e:?}");
        let s = e.to_string();
        assert!(s.chars().next().unwrap().is_lowercase(), "{s}");
        assert!(s.contains("training.export"), "no fix named: {s}");
    }
    // shapes follow K and D
    let mut bad = t.clone();
    bad.insert("bound.lo".into(), (vec![13], vec![0.0; 13]));
    assert!(matches!(load(&bad), Error::WrongShape { name, .. } if name == "bound.lo"));
    let mut bad = t.clone();
    bad.remove("face.basis");
    assert!(matches!(load(&bad), Error::MissingTensor { name } if name == "face.basis"));
    // face tensors stored as F16 are refused
    let mut meta = meta_of(&info);
    meta.insert("version".into(), "2".into());
    meta.insert("state".into(), "semantic".into());
    let f16 = write_raw_with(&meta, &t, &|n| {
        if n == "face.basis" {
            Dtype::F16
        } else {
            Dtype::F32
        }
    });
    let e = Model::from_bytes(&f16).unwrap_err();
    assert!(
        matches!(&e, Error::FaceModelDtype { name, .. } if name == "face.basis"),
        "{e:?}"
    );
    assert!(e.to_string().contains("must be F32"), "{e}");
    // face tensors in a landmark file are unexpected
    let (linfo, mut lt) = tiny_rnn();
    lt.insert("face.mean".into(), t["face.mean"].clone());
    assert!(matches!(
        Model::from_bytes(&write(&linfo, &lt, Dtype::F32)),
        Err(Error::UnexpectedTensor { name }) if name == "face.mean"
    ));
}

#[test]
fn inconsistent_state_metadata_is_named() {
    let (info, t) = tiny_semantic(ModelKind::Rnn);
    let base = {
        let mut m = meta_of(&info);
        m.insert("version".into(), "2".into());
        m.insert("state".into(), "semantic".into());
        m
    };
    assert!(Model::from_bytes(&write_raw(&base, &t, Dtype::F32)).is_ok());
    let cases: Vec<(&str, &str, &str)> = vec![
        ("version", "1", "state"),       // semantic needs version 2
        ("state", "landmarks", "state"), // metadata and config disagree
        ("state", "pixels", "state"),
        (
            "config",
            r#"{"hidden": 6, "mlp": 10, "output": "velocity", "pair_mixing": true, "state": "semantic"}"#,
            "config",
        ),
        (
            "config",
            r#"{"hidden": 6, "mlp": 10, "output": "velocity", "pair_mixing": true, "state": "semantic", "modes": 200}"#,
            "config",
        ),
    ];
    for (key, value, want) in cases {
        let mut m = base.clone();
        m.insert(key.into(), value.into());
        match Model::from_bytes(&write_raw(&m, &t, Dtype::F32)) {
            Err(Error::BadMetadata { key: k, .. }) => assert_eq!(k, want, "{key}={value}"),
            other => panic!("{key}={value}: {other:?}"),
        }
    }
}

#[test]
fn mean_reversion_leak_is_read_and_validated() {
    let (info, t) = tiny_semantic(ModelKind::Rnn);
    let mut base = meta_of(&info);
    base.insert("version".into(), "2".into());
    base.insert("state".into(), "semantic".into());
    let cfg: serde_json::Value = serde_json::from_str(&base["config"]).unwrap();
    let with_leak = |leak: serde_json::Value| {
        let mut c = cfg.clone();
        c["leak"] = leak;
        let mut m = base.clone();
        m.insert("config".into(), c.to_string());
        Model::from_bytes(&write_raw(&m, &t, Dtype::F32))
    };
    assert_eq!(
        Model::from_bytes(&write_raw(&base, &t, Dtype::F32))
            .unwrap()
            .info()
            .leak,
        1.0
    );
    assert_eq!(with_leak(serde_json::json!(0.9)).unwrap().info().leak, 0.9);
    // the log-scale coordinate's own leak (config key `leak_scale`, absent = None = `leak`)
    let load = |keys: &[(&str, serde_json::Value)]| {
        Model::from_bytes(&write_raw(
            &with_config_keys(&info, true, keys),
            &t,
            Dtype::F32,
        ))
    };
    assert_eq!(
        with_leak(serde_json::json!(0.9)).unwrap().info().leak_scale,
        None
    );
    let model = load(&[
        ("leak", serde_json::json!(0.99)),
        ("leak_scale", serde_json::json!(0.96)),
    ])
    .unwrap();
    assert_eq!(
        (model.info().leak, model.info().leak_scale),
        (0.99, Some(0.96))
    );
    let (back, _) = headmotion::weights::read(&write(model.info(), &t, Dtype::F32)).unwrap();
    assert_eq!(back.leak_scale, Some(0.96), "the writer keeps the key");
    for key in ["leak", "leak_scale"] {
        for bad in [
            serde_json::json!(0.2),
            serde_json::json!(1.5),
            serde_json::json!("x"),
        ] {
            match load(&[("leak", serde_json::json!(0.99)), (key, bad.clone())]) {
                Err(Error::BadMetadata {
                    key: "config",
                    problem,
                }) => assert!(problem.contains(&format!("`{key}` must be")), "{problem}"),
                other => panic!("{key} {bad}: {other:?}"),
            }
        }
    }
}

/// `info`'s metadata with the config key `mode_origin` set to `m` (version 2; semantic when asked).
fn with_mode_origin(
    info: &ModelInfo,
    semantic: bool,
    m: serde_json::Value,
) -> BTreeMap<String, String> {
    let mut meta = meta_of(info);
    if semantic {
        meta.insert("version".into(), "2".into());
        meta.insert("state".into(), "semantic".into());
    }
    let mut c: serde_json::Value = serde_json::from_str(&meta["config"]).unwrap();
    c["mode_origin"] = m;
    meta.insert("config".into(), c.to_string());
    meta
}

#[test]
fn mode_origin_is_read_and_validated() {
    // SPEC 9.5: the model's trained mode origin, a number in [0, 1], absent = 0
    let (info, t) = tiny_semantic(ModelKind::Rnn);
    let load = |m: serde_json::Value| {
        Model::from_bytes(&write_raw(
            &with_mode_origin(&info, true, m),
            &t,
            Dtype::F32,
        ))
    };
    let mut base = meta_of(&info);
    base.insert("version".into(), "2".into());
    base.insert("state".into(), "semantic".into());
    let plain = Model::from_bytes(&write_raw(&base, &t, Dtype::F32)).unwrap();
    assert_eq!(plain.info().mode_origin, 0.0, "absent = 0");
    for (v, want) in [(0.0, 0.0f32), (0.5, 0.5), (1.0, 1.0), (0.25, 0.25)] {
        assert_eq!(load(serde_json::json!(v)).unwrap().info().mode_origin, want);
    }
    assert_eq!(load(serde_json::json!(1)).unwrap().info().mode_origin, 1.0);
    for bad in [
        serde_json::json!(-0.1),
        serde_json::json!(1.5),
        serde_json::json!("0.5"),
        serde_json::json!(true),
        serde_json::json!(null),
        serde_json::json!([0.5]),
    ] {
        match load(bad.clone()) {
            Err(Error::BadMetadata {
                key: "config",
                problem,
            }) => assert!(
                problem.contains("`mode_origin` must be a number in [0, 1]"),
                "{problem}"
            ),
            other => panic!("mode_origin {bad}: {other:?}"),
        }
    }
}

#[test]
fn mode_origin_on_a_landmark_model_is_refused() {
    let (info, t) = tiny_rnn();
    let load = |m: serde_json::Value| {
        Model::from_bytes(&write_raw(
            &with_mode_origin(&info, false, m),
            &t,
            Dtype::F32,
        ))
    };
    match load(serde_json::json!(0.5)) {
        Err(Error::BadMetadata {
            key: "config",
            problem,
        }) => assert!(
            problem.contains("semantic models only") && problem.contains("re-export without it"),
            "{problem}"
        ),
        other => panic!("mode_origin on landmarks: {other:?}"),
    }
    // 0 is no origin: harmless on any model
    assert_eq!(
        load(serde_json::json!(0.0)).unwrap().info().mode_origin,
        0.0
    );
}

#[test]
fn latent_config_is_read_and_validated() {
    // SPEC 9.7: `latent` widens every step input by L columns; shapes and ranges are checked
    let (info, t) = tiny_semantic(ModelKind::Rnn);
    let mut base = meta_of(&info);
    base.insert("version".into(), "2".into());
    base.insert("state".into(), "semantic".into());
    let cfg: serde_json::Value = serde_json::from_str(&base["config"]).unwrap();
    let with = |latent: serde_json::Value, hold: serde_json::Value| {
        let mut c = cfg.clone();
        c["latent"] = latent;
        c["latent_hold"] = hold;
        let mut m = base.clone();
        m.insert("config".into(), c.to_string());
        m
    };
    // the tensors of a latent-free model do not fit a latent config: a shape error naming the tensor
    match Model::from_bytes(&write_raw(
        &with(serde_json::json!(3), serde_json::json!(7)),
        &t,
        Dtype::F32,
    )) {
        Err(Error::WrongShape { name, .. }) => assert!(
            name == "lstm.weight_ih" || name == "out.fc1.weight",
            "{name}"
        ),
        other => panic!("latent 3 on latent-free tensors: {other:?}"),
    }
    for (l, h) in [
        (serde_json::json!(65), serde_json::json!(7)),
        (serde_json::json!(-1), serde_json::json!(7)),
        (serde_json::json!(2), serde_json::json!(0)),
        (serde_json::json!("x"), serde_json::json!(7)),
    ] {
        match Model::from_bytes(&write_raw(&with(l.clone(), h.clone()), &t, Dtype::F32)) {
            Err(Error::BadMetadata {
                key: "config",
                problem,
            }) => assert!(problem.contains("latent"), "{problem}"),
            other => panic!("latent {l} hold {h}: {other:?}"),
        }
    }
    // latent 0 is the plain model
    let m = Model::from_bytes(&write_raw(
        &with(serde_json::json!(0), serde_json::json!(20)),
        &t,
        Dtype::F32,
    ))
    .unwrap();
    assert_eq!(m.config().latent().channels, 0);
}

#[test]
fn latent_on_a_landmark_model_is_refused() {
    let (info, t) = tiny_rnn();
    let mut m = meta_of(&info);
    let mut c: serde_json::Value = serde_json::from_str(&m["config"]).unwrap();
    c["latent"] = serde_json::json!(2);
    m.insert("config".into(), c.to_string());
    match Model::from_bytes(&write_raw(&m, &t, Dtype::F32)) {
        Err(Error::BadMetadata {
            key: "config",
            problem,
        }) => assert!(problem.contains("semantic"), "{problem}"),
        other => panic!("latent on landmarks: {other:?}"),
    }
}

/// `info`'s metadata (version 2, semantic when asked) with the config keys `keys` set.
fn with_config_keys(
    info: &ModelInfo,
    semantic: bool,
    keys: &[(&str, serde_json::Value)],
) -> BTreeMap<String, String> {
    let mut meta = meta_of(info);
    meta.insert("version".into(), "2".into());
    if semantic {
        meta.insert("state".into(), "semantic".into());
    }
    let mut c: serde_json::Value = serde_json::from_str(&meta["config"]).unwrap();
    for (k, v) in keys {
        c[*k] = v.clone();
    }
    meta.insert("config".into(), c.to_string());
    meta
}

#[test]
fn activity_envelope_keys_are_read_validated_and_written_back() {
    // SPEC 9.9: activity_between / activity_within in [0, 2] (absent 0), activity_tau in [0.04, 600]
    // (absent 2); the writer emits the three only when the envelope is on
    use headmotion::ActivityConfig;
    let (info, t) = tiny_semantic(ModelKind::Rnn);
    let load = |keys: &[(&str, serde_json::Value)]| {
        Model::from_bytes(&write_raw(
            &with_config_keys(&info, true, keys),
            &t,
            Dtype::F32,
        ))
    };
    assert_eq!(load(&[]).unwrap().info().activity, ActivityConfig::NONE);
    let keyed = load(&[
        ("activity_between", serde_json::json!(0.5)),
        ("activity_within", serde_json::json!(0.7)),
        ("activity_tau", serde_json::json!(0.3)),
    ])
    .unwrap();
    let want = ActivityConfig {
        between: 0.5,
        within: 0.7,
        tau: 0.3,
    };
    assert_eq!(keyed.info().activity, want);
    // one log-sd alone is an envelope; integers are numbers; tau defaults to 2
    let within = load(&[("activity_within", serde_json::json!(1))]).unwrap();
    assert_eq!(
        within.info().activity,
        ActivityConfig {
            within: 1.0,
            ..ActivityConfig::NONE
        }
    );
    // the writer: the keys round-trip exactly (f64), and a model without an envelope writes none
    let mut info2 = info.clone();
    info2.activity = want;
    let bytes = write(&info2, &t, Dtype::F32);
    assert_eq!(
        Model::from_bytes(&bytes).unwrap().info().activity,
        want,
        "round trip"
    );
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let config = header.metadata().as_ref().unwrap()["config"].clone();
    assert!(
        config.contains("\"activity_within\":0.7") && config.contains("\"activity_tau\":0.3"),
        "{config}"
    );
    info2.activity = ActivityConfig {
        tau: 5.0,
        ..ActivityConfig::NONE
    };
    let bytes = write(&info2, &t, Dtype::F32);
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    assert!(
        !header.metadata().as_ref().unwrap()["config"].contains("activity"),
        "an envelope that is off is not written"
    );
    for (key, bad) in [
        ("activity_between", serde_json::json!(-0.1)),
        ("activity_between", serde_json::json!(2.5)),
        ("activity_within", serde_json::json!("0.5")),
        ("activity_within", serde_json::json!(true)),
        ("activity_within", serde_json::json!(null)),
        ("activity_tau", serde_json::json!(0.0)),
        ("activity_tau", serde_json::json!(0.01)),
        ("activity_tau", serde_json::json!(601)),
        ("activity_tau", serde_json::json!([2.0])),
    ] {
        match load(&[
            ("activity_within", serde_json::json!(0.5)),
            (key, bad.clone()),
        ]) {
            Err(e @ Error::BadMetadata { key: "config", .. }) => {
                let s = e.to_string();
                assert!(
                    s.contains(&format!("`{key}` must be a number in [")),
                    "{key} {bad}: {s}"
                );
                assert!(s.contains("training.export"), "no fix named: {s}");
            }
            other => panic!("{key} = {bad}: {other:?}"),
        }
    }
}

#[test]
fn activity_envelope_on_a_landmark_or_delta_model_is_refused() {
    let on = [
        ("activity_between", serde_json::json!(0.3)),
        ("activity_tau", serde_json::json!(1.0)),
    ];
    let check = |r: Result<Model, Error>, what: &str| match r {
        Err(e @ Error::BadMetadata { key: "config", .. }) => {
            let s = e.to_string();
            assert!(
                s.contains("semantic models with a velocity head") && s.contains("set both to 0"),
                "{what}: {s}"
            );
        }
        other => panic!("{what}: {other:?}"),
    };
    let (lm, lt) = tiny_rnn();
    check(
        Model::from_bytes(&write_raw(
            &with_config_keys(&lm, false, &on),
            &lt,
            Dtype::F32,
        )),
        "landmarks",
    );
    // a semantic delta head
    let cfg = match tiny_rnn().0.config {
        ModelConfig::Rnn(mut c) => {
            c.output = headmotion::OutputHead::Delta;
            ModelConfig::Rnn(c)
        }
        other => other,
    }
    .with_state(headmotion::StateKind::Semantic { modes: 10 });
    let (di, dt) = (ModelInfo::new(cfg), random_tensors(&cfg, 6));
    let mut meta = with_config_keys(&di, true, &on);
    meta.insert("variant".into(), "delta".into());
    check(
        Model::from_bytes(&write_raw(&meta, &dt, Dtype::F32)),
        "delta",
    );
    // both log-sds 0 is no envelope: harmless on any model (tau is still range-checked)
    let off = [
        ("activity_between", serde_json::json!(0.0)),
        ("activity_within", serde_json::json!(0)),
        ("activity_tau", serde_json::json!(3.0)),
    ];
    let m = Model::from_bytes(&write_raw(
        &with_config_keys(&lm, false, &off),
        &lt,
        Dtype::F32,
    ))
    .unwrap();
    assert!(!m.info().activity.is_on());
    assert!(Model::from_bytes(&write_raw(
        &with_config_keys(&lm, false, &[("activity_tau", serde_json::json!(0.0))]),
        &lt,
        Dtype::F32,
    ))
    .is_err());
    // the in-memory builder checks the same
    let sem = Model::random(tiny_semantic(ModelKind::Rnn).0.config, 1).unwrap();
    let act = headmotion::ActivityConfig {
        between: 0.3,
        within: 0.2,
        tau: 1.0,
    };
    assert_eq!(sem.with_activity(act).unwrap().info().activity, act);
    assert!(sem
        .with_activity(headmotion::ActivityConfig { tau: 0.0, ..act })
        .is_err());
    let lmodel = Model::random(lm.config, 1).unwrap();
    assert!(matches!(
        lmodel.with_activity(act),
        Err(Error::BadMetadata { key: "config", .. })
    ));
}
