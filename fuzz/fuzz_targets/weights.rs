//! `Model::from_bytes` on arbitrary bytes: every input is a model or a named error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = headmotion::Model::from_bytes(data) {
        // a model that loads must also run: one animator step on the template face
        let face = headmotion::Face::from_points(&headmotion::landmarks::template_face()).unwrap();
        if let Ok(mut a) = headmotion::Animator::new(
            std::sync::Arc::new(model),
            &face,
            1,
            headmotion::NoiseSettings::default(),
        ) {
            let _ = a.step();
        }
    }
});
