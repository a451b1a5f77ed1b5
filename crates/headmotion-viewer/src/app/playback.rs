//! The playback panel: Play / Pause, Step, Restart, the playback speed, the frame counter and, for
//! semantic models, how often the state's bound engaged.

use super::ViewerApp;
use crate::clock::FPS;

/// Lays out the panel and applies its buttons and slider.
pub(super) fn ui(app: &mut ViewerApp, ui: &mut egui::Ui) {
    ui.horizontal(|ui| {
        if app.playing {
            if ui.button("Pause").clicked() {
                app.set_playing(false);
            }
        } else if ui.button("Play").clicked() {
            app.set_playing(true);
        }
        if ui.button("Step").clicked() {
            app.single_step();
        }
        if ui.button("Restart").clicked() {
            app.restart();
        }
    });
    let mut speed = app.speed;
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
        app.set_speed(speed);
    }
    ui.label(format!(
        "frame {} ({:.1} s)",
        app.frame_index(),
        app.frame_index() as f64 / FPS
    ));
    if let Some(n) = app.bound_engaged() {
        ui.small(format!(
            "bound engaged: {n} of {} frames",
            app.frame_index()
        ))
        .on_hover_text(
            "steps on which the semantic state of character 0 reached its bound \
                     (docs/SPEC.md 9.4); a healthy model stays at 0",
        );
    }
}
