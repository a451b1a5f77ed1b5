//! How a face is drawn: colours per part, line width, markers, fills.

use tiny_skia::Color;

use crate::regions::Part;
use crate::Error;

/// Largest accepted line width and marker radius, in pixels.
pub const MAX_STYLE_PX: f32 = 256.0;

/// Drawing style of a face.
///
/// Widths and radii are in canvas pixels (they do not scale with the viewport), so a crowd of
/// small faces wants a thinner style than one large face.
#[derive(Clone, Debug, PartialEq)]
pub struct Style {
    /// Canvas colour used by [`crate::render_face`], [`crate::render_grid`] and friends, by the
    /// inner mouth when `fill_lips` is set, and as the matte of [`crate::Palette::from_style`].
    /// [`crate::draw_face`] itself never clears the canvas.
    pub background: Color,
    /// Jaw line colour.
    pub jaw: Color,
    /// Brow colour.
    pub brows: Color,
    /// Nose colour.
    pub nose: Color,
    /// Eye colour (outline and fill).
    pub eyes: Color,
    /// Lip colour (outline and fill).
    pub lips: Color,
    /// Stroke width in pixels. Up to 1 px tiny-skia draws anti-aliased hairlines (its fast
    /// path, about 3x cheaper than wider strokes; below 1 px they get fainter); `0` is a plain
    /// hairline. Non-zero widths use round caps and joins.
    pub line_width: f32,
    /// Radius in pixels of a dot drawn on every landmark, or `None` for no dots.
    pub markers: Option<f32>,
    /// Colour of the landmark dots.
    pub marker_color: Color,
    /// Fill both eyes with the eye colour.
    pub fill_eyes: bool,
    /// Fill the outer lip loop with the lip colour and the inner loop (the open mouth) with the
    /// background colour.
    pub fill_lips: bool,
    /// Join the nose base to the nose tip (the loop 30-31-...-35-30) instead of the open
    /// polyline 31-35.
    pub join_nose: bool,
}

fn rgb(r: u8, g: u8, b: u8) -> Color {
    Color::from_rgba8(r, g, b, 255)
}

impl Default for Style {
    /// Light lines on a dark background, 1-px anti-aliased lines (chosen by the benchmark: about
    /// 40 us for a 256x256 face against about 110 us for 1.5 or 2 px), no markers, no fills.
    fn default() -> Self {
        Style {
            background: rgb(0x1c, 0x1f, 0x26),
            jaw: rgb(0xc8, 0xcc, 0xd4),
            brows: rgb(0xe0, 0xb8, 0x7a),
            nose: rgb(0xa8, 0xb4, 0xc4),
            eyes: rgb(0x7c, 0xc8, 0xf0),
            lips: rgb(0xe8, 0x7a, 0x7a),
            line_width: 1.0,
            markers: None,
            marker_color: rgb(0xff, 0xff, 0xff),
            fill_eyes: false,
            fill_lips: false,
            join_nose: true,
        }
    }
}

impl Style {
    /// A style for checking landmarks: black background, saturated colour per part, hairlines
    /// and a red dot on every point.
    pub fn debug() -> Self {
        Style {
            background: rgb(0, 0, 0),
            jaw: rgb(0xff, 0xff, 0xff),
            brows: rgb(0xff, 0xd7, 0x00),
            nose: rgb(0x00, 0xe5, 0xff),
            eyes: rgb(0x3c, 0xff, 0x3c),
            lips: rgb(0xff, 0x3c, 0xff),
            line_width: 0.0,
            markers: Some(1.25),
            marker_color: rgb(0xff, 0x30, 0x30),
            fill_eyes: false,
            fill_lips: false,
            join_nose: true,
        }
    }

    /// A cartoon style: 2-px strokes, filled eyes and lips.
    pub fn filled() -> Self {
        Style {
            line_width: 2.0,
            fill_eyes: true,
            fill_lips: true,
            ..Style::default()
        }
    }

    /// The same style with another line width (`0` = hairline).
    pub fn with_line_width(mut self, line_width: f32) -> Self {
        self.line_width = line_width;
        self
    }

    /// The colour of one part.
    pub fn color(&self, part: Part) -> Color {
        match part {
            Part::Jaw => self.jaw,
            Part::Brows => self.brows,
            Part::Nose => self.nose,
            Part::Eyes => self.eyes,
            Part::Lips => self.lips,
        }
    }

    /// Checks the numeric fields.
    ///
    /// # Errors
    /// [`Error::InvalidStyle`] when `line_width` or the marker radius is negative, not finite or
    /// above [`MAX_STYLE_PX`].
    pub fn validate(&self) -> Result<(), Error> {
        let ok = |v: f32| v.is_finite() && (0.0..=MAX_STYLE_PX).contains(&v);
        if !ok(self.line_width) {
            return Err(Error::InvalidStyle {
                field: "line_width",
                value: self.line_width,
            });
        }
        if let Some(r) = self.markers {
            if !ok(r) {
                return Err(Error::InvalidStyle {
                    field: "markers",
                    value: r,
                });
            }
        }
        Ok(())
    }

    /// How far (pixels) ink can reach beyond a landmark: half the line width, the marker
    /// radius, plus anti-aliasing.
    pub(crate) fn reach(&self) -> f32 {
        self.line_width.max(1.0) * 0.5 + self.markers.unwrap_or(0.0) + 2.0
    }
}
