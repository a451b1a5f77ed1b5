//! The streaming API for games: [`Crowd`] steps N characters together through the same batched kernels;
//! an [`Animator`] is a crowd of one.
//!
//! Each character is one pair of rows: its reference face and an augmented partner (SPEC 6, see
//! [`noise`](crate::noise)). Every frame is returned in the character's own face coordinates (pixels if
//! the face was given in pixels) and in model space. Frame 0 is the reference itself; each `step()`
//! produces the next frame, endlessly. A character's frames depend only on the weights, its face, seed
//! and settings: bit-identical on every run on the same CPU, whoever else shares the batch.
//!
//! Semantic models (SPEC 9.5): the partner's reference face is the character's reference too, so the
//! partner starts at the pose offset its augmentation made; each character counts the steps on which
//! the bound of the state engaged ([`Crowd::bound_engaged`]). A character whose state or frame turns
//! non-finite restarts from its reference and counts it ([`Crowd::restarts`]), so every frame returned
//! is finite. Frames are also offered as [`glam::Vec2`] points ([`Crowd::frame_vec2`]).
//!
//! Render rate: [`Crowd::frame_at`] interpolates between the last two 25-fps frames, so a game that
//! renders at 60-144 Hz draws smooth motion. Cores: [`Crowd::with_threads`] splits the characters into
//! contiguous shards, each its own batched [`Generator`], stepped on the crowd's persistent worker
//! threads (started once, at construction); every kernel works row by row in the same order whatever
//! the batch, so the frames are bit-identical to one thread.

use std::sync::{Arc, Mutex};

use glam::Vec2;

use crate::error::Error;
use crate::face::Face;
use crate::generator::Generator;
use crate::landmarks::{FRAME, N_POINTS};
use crate::latent::latent_key;
use crate::model::Model;
use crate::noise::{Draws, NoiseSettings};
use crate::pool::Pool;

/// One character of a [`Crowd`]: its reference face, seed and augmentation settings.
#[derive(Clone, Debug)]
pub struct CharacterSpec {
    /// The reference face (frame 0).
    pub face: Face,
    /// Seed of the character's random draws.
    pub seed: u64,
    /// Augmentation settings (sanitized when used).
    pub settings: NoiseSettings,
}

impl CharacterSpec {
    /// A character with default settings.
    pub fn new(face: Face, seed: u64) -> Self {
        CharacterSpec {
            face,
            seed,
            settings: NoiseSettings::default(),
        }
    }
}

#[derive(Clone, Debug)]
struct Character {
    face: Face,
    seed: u64,
    settings: NoiseSettings,
    pending: NoiseSettings,
    frame: [[f32; 2]; N_POINTS],
    /// The frame before `frame` (face coordinates), for [`Crowd::frame_at`].
    prev: [[f32; 2]; N_POINTS],
    frame_model: [[f32; 2]; N_POINTS],
    partner: [[f32; 2]; N_POINTS],
    partner_model: [[f32; 2]; N_POINTS],
    /// Restarts because the character's state turned non-finite ([`Crowd::restarts`]).
    restarts: u64,
}

/// N characters stepped together (rows `2j, 2j+1` of a shard's [`Generator`] are its character `j` and
/// the partner; one shard per thread, see [`Crowd::with_threads`]).
///
/// Construction allocates everything and starts the worker threads (one per shard but the first);
/// [`Crowd::step`] hands the shards to them and spawns nothing (it allocates a few pointers per step
/// when it has workers). `Send`, so a game can also step separate crowds on threads of its own. A clone
/// starts workers of its own.
#[derive(Debug)]
pub struct Crowd {
    /// One batched generator per shard of consecutive characters.
    shards: Vec<Generator>,
    /// First character of each shard, plus `chars.len()` at the end.
    starts: Vec<usize>,
    chars: Vec<Character>,
    /// Workers for shards `1 ..` (none with one shard).
    pool: Pool,
}

impl Clone for Crowd {
    fn clone(&self) -> Self {
        Crowd {
            shards: self.shards.clone(),
            starts: self.starts.clone(),
            chars: self.chars.clone(),
            pool: Pool::new(self.shards.len() - 1),
        }
    }
}

