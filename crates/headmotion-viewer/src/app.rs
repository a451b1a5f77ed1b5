//! [`ViewerApp`]: the viewer's state and its egui UI, testable without a window.
//!
//! Each call of [`ViewerApp::ui`] reads the time, lets the [`FixedStep`] clock decide how many
//! 25 fps steps are due (none while paused), steps the crowd, draws the current frames with
//! `headmotion-render` into a texture and lays out the controls around it.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::Arc;

use headmotion::{Face, KvStorage, Model, NoiseSettings};
use headmotion_files::assets::{self, FaceEntry, FaceSource, ModelEntry};
use headmotion_files::draw::model_window;
use headmotion_files::faces::{self, Points};
use headmotion_render::{draw_face, new_canvas, tiny_skia, Coords, Style, Viewport};

use crate::clock::{FixedStep, FPS};
use crate::plot::{face_size, SpeedHistory};
use crate::sim::{Sim, MAX_CHARACTERS};

/// Most characters recorded into an exported GIF (the first ones of the crowd).
pub const MAX_GIF_CHARACTERS: usize = 16;
/// Longest GIF export, seconds.
pub const MAX_GIF_SECONDS: f32 = 60.0;
/// Most wall time spent stepping the animation in one UI frame, seconds.
const STEP_BUDGET_SECS: f64 = 0.035;
/// Largest side of the animation canvas, pixels.
const MAX_CANVAS: f32 = 1024.0;

/// A GIF being recorded from the live animation.
struct Recording {
    path: PathBuf,
    target: usize,
    streams: Vec<Vec<Points>>,
}

/// Where the GIF export stands.
enum ExportState {
    Idle,
    Recording(Recording),
    Writing(mpsc::Receiver<Result<String, String>>),
}

/// The viewer: model and face pickers, noise sliders, playback, crowd mode, partner, GIF export
/// and the head-speed plot. See the crate doc for the controls.
pub struct ViewerApp {
    root: Option<PathBuf>,
    models: Vec<ModelEntry>,
    model_note: Option<String>,
    model_idx: usize,
    loaded: HashMap<PathBuf, Arc<Model>>,
    model: Option<Arc<Model>>,
    faces: Vec<FaceEntry>,
    face_idx: usize,
    face: Option<Face>,
    face_points: Points,
    face_path: String,
    model_path: String,
    seed: u64,
    seed_source: u64,
    settings: NoiseSettings,
    characters: usize,
    /// KV cache of a Transformer's crowd (`Model::with_kv_storage`; RNNs have none).
    kv: KvStorage,
    sim: Option<Sim>,
    playing: bool,
    speed: f32,
    clock: FixedStep,
    show_partner: bool,
    /// Interpolate between the last two frames at the display rate (on displays above 25 Hz).
    smooth: bool,
    /// Drawing style, one of `Style::NAMES`.
    style: &'static str,
    /// The fraction the canvas was last drawn at (1 = the current frame).
    drawn_alpha: f32,
    history: SpeedHistory,
    prev: Option<Points>,
    gif_seconds: f32,
    gif_path: String,
    export: ExportState,
    export_status: Option<String>,
    error: Option<String>,
    texture: Option<egui::TextureHandle>,
    dirty: bool,
    canvas_px: [u32; 2],
    render_secs: f64,
}

impl ViewerApp {
    /// A viewer on the project found by [`assets::find_root`].
    pub fn discover() -> Self {
        Self::new(assets::find_root())
    }

    /// A viewer on the models and faces of the project at `root` (none when `None`). Opens on
    /// the default model and the first face and plays immediately. Problems (no model, a bad
    /// file) are shown in the window, never a panic.
    pub fn new(root: Option<PathBuf>) -> Self {
        let mut app = ViewerApp {
            root: root.clone(),
            models: Vec::new(),
            model_note: None,
            model_idx: 0,
            loaded: HashMap::new(),
            model: None,
            faces: assets::list_faces(root.as_deref()),
            face_idx: 0,
            face: None,
            face_points: faces::MEAN_FACE,
            face_path: String::new(),
            model_path: String::new(),
            seed: 0,
            seed_source: 0x5eed,
            settings: NoiseSettings::default(),
            characters: 1,
            kv: KvStorage::F32,
            sim: None,
            playing: true,
            speed: 1.0,
            clock: FixedStep::default(),
            show_partner: false,
            smooth: true,
            style: "portrait",
            drawn_alpha: 1.0,
            history: SpeedHistory::new(250),
            prev: None,
            gif_seconds: 4.0,
            gif_path: "headmotion.gif".into(),
            export: ExportState::Idle,
            export_status: None,
            error: None,
            texture: None,
            dirty: true,
            canvas_px: [0, 0],
            render_secs: 0.0,
        };
        let mut startup_error = match root.as_deref().map(assets::list_models) {
            Some(Ok(catalog)) => {
                app.models = catalog.models;
                app.model_note = catalog.note;
                None
            }
            Some(Err(e)) => Some(e.to_string()),
            None => Some(headmotion_files::Error::NoAssets.to_string()),
        };
        // the first face that loads (the built-in mean face always does)
        for i in 0..app.faces.len() {
            if app.select_face(i) {
                break;
            }
            startup_error = startup_error.or(app.error.take());
        }
        // the first model that loads
        for i in 0..app.models.len() {
            if app.select_model(i) {
                break;
            }
            startup_error = startup_error.or(app.error.take());
        }
        if app.model.is_some() && app.face.is_some() {
            // what failed on the way is still worth knowing
            app.error = app.error.take().or(startup_error);
        } else {
            app.error = startup_error.or(app.error.take());
        }
        app
    }

