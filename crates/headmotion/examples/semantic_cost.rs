//! Measures the per-frame cost of the semantic state (bound + decode per step) next to the landmark
//! state, same network sizes (cpu preset, random weights, K = 24): `cargo run --release --example
//! semantic_cost -p headmotion`. Prints medians; asserts nothing.
use std::sync::Arc;
use std::time::Instant;

use headmotion::{landmarks, CharacterSpec, Crowd, Face, Model, ModelConfig, ModelKind, StateKind};

fn main() -> Result<(), headmotion::Error> {
    let face = Face::from_points(&landmarks::template_face())?;
    for kind in [ModelKind::Rnn, ModelKind::Transformer] {
        for state in [StateKind::Landmarks, StateKind::Semantic { modes: 24 }] {
            let model = Arc::new(Model::random(ModelConfig::cpu(kind).with_state(state), 1)?);
            for n in [1usize, 64] {
                let specs = (0..n as u64)
                    .map(|s| CharacterSpec::new(face.clone(), s))
                    .collect();
                let mut c = Crowd::new(model.clone(), specs)?;
                for _ in 0..50 {
                    c.step();
                }
                let mut times = Vec::new();
                for _ in 0..15 {
                    let t0 = Instant::now();
                    for _ in 0..40 {
                        c.step();
                    }
                    times.push(t0.elapsed().as_secs_f64() / 40.0);
                }
                times.sort_by(f64::total_cmp);
                println!(
                    "{:<18} {:<10} {n:>3} characters: {:8.1} us per step (median of 15 x 40), {:6.2} us per character",
                    kind.as_str(),
                    state.as_str(),
                    times[7] * 1e6,
                    times[7] * 1e6 / n as f64
                );
            }
        }
    }
    Ok(())
}
