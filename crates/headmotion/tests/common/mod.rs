//! Helpers shared by the integration tests of the optional semantic parts (slow layer, mode origin,
//! activity envelope): fixture loading, a test face, bit-exact traces and the standard start of a pair.
#![allow(dead_code)] // each test binary uses a subset

use std::path::PathBuf;
use std::sync::Arc;

use headmotion::landmarks::{template_face, FRAME};
use headmotion::{Animator, Face, Generator, Model, NoiseSettings, SlowConfig, SlowWeights};

/// A parity fixture's weights file of `tests/fixtures`.
pub fn fixture(name: &str) -> Arc<Model> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name);
    Arc::new(Model::load(p).unwrap())
}

/// `base` with a random stable VAR(2) slow layer on 6 coordinates (knot every 5 frames, gain 1).
pub fn with_slow(base: &Model, seed: u64) -> Arc<Model> {
    Arc::new(
        base.with_slow_layer(
            Some(SlowWeights::random(2, 6, seed)),
            SlowConfig { hold: 5, gain: 1.0 },
        )
        .unwrap(),
    )
}

/// The template face placed in a 720 x 540 pixel frame.
pub fn face() -> Face {
    let p = template_face().map(|q| [q[0] * 720.0 + 100.0, q[1] * 540.0 + 40.0]);
    Face::from_points(&p).unwrap()
}

/// The bits of `v` (bit-exact comparisons).
pub fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The bits of a frame of 68 points.
pub fn frame_bits(f: &[[f32; 2]; 68]) -> Vec<u32> {
    f.iter().flatten().map(|v| v.to_bits()).collect()
}

/// `n` frames and states of an animator on [`face`], as bits (frame 0 first).
pub fn run(model: &Arc<Model>, seed: u64, settings: NoiseSettings, n: usize) -> Vec<Vec<u32>> {
    let mut a = Animator::new(model.clone(), &face(), seed, settings).unwrap();
    let mut out = vec![frame_bits(a.frame())];
    for _ in 0..n {
        a.step();
        let mut v = frame_bits(a.frame());
        v.extend(a.state().iter().map(|x| x.to_bits()));
        out.push(v);
    }
    out
}

/// Starts pair 0 of `g` on the template (the partner shifted by 0.01 in x) with a small velocity;
/// returns the two start frames.
pub fn start_template_pair(g: &mut Generator) -> ([f32; FRAME], [f32; FRAME]) {
    let x0: [f32; FRAME] = std::array::from_fn(|i| template_face()[i / 2][i % 2]);
    let x1: [f32; FRAME] = std::array::from_fn(|i| x0[i] + if i % 2 == 0 { 0.01 } else { 0.0 });
    let v: [f32; FRAME] = std::array::from_fn(|i| if i % 2 == 0 { 0.002 } else { -0.001 });
    g.start_pair(0, [&x0, &x1], [&v, &v], [&x0, &x0], None);
    (x0, x1)
}
