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
    /// A filled face under the lines (skin, eye whites with irises, thick brows, lips and the open
    /// mouth), or `None` for the line drawing alone. See [`Portrait`].
    pub portrait: Option<Portrait>,
}

/// The colours and proportions of a filled face, all derived from the 68 points each frame:
///
/// - **skin**: the jaw line closed by a half-ellipse dome over the forehead (on the line between the jaw
///   ends, as high as the highest brow point plus `forehead` / 2 times the chin-to-nose-bridge length,
///   tilted with the face);
/// - **eyes**: each eye loop filled white, an iris of radius `iris_size` x the eye's width at the loop's
///   centre and a pupil inside it, both clipped to the loop, so a closing lid covers them (blinks);
/// - **brows**: stroked `brow_width` x the face width (outer jaw corners 0-16), round caps;
/// - **lips**: the outer loop filled `lips`, the inner loop (the open mouth) `mouth`.
///
/// The style's part colours and line width then draw the outlines on top.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Portrait {
    /// Skin fill.
    pub skin: Color,
    /// Eye white.
    pub eye_white: Color,
    /// Iris.
    pub iris: Color,
    /// Pupil.
    pub pupil: Color,
    /// Lip fill.
    pub lips: Color,
    /// Open-mouth fill.
    pub mouth: Color,
    /// Brow fill colour (the thick stroke).
    pub brows: Color,
    /// Forehead height above the brows, in chin-to-nose-bridge lengths x 2 (0 to 2).
    pub forehead: f32,
    /// Iris radius as a fraction of the eye width (0 to 1).
    pub iris_size: f32,
    /// Brow stroke width as a fraction of the face width (0 to 0.2).
    pub brow_width: f32,
}

impl Default for Portrait {
    fn default() -> Self {
        Portrait {
            skin: rgb(0xe9, 0xc3, 0xa6),
            eye_white: rgb(0xf6, 0xf3, 0xee),
            iris: rgb(0x4a, 0x6f, 0x8c),
            pupil: rgb(0x14, 0x16, 0x1c),
            lips: rgb(0xc2, 0x5b, 0x5e),
            mouth: rgb(0x5a, 0x1e, 0x24),
            brows: rgb(0x5b, 0x40, 0x2e),
            forehead: 0.55,
            iris_size: 0.22,
            brow_width: 0.035,
        }
    }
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
            portrait: None,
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
            portrait: None,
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

    /// A face a player would look at: the filled [`Portrait`] (skin, eyes with irises, brows, lips)
    /// with thin darker outlines, on a soft dark background.
    pub fn portrait() -> Self {
        Style {
            background: rgb(0x2b, 0x30, 0x3b),
            jaw: rgb(0xb8, 0x8c, 0x70),
            brows: rgb(0x5b, 0x40, 0x2e),
            nose: rgb(0xb0, 0x84, 0x68),
            eyes: rgb(0x3a, 0x2a, 0x24),
            lips: rgb(0x9a, 0x3e, 0x44),
            line_width: 1.25,
            portrait: Some(Portrait::default()),
            ..Style::default()
        }
    }

    /// A style by name, as the CLI's `--style` and the viewer's picker spell it: `lines` (the
    /// default), `filled` (filled eyes and lips), `portrait` (the filled face) or `debug`.
    ///
    /// # Errors
    /// A message naming the choices when `name` is none of them.
    pub fn named(name: &str) -> Result<Style, String> {
        match name {
            "lines" => Ok(Style::default()),
            "filled" => Ok(Style::filled()),
            "portrait" => Ok(Style::portrait()),
            "debug" => Ok(Style::debug()),
            other => Err(format!(
                "unknown style {other:?}: use one of {}",
                Style::NAMES.join(", ")
            )),
        }
    }

    /// The names [`Style::named`] accepts.
    pub const NAMES: [&'static str; 4] = ["lines", "filled", "portrait", "debug"];

    /// The same style with another line width (`0` = hairline).
    pub fn with_line_width(mut self, line_width: f32) -> Self {
        self.line_width = line_width;
        self
    }

    /// The style for faces drawn in `cell`-pixel cells: below 96 px the lines are at most 1 px wide,
    /// below 48 px plain hairlines, so thick lines do not swamp small faces; otherwise unchanged.
    pub fn for_cell(&self, cell: u32) -> Style {
        let thin = if cell < 48 { 0.0 } else { 1.0 };
        if cell < 96 && self.line_width > thin {
            self.clone().with_line_width(thin)
        } else {
            self.clone()
        }
    }

    /// The same lines at 60% brightness without the [`Portrait`] fill: a character's partner drawn
    /// beside it (the background is unchanged).
    pub fn dimmed(&self) -> Style {
        let dim = |c: Color| {
            Color::from_rgba(c.red() * 0.6, c.green() * 0.6, c.blue() * 0.6, 1.0).unwrap_or(c)
        };
        Style {
            portrait: None,
            jaw: dim(self.jaw),
            brows: dim(self.brows),
            nose: dim(self.nose),
            eyes: dim(self.eyes),
            lips: dim(self.lips),
            ..self.clone()
        }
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
        if let Some(p) = &self.portrait {
            let within = |v: f32, hi: f32| v.is_finite() && (0.0..=hi).contains(&v);
            for (field, value, hi) in [
                ("portrait.forehead", p.forehead, 2.0),
                ("portrait.iris_size", p.iris_size, 1.0),
                ("portrait.brow_width", p.brow_width, 0.2),
            ] {
                if !within(value, hi) {
                    return Err(Error::InvalidStyle { field, value });
                }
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
