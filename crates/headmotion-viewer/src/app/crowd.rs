//! The crowd panel: how many characters, what a step costs, the Transformer's KV cache, and how
//! the crowd is drawn (partners, style, smoothing).

use headmotion::landmarks::MAX_CHARACTERS;
use headmotion::KvStorage;
use headmotion_render::Style;

use super::ViewerApp;

/// Lays out the panel and applies its settings.
pub(super) fn ui(app: &mut ViewerApp, ui: &mut egui::Ui) {
    let mut n = app.characters;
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
        app.set_characters(n);
    }
    if let Some(sim) = &app.sim {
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
        ui.small(format!("draw time: {:.2} ms", app.render_secs * 1e3));
    }
    if app.model_is_transformer() {
        let mut kv = app.kv;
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
        app.set_kv_storage(kv);
    }
    let mut show = app.show_partner;
    if ui.checkbox(&mut show, "Show partner").changed() {
        app.set_show_partner(show);
    }
    let mut style = app.style;
    egui::ComboBox::from_label("Style")
        .selected_text(style)
        .show_ui(ui, |ui| {
            for n in Style::NAMES {
                ui.selectable_value(&mut style, n, n);
            }
        });
    if style != app.style {
        app.set_style(style);
    }
    let mut smooth = app.smooth;
    if ui
        .checkbox(&mut smooth, "Smooth (interpolate to the display rate)")
        .on_hover_text(
            "The model makes 25 frames a second; on a faster display each repaint draws the \
             face between the last two frames (Crowd::frame_at)",
        )
        .changed()
    {
        app.set_smooth(smooth);
    }
}