/// Writes character `c`'s frame (row `2j` of `gen`) and its partner's into `c`.
fn publish(gen: &Generator, j: usize, c: &mut Character) {
    c.frame_model = to_points(gen.position(2 * j));
    c.partner_model = to_points(gen.position(2 * j + 1));
    for k in 0..N_POINTS {
        c.frame[k] = c.face.from_model(c.frame_model[k]);
        c.partner[k] = c.face.from_model(c.partner_model[k]);
    }
}

/// Steps one shard and publishes its characters (the work of one thread). A character whose state or
/// frame (in model space or in its face's coordinates) is no longer finite restarts from its
/// reference and counts it, so no NaN or infinity leaves the crate.
fn step_shard(gen: &mut Generator, chars: &mut [Character]) {
    gen.step();
    for (j, c) in chars.iter_mut().enumerate() {
        c.prev = c.frame;
        publish(gen, j, c);
        let finite = |f: &[[f32; 2]; N_POINTS]| f.iter().flatten().all(|v| v.is_finite());
        if !(gen.row_is_finite(2 * j)
            && gen.row_is_finite(2 * j + 1)
            && finite(&c.frame)
            && finite(&c.partner))
        {
            c.restarts += 1;
            restart_character(gen, j, c);
        }
    }
}

/// Starts character `c` (pair `j` of `gen`) anew from its reference face with its seed and pending
/// settings, and publishes its frame 0.
fn restart_character(gen: &mut Generator, j: usize, c: &mut Character) {
    c.settings = c.pending;
    let reference = c.face.model_frame();
    let d = Draws::new(&reference, c.seed, c.settings);
    // the mode origin (SPEC 9.5) depends on the start, so it is set before it: the setting's override
    // or the model's own
    let m = c.settings.mode_origin_or(gen.model().info().mode_origin);
    gen.set_mode_origin(j, m);
    let vel = |v: [f32; 2]| {
        let mut f = [0.0f32; FRAME];
        for k in 0..N_POINTS {
            f[2 * k] = v[0];
            f[2 * k + 1] = v[1];
        }
        f
    };
    gen.start_pair(
        j,
        [&reference, &d.partner],
        [&vel(d.vel_ref), &vel(d.vel_partner)],
        [&reference, &reference],
        None,
    );
    // the latent keys (SPEC 9.7): rows 0 and 1 of the character's seed; they also key a slow layer
    // (SPEC 9.8) and an activity envelope (SPEC 9.9), which restart from them at frame 0
    let (seed, amp) = (c.seed, c.settings.latent);
    gen.set_latent(j, [latent_key(seed, 0), latent_key(seed, 1)], amp);
    gen.set_slow(j, c.settings.slow);
    gen.set_activity(j, c.settings.activity);
    publish(gen, j, c);
    c.prev = c.frame; // a (re)start has no motion to interpolate
}

fn to_points(f: &[f32]) -> [[f32; 2]; N_POINTS] {
    let mut p = [[0.0; 2]; N_POINTS];
    for (i, q) in p.iter_mut().enumerate() {
        *q = [f[2 * i], f[2 * i + 1]];
    }
    p
}

impl Crowd {
    /// Builds a crowd and draws each character's partner and initial velocities.
    ///
    /// `model` is a [`Model`] (moved in) or an `Arc<Model>` (shared: crowds and animators built from
    /// clones of one `Arc` hold one copy of the weights). Faces given in pixels are re-mapped to the
    /// model's `face_size`. Errors: [`Error::EmptyCrowd`], [`Error::ContextTooLarge`] /
    /// [`Error::OutOfMemory`] (too many characters for the model's context).
    pub fn new(model: impl Into<Arc<Model>>, specs: Vec<CharacterSpec>) -> Result<Crowd, Error> {
        Crowd::with_threads(model, specs, 1)
    }

