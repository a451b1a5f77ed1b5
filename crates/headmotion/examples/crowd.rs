//! A crowd for a game: 64 characters of one face stepped on two threads at 25 fps and drawn at a
//! 60 Hz render rate with `frame_at` (a fixed-timestep accumulator); prints the step cost.
//! `cargo run --release --example crowd -p headmotion` (built, not run, by `cargo test`).
use std::time::Instant;

use headmotion::{landmarks, CharacterSpec, Crowd, Face, Model};

fn main() -> Result<(), headmotion::Error> {
    let model = Model::bundled();
    let face = Face::bundled("mean")?;
    let specs = (0..64)
        .map(|seed| CharacterSpec::new(face.clone(), seed))
        .collect();
    let mut crowd = Crowd::with_threads(model, specs, 2)?; // frames are the same on any thread count
    let (model_dt, render_dt) = (1.0 / landmarks::FPS as f64, 1.0 / 60.0);
    let (mut acc, mut steps, mut busy) = (0.0f64, 0u32, 0.0f64);
    for _render_frame in 0..300 {
        // five seconds of a 60 Hz game loop
        acc += render_dt;
        while acc >= model_dt {
            let t = Instant::now();
            crowd.step();
            busy += t.elapsed().as_secs_f64();
            steps += 1;
            acc -= model_dt;
        }
        let alpha = (acc / model_dt) as f32;
        for i in 0..crowd.len() {
            let points = crowd.frame_at(i, alpha); // what to draw for character i this render frame
            debug_assert!(points.iter().all(|p| p[0].is_finite() && p[1].is_finite()));
        }
    }
    println!(
        "{} characters, {steps} steps on {} threads: {:.3} ms per step (budget 40 ms), {} restarts",
        crowd.len(),
        crowd.threads(),
        1e3 * busy / steps as f64,
        (0..crowd.len()).map(|i| crowd.restarts(i)).sum::<u64>()
    );
    Ok(())
}
