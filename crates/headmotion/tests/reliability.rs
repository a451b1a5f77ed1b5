//! Hostile inputs: extreme but finite weights, a model that diverges only after the load
//! check, duplicate and countless tensors, files that are not files, a context too large to allocate.
//! Every case is a named error or a counted restart, and no non-finite frame leaves the crate.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use headmotion::weights::{self, TensorSet, MAX_TENSORS};
use headmotion::{
    landmarks, CharacterSpec, Crowd, Dtype, Error, Face, Generator, Model, ModelConfig, ModelInfo,
    ModelKind, NoiseSettings,
};

fn fixture_bytes(name: &str) -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/fixtures")
            .join(name),
    )
    .unwrap()
}

/// A fixture's info and tensors with every network tensor value replaced by `f(name, index)`.
fn rewritten(name: &str, f: impl Fn(&str, usize) -> f32) -> (ModelInfo, TensorSet) {
    let (info, mut set) = weights::read(&fixture_bytes(name)).unwrap();
    for (n, (_, values)) in set.iter_mut() {
        if !weights::is_face_tensor(n) {
            for (i, v) in values.iter_mut().enumerate() {
                *v = f(n, i);
            }
        }
    }
    (info, set)
}

fn temp_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("headmotion-reliability-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn every_weight_1e30_is_refused_by_the_load_time_roll_out() {
    for name in [
        "rnn-gan.safetensors",
        "transformer-gan.safetensors",
        "rnn-semantic.safetensors",
        "transformer-semantic.safetensors",
    ] {
        let (info, set) = rewritten(name, |_, _| 1e30);
        let e = Model::from_bytes(&weights::write(&info, &set, Dtype::F32)).unwrap_err();
        assert!(
            matches!(e, Error::DivergentRollout { frames: 200, .. }),
            "{name}: {e:?}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains("200-frame roll-out") && msg.contains("not finite"),
            "{msg}"
        );
        // the unmodified file loads
        Model::from_bytes(&fixture_bytes(name)).unwrap();
    }
}

/// The landmark RNN fixture with every weight zero and the head's bias `v`: a constant velocity `v`
/// per frame, so positions grow linearly and overflow f32 near frame `3.4e38 / v`.
fn constant_velocity_model(v: f32) -> Arc<Model> {
    let (info, set) = rewritten("rnn-gan.safetensors", |n, _| {
        if n == "out.fc3.bias" {
            v
        } else {
            0.0
        }
    });
    Arc::new(Model::from_bytes(&weights::write(&info, &set, Dtype::F32)).unwrap())
}

#[test]
fn a_character_that_diverges_after_the_load_check_restarts_and_is_counted() {
    // finite for the 200 frames of the load check, infinite from frame ~341
    let model = constant_velocity_model(1e36);
    let face = Face::normalised(&landmarks::template_face()).unwrap();
    let specs = (0..3)
        .map(|s| CharacterSpec::new(face.clone(), s))
        .collect();
    let mut crowd = Crowd::new(Arc::clone(&model), specs).unwrap();
    for t in 1..=1000 {
        crowd.step();
        for i in 0..crowd.len() {
            let finite = |f: &[[f32; 2]; 68]| f.iter().flatten().all(|v| v.is_finite());
            assert!(
                finite(crowd.frame(i)) && finite(crowd.partner(i)),
                "frame {t}"
            );
            assert!(finite(&crowd.frame_at(i, 0.5)), "frame {t}");
            assert!(crowd.state(i).iter().all(|v| v.is_finite()), "frame {t}");
        }
        if t == 300 {
            assert_eq!(crowd.restarts(0), 0, "finite until frame 300");
        }
    }
    for i in 0..crowd.len() {
        // diverges at ~341 and ~682 after its restart
        assert_eq!(crowd.restarts(i), 2, "character {i}");
        assert!(crowd.frame_index(i) < 341);
    }
    // a reset keeps the count
    crowd.reset(0, 9).unwrap();
    assert_eq!(crowd.restarts(0), 2);
    // a healthy model never restarts
    let healthy = Arc::new(Model::from_bytes(&fixture_bytes("rnn-gan.safetensors")).unwrap());
    let mut a = headmotion::Animator::new(healthy, &face, 1, NoiseSettings::default()).unwrap();
    for _ in 0..500 {
        a.step();
    }
    assert_eq!(a.restarts(), 0);
}

#[test]
fn overflow_in_face_coordinates_also_restarts() {
    // model space stays finite for 3,400 frames (1e35 per frame), but a face 1,000 times larger
    // than model space maps it past f32 within a few frames
    let model = constant_velocity_model(1e35);
    let big = landmarks::template_face().map(|p| [p[0] * 1e3, p[1] * 1e3]);
    let face = Face::from_points(&big).unwrap();
    let mut a = headmotion::Animator::new(model, &face, 0, NoiseSettings::default()).unwrap();
    for _ in 0..50 {
        assert!(a.step().iter().flatten().all(|v| v.is_finite()));
    }
    assert!(a.restarts() > 0);
}