    // ----- state queries (used by the UI tests) -----

    /// Frames generated since the last restart.
    pub fn frame_index(&self) -> u64 {
        self.sim.as_ref().map_or(0, Sim::frame_index)
    }

    /// Steps on which the semantic state's bound engaged for the shown character (character 0) since
    /// the animation (re)started; `None` for landmark models or without an animation.
    pub fn bound_engaged(&self) -> Option<u64> {
        self.sim
            .as_ref()
            .filter(|s| s.is_semantic())
            .map(|s| s.bound_engaged(0))
    }

    /// Whether the animation is playing.
    pub fn is_playing(&self) -> bool {
        self.playing
    }

    /// The noise settings of the sliders.
    pub fn settings(&self) -> NoiseSettings {
        self.settings
    }

    /// The noise settings the running animation was built with (`None` without a model).
    pub fn live_settings(&self) -> Option<NoiseSettings> {
        self.sim.as_ref().map(Sim::settings)
    }

    /// Seed of the running animation's first character.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Names of the models in the picker.
    pub fn model_names(&self) -> Vec<String> {
        self.models.iter().map(|m| m.name.clone()).collect()
    }

    /// Name of the selected model (`None` when no model loaded).
    pub fn model_name(&self) -> Option<&str> {
        self.model.as_ref()?;
        self.models.get(self.model_idx).map(|m| m.name.as_str())
    }

    /// The loaded model.
    pub fn model(&self) -> Option<&Arc<Model>> {
        self.model.as_ref()
    }

    /// Whether the loaded model reads a latent input (SPEC 9.7; the viewer then shows its amplitude).
    pub fn model_has_latent(&self) -> bool {
        self.model
            .as_ref()
            .is_some_and(|m| m.config().latent().channels > 0)
    }

    /// Whether the loaded model has a slow sway layer (SPEC 9.8; the viewer then enables its slider).
    pub fn model_has_slow(&self) -> bool {
        self.model
            .as_ref()
            .is_some_and(|m| m.slow_layer().is_some())
    }

    /// Whether the loaded model has an activity envelope (SPEC 9.9; the viewer then enables its slider).
    pub fn model_has_activity(&self) -> bool {
        self.model
            .as_ref()
            .is_some_and(|m| m.info().activity.is_on())
    }

    /// The loaded model's own mode origin (SPEC 9.5, its config key `mode_origin`; 0 without one) for a
    /// semantic model, `None` for a landmark model or none loaded (the viewer then disables its slider).
    pub fn model_mode_origin(&self) -> Option<f32> {
        self.model
            .as_ref()
            .filter(|m| m.state().is_semantic())
            .map(|m| m.info().mode_origin)
    }

    /// The "Activity" slider (SPEC 9.9) on `s.activity` (0..4): the amplitude of the model's activity
    /// envelope. Disabled, and says so, for a model without one. True when it changed `s`.
    fn activity_slider(&self, ui: &mut egui::Ui, s: &mut NoiseSettings) -> bool {
        let has = self.model_has_activity();
        let (label, tip) = if has {
            (
                "Activity",
                "How much characters differ in liveliness and move in bursts: 0 = every character \
                 moves evenly, 1 = as shipped, above 1 the differences and bursts grow.",
            )
        } else {
            (
                "Activity (model has none)",
                "How much characters differ in liveliness and move in bursts (0 = every character \
                 moves evenly, 1 = as shipped): this model has no activity envelope, so the slider \
                 does nothing.",
            )
        };
        ui.add_enabled(
            has,
            egui::Slider::new(&mut s.activity, 0.0..=4.0).text(label),
        )
        .on_hover_text(tip)
        .on_disabled_hover_text(tip)
        .changed()
    }

    /// The "Mode origin" slider (SPEC 9.5) on `s`: it shows the override, or the model's own while there
    /// is none, and moving it sets the override. Disabled, and says so, for a landmark model. True when
    /// it changed `s`.
    fn mode_origin_slider(&self, ui: &mut egui::Ui, s: &mut NoiseSettings) -> bool {
        let own = self.model_mode_origin();
        let (label, tip) = if own.is_some() {
            (
                "Mode origin",
                "Share of the face's own expression the model measures from: higher keeps unusual \
                 faces themselves (0 = from the mean face). Starts at the model's own value, the one \
                 it was trained with; takes effect when a character restarts.",
            )
        } else {
            (
                "Mode origin (landmark model)",
                "Share of the face's own expression a semantic model measures from: a landmark model \
                 has no expression modes, so the slider does nothing.",
            )
        };
        let mut m = s.mode_origin.or(own).unwrap_or(0.0);
        let changed = ui
            .add_enabled(
                own.is_some(),
                egui::Slider::new(&mut m, 0.0..=1.0).text(label),
            )
            .on_hover_text(tip)
            .on_disabled_hover_text(tip)
            .changed();
        if changed {
            s.mode_origin = Some(m);
        }
        changed
    }

    /// Names of the faces in the picker.
    pub fn face_names(&self) -> Vec<String> {
        self.faces.iter().map(|f| f.name.clone()).collect()
    }

