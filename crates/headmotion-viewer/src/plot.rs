//! A small live plot of head speed, drawn with the egui painter.
//!
//! Head speed of a frame: the mean displacement of the 68 points since the previous frame,
//! times the frame rate, divided by the reference face size (bounding-box side), so it reads in
//! face sizes per second whatever the face's coordinates are:
//!
//! ```text
//! speed_t = FPS / size * (1/68) * sum_i |p_t[i] - p_{t-1}[i]|
//! ```

use std::collections::VecDeque;

use headmotion::landmarks::{Points, FPS};

/// The last [`SpeedHistory::capacity`] head speeds of one character.
#[derive(Debug, Clone)]
pub struct SpeedHistory {
    values: VecDeque<f32>,
    capacity: usize,
}

impl SpeedHistory {
    /// An empty history keeping `capacity` values (at least 2).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(2);
        SpeedHistory {
            values: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// Most values kept.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The kept values, oldest first.
    pub fn values(&self) -> impl Iterator<Item = f32> + '_ {
        self.values.iter().copied()
    }

    /// Number of kept values.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True when nothing has been pushed since the last clear.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Forget every value.
    pub fn clear(&mut self) {
        self.values.clear();
    }

    /// Append the speed between two frames (see the module doc); a non-finite result (a NaN
    /// point, a zero face size) is stored as 0.
    pub fn push_frames(&mut self, prev: &Points, cur: &Points, face_size: f32) {
        self.push(head_speed(prev, cur, face_size));
    }

    /// Append one value, dropping the oldest when full.
    pub fn push(&mut self, v: f32) {
        if self.values.len() == self.capacity {
            self.values.pop_front();
        }
        self.values.push_back(if v.is_finite() { v } else { 0.0 });
    }

    /// Draw the plot into a `size` rectangle: a line of the values scaled to the largest one (at
    /// least `min_top`), with the current value and the scale written on it.
    pub fn show(&self, ui: &mut egui::Ui, size: egui::Vec2, min_top: f32) -> egui::Response {
        let (rect, response) = ui.allocate_exact_size(size, egui::Sense::hover());
        let painter = ui.painter_at(rect);
        let visuals = ui.visuals();
        painter.rect_filled(rect, 2.0, visuals.extreme_bg_color);
        let top = self
            .values
            .iter()
            .copied()
            .fold(min_top.max(1e-6), f32::max);
        let n = self.capacity as f32 - 1.0;
        let points: Vec<egui::Pos2> = self
            .values
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let x = rect.left()
                    + rect.width() * (i as f32 + (self.capacity - self.values.len()) as f32) / n;
                let y = rect.bottom() - rect.height() * (v / top).clamp(0.0, 1.0);
                egui::pos2(x, y)
            })
            .collect();
        if points.len() >= 2 {
            painter.add(egui::Shape::line(
                points,
                egui::Stroke::new(1.5, egui::Color32::from_rgb(0x7c, 0xc8, 0xf0)),
            ));
        }
        let current = self.values.back().copied().unwrap_or(0.0);
        painter.text(
            rect.left_top() + egui::vec2(4.0, 2.0),
            egui::Align2::LEFT_TOP,
            format!("{current:.3} face/s (top {top:.2})"),
            egui::FontId::monospace(10.0),
            visuals.text_color(),
        );
        response
    }
}

/// Head speed between two frames, in face sizes per second (module doc).
pub fn head_speed(prev: &Points, cur: &Points, face_size: f32) -> f32 {
    let sum: f32 = prev
        .iter()
        .zip(cur)
        .map(|(a, b)| ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt())
        .sum();
    sum / 68.0 * FPS / face_size
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_of_a_translation() {
        let a = [[0.0f32; 2]; 68];
        let mut b = a;
        for p in &mut b {
            p[0] += 3.0;
            p[1] += 4.0;
        }
        // 5 units per frame, 25 fps, face size 10 -> 12.5 face sizes per second
        assert!((head_speed(&a, &b, 10.0) - 12.5).abs() < 1e-5);
        let mut h = SpeedHistory::new(3);
        for v in [1.0, 2.0, f32::NAN, 4.0] {
            h.push(v);
        }
        assert_eq!(h.values().collect::<Vec<_>>(), vec![2.0, 0.0, 4.0]);
        h.push_frames(&a, &b, 0.0);
        assert_eq!(
            h.values().last(),
            Some(0.0),
            "zero face size gives inf, stored as 0"
        );
    }
}
