//! Bevy plugin for [`headmotion`]: add [`HeadMotionPlugin`], spawn entities with a [`HeadMotion`]
//! component (face, seed, noise, optionally a model), and read their [`Landmarks`] every frame.
//!
//! The example uses the shipped models and faces (feature `bundled`, opt-in: they are for research
//! and non-commercial use only, while the code is MIT OR Apache-2.0). Without it, give the plugin
//! weights of your own: `HeadMotionPlugin::new(Model::load("my-model.safetensors")?)`.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use headmotion::Face;
//! use headmotion_bevy::{HeadMotion, HeadMotionPlugin, Landmarks};
//!
//! fn spawn(mut commands: Commands) {
//!     for seed in 0..16 {
//!         commands.spawn(HeadMotion::new(Face::bundled("face1").unwrap(), seed));
//!     }
//! }
//!
//! fn read(q: Query<&Landmarks>) {
//!     for lm in &q {
//!         let _nose_tip: Vec2 = lm.points[30]; // face coordinates, interpolated to this frame
//!     }
//! }
//!
//! App::new()
//!     .add_plugins((MinimalPlugins, HeadMotionPlugin::default()))
//!     .add_systems(Startup, spawn)
//!     .add_systems(Update, read)
//!     .run();
//! ```
//!
//! How it runs:
//! - **Batching**: entities that gain a [`HeadMotion`] in the same frame (a grid spawned at once) and
//!   share a model become one [`Crowd`], stepped through the crate's batched kernels on
//!   [`HeadMotionPlugin::threads`] threads; later arrivals form batches of their own. An entity whose
//!   component is removed (or despawned) leaves its batch; an empty batch is dropped.
//! - **Clock**: the model makes 25 frames a second. The plugin steps in `FixedUpdate` from an
//!   accumulator of the fixed clock's time, so it keeps 25 fps whatever the game's fixed rate; by
//!   default it also sets that rate to 25 Hz ([`HeadMotionPlugin::set_fixed_rate`]), one step per tick.
//! - **Render rate**: in `PostUpdate` every entity's [`Landmarks`] get the frame at the fraction of the
//!   period elapsed since its last step ([`Crowd::frame_at`]), so a 144 Hz game draws smooth motion.
//! - **Changes**: changing an entity's [`HeadMotion`] (seed, noise, face) restarts that character from
//!   its reference with the new values; other characters are untouched.
//!
//! Landmarks are in the face's own coordinates (those the [`Face`] was given in: `[0, 1]` model space
//! for [`Face::bundled`] faces, pixels for [`Face::from_points`]), `y` pointing down as in images: flip
//! `y` to draw in Bevy's world space (see `examples/grid.rs`).

use std::collections::HashMap;
use std::sync::Arc;

use bevy::prelude::*;
pub use headmotion;
use headmotion::{CharacterSpec, Crowd, Face, Model, NoiseSettings};

/// Frames per second of every model ([`headmotion::landmarks::FPS`]), as the clock's `f64`.
pub const FPS: f64 = headmotion::landmarks::FPS as f64;
const DT: f64 = 1.0 / FPS;
/// Most model steps taken in one `FixedUpdate` (a stalled game does not catch up all at once).
const MAX_STEPS: usize = 8;

/// An animated head: its reference face, seed, augmentation noise and (optionally) its own model.
#[derive(Component, Clone, Debug)]
pub struct HeadMotion {
    /// The reference face (frame 0).
    pub face: Face,
    /// Seed of the character's random draws (the same seed replays the same motion).
    pub seed: u64,
    /// Augmentation noise that drives the model (the viewer's sliders).
    pub noise: NoiseSettings,
    /// The generator; `None` uses the plugin's ([`HeadMotionPlugin::model`]).
    pub model: Option<Arc<Model>>,
}

impl HeadMotion {
    /// A head on `face` with `seed`, default noise and the plugin's model.
    pub fn new(face: Face, seed: u64) -> Self {
        HeadMotion {
            face,
            seed,
            noise: NoiseSettings::default(),
            model: None,
        }
    }

    /// The same head with other noise settings.
    pub fn with_noise(mut self, noise: NoiseSettings) -> Self {
        self.noise = noise;
        self
    }

    /// The same head on its own model (a [`Model`] or an `Arc<Model>`). Heads spawned together batch
    /// into one crowd when they share the model: pass clones of one `Arc<Model>`.
    pub fn with_model(mut self, model: impl Into<Arc<Model>>) -> Self {
        self.model = Some(model.into());
        self
    }
}