    /// Name of the selected face.
    pub fn face_name(&self) -> &str {
        self.faces
            .get(self.face_idx)
            .map_or("", |f| f.name.as_str())
    }

    /// Characters of the running animation.
    pub fn characters(&self) -> usize {
        self.sim.as_ref().map_or(self.characters, Sim::characters)
    }

    /// The error shown in the window, if any.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// The GIF export's last message, if any.
    pub fn export_status(&self) -> Option<&str> {
        self.export_status.as_deref()
    }

    /// The current frame of character `i` (`None` without a model or out of range).
    pub fn frame(&self, i: usize) -> Option<&Points> {
        let sim = self.sim.as_ref()?;
        (i < sim.characters()).then(|| sim.frame(i))
    }

    /// The head-speed history of character 0.
    pub fn speed_history(&self) -> &SpeedHistory {
        &self.history
    }

    /// Smoothed wall time of one step of the whole crowd, seconds (`None` before the first step).
    pub fn step_secs(&self) -> Option<f64> {
        self.sim.as_ref().and_then(Sim::step_secs)
    }

    /// Wall time of the last drawing of the animation canvas, seconds.
    pub fn draw_secs(&self) -> f64 {
        self.render_secs
    }

    /// Size in pixels of the last drawn animation canvas.
    pub fn canvas_size(&self) -> [u32; 2] {
        self.canvas_px
    }

    // ----- actions (the UI calls these; tests may too) -----

    /// Play or pause.
    pub fn set_playing(&mut self, playing: bool) {
        if playing != self.playing {
            self.playing = playing;
            self.clock.pause();
        }
    }

    /// Advance exactly one frame (used by the "Step" button; pauses first).
    pub fn single_step(&mut self) {
        self.set_playing(false);
        self.step_sim(1);
    }

    /// Restart the animation from the reference face with the current seed and settings.
    pub fn restart(&mut self) {
        self.rebuild();
    }

    /// The KV cache storage a Transformer's crowd runs with.
    pub fn kv_storage(&self) -> KvStorage {
        self.kv
    }

    /// Run Transformer crowds with their KV cache held as `kv` (restarts the animation when it changes;
    /// RNNs have no cache and animate the same).
    pub fn set_kv_storage(&mut self, kv: KvStorage) {
        if kv != self.kv {
            self.kv = kv;
            self.rebuild();
        }
    }

    /// Whether the model in use is a Transformer (the KV-cache picker applies).
    pub fn model_is_transformer(&self) -> bool {
        self.model
            .as_ref()
            .is_some_and(|m| m.info().kind == headmotion::ModelKind::Transformer)
    }

    /// Pick model `i` of the picker; on failure the previous model stays and the error is shown.
    /// Returns whether the model is now in use.
    pub fn select_model(&mut self, i: usize) -> bool {
        let Some(entry) = self.models.get(i).cloned() else {
            return false;
        };
        match self.load_model(&entry.path) {
            Ok(m) => {
                self.model = Some(m);
                self.model_idx = i;
                self.error = None;
                self.rebuild();
                true
            }
            Err(e) => {
                self.error = Some(e);
                false
            }
        }
    }

    /// Load a model file from a path typed by the user, add it to the picker and use it.
    pub fn load_model_file(&mut self, path: &str) -> bool {
        let path = PathBuf::from(path.trim());
        match self.load_model(&path) {
            Ok(_) => {
                let name = path.file_stem().map_or_else(
                    || path.display().to_string(),
                    |s| s.to_string_lossy().into(),
                );
                let i = match self.models.iter().position(|m| m.path == path) {
                    Some(i) => i,
                    None => {
                        self.models.push(ModelEntry { name, path });
                        self.models.len() - 1
                    }
                };
                self.select_model(i)
            }
            Err(e) => {
                self.error = Some(e);
                false
            }
        }
    }

    fn load_model(&mut self, path: &Path) -> Result<Arc<Model>, String> {
        if let Some(m) = self.loaded.get(path) {
            return Ok(m.clone());
        }
        let m = Arc::new(
            Model::load(path).map_err(|e| format!("cannot load model {}: {e}", path.display()))?,
        );
        self.loaded.insert(path.to_path_buf(), m.clone());
        Ok(m)
    }

    /// Pick face `i` of the picker; on failure the previous face stays and the error is shown.
    pub fn select_face(&mut self, i: usize) -> bool {
        let Some(entry) = self.faces.get(i).cloned() else {
            return false;
        };
        let loaded = entry.load().map_err(|e| e.to_string()).and_then(|pts| {
            Face::from_points(&pts)
                .map(|f| (pts, f))
                .map_err(|e| format!("{}: {e}", entry.name))
        });
        match loaded {
            Ok((pts, face)) => {
                self.face_points = pts;
                self.face = Some(face);
                self.face_idx = i;
                self.error = None;
                self.rebuild();
                true
            }
            Err(e) => {
                self.error = Some(e);
                false
            }
        }
    }

