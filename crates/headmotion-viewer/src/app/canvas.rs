//! The animation canvas: the crowd drawn by `headmotion_render::render_crowd` in the model's view
//! of the reference face, uploaded as a texture and shown under a caption.

use headmotion::landmarks::Points;
use headmotion_render::{render_crowd, CrowdLayout, Style};

use super::ViewerApp;

/// Largest side of the animation canvas, pixels.
const MAX_CANVAS: f32 = 1024.0;

/// Lays out the canvas, redrawing it when the frame, the size or the drawing settings changed.
pub(super) fn ui(app: &mut ViewerApp, ui: &mut egui::Ui) {
    let Some(sim) = &app.sim else {
        ui.centered_and_justified(|ui| {
            ui.label("no animation: pick a model and a face (see the error on the left)")
        });
        return;
    };
    let n = sim.characters();
    let layout = CrowdLayout::new(n, app.show_partner);
    let avail = ui.available_size() - egui::vec2(0.0, 20.0);
    let cell = layout.fit_cell(avail.x, avail.y, MAX_CANVAS);
    let px = layout.canvas_size(cell);
    if px != app.canvas_px {
        app.canvas_px = px;
        app.dirty = true;
    }
    if app.dirty || app.texture.is_none() {
        let t0 = std::time::Instant::now();
        let alpha = app.drawn_alpha;
        let frames: Vec<Points> = (0..n)
            .map(|i| {
                if alpha >= 1.0 {
                    *sim.frame(i)
                } else {
                    sim.frame_at(i, alpha)
                }
            })
            .collect();
        let faces: Vec<&[[f32; 2]]> = frames.iter().map(|f| f.as_slice()).collect();
        let partners: Vec<&[[f32; 2]]> = match app.show_partner {
            true => (0..n).map(|i| sim.partner(i).as_slice()).collect(),
            false => Vec::new(),
        };
        let base = Style::named(app.style).unwrap_or_default();
        match render_crowd(&layout, cell, &faces, &partners, app.view, &base) {
            Ok(canvas) => {
                let image = egui::ColorImage::from_rgba_premultiplied(
                    [px[0] as usize, px[1] as usize],
                    canvas.data(),
                );
                match &mut app.texture {
                    Some(t) => t.set(image, egui::TextureOptions::LINEAR),
                    None => {
                        app.texture = Some(ui.ctx().load_texture(
                            "animation",
                            image,
                            egui::TextureOptions::LINEAR,
                        ))
                    }
                }
            }
            Err(e) => app.error = Some(format!("cannot draw the frame: {e}")),
        }
        app.render_secs = t0.elapsed().as_secs_f64();
        app.dirty = false;
    }
    ui.label(format!(
        "{} | {} | seed {} | {} character(s){}",
        app.model_name().unwrap_or("-"),
        app.face_name(),
        app.seed,
        n,
        if app.show_partner { " + partners" } else { "" }
    ));
    if let Some(tex) = &app.texture {
        let size = egui::vec2(px[0] as f32, px[1] as f32);
        ui.add(egui::Image::new((tex.id(), size)).alt_text("animated face landmarks"));
    }
}
