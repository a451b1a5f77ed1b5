//! The "Model" and "Reference face" panel: the model picker with the model's summary and a
//! model-file field, the face picker with a face-file field, and the seed.

use super::ViewerApp;

/// Lays out the panel and applies what the user picked.
pub(super) fn ui(app: &mut ViewerApp, ui: &mut egui::Ui) {
    let current = app
        .models
        .get(app.model_idx)
        .map_or("(none)".to_string(), |m| m.name.clone());
    let names = app.models.iter().map(|m| m.name.as_str());
    if let Some(i) = picker(ui, "Model", current, names, app.model_idx) {
        if i != app.model_idx || app.model.is_none() {
            app.select_model(i);
        }
    }
    if let Some(m) = &app.model {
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
    let load = "path.safetensors";
    if file_field(ui, "Model file", &mut app.model_path, load, "Load model") {
        let p = app.model_path.clone();
        app.load_model_file(&p);
    }

    ui.separator();
    let current = app.face_name().to_string();
    let names = app.faces.iter().map(|f| f.name.as_str());
    if let Some(i) = picker(ui, "Reference face", current, names, app.face_idx) {
        if i != app.face_idx {
            app.select_face(i);
        }
    }
    let load = ".json / .npy / .npz";
    if file_field(ui, "Face file", &mut app.face_path, load, "Load face") {
        let p = app.face_path.clone();
        app.load_face_file(&p);
    }

    ui.horizontal(|ui| {
        let label = ui.label("Seed");
        let mut seed = app.seed;
        if ui
            .add(egui::DragValue::new(&mut seed).range(0..=u32::MAX as u64))
            .labelled_by(label.id)
            .changed()
        {
            app.set_seed(seed);
        }
        if ui.button("New seed").clicked() {
            app.new_seed();
        }
    });
}

/// A combo box `label` showing `current`, one entry per name, `selected` ticked: the entry
/// clicked, if any.
fn picker<'a>(
    ui: &mut egui::Ui,
    label: &str,
    current: String,
    names: impl Iterator<Item = &'a str>,
    selected: usize,
) -> Option<usize> {
    let mut pick = None;
    egui::ComboBox::from_label(label)
        .selected_text(current)
        .show_ui(ui, |ui| {
            for (i, name) in names.enumerate() {
                if ui.selectable_label(i == selected, name).clicked() {
                    pick = Some(i);
                }
            }
        });
    pick
}

/// A labelled path field (`hint` shown while empty) and a button beside it: whether the button
/// was clicked.
fn file_field(ui: &mut egui::Ui, label: &str, path: &mut String, hint: &str, button: &str) -> bool {
    ui.horizontal(|ui| {
        let label = ui.label(label);
        ui.add(
            egui::TextEdit::singleline(path)
                .desired_width(120.0)
                .hint_text(hint),
        )
        .labelled_by(label.id);
        ui.button(button).clicked()
    })
    .inner
}