/// The 68 landmarks of a [`HeadMotion`] entity at this render frame, written by the plugin.
#[derive(Component, Clone, Debug)]
pub struct Landmarks {
    /// Points in the face's coordinates (docs/SPEC.md section 1 order), interpolated to this frame.
    pub points: [Vec2; 68],
    /// Index of the newest model frame (0 = the reference).
    pub frame: u64,
    /// Fraction between the previous and the newest model frame the points are at.
    pub alpha: f32,
}

/// Adds the stepping and writing systems. [`HeadMotionPlugin::new`]: your model, 1 thread, fixed rate
/// set to 25 Hz; `Default` (feature `bundled`): the same on the crate's bundled model.
#[derive(Clone)]
pub struct HeadMotionPlugin {
    /// The model of every [`HeadMotion`] without one of its own (`Default`: `Model::bundled()`).
    pub model: Arc<Model>,
    /// Threads per batch ([`Crowd::with_threads`]; frames are the same for any count).
    pub threads: usize,
    /// Set `Time<Fixed>` to 25 Hz (one model step per fixed tick). Off: the game keeps its own fixed
    /// rate and the plugin steps whenever 40 ms of fixed time have accumulated.
    pub set_fixed_rate: bool,
}

impl HeadMotionPlugin {
    /// The plugin on `model` (a [`Model`] or an `Arc<Model>`), 1 thread, fixed rate set to 25 Hz.
    pub fn new(model: impl Into<Arc<Model>>) -> Self {
        HeadMotionPlugin {
            model: model.into(),
            threads: 1,
            set_fixed_rate: true,
        }
    }
}

/// The plugin on the bundled SUHMo-RNN (feature `bundled`: research and non-commercial use only).
#[cfg(feature = "bundled")]
impl Default for HeadMotionPlugin {
    fn default() -> Self {
        HeadMotionPlugin::new(Model::bundled())
    }
}

struct Batch {
    crowd: Crowd,
    entities: Vec<Option<Entity>>,
    live: usize,
}

/// The plugin's state: the batches, the 25-fps accumulator and the last error.
#[derive(Resource)]
pub struct HeadMotionCrowds {
    model: Arc<Model>,
    threads: usize,
    batches: Vec<Batch>,
    /// entity -> (batch, character)
    index: HashMap<Entity, (usize, usize)>,
    acc: f64,
    last_error: Option<String>,
}

impl HeadMotionCrowds {
    /// Number of batches (crowds) being stepped.
    pub fn batches(&self) -> usize {
        self.batches.len()
    }

    /// Number of animated entities.
    pub fn characters(&self) -> usize {
        self.index.len()
    }

    /// The last error (a batch the model refused, for example too many characters for a
    /// Transformer's context); the entities of that batch get no [`Landmarks`].
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    /// The crowd and character index of `entity` (for reading more than the landmarks: partner,
    /// state, bound counts).
    pub fn crowd_of(&self, entity: Entity) -> Option<(&Crowd, usize)> {
        let &(b, i) = self.index.get(&entity)?;
        Some((&self.batches[b].crowd, i))
    }

    fn alpha(&self, overstep: f64) -> f32 {
        ((self.acc + overstep) / DT).clamp(0.0, 1.0) as f32
    }
}

impl Plugin for HeadMotionPlugin {
    fn build(&self, app: &mut App) {
        if self.set_fixed_rate {
            app.insert_resource(Time::<Fixed>::from_hz(FPS));
        }
        app.insert_resource(HeadMotionCrowds {
            model: Arc::clone(&self.model),
            threads: self.threads.max(1),
            batches: Vec::new(),
            index: HashMap::new(),
            acc: 0.0,
            last_error: None,
        })
        .add_systems(PreUpdate, (forget_removed, register_new, apply_changes).chain())
        .add_systems(FixedUpdate, step_crowds)
        .add_systems(PostUpdate, write_landmarks);
    }
}

fn points(frame: [[f32; 2]; 68]) -> [Vec2; 68] {
    frame.map(|p| Vec2::new(p[0], p[1]))
}

/// Entities that lost their [`HeadMotion`] leave their batch; empty batches are dropped.
fn forget_removed(mut removed: RemovedComponents<HeadMotion>, mut crowds: ResMut<HeadMotionCrowds>) {
    for e in removed.read() {
        if let Some((b, i)) = crowds.index.remove(&e) {
            let batch = &mut crowds.batches[b];
            batch.entities[i] = None;
            batch.live -= 1;
        }
    }
    drop_empty(&mut crowds);
}

/// Drops the batches no entity is left in (so they are not stepped) and re-indexes the rest.
fn drop_empty(crowds: &mut HeadMotionCrowds) {
    if crowds.batches.iter().all(|b| b.live > 0) {
        return;
    }
    crowds.batches.retain(|b| b.live > 0);
    crowds.index.clear();
    for (b, batch) in crowds.batches.iter().enumerate() {
        for (i, e) in batch.entities.iter().enumerate() {
            if let Some(e) = e {
                crowds.index.insert(*e, (b, i));
            }
        }
    }
}

