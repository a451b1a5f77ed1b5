//! The smallest program: one character on the bundled SUHMo-RNN, two seconds of motion printed as the
//! nose tip's position. `cargo run --example hello -p headmotion` (built, not run, by `cargo test`).
use headmotion::{Animator, Face, Model, NoiseSettings};

fn main() -> Result<(), headmotion::Error> {
    let model = Model::bundled(); // the shipped SUHMo-RNN, compiled in (feature `bundled`)
    let face = Face::bundled("mean")?; // or Face::from_points(&your_68_points_in_pixels)?
    let mut animator = Animator::new(model, &face, 7, NoiseSettings::default())?;
    for frame in 1..=50 {
        let points = animator.step(); // one frame = 1/25 s, in the face's own coordinates
        let nose = points[30]; // landmark 31 of the 68-point scheme: the nose tip
        println!(
            "frame {frame:2}: nose tip at ({:.4}, {:.4})",
            nose[0], nose[1]
        );
    }
    Ok(())
}
