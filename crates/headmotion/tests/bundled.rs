//! The models and faces compiled into the crate (feature `bundled`): they load, animate, and are the
//! shipped files byte for byte whenever the repository is around (a packaged crate has no `assets/`).
#![cfg(feature = "bundled")]

use std::path::Path;

use headmotion::{bundled, Animator, CharacterSpec, Crowd, Face, Model, NoiseSettings};

#[test]
fn every_bundled_model_loads_and_animates_every_bundled_face() {
    assert!(bundled::model_names().contains(&bundled::DEFAULT_MODEL));
    for name in bundled::model_names() {
        let m = Model::bundled_named(name).unwrap();
        for face in bundled::face_names() {
            let f = Face::bundled(face).unwrap();
            assert!(f.is_normalised());
            let mut a = Animator::new(m.clone(), &f, 3, NoiseSettings::default()).unwrap();
            for _ in 0..50 {
                a.step();
            }
            assert!(a
                .frame()
                .iter()
                .all(|p| p[0].is_finite() && p[1].is_finite()));
            assert_ne!(a.frame(), f.points(), "{name} on {face} moves");
        }
    }
    let specs: Vec<_> = (0..4)
        .map(|s| CharacterSpec::new(Face::bundled("mean").unwrap(), s))
        .collect();
    let mut a = Crowd::new(Model::bundled(), specs.clone()).unwrap();
    let named = Model::bundled_named(bundled::DEFAULT_MODEL).unwrap();
    let mut b = Crowd::new(named, specs).unwrap();
    for _ in 0..5 {
        a.step();
        b.step();
    }
    for i in 0..4 {
        assert_eq!(
            a.frame(i),
            b.frame(i),
            "Model::bundled() is the default model"
        );
    }
}

#[test]
fn bundled_models_are_models_like_loaded_ones() {
    // the same type as Model::load and the builders: no Arc to unwrap, a Model moves into a crowd
    let m: Model = Model::bundled_named("suhmo-transformer")
        .unwrap()
        .with_kv_storage(headmotion::KvStorage::F16);
    let face = Face::bundled("face1").unwrap();
    let mut a = Animator::new(m, &face, 1, NoiseSettings::default()).unwrap();
    assert!(a.step().iter().all(|p| p[0].is_finite()));
}

#[test]
fn unknown_names_are_errors_that_list_the_bundled_ones() {
    let e = Model::bundled_named("suhmo-gru").unwrap_err().to_string();
    assert!(e.contains("suhmo-rnn") && e.contains("Model::load"), "{e}");
    let e = Face::bundled("nobody").unwrap_err().to_string();
    assert!(e.contains("face1") && e.contains("mean"), "{e}");
}

#[test]
fn bundled_bytes_are_the_shipped_files() {
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets");
    if !assets.join("models").is_dir() {
        eprintln!("skipped: no repository assets/ beside the crate (a packaged crate)");
        return;
    }
    for (name, bytes) in bundled::MODELS {
        let shipped = std::fs::read(assets.join(format!("models/{name}.safetensors"))).unwrap();
        assert!(
            shipped == *bytes,
            "crates/headmotion/bundled/models/{name}.safetensors differs from assets/models: \
             `python -m training.ship` refreshes it, or copy the shipped file over"
        );
    }
    for (name, text) in bundled::FACES {
        let shipped = std::fs::read_to_string(assets.join(format!("faces/{name}.json"))).unwrap();
        assert_eq!(
            shipped, *text,
            "crates/headmotion/bundled/faces/{name}.json differs from assets/faces"
        );
    }
}
