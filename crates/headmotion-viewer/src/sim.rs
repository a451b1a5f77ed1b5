//! The running animation: one [`headmotion::Crowd`] of 1 to [`MAX_CHARACTERS`] characters sharing a
//! reference face, character `i` seeded with `seed + i`, plus the measured step time.

use std::sync::Arc;
use std::time::Instant;

use headmotion::landmarks::{Points, MAX_CHARACTERS};
use headmotion::{CharacterSpec, Crowd, Face, Model, NoiseSettings};

/// Threads for a crowd of `characters`: one below 32 characters (a small crowd's step is a fraction of a
/// millisecond; the thread benchmark starts at 64, reports/bench/threads.md), otherwise the machine's
/// cores up to 4 (the frames are the same either way).
pub fn threads_for(characters: usize) -> usize {
    if characters < 32 {
        return 1;
    }
    std::thread::available_parallelism().map_or(1, |n| n.get().min(4))
}

/// A crowd plus what it was built from.
pub struct Sim {
    crowd: Crowd,
    settings: NoiseSettings,
    seed: u64,
    characters: usize,
    frame: u64,
    /// Exponential moving average of the wall time of one crowd step, seconds.
    step_secs: Option<f64>,
}

impl Sim {
    /// A crowd of `characters` (clamped to 1..=[`MAX_CHARACTERS`]) on `face`.
    ///
    /// # Errors
    /// The generator's error when it refuses the characters.
    pub fn new(
        model: Arc<Model>,
        face: &Face,
        seed: u64,
        settings: NoiseSettings,
        characters: usize,
    ) -> Result<Sim, headmotion::Error> {
        let characters = characters.clamp(1, MAX_CHARACTERS);
        let specs = (0..characters as u64)
            .map(|i| CharacterSpec {
                face: face.clone(),
                seed: seed.wrapping_add(i),
                settings,
            })
            .collect();
        let crowd = Crowd::with_threads(model, specs, threads_for(characters))?;
        Ok(Sim {
            crowd,
            settings,
            seed,
            characters,
            frame: 0,
            step_secs: None,
        })
    }

    /// Advance every character by one frame and time it.
    pub fn step(&mut self) {
        let t0 = Instant::now();
        self.crowd.step();
        let dt = t0.elapsed().as_secs_f64();
        self.step_secs = Some(match self.step_secs {
            None => dt,
            Some(avg) => 0.9 * avg + 0.1 * dt,
        });
        self.frame += 1;
    }

    /// The current frame of character `i` in the face's coordinates.
    pub fn frame(&self, i: usize) -> &Points {
        self.crowd.frame(i)
    }

    /// Character `i`'s frame at `alpha` between its last two frames ([`Crowd::frame_at`]).
    pub fn frame_at(&self, i: usize, alpha: f32) -> Points {
        self.crowd.frame_at(i, alpha)
    }

    /// Threads the crowd steps on.
    pub fn threads(&self) -> usize {
        self.crowd.threads()
    }

    /// The current frame of character `i`'s partner.
    pub fn partner(&self, i: usize) -> &Points {
        self.crowd.partner(i)
    }

    /// Steps on which the bound of the semantic state engaged for character `i` (0 for landmark
    /// models; a healthy model stays at 0).
    pub fn bound_engaged(&self, i: usize) -> u64 {
        self.crowd.bound_engaged(i)
    }

    /// Whether the model runs in the semantic state (so the bound count means something).
    pub fn is_semantic(&self) -> bool {
        self.crowd.model().state().is_semantic()
    }

    /// Frames generated since the start.
    pub fn frame_index(&self) -> u64 {
        self.frame
    }

    /// The settings the crowd was built with.
    pub fn settings(&self) -> NoiseSettings {
        self.settings
    }

    /// Seed of character 0.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Number of characters.
    pub fn characters(&self) -> usize {
        self.characters
    }

    /// Smoothed wall time of one step of the whole crowd, seconds (`None` before the first step).
    pub fn step_secs(&self) -> Option<f64> {
        self.step_secs
    }
}
