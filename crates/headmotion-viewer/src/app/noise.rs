//! The "Augmentation noise" panel: the sliders of docs/SPEC.md section 6 (partner flip, rescale,
//! translation, initial velocity), the latent amplitude, and the model's optional layers (slow
//! sway, activity envelope, mode origin), each disabled, and saying so, for a model without it.
//! Any change restarts the animation with the new settings.

use std::ops::RangeInclusive;

use headmotion::NoiseSettings;

use super::ViewerApp;

/// Lays out the panel and restarts the animation when a setting changed.
pub(super) fn ui(app: &mut ViewerApp, ui: &mut egui::Ui) {
    ui.label("Augmentation noise (restarts the animation)");
    let mut s = app.settings;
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
    if app.model_has_latent() {
        changed |= ui
            .add(egui::Slider::new(&mut s.latent, 0.0..=4.0).text("Latent amplitude"))
            .on_hover_text(
                "Scale of the random latent the model reads every step (its source of variety \
                 over time): 1 is what it was trained with, 0 a deterministic stream, above 1 \
                 livelier and less natural motion.",
            )
            .changed();
    }
    // the slow sway layer (SPEC 9.8)
    changed |= model_slider(
        ui,
        app.model_has_slow(),
        &mut s.slow,
        0.0..=4.0,
        (
            "Slow sway",
            "Amplitude of the model's slow sway layer: a slow random drift of the head pose and \
             expression (periods of 2-10 s, the sway real heads have) added before the bound. \
             1 is as the model was made, 0 turns it off, above 1 sways more.",
        ),
        (
            "Slow sway (model has none)",
            "Amplitude of a slow sway layer (a slow random drift of the head at periods of \
             2-10 s): this model has none, so the slider does nothing. Models exported with a \
             slow layer (`python -m training.slow attach`) enable it.",
        ),
    );
    // the activity envelope (SPEC 9.9) on s.activity
    changed |= model_slider(
        ui,
        app.model_has_activity(),
        &mut s.activity,
        0.0..=4.0,
        (
            "Activity",
            "How much characters differ in liveliness and move in bursts: 0 = every character \
             moves evenly, 1 = as shipped, above 1 the differences and bursts grow.",
        ),
        (
            "Activity (model has none)",
            "How much characters differ in liveliness and move in bursts (0 = every character \
             moves evenly, 1 = as shipped): this model has no activity envelope, so the slider \
             does nothing.",
        ),
    );
    changed |= mode_origin_slider(app, ui, &mut s);
    if ui.button("Default noise").clicked() {
        s = NoiseSettings::default();
        changed = true;
    }
    if changed {
        app.set_settings(s);
    }
}

/// A slider on `value` over `range` for a layer the model may lack: with the layer, enabled with
/// the label and hover text of `on`; without it, disabled with those of `off` (which say so).
/// True when it changed `value`.
fn model_slider(
    ui: &mut egui::Ui,
    has: bool,
    value: &mut f32,
    range: RangeInclusive<f32>,
    on: (&str, &str),
    off: (&str, &str),
) -> bool {
    let (label, tip) = if has { on } else { off };
    ui.add_enabled(has, egui::Slider::new(value, range).text(label))
        .on_hover_text(tip)
        .on_disabled_hover_text(tip)
        .changed()
}

/// The "Mode origin" slider (SPEC 9.5) on `s`: it shows the override, or the model's own while there
/// is none, and moving it sets the override. Disabled, and says so, for a landmark model. True when
/// it changed `s`.
fn mode_origin_slider(app: &ViewerApp, ui: &mut egui::Ui, s: &mut NoiseSettings) -> bool {
    let own = app.model_mode_origin();
    let mut m = s.mode_origin.or(own).unwrap_or(0.0);
    let changed = model_slider(
        ui,
        own.is_some(),
        &mut m,
        0.0..=1.0,
        (
            "Mode origin",
            "Share of the face's own expression the model measures from: higher keeps unusual \
             faces themselves (0 = from the mean face). Starts at the model's own value, the one \
             it was trained with; takes effect when a character restarts.",
        ),
        (
            "Mode origin (landmark model)",
            "Share of the face's own expression a semantic model measures from: a landmark model \
             has no expression modes, so the slider does nothing.",
        ),
    );
    if changed {
        s.mode_origin = Some(m);
    }
    changed
}
