//! `Model::from_bytes` on arbitrary bytes: every input is a model or a named error, never a panic, and a
//! model that loads hands out finite frames only.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = headmotion::Model::from_bytes(data) {
        // a model that loads must also run: one animator step on the template face
        let face = headmotion::Face::from_points(&headmotion::landmarks::template_face()).unwrap();
        if let Ok(mut a) =
            headmotion::Animator::new(model, &face, 1, headmotion::NoiseSettings::default())
        {
            // no NaN or infinity leaves the crate: a state that turns non-finite restarts the
            // character (counted), so every frame handed out is finite
            for _ in 0..3 {
                let f = a.step();
                assert!(
                    f.iter().flatten().all(|v| v.is_finite()),
                    "a loaded model produced a non-finite frame"
                );
            }
        }
    }
});