    /// Load a face from a path typed by the user (json, npy or landmark npz), add it to the
    /// picker and use it. A bad file shows an error and keeps the current face.
    pub fn load_face_file(&mut self, path: &str) -> bool {
        let path = PathBuf::from(path.trim());
        if path.as_os_str().is_empty() {
            self.error = Some("type the path of a face file (.json, .npy or .npz) first".into());
            return false;
        }
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |s| s.to_string_lossy().into(),
        );
        if let Some(i) = self
            .faces
            .iter()
            .position(|f| f.source == FaceSource::File(path.clone()))
        {
            return self.select_face(i);
        }
        self.faces.push(FaceEntry {
            name,
            source: FaceSource::File(path),
        });
        let i = self.faces.len() - 1;
        if self.select_face(i) {
            true
        } else {
            self.faces.pop();
            false
        }
    }

    /// Use another seed and restart.
    pub fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
        self.rebuild();
    }

    /// Draw a fresh seed (different from the current one) and restart.
    pub fn new_seed(&mut self) {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        self.seed_source = self.seed_source.wrapping_add(nanos | 1);
        let mut s = splitmix(self.seed_source) % 1_000_000;
        if s == self.seed {
            s = (s + 1) % 1_000_000;
        }
        self.set_seed(s);
    }

    /// Set the augmentation noise (sanitised into its ranges) and restart with it.
    pub fn set_settings(&mut self, settings: NoiseSettings) {
        self.settings = settings.sanitized();
        self.rebuild();
    }

    /// Set the number of characters (1 to 256) and restart.
    pub fn set_characters(&mut self, n: usize) {
        self.characters = n.clamp(1, MAX_CHARACTERS);
        self.rebuild();
    }

    /// Show or hide each character's partner.
    pub fn set_show_partner(&mut self, show: bool) {
        self.show_partner = show;
        self.dirty = true;
    }

    /// Pick the drawing style by name (`lines`, `filled`, `portrait`, `debug`); unknown names are
    /// ignored and return false.
    pub fn set_style(&mut self, name: &str) -> bool {
        match Style::NAMES.iter().find(|n| **n == name) {
            Some(n) => {
                self.style = n;
                self.dirty = true;
                true
            }
            None => false,
        }
    }

    /// The drawing style's name.
    pub fn style_name(&self) -> &'static str {
        self.style
    }

    /// Interpolate frames to the display rate (see [`ViewerApp::render_alpha`]) or show whole
    /// 25-fps frames.
    pub fn set_smooth(&mut self, smooth: bool) {
        self.smooth = smooth;
        self.dirty = true;
    }

    /// Whether frames are interpolated to the display rate.
    pub fn smooth(&self) -> bool {
        self.smooth
    }

    /// The fraction between the previous and the current frame the canvas shows: the clock's
    /// [`FixedStep::alpha`] while playing smoothly, 1 (the current frame) when paused, when smoothing
    /// is off, or when the display repaints at 25 Hz or slower (`repaint_dt` seconds between repaints),
    /// where interpolation would only add a frame of delay.
    pub fn render_alpha(&self, repaint_dt: f32) -> f32 {
        let fast = repaint_dt.is_finite() && repaint_dt > 0.0 && (repaint_dt as f64) < 0.9 / FPS;
        if self.playing && self.smooth && fast {
            self.clock.alpha()
        } else {
            1.0
        }
    }

    /// Set the playback speed (0.1 to 4).
    pub fn set_speed(&mut self, speed: f32) {
        self.speed = if speed.is_finite() {
            speed.clamp(0.1, 4.0)
        } else {
            1.0
        };
    }

    /// Start recording the next `seconds` of the animation into a GIF at `path` (`.gif` added
    /// when missing). The file is written in the background once the frames are in.
    pub fn start_export(&mut self, seconds: f32, path: &str) {
        if matches!(self.export, ExportState::Writing(_)) {
            self.export_status = Some("a GIF is still being written; wait for it".into());
            return;
        }
        if self.sim.is_none() {
            self.error = Some("no animation to export: load a model first".into());
            return;
        }
        let path = path.trim();
        if path.is_empty() {
            self.error = Some("type a file name for the GIF first".into());
            return;
        }
        let mut path = PathBuf::from(path);
        if !path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("gif"))
        {
            path.as_mut_os_string().push(".gif");
        }
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            if !dir.is_dir() {
                self.error = Some(format!(
                    "cannot write {}: folder {} does not exist",
                    path.display(),
                    dir.display()
                ));
                return;
            }
        }
        let seconds = if seconds.is_finite() {
            seconds.clamp(0.04, MAX_GIF_SECONDS)
        } else {
            4.0
        };
        let target = ((seconds as f64 * FPS).round() as usize).max(1);
        let k = self.characters().min(MAX_GIF_CHARACTERS);
        self.export = ExportState::Recording(Recording {
            path,
            target,
            streams: vec![Vec::with_capacity(target); k],
        });
        self.export_status = Some(format!("recording 0/{target} frames"));
    }

    fn rebuild(&mut self) {
        self.sim = None;
        self.history.clear();
        self.prev = None;
        self.dirty = true;
        self.clock.pause();
        if let ExportState::Recording(_) = self.export {
            self.export = ExportState::Idle;
            self.export_status = Some("GIF recording cancelled by the restart".into());
        }
        let (Some(model), Some(face)) = (self.model.clone(), self.face.clone()) else {
            return;
        };
        let face = face.with_face_size(model.info().face_size);
        let model = if self.kv == KvStorage::F32 {
            model
        } else {
            Arc::new(model.with_kv_storage(self.kv))
        };
        match Sim::new(model, &face, self.seed, self.settings, self.characters) {
            Ok(sim) => {
                self.prev = Some(*sim.frame(0));
                self.sim = Some(sim);
            }
            Err(e) => self.error = Some(format!("cannot start the animation: {e}")),
        }
    }

    fn step_sim(&mut self, steps: usize) {
        let Some(sim) = self.sim.as_mut() else { return };
        let size = face_size(&self.face_points);
        for _ in 0..steps {
            sim.step();
            let cur = *sim.frame(0);
            if let Some(prev) = &self.prev {
                self.history.push_frames(prev, &cur, size);
            }
            self.prev = Some(cur);
            if let ExportState::Recording(rec) = &mut self.export {
                for (i, s) in rec.streams.iter_mut().enumerate() {
                    s.push(*sim.frame(i));
                }
            }
            self.dirty = true;
        }
        let done =
            matches!(&self.export, ExportState::Recording(r) if r.streams[0].len() >= r.target);
        if let ExportState::Recording(rec) = &self.export {
            if !done {
                self.export_status = Some(format!(
                    "recording {}/{} frames",
                    rec.streams[0].len(),
                    rec.target
                ));
            }
        }
        if done {
            if let ExportState::Recording(rec) =
                std::mem::replace(&mut self.export, ExportState::Idle)
            {
                let (tx, rx) = mpsc::channel();
                self.export_status = Some(format!("writing {} ...", rec.path.display()));
                std::thread::spawn(move || {
                    let result = headmotion_files::export::write_streams(&rec.path, &rec.streams)
                        .map(|()| {
                            let shown =
                                std::fs::canonicalize(&rec.path).unwrap_or(rec.path.clone());
                            format!(
                                "exported {} ({} frames, {} character(s))",
                                shown.display(),
                                rec.target,
                                rec.streams.len()
                            )
                        })
                        .map_err(|e| e.to_string());
                    let _ = tx.send(result);
                });
                self.export = ExportState::Writing(rx);
            }
        }
    }

    /// Block until a GIF being written is done (tests and shutdown). Returns the final message.
    pub fn wait_for_export(&mut self) -> Option<String> {
        if let ExportState::Writing(rx) = &self.export {
            let msg = match rx.recv() {
                Ok(Ok(m)) => m,
                Ok(Err(e)) => {
                    self.error = Some(e.clone());
                    e
                }
                Err(_) => "the GIF writer stopped unexpectedly".into(),
            };
            self.export = ExportState::Idle;
            self.export_status = Some(msg);
        }
        self.export_status.clone()
    }

    fn poll_export(&mut self) {
        if let ExportState::Writing(rx) = &self.export {
            match rx.try_recv() {
                Ok(Ok(m)) => {
                    self.export_status = Some(m);
                    self.export = ExportState::Idle;
                }
                Ok(Err(e)) => {
                    self.export_status = Some("GIF export failed".into());
                    self.error = Some(e);
                    self.export = ExportState::Idle;
                }
                Err(mpsc::TryRecvError::Empty) => {}
                Err(mpsc::TryRecvError::Disconnected) => {
                    self.export_status = Some("the GIF writer stopped unexpectedly".into());
                    self.export = ExportState::Idle;
                }
            }
        }
    }

    // ----- the frame -----

    /// Run one UI frame: advance the clock, step, draw, lay out the controls.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        let now = ui.input(|i| i.time);
        if self.playing {
            let steps = self.clock.advance(now, self.speed as f64);
            // keep the window responsive when a big crowd cannot keep up: stop stepping once a
            // frame's budget is spent and let the animation run slower than real time
            let t0 = std::time::Instant::now();
            for _ in 0..steps {
                self.step_sim(1);
                if t0.elapsed().as_secs_f64() > STEP_BUDGET_SECS {
                    self.clock.drop_backlog();
                    break;
                }
            }
        }
        self.poll_export();
        let alpha = self.render_alpha(ui.input(|i| i.stable_dt));
        if alpha != self.drawn_alpha {
            self.drawn_alpha = alpha;
            self.dirty = true;
        }

        egui::Panel::left("controls")
            .default_size(300.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.controls(ui));
            });
        egui::CentralPanel::default_margins().show(ui, |ui| self.canvas(ui));

        if self.playing && self.sim.is_some() {
            let mut wait = self.clock.until_next(self.speed as f64);
            if self.smooth {
                // about every display frame (vsync caps it): each repaint draws its own fraction
                wait = wait.min(1.0 / 240.0);
            }
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_secs_f64(wait.max(0.002)));
        }
        if matches!(self.export, ExportState::Writing(_)) {
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(50));
        }
    }

    fn controls(&mut self, ui: &mut egui::Ui) {
        ui.heading("headmotion");
        if let Some(err) = self.error.clone() {
            ui.horizontal_wrapped(|ui| {
                ui.colored_label(ui.visuals().error_fg_color, format!("error: {err}"));
                if ui.small_button("Dismiss").clicked() {
                    self.error = None;
                }
            });
        }
        if let Some(root) = &self.root {
            ui.small(format!("assets: {}", root.display()));
        }
        if let Some(note) = &self.model_note {
            ui.colored_label(ui.visuals().warn_fg_color, note);
        }
        ui.separator();

        // model picker
        let current = self
            .models
            .get(self.model_idx)
            .map_or("(none)".to_string(), |m| m.name.clone());
        let mut pick = None;
        egui::ComboBox::from_label("Model")
            .selected_text(current)
            .show_ui(ui, |ui| {
                for (i, m) in self.models.iter().enumerate() {
                    if ui.selectable_label(i == self.model_idx, &m.name).clicked() {
                        pick = Some(i);
                    }
                }
            });
        if let Some(i) = pick {
            if i != self.model_idx || self.model.is_none() {
                self.select_model(i);
            }
        }
        if let Some(m) = &self.model {
            let info = m.info();
            let state = match info.state() {
                headmotion::StateKind::Landmarks => "landmark state".to_string(),
                headmotion::StateKind::Semantic { modes } => format!("semantic state, K = {modes}"),
            };
            ui.small(format!(
                "{} / {} / {state} ({} MACs per row-step)",
                info.kind.as_str(),
                info.variant.as_str(),
                m.macs_per_row_step()
            ));
        }
        ui.horizontal(|ui| {
            let label = ui.label("Model file");
            ui.add(
                egui::TextEdit::singleline(&mut self.model_path)
                    .desired_width(120.0)
                    .hint_text("path.safetensors"),
            )
            .labelled_by(label.id);
            if ui.button("Load model").clicked() {
                let p = self.model_path.clone();
                self.load_model_file(&p);
            }
        });

        // face picker
        ui.separator();
        let mut pick = None;
        egui::ComboBox::from_label("Reference face")
            .selected_text(self.face_name().to_string())
            .show_ui(ui, |ui| {
                for (i, f) in self.faces.iter().enumerate() {
                    if ui.selectable_label(i == self.face_idx, &f.name).clicked() {
                        pick = Some(i);
                    }
                }
            });
        if let Some(i) = pick {
            if i != self.face_idx {
                self.select_face(i);
            }
        }
        ui.horizontal(|ui| {
            let label = ui.label("Face file");
            ui.add(
                egui::TextEdit::singleline(&mut self.face_path)
                    .desired_width(120.0)
                    .hint_text(".json / .npy / .npz"),
            )
            .labelled_by(label.id);
            if ui.button("Load face").clicked() {
                let p = self.face_path.clone();
                self.load_face_file(&p);
            }
        });

        // seed
        ui.horizontal(|ui| {
            let label = ui.label("Seed");
            let mut seed = self.seed;
            if ui
                .add(egui::DragValue::new(&mut seed).range(0..=u32::MAX as u64))
                .labelled_by(label.id)
                .changed()
            {
                self.set_seed(seed);
            }
            if ui.button("New seed").clicked() {
                self.new_seed();
            }
        });

        // augmentation noise
        ui.separator();
        ui.label("Augmentation noise (restarts the animation)");
        let mut s = self.settings;
        let mut changed = false;
        changed |= ui
            .add(egui::Slider::new(&mut s.flip_prob, 0.0..=1.0).text("Partner flip probability"))
            .on_hover_text(
                "Each character is generated together with a partner: an augmented copy of its face \
                 whose motion is mixed into the character's own (SUHMo's pair mixing). This is the \
                 chance that the partner is the mirror image of the face; a different draw gives a \
                 different stream of motion, not a mirrored face on screen.",
            )
            .changed();
        changed |= ui
            .add(egui::Slider::new(&mut s.rescale_min, 0.1..=1.0).text("Rescale minimum"))
            .on_hover_text(
                "The partner is scaled by a random factor between this value and 1: lower values \
                 make partners more unlike the face, and the character's motion more varied between \
                 seeds (1 = the partner keeps the face's size).",
            )
            .changed();
        changed |= ui
            .add(egui::Slider::new(&mut s.translate, 0.0..=1.0).text("Translation range"))
            .on_hover_text(
                "How much of the free room around the face the partner may be moved into (0 = the \
                 partner sits where the face is). Moves the partner only; the character's face starts \
                 where you placed it.",
            )
            .changed();
        changed |= ui
            .add(
                egui::Slider::new(&mut s.init_vel, 0.0..=0.05)
                    .text("Initial velocity")
                    .max_decimals(4),
            )
            .on_hover_text(
                "The largest random speed (face widths per frame) the face and its partner start with: \
                 0 starts from rest, larger values start with a nudge in a random direction.",
            )
            .changed();
        if self.model_has_latent() {
            changed |= ui
                .add(egui::Slider::new(&mut s.latent, 0.0..=4.0).text("Latent amplitude"))
                .on_hover_text(
                    "Scale of the random latent the model reads every step (its source of variety \
                     over time): 1 is what it was trained with, 0 a deterministic stream, above 1 \
                     livelier and less natural motion.",
                )
                .changed();
        }
        // the slow sway layer (SPEC 9.8): disabled, and says so, for a model without one
        let has_slow = self.model_has_slow();
        let (slow_label, slow_tip) = if has_slow {
            (
                "Slow sway",
                "Amplitude of the model's slow sway layer: a slow random drift of the head pose and \
                 expression (periods of 2-10 s, the sway real heads have) added before the bound. \
                 1 is as the model was made, 0 turns it off, above 1 sways more.",
            )
        } else {
            (
                "Slow sway (model has none)",
                "Amplitude of a slow sway layer (a slow random drift of the head at periods of \
                 2-10 s): this model has none, so the slider does nothing. Models exported with a \
                 slow layer (`python -m training.slow attach`) enable it.",
            )
        };
        changed |= ui
            .add_enabled(
                has_slow,
                egui::Slider::new(&mut s.slow, 0.0..=4.0).text(slow_label),
            )
            .on_hover_text(slow_tip)
            .on_disabled_hover_text(slow_tip)
            .changed();
        changed |= self.activity_slider(ui, &mut s);
        changed |= self.mode_origin_slider(ui, &mut s);
        if ui.button("Default noise").clicked() {
            s = NoiseSettings::default();
            changed = true;
        }
        if changed {
            self.set_settings(s);
        }

        // playback
        ui.separator();
        ui.horizontal(|ui| {
            if self.playing {
                if ui.button("Pause").clicked() {
                    self.set_playing(false);
                }
            } else if ui.button("Play").clicked() {
                self.set_playing(true);
            }
            if ui.button("Step").clicked() {
                self.single_step();
            }
            if ui.button("Restart").clicked() {
                self.restart();
            }
        });
        let mut speed = self.speed;
        if ui
            .add(
                egui::Slider::new(&mut speed, 0.1..=4.0)
                    .text("Playback speed")
                    .logarithmic(true),
            )
            .on_hover_text(
                "Plays the 25 fps animation faster or slower; the motion itself does not change.",
            )
            .changed()
        {
            self.set_speed(speed);
        }
        ui.label(format!(
            "frame {} ({:.1} s)",
            self.frame_index(),
            self.frame_index() as f64 / FPS
        ));
        if let Some(n) = self.bound_engaged() {
            ui.small(format!(
                "bound engaged: {n} of {} frames",
                self.frame_index()
            ))
            .on_hover_text(
                "steps on which the semantic state of character 0 reached its bound \
                     (docs/SPEC.md 9.4); a healthy model stays at 0",
            );
        }

        // crowd
        ui.separator();
        let mut n = self.characters;
        if ui
            .add(
                egui::Slider::new(&mut n, 1..=MAX_CHARACTERS)
                    .text("Characters")
                    .logarithmic(true),
            )
            .on_hover_text(
                "How many characters are animated together (one batched crowd step); the step time \
                 below shows what that costs on this CPU.",
            )
            .changed()
        {
            self.set_characters(n);
        }
        if let Some(sim) = &self.sim {
            match sim.step_secs() {
                Some(secs) => ui.label(format!(
                    "step time: {:.3} ms per frame ({:.1} us per character, {} thread{}, {} kernels, budget 40 ms)",
                    secs * 1e3,
                    secs * 1e6 / sim.characters() as f64,
                    sim.threads(),
                    if sim.threads() == 1 { "" } else { "s" },
                    headmotion::KernelPath::Auto.resolve()
                )),
                None => ui.label("step time: (not stepped yet)"),
            };
            ui.small(format!("draw time: {:.2} ms", self.render_secs * 1e3));
        }
        if self.model_is_transformer() {
            let mut kv = self.kv;
            egui::ComboBox::from_label("KV cache")
                .selected_text(kv.as_str())
                .show_ui(ui, |ui| {
                    for k in KvStorage::ALL {
                        ui.selectable_value(&mut kv, k, k.as_str());
                    }
                })
                .response
                .on_hover_text(
                    "how the Transformer holds its attention cache: f32 (as trained, PyTorch parity), \
                     f16 or i8 (smaller and faster for big crowds; frames move by the rounding, \
                     reports/bench/kv_storage.md); restarts the animation",
                );
            self.set_kv_storage(kv);
        }
        let mut show = self.show_partner;
        if ui.checkbox(&mut show, "Show partner").changed() {
            self.set_show_partner(show);
        }
        let mut style = self.style;
        egui::ComboBox::from_label("Style")
            .selected_text(style)
            .show_ui(ui, |ui| {
                for n in Style::NAMES {
                    ui.selectable_value(&mut style, n, n);
                }
            });
        if style != self.style {
            self.set_style(style);
        }
        let mut smooth = self.smooth;
        if ui
            .checkbox(&mut smooth, "Smooth (interpolate to the display rate)")
            .on_hover_text(
                "The model makes 25 frames a second; on a faster display each repaint draws the \
                 face between the last two frames (Crowd::frame_at)",
            )
            .changed()
        {
            self.set_smooth(smooth);
        }

        // GIF export
        ui.separator();
        ui.horizontal(|ui| {
            let label = ui.label("GIF seconds");
            ui.add(
                egui::DragValue::new(&mut self.gif_seconds)
                    .range(0.04..=MAX_GIF_SECONDS)
                    .speed(0.1),
            )
            .labelled_by(label.id);
        });
        ui.horizontal(|ui| {
            let label = ui.label("GIF path");
            ui.add(egui::TextEdit::singleline(&mut self.gif_path).desired_width(150.0))
                .labelled_by(label.id);
        });
        let busy = !matches!(self.export, ExportState::Idle);
        if ui
            .add_enabled(!busy, egui::Button::new("Export GIF"))
            .clicked()
        {
            let (secs, path) = (self.gif_seconds, self.gif_path.clone());
            self.start_export(secs, &path);
        }
        if let Some(status) = &self.export_status {
            let hint = if matches!(self.export, ExportState::Recording(_)) && !self.playing {
                " (press Play)"
            } else {
                ""
            };
            ui.small(format!("{status}{hint}"));
        }

        // head speed plot
        ui.separator();
        ui.label("Head speed (face sizes per second, last 10 s)");
        let w = ui.available_width().clamp(120.0, 280.0);
        self.history.show(ui, egui::vec2(w, 60.0), 0.2);
    }

    fn canvas(&mut self, ui: &mut egui::Ui) {
        let Some(sim) = &self.sim else {
            ui.centered_and_justified(|ui| {
                ui.label("no animation: pick a model and a face (see the error on the left)")
            });
            return;
        };
        let n = sim.characters();
        let pair_cols = (n as f64).sqrt().ceil().max(1.0) as usize;
        let rows = n.div_ceil(pair_cols);
        let cols = if self.show_partner {
            2 * pair_cols
        } else {
            pair_cols
        };
        let avail = ui.available_size() - egui::vec2(0.0, 20.0);
        let cell = (avail.x / cols as f32)
            .min(avail.y / rows as f32)
            .min(MAX_CANVAS / cols.max(rows) as f32)
            .max(8.0)
            .floor() as u32;
        let px = [cell * cols as u32, cell * rows as u32];
        if px != self.canvas_px {
            self.canvas_px = px;
            self.dirty = true;
        }
        if self.dirty || self.texture.is_none() {
            let t0 = std::time::Instant::now();
            let face_size = self.model.as_ref().map_or(0.45, |m| m.info().face_size);
            let coords = model_window(&self.face_points, face_size);
            let alpha = self.drawn_alpha;
            let base = Style::named(self.style).unwrap_or_default();
            match draw_crowd(
                sim,
                px,
                cols,
                pair_cols,
                self.show_partner,
                coords,
                alpha,
                base,
            ) {
                Ok(image) => match &mut self.texture {
                    Some(t) => t.set(image, egui::TextureOptions::LINEAR),
                    None => {
                        self.texture = Some(ui.ctx().load_texture(
                            "animation",
                            image,
                            egui::TextureOptions::LINEAR,
                        ))
                    }
                },
                Err(e) => self.error = Some(format!("cannot draw the frame: {e}")),
            }
            self.render_secs = t0.elapsed().as_secs_f64();
            self.dirty = false;
        }
        ui.label(format!(
            "{} | {} | seed {} | {} character(s){}",
            self.model_name().unwrap_or("-"),
            self.face_name(),
            self.seed,
            n,
            if self.show_partner { " + partners" } else { "" }
        ));
        if let Some(tex) = &self.texture {
            let size = egui::vec2(px[0] as f32, px[1] as f32);
            ui.add(egui::Image::new((tex.id(), size)).alt_text("animated face landmarks"));
        }
    }
}