    /// [`Crowd::new`] stepped on `threads` threads (the calling one and `threads - 1` persistent
    /// workers started here): the characters are split into that many contiguous shards of near-equal
    /// size (at most one shard per character). Frames are bit-identical to one thread. A worker the OS
    /// refuses to start is counted ([`Crowd::threads_refused`]) and its shard steps on the calling
    /// thread: fewer threads, the same frames, never a panic. Speed-ups: `reports/bench/threads.md`.
    ///
    /// Errors: as [`Crowd::new`], and [`Error::BadArgument`] for `threads == 0`.
    pub fn with_threads(
        model: impl Into<Arc<Model>>,
        specs: Vec<CharacterSpec>,
        threads: usize,
    ) -> Result<Crowd, Error> {
        let model: Arc<Model> = model.into();
        if specs.is_empty() {
            return Err(Error::EmptyCrowd);
        }
        if threads == 0 {
            return Err(Error::BadArgument(
                "threads must be at least 1 (1 = the calling thread only)".into(),
            ));
        }
        let face_size = model.info().face_size;
        let n = specs.len();
        let t = threads.min(n);
        let starts: Vec<usize> = (0..=t).map(|s| s * n / t).collect();
        let shards = starts
            .windows(2)
            .map(|w| Generator::new(Arc::clone(&model), w[1] - w[0]))
            .collect::<Result<Vec<_>, Error>>()?;
        let chars = specs
            .into_iter()
            .map(|s| {
                let settings = s.settings.sanitized();
                Character {
                    face: s.face.with_face_size(face_size),
                    seed: s.seed,
                    settings,
                    pending: settings,
                    frame: [[0.0; 2]; N_POINTS],
                    prev: [[0.0; 2]; N_POINTS],
                    frame_model: [[0.0; 2]; N_POINTS],
                    partner: [[0.0; 2]; N_POINTS],
                    partner_model: [[0.0; 2]; N_POINTS],
                    restarts: 0,
                }
            })
            .collect();
        let pool = Pool::new(shards.len() - 1);
        let mut crowd = Crowd {
            shards,
            starts,
            chars,
            pool,
        };
        for i in 0..crowd.chars.len() {
            crowd.restart(i);
        }
        Ok(crowd)
    }

    /// Shard and row pair of character `i`.
    fn locate(&self, i: usize) -> (usize, usize) {
        let s = self.starts.partition_point(|&st| st <= i) - 1;
        (s, i - self.starts[s])
    }

    fn gen_of(&self, i: usize) -> (&Generator, usize) {
        let (s, j) = self.locate(i);
        (&self.shards[s], j)
    }

    /// Number of shards, the threads [`Crowd::step`] asks for (the calling thread and one worker per
    /// shard but the first; fewer run when the OS refused some, [`Crowd::threads_refused`]).
    pub fn threads(&self) -> usize {
        self.shards.len()
    }

    /// Worker threads the OS refused to start (their shards step on the calling thread).
    pub fn threads_refused(&self) -> usize {
        self.pool.refused()
    }

    fn restart(&mut self, i: usize) {
        let (s, j) = self.locate(i);
        restart_character(&mut self.shards[s], j, &mut self.chars[i]);
    }

    /// Advances every character by one frame (1/25 s), on [`Crowd::threads`] threads.
    pub fn step(&mut self) {
        if self.shards.len() == 1 {
            step_shard(&mut self.shards[0], &mut self.chars);
            return;
        }
        let mut rest: &mut [Character] = &mut self.chars;
        let mut work = Vec::with_capacity(self.shards.len());
        for (gen, w) in self.shards.iter_mut().zip(self.starts.windows(2)) {
            let (mine, tail) = rest.split_at_mut(w[1] - w[0]);
            rest = tail;
            // one lock per shard, taken once by the one job that steps it (never contended)
            work.push(Mutex::new((gen, mine)));
        }
        let n = work.len();
        // the calling thread takes the first shard, worker k the shard k + 1
        self.pool.run(n, &|i| {
            let mut w = work[i].lock().unwrap_or_else(|e| e.into_inner());
            let (gen, chars) = &mut *w;
            step_shard(gen, chars);
        });
    }

    /// Character `i`'s frame at the render time between its last two 25-fps frames, in its face's
    /// coordinates: `prev + alpha (frame - prev)`, `alpha` in `[0, 1]` (clamped; NaN reads as 1).
    /// A game that renders at 60-144 Hz steps the crowd from a fixed-timestep accumulator and draws
    /// `frame_at(i, acc / dt)` ("Fix your timestep", Fiedler 2004): `alpha = 0` is the previous frame,
    /// `1` the current one ([`Crowd::frame`]). After a (re)start both are the reference.
    /// Panics if `i >= len()`.
    pub fn frame_at(&self, i: usize, alpha: f32) -> [[f32; 2]; N_POINTS] {
        let a = if alpha.is_nan() {
            1.0
        } else {
            alpha.clamp(0.0, 1.0)
        };
        let c = &self.chars[i];
        let mut out = c.frame;
        for (o, (p, f)) in out.iter_mut().zip(c.prev.iter().zip(c.frame.iter())) {
            *o = [p[0] + a * (f[0] - p[0]), p[1] + a * (f[1] - p[1])];
        }
        out
    }

