//! The "Export GIF" panel and the export it runs: the next N seconds of the live animation are
//! recorded frame by frame, then written in the background by `headmotion_files::export`.

use std::path::PathBuf;
use std::sync::mpsc;

use headmotion::landmarks::Points;

use crate::clock::FPS;

/// Most characters recorded into an exported GIF (the first ones of the crowd).
pub const MAX_GIF_CHARACTERS: usize = 16;
/// Longest GIF export, seconds.
pub const MAX_GIF_SECONDS: f32 = 60.0;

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

/// The GIF export: the panel's fields, the recording or the background write, and the last message.
pub(super) struct GifExport {
    seconds: f32,
    path: String,
    state: ExportState,
    status: Option<String>,
}

impl GifExport {
    /// Idle, on 4 seconds into `headmotion.gif`.
    pub(super) fn new() -> GifExport {
        GifExport {
            seconds: 4.0,
            path: "headmotion.gif".into(),
            state: ExportState::Idle,
            status: None,
        }
    }

    /// The last message, if any.
    pub(super) fn status(&self) -> Option<&str> {
        self.status.as_deref()
    }

    /// Whether a GIF is being written in the background.
    pub(super) fn is_writing(&self) -> bool {
        matches!(self.state, ExportState::Writing(_))
    }

    /// Start recording the next `seconds` of `characters` characters (`None`: no animation) into
    /// `path` (`.gif` added when missing). While a GIF is still being written it only says so.
    ///
    /// # Errors
    /// The message for the window's error line: no animation, no path, a missing folder.
    pub(super) fn start(
        &mut self,
        seconds: f32,
        path: &str,
        characters: Option<usize>,
    ) -> Result<(), String> {
        if self.is_writing() {
            self.status = Some("a GIF is still being written; wait for it".into());
            return Ok(());
        }
        let Some(characters) = characters else {
            return Err("no animation to export: load a model first".into());
        };
        let path = path.trim();
        if path.is_empty() {
            return Err("type a file name for the GIF first".into());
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
                return Err(format!(
                    "cannot write {}: folder {} does not exist",
                    path.display(),
                    dir.display()
                ));
            }
        }
        let seconds = if seconds.is_finite() {
            seconds.clamp(0.04, MAX_GIF_SECONDS)
        } else {
            4.0
        };
        let target = ((seconds as f64 * FPS).round() as usize).max(1);
        let k = characters.min(MAX_GIF_CHARACTERS);
        self.state = ExportState::Recording(Recording {
            path,
            target,
            streams: vec![Vec::with_capacity(target); k],
        });
        self.status = Some(format!("recording 0/{target} frames"));
        Ok(())
    }

    /// Drops a recording in progress (the animation restarted).
    pub(super) fn cancel(&mut self) {
        if let ExportState::Recording(_) = self.state {
            self.state = ExportState::Idle;
            self.status = Some("GIF recording cancelled by the restart".into());
        }
    }

    /// Records one step: `frame(i)` is character `i`'s new frame.
    pub(super) fn record(&mut self, frame: impl Fn(usize) -> Points) {
        if let ExportState::Recording(rec) = &mut self.state {
            for (i, s) in rec.streams.iter_mut().enumerate() {
                s.push(frame(i));
            }
        }
    }

    /// After a batch of steps: the recording's progress, or, once all its frames are in, the
    /// background write.
    pub(super) fn after_steps(&mut self) {
        let done =
            matches!(&self.state, ExportState::Recording(r) if r.streams[0].len() >= r.target);
        if let ExportState::Recording(rec) = &self.state {
            if !done {
                self.status = Some(format!(
                    "recording {}/{} frames",
                    rec.streams[0].len(),
                    rec.target
                ));
            }
        }
        if done {
            if let ExportState::Recording(rec) =
                std::mem::replace(&mut self.state, ExportState::Idle)
            {
                let (tx, rx) = mpsc::channel();
                self.status = Some(format!("writing {} ...", rec.path.display()));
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
                self.state = ExportState::Writing(rx);
            }
        }
    }

    /// Blocks until a GIF being written is done; returns the writer's error, if any.
    pub(super) fn wait(&mut self) -> Option<String> {
        let mut error = None;
        if let ExportState::Writing(rx) = &self.state {
            let msg = match rx.recv() {
                Ok(Ok(m)) => m,
                Ok(Err(e)) => {
                    error = Some(e.clone());
                    e
                }
                Err(_) => "the GIF writer stopped unexpectedly".into(),
            };
            self.state = ExportState::Idle;
            self.status = Some(msg);
        }
        error
    }

    /// Takes the background write's result when it is there; returns the writer's error, if any.
    pub(super) fn poll(&mut self) -> Option<String> {
        let mut error = None;
        if let ExportState::Writing(rx) = &self.state {
            match rx.try_recv() {
                Ok(Ok(m)) => {
                    self.status = Some(m);
                    self.state = ExportState::Idle;
                }
                Ok(Err(e)) => {
                    self.status = Some("GIF export failed".into());
                    error = Some(e);
                    self.state = ExportState::Idle;
                }
                Err(mpsc::TryRecvError::Empty) => {}
                Err(mpsc::TryRecvError::Disconnected) => {
                    self.status = Some("the GIF writer stopped unexpectedly".into());
                    self.state = ExportState::Idle;
                }
            }
        }
        error
    }

    /// The panel: seconds, path, the "Export GIF" button (which starts recording `characters`
    /// characters, as [`GifExport::start`]) and the last message, with a hint to press Play while a
    /// recording waits on a paused animation. Returns the button's error for the window's error line.
    pub(super) fn ui(
        &mut self,
        ui: &mut egui::Ui,
        playing: bool,
        characters: Option<usize>,
    ) -> Option<String> {
        ui.horizontal(|ui| {
            let label = ui.label("GIF seconds");
            ui.add(
                egui::DragValue::new(&mut self.seconds)
                    .range(0.04..=MAX_GIF_SECONDS)
                    .speed(0.1),
            )
            .labelled_by(label.id);
        });
        ui.horizontal(|ui| {
            let label = ui.label("GIF path");
            ui.add(egui::TextEdit::singleline(&mut self.path).desired_width(150.0))
                .labelled_by(label.id);
        });
        let busy = !matches!(self.state, ExportState::Idle);
        let mut error = None;
        if ui
            .add_enabled(!busy, egui::Button::new("Export GIF"))
            .clicked()
        {
            let path = self.path.clone();
            error = self.start(self.seconds, &path, characters).err();
        }
        if let Some(status) = &self.status {
            let hint = if matches!(self.state, ExportState::Recording(_)) && !playing {
                " (press Play)"
            } else {
                ""
            };
            ui.small(format!("{status}{hint}"));
        }
        error
    }
}