/// Draw every character (and its partner in the next cell when `partners`) into a canvas of
/// `px` pixels with `cols` square cells per row. Each face is drawn into its own cell pixmap
/// and copied in, so a face that wanders off (an untrained model) is clipped to its cell and
/// never paints over, or slows down, the rest of the crowd.
#[allow(clippy::too_many_arguments)] // one call site; the settings of one drawing
fn draw_crowd(
    sim: &Sim,
    px: [u32; 2],
    cols: usize,
    pair_cols: usize,
    partners: bool,
    coords: Coords,
    alpha: f32,
    base: Style,
) -> Result<egui::ColorImage, headmotion_render::Error> {
    let n = sim.characters();
    let cell = (px[0] / cols.max(1) as u32).max(1);
    let mut style = base;
    if cell < 96 {
        let thin = if cell < 48 { 0.0 } else { 1.0 };
        style = style.clone().with_line_width(style.line_width.min(thin));
    }
    let partner_style = Style {
        portrait: None, // partners stay dimmed line drawings beside the character
        jaw: dim(style.jaw),
        brows: dim(style.brows),
        nose: dim(style.nose),
        eyes: dim(style.eyes),
        lips: dim(style.lips),
        ..style.clone()
    };
    let mut canvas = new_canvas(px[0], px[1], style.background)?;
    let mut tile = new_canvas(cell, cell, style.background)?;
    let paint = tiny_skia::PixmapPaint::default();
    let mut put =
        |canvas: &mut tiny_skia::Pixmap, col: usize, row: usize, face: &Points, st: &Style| {
            tile.fill(st.background);
            draw_face(
                &mut tile.as_mut(),
                face,
                coords,
                Viewport::full(cell, cell),
                st,
            )?;
            let (x, y) = ((col as u32 * cell) as i32, (row as u32 * cell) as i32);
            canvas.draw_pixmap(
                x,
                y,
                tile.as_ref(),
                &paint,
                tiny_skia::Transform::identity(),
                None,
            );
            Ok::<(), headmotion_render::Error>(())
        };
    for i in 0..n {
        let (c, r) = (i % pair_cols, i / pair_cols);
        let c = if partners { 2 * c } else { c };
        let face = if alpha >= 1.0 {
            *sim.frame(i)
        } else {
            sim.frame_at(i, alpha)
        };
        put(&mut canvas, c, r, &face, &style)?;
        if partners {
            put(&mut canvas, c + 1, r, sim.partner(i), &partner_style)?;
        }
    }
    Ok(egui::ColorImage::from_rgba_premultiplied(
        [px[0] as usize, px[1] as usize],
        canvas.data(),
    ))
}

/// One SplitMix64 output for `x` (a well-mixed hash; not cryptographic).
fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn dim(c: tiny_skia::Color) -> tiny_skia::Color {
    tiny_skia::Color::from_rgba(c.red() * 0.6, c.green() * 0.6, c.blue() * 0.6, 1.0).unwrap_or(c)
}

/// eframe glue: the window calls [`ViewerApp::ui`] every frame.
impl eframe::App for ViewerApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        ViewerApp::ui(self, ui);
    }
}