    /// [`Crowd::frame_at`] as glam points.
    pub fn frame_at_vec2(&self, i: usize, alpha: f32) -> [Vec2; N_POINTS] {
        self.frame_at(i, alpha).map(Vec2::from_array)
    }

    /// Number of characters.
    pub fn len(&self) -> usize {
        self.chars.len()
    }

    /// Always false (a crowd has at least one character).
    pub fn is_empty(&self) -> bool {
        self.chars.is_empty()
    }

    /// Character `i`'s current frame in its face's coordinates. Panics if `i >= len()`.
    pub fn frame(&self, i: usize) -> &[[f32; 2]; N_POINTS] {
        &self.chars[i].frame
    }

    /// Character `i`'s current frame in model space.
    pub fn frame_model(&self, i: usize) -> &[[f32; 2]; N_POINTS] {
        &self.chars[i].frame_model
    }

    /// Character `i`'s current frame in its face's coordinates as glam points (the same values as
    /// [`Crowd::frame`]). Panics if `i >= len()`.
    pub fn frame_vec2(&self, i: usize) -> [Vec2; N_POINTS] {
        self.chars[i].frame.map(Vec2::from_array)
    }

    /// Character `i`'s partner as glam points (the same values as [`Crowd::partner`]).
    pub fn partner_vec2(&self, i: usize) -> [Vec2; N_POINTS] {
        self.chars[i].partner.map(Vec2::from_array)
    }

    /// How many steps of character `i` engaged the bound of the semantic state since its last (re)start
    /// (SPEC 9.4; always 0 for landmark models). A good model almost never engages it: a busy bound
    /// is a defect of the model to report, not a feature. Panics if `i >= len()`.
    pub fn bound_engaged(&self, i: usize) -> u64 {
        let (g, j) = self.gen_of(i);
        g.bound_engaged(2 * j)
    }

    /// How many times character `i` restarted from its reference because its state or frame turned
    /// non-finite (NaN or infinity: an unstable model, or extreme weights that the load-time roll-out
    /// did not reach), since the crowd was built; [`Crowd::reset`] does not clear it. The frames a crowd
    /// returns are always finite; any count above 0 is a defect of the model to report. Panics if
    /// `i >= len()`.
    pub fn restarts(&self, i: usize) -> u64 {
        self.chars[i].restarts
    }

    /// The same count for character `i`'s partner row.
    pub fn partner_bound_engaged(&self, i: usize) -> u64 {
        let (g, j) = self.gen_of(i);
        g.bound_engaged(2 * j + 1)
    }

    /// Character `i`'s current state (`D` floats: the model-space landmarks, or
    /// `[dx, dy, dls, droll, a_1 .. a_K]` for semantic models, see [`state`](crate::state)), as shown:
    /// with a slow model's sway added ([`Generator::state`]).
    pub fn state(&self, i: usize) -> &[f32] {
        let (g, j) = self.gen_of(i);
        g.state(2 * j)
    }

    /// Character `i`'s partner (the augmented copy it is paired with), in the character's face coordinates.
    pub fn partner(&self, i: usize) -> &[[f32; 2]; N_POINTS] {
        &self.chars[i].partner
    }

    /// Character `i`'s partner in model space.
    pub fn partner_model(&self, i: usize) -> &[[f32; 2]; N_POINTS] {
        &self.chars[i].partner_model
    }

    /// Index of character `i`'s current frame (0 = the reference).
    pub fn frame_index(&self, i: usize) -> u64 {
        let (g, j) = self.gen_of(i);
        g.frame_index(2 * j)
    }

    /// Character `i`'s face.
    pub fn face(&self, i: usize) -> &Face {
        &self.chars[i].face
    }

    /// Settings character `i` is running with.
    pub fn settings(&self, i: usize) -> NoiseSettings {
        self.chars[i].settings
    }

    /// Settings for character `i`'s next [`Crowd::reset`] (sanitized).
    ///
    /// Errors: [`Error::BadArgument`] if `i >= len()`.
    pub fn set_settings(&mut self, i: usize, settings: NoiseSettings) -> Result<(), Error> {
        self.check(i)?;
        self.chars[i].pending = settings.sanitized();
        Ok(())
    }

