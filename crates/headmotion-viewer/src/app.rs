//! [`ViewerApp`]: the viewer's state and its egui UI, testable without a window.
//!
//! Each call of [`ViewerApp::ui`] reads the time, lets the [`FixedStep`] clock decide how many
//! 25 fps steps are due (none while paused), steps the crowd, draws the current frames with
//! `headmotion-render` into a texture and lays out the controls around it.
//!
//! The window is made of panels, one module of `app/` with its `ui()` each, in this order down the
//! left column: `source` (model, face, seed), `noise` (the augmentation-noise sliders), `playback`,
//! `crowd` (characters, KV cache, drawing), `export` (the GIF export, a struct with its own state)
//! and the head-speed plot ([`crate::plot`]); `canvas` fills the rest of the window.

mod canvas;
mod crowd;
mod export;
mod noise;
mod playback;
mod source;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use headmotion::landmarks::{Points, MAX_CHARACTERS};
use headmotion::latent::splitmix64;
use headmotion::{Face, KvStorage, Model, NoiseSettings};
use headmotion_files::assets::{self, FaceEntry, FaceSource, ModelEntry};
use headmotion_render::{Coords, Style};

use self::export::GifExport;
pub use self::export::{MAX_GIF_CHARACTERS, MAX_GIF_SECONDS};
use crate::clock::{FixedStep, FPS};
use crate::plot::SpeedHistory;
use crate::sim::Sim;

/// Most wall time spent stepping the animation in one UI frame, seconds.
const STEP_BUDGET_SECS: f64 = 0.035;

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
    /// The model's unit square in the reference face's coordinates: what the canvas shows.
    view: Coords,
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
    export: GifExport,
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
            view: Coords::Normalised,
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
            export: GifExport::new(),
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
        self.export.status()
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
        let loaded = entry
            .load()
            .map_err(|e| e.to_string())
            .and_then(|pts| Face::from_points(&pts).map_err(|e| format!("{}: {e}", entry.name)));
        match loaded {
            Ok(face) => {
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
        let mut s = splitmix64(self.seed_source) % 1_000_000;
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
        let characters = self.sim.as_ref().map(Sim::characters);
        if let Err(e) = self.export.start(seconds, path, characters) {
            self.error = Some(e);
        }
    }

    fn rebuild(&mut self) {
        self.sim = None;
        self.history.clear();
        self.prev = None;
        self.dirty = true;
        self.clock.pause();
        self.export.cancel();
        let (Some(model), Some(face)) = (self.model.clone(), self.face.clone()) else {
            return;
        };
        let face = face.with_face_size(model.info().face_size);
        self.view = Coords::from_square(face.model_window());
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
        let size = self.face.as_ref().map_or(0.0, Face::size);
        for _ in 0..steps {
            sim.step();
            let cur = *sim.frame(0);
            if let Some(prev) = &self.prev {
                self.history.push_frames(prev, &cur, size);
            }
            self.prev = Some(cur);
            self.export.record(|i| *sim.frame(i));
            self.dirty = true;
        }
        self.export.after_steps();
    }

    /// Block until a GIF being written is done (tests and shutdown). Returns the final message.
    pub fn wait_for_export(&mut self) -> Option<String> {
        if let Some(e) = self.export.wait() {
            self.error = Some(e);
        }
        self.export.status().map(str::to_string)
    }

    fn poll_export(&mut self) {
        if let Some(e) = self.export.poll() {
            self.error = Some(e);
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
        egui::CentralPanel::default_margins().show(ui, |ui| canvas::ui(self, ui));

        if self.playing && self.sim.is_some() {
            let mut wait = self.clock.until_next(self.speed as f64);
            if self.smooth {
                // about every display frame (vsync caps it): each repaint draws its own fraction
                wait = wait.min(1.0 / 240.0);
            }
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_secs_f64(wait.max(0.002)));
        }
        if self.export.is_writing() {
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(50));
        }
    }

    /// The left column: the title, the error and asset lines, then the panels.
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
        source::ui(self, ui);
        ui.separator();
        noise::ui(self, ui);
        ui.separator();
        playback::ui(self, ui);
        ui.separator();
        crowd::ui(self, ui);
        ui.separator();
        let characters = self.sim.as_ref().map(Sim::characters);
        if let Some(e) = self.export.ui(ui, self.playing, characters) {
            self.error = Some(e);
        }
        ui.separator();
        ui.label("Head speed (face sizes per second, last 10 s)");
        let w = ui.available_width().clamp(120.0, 280.0);
        self.history.show(ui, egui::vec2(w, 60.0), 0.2);
    }
}

/// eframe glue: the window calls [`ViewerApp::ui`] every frame.
impl eframe::App for ViewerApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        ViewerApp::ui(self, ui);
    }
}