/// Rebuilds a safetensors file from `bytes` with its header's top-level entries passed through `f`
/// (as `"key":value` JSON fragments), so tests can write headers serde would never produce.
fn with_header_entries(bytes: &[u8], f: impl Fn(Vec<String>) -> Vec<String>) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let entries = header
        .iter()
        .map(|(k, v)| format!("{}:{v}", serde_json::Value::from(k.as_str())))
        .collect();
    let mut h = format!("{{{}}}", f(entries).join(",")).into_bytes();
    while h.len() % 8 != 0 {
        h.push(b' ');
    }
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

#[test]
fn duplicate_tensor_keys_are_refused() {
    let bytes = fixture_bytes("rnn-gan.safetensors");
    let dup = with_header_entries(&bytes, |mut e| {
        let bias = e
            .iter()
            .find(|s| s.starts_with("\"out.fc3.bias\""))
            .unwrap()
            .clone();
        // the same name again, pointing at another tensor's bytes
        let other = e
            .iter()
            .find(|s| s.starts_with("\"out.fc2.bias\""))
            .unwrap()
            .clone();
        e.push(other.replacen("out.fc2.bias", "out.fc3.bias", 1));
        assert_ne!(bias, e[e.len() - 1]);
        e
    });
    let e = Model::from_bytes(&dup).unwrap_err();
    assert!(
        matches!(&e, Error::DuplicateTensor { name } if name == "out.fc3.bias"),
        "{e:?}"
    );
    assert!(e.to_string().contains("twice"), "{e}");
    // the rebuilt header without the duplicate still loads
    Model::from_bytes(&with_header_entries(&bytes, |e| e)).unwrap();
}

#[test]
fn headers_with_more_tensors_than_any_model_are_refused_quickly() {
    let bytes = fixture_bytes("rnn-gan.safetensors");
    // (tensors in all, refused?): one past the limit, a 12 MB header, exactly the limit
    for (total, refused) in [
        (MAX_TENSORS + 1, true),
        (200_000, true),
        (MAX_TENSORS, false),
    ] {
        let t0 = std::time::Instant::now();
        let many = with_header_entries(&bytes, |mut e| {
            let have = e.len() - 1; // minus __metadata__
            e.extend((have..total).map(|i| {
                format!("\"empty.{i}\":{{\"dtype\":\"F32\",\"shape\":[0],\"data_offsets\":[0,0]}}")
            }));
            e
        });
        let e = Model::from_bytes(&many).unwrap_err();
        if refused {
            assert!(
                matches!(
                    e,
                    Error::TooManyTensors {
                        max: MAX_TENSORS,
                        ..
                    }
                ),
                "{total}: {e:?}"
            );
            assert!(e.to_string().contains("at most"), "{e}");
            assert!(t0.elapsed().as_secs_f64() < 5.0, "{:?}", t0.elapsed());
        } else {
            assert!(
                matches!(e, Error::UnexpectedTensor { .. }),
                "{total}: {e:?}"
            );
        }
    }
}

#[test]
fn paths_that_are_not_weights_files_are_refused_from_their_metadata() {
    let dir = temp_dir();
    // a directory
    let e = Model::load(&dir).unwrap_err();
    assert!(matches!(e, Error::NotAFile { .. }), "{e:?}");
    assert!(e.to_string().contains("not a regular file"), "{e}");
    // a symlink to /dev/zero, refused before reading a byte
    #[cfg(unix)]
    if Path::new("/dev/zero").exists() {
        let link = dir.join("zero.safetensors");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        let t0 = std::time::Instant::now();
        let e = Model::load(&link).unwrap_err();
        assert!(matches!(e, Error::NotAFile { .. }), "{e:?}");
        assert!(t0.elapsed().as_secs_f64() < 1.0);
        std::fs::remove_file(&link).unwrap();
    }
    // a (sparse) file above the cap
    let big = dir.join("big.safetensors");
    let f = std::fs::File::create(&big).unwrap();
    f.set_len(headmotion::model::MAX_MODEL_BYTES + 1).unwrap();
    drop(f);
    let e = Model::load(&big).unwrap_err();
    assert!(
        matches!(e, Error::FileTooLarge { bytes, limit, .. } if bytes == limit + 1),
        "{e:?}"
    );
    assert!(e.to_string().contains("larger than"), "{e}");
    std::fs::remove_file(&big).unwrap();
}

#[test]
fn a_kv_cache_that_cannot_be_allocated_names_the_context() {
    let mut cfg = ModelConfig::cpu(ModelKind::Transformer);
    if let ModelConfig::Transformer(t) = &mut cfg {
        t.embed = 8;
        t.heads = 2;
        t.layers = 1;
        t.ff = 8;
        t.head_hidden = 8;
        t.context = 1 << 20;
    }
    let model = Arc::new(Model::random(cfg, 1).unwrap());
    // 2^25 rows x 2^20 slots x 8 floats: a petabyte per cache
    let e = Generator::new(model, 1 << 24).unwrap_err();
    assert!(
        matches!(
            e,
            Error::ContextTooLarge {
                context: 1048576,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("context 1048576"), "{e}");
}
