//! The models and faces compiled into the crate (feature `bundled`): they load, animate, and are the
//! shipped files byte for byte whenever the repository is around (a packaged crate has no `assets/`).
#![cfg(feature = "bundled")]

use std::path::Path;
use std::sync::Arc;

use headmotion::{bundled, Animator, CharacterSpec, Crowd, Face, Model, NoiseSettings};

#[test]
fn every_bundled_model_loads_and_animates_every_bundled_face() {
    assert!(bundled::model_names().contains(&bundled::DEFAULT_MODEL));
    for name in bundled::model_names() {
        let m = Model::bundled_named(name).unwrap();
        assert!(
            Arc::ptr_eq(&m, &Model::bundled_named(name).unwrap()),
            "parsed once"
        );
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
    let d = Model::bundled();
    assert!(Arc::ptr_eq(
        &d,
        &Model::bundled_named(bundled::DEFAULT_MODEL).unwrap()
    ));
    let specs = (0..4)
        .map(|s| CharacterSpec::new(Face::bundled("mean").unwrap(), s))
        .collect();
    Crowd::new(d, specs).unwrap().step();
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