    /// Restarts character `i` from its reference face with a new seed (and any pending settings).
    ///
    /// Errors: [`Error::BadArgument`] if `i >= len()`.
    pub fn reset(&mut self, i: usize, seed: u64) -> Result<(), Error> {
        self.check(i)?;
        self.chars[i].seed = seed;
        self.restart(i);
        Ok(())
    }

    /// The model.
    pub fn model(&self) -> &Arc<Model> {
        self.shards[0].model()
    }

    fn check(&self, i: usize) -> Result<(), Error> {
        if i >= self.chars.len() {
            return Err(Error::BadArgument(format!(
                "character {i} does not exist, the crowd has {}",
                self.chars.len()
            )));
        }
        Ok(())
    }
}

/// One endless landmark stream from one reference face: a [`Crowd`] of one.
#[derive(Clone, Debug)]
pub struct Animator {
    crowd: Crowd,
}

impl Animator {
    /// An animator for `face` with its seed and augmentation settings (sanitized); `model` is a
    /// [`Model`] or an `Arc<Model>`, as for [`Crowd::new`].
    ///
    /// Errors: [`Error::OutOfMemory`] if the model's state cannot be allocated.
    pub fn new(
        model: impl Into<Arc<Model>>,
        face: &Face,
        seed: u64,
        settings: NoiseSettings,
    ) -> Result<Animator, Error> {
        let crowd = Crowd::new(
            model,
            vec![CharacterSpec {
                face: face.clone(),
                seed,
                settings,
            }],
        )?;
        Ok(Animator { crowd })
    }

    /// The next frame, in the face's own coordinates.
    pub fn step(&mut self) -> &[[f32; 2]; N_POINTS] {
        self.crowd.step();
        self.crowd.frame(0)
    }

    /// The current frame in the face's coordinates (the reference before the first step).
    pub fn frame(&self) -> &[[f32; 2]; N_POINTS] {
        self.crowd.frame(0)
    }

    /// The current frame in model space.
    pub fn frame_model(&self) -> &[[f32; 2]; N_POINTS] {
        self.crowd.frame_model(0)
    }

    /// The current frame in the face's coordinates as glam points.
    pub fn frame_vec2(&self) -> [Vec2; N_POINTS] {
        self.crowd.frame_vec2(0)
    }

    /// The frame at `alpha` in `[0, 1]` between the previous and the current frame (see
    /// [`Crowd::frame_at`]): smooth motion at any render rate.
    pub fn frame_at(&self, alpha: f32) -> [[f32; 2]; N_POINTS] {
        self.crowd.frame_at(0, alpha)
    }

    /// Steps on which the bound of the semantic state engaged since the last reset (0 for landmark
    /// models); see [`Crowd::bound_engaged`].
    pub fn bound_engaged(&self) -> u64 {
        self.crowd.bound_engaged(0)
    }

    /// Restarts because the state turned non-finite (see [`Crowd::restarts`]).
    pub fn restarts(&self) -> u64 {
        self.crowd.restarts(0)
    }

    /// The current state (see [`Crowd::state`]).
    pub fn state(&self) -> &[f32] {
        self.crowd.state(0)
    }

    /// The partner's current frame (face coordinates).
    pub fn partner(&self) -> &[[f32; 2]; N_POINTS] {
        self.crowd.partner(0)
    }

    /// The partner's current frame in model space.
    pub fn partner_model(&self) -> &[[f32; 2]; N_POINTS] {
        self.crowd.partner_model(0)
    }

    /// Index of the current frame (0 = the reference).
    pub fn frame_index(&self) -> u64 {
        self.crowd.frame_index(0)
    }

    /// Restarts the stream from the reference with a new seed (and the settings of
    /// [`Animator::set_settings`], if any).
    pub fn reset(&mut self, seed: u64) {
        let _ = self.crowd.reset(0, seed);
    }

    /// Settings for the next [`Animator::reset`] (sanitized).
    pub fn set_settings(&mut self, settings: NoiseSettings) {
        let _ = self.crowd.set_settings(0, settings);
    }

    /// Settings in use.
    pub fn settings(&self) -> NoiseSettings {
        self.crowd.settings(0)
    }

    /// The face (with the model's face size applied).
    pub fn face(&self) -> &Face {
        self.crowd.face(0)
    }

    /// The model.
    pub fn model(&self) -> &Arc<Model> {
        self.crowd.model()
    }
}