/// Newcomers become one batch per model; each gets its reference frame as [`Landmarks`] at once.
fn register_new(
    mut commands: Commands,
    added: Query<(Entity, &HeadMotion), Added<HeadMotion>>,
    mut crowds: ResMut<HeadMotionCrowds>,
) {
    let mut groups: Vec<(Arc<Model>, Vec<(Entity, CharacterSpec)>)> = Vec::new();
    for (e, hm) in &added {
        if crowds.index.contains_key(&e) {
            continue;
        }
        let model = hm.model.clone().unwrap_or_else(|| Arc::clone(&crowds.model));
        let spec = CharacterSpec {
            face: hm.face.clone(),
            seed: hm.seed,
            settings: hm.noise,
        };
        match groups.iter_mut().find(|g| Arc::ptr_eq(&g.0, &model)) {
            Some(g) => g.1.push((e, spec)),
            None => groups.push((model, vec![(e, spec)])),
        }
    }
    for (model, members) in groups {
        let (entities, specs): (Vec<Entity>, Vec<CharacterSpec>) = members.into_iter().unzip();
        match Crowd::with_threads(model, specs, crowds.threads) {
            Ok(crowd) => {
                let b = crowds.batches.len();
                for (i, &e) in entities.iter().enumerate() {
                    crowds.index.insert(e, (b, i));
                    commands.entity(e).insert(Landmarks {
                        points: points(*crowd.frame(i)),
                        frame: 0,
                        alpha: 1.0,
                    });
                }
                crowds.batches.push(Batch {
                    live: entities.len(),
                    entities: entities.into_iter().map(Some).collect(),
                    crowd,
                });
            }
            Err(e) => crowds.last_error = Some(format!("headmotion: {e}")),
        }
    }
}

/// A changed [`HeadMotion`] restarts its character with the new seed and noise (a new face or model
/// moves the entity to a batch of its own, as a newcomer).
fn apply_changes(
    mut commands: Commands,
    changed: Query<(Entity, &HeadMotion), Changed<HeadMotion>>,
    mut crowds: ResMut<HeadMotionCrowds>,
) {
    for (e, hm) in &changed {
        let Some(&(b, i)) = crowds.index.get(&e) else {
            continue; // added this frame (register_new) or refused
        };
        let c = &mut crowds.batches[b].crowd;
        let same_model = hm.model.as_ref().is_none_or(|m| Arc::ptr_eq(m, c.model()));
        if c.face(i).points() != hm.face.points() || !same_model {
            // leave the batch and come back as a newcomer next frame
            let batch = &mut crowds.batches[b];
            batch.entities[i] = None;
            batch.live -= 1;
            crowds.index.remove(&e);
            let again = hm.clone();
            commands.entity(e).remove::<HeadMotion>().insert(again);
            continue;
        }
        if c.frame_index(i) == 0 && c.settings(i) == hm.noise.sanitized() {
            continue; // just registered: nothing to restart
        }
        let _ = c.set_settings(i, hm.noise);
        let _ = c.reset(i, hm.seed);
    }
    drop_empty(&mut crowds); // every entity of a batch may have moved out
}

/// Advances every batch by the whole 25-fps frames the fixed clock has accumulated.
fn step_crowds(time: Res<Time<Fixed>>, mut crowds: ResMut<HeadMotionCrowds>) {
    crowds.acc += time.delta_secs_f64();
    let mut steps = 0;
    while crowds.acc + 1e-9 >= DT {
        crowds.acc -= DT;
        steps += 1;
        if steps > MAX_STEPS {
            crowds.acc = 0.0; // drop the backlog of a long stall
            break;
        }
        for batch in &mut crowds.batches {
            batch.crowd.step();
        }
    }
}

/// Writes every entity's interpolated landmarks for this render frame.
fn write_landmarks(
    fixed: Res<Time<Fixed>>,
    crowds: Res<HeadMotionCrowds>,
    mut q: Query<&mut Landmarks>,
) {
    let alpha = crowds.alpha(fixed.overstep().as_secs_f64());
    for batch in &crowds.batches {
        for (i, e) in batch.entities.iter().enumerate() {
            let Some(e) = e else { continue };
            if let Ok(mut lm) = q.get_mut(*e) {
                lm.points = points(batch.crowd.frame_at(i, alpha));
                lm.frame = batch.crowd.frame_index(i);
                lm.alpha = alpha;
            }
        }
    }
}
