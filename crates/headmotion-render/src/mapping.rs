//! Where input points land on the canvas: [`Coords`] (what the input numbers mean) and
//! [`Viewport`] (the target rectangle), combined into one uniform scale plus offset.
//!
//! A source rectangle `(sx, sy, sw, sh)` is fitted into the viewport `(vx, vy, vw, vh)` keeping
//! the aspect ratio and centred (letterboxed):
//! ```text
//! s  = min(vw / sw, vh / sh)
//! px = vx + (vw - sw s) / 2 + (x - sx) s
//! py = vy + (vh - sh s) / 2 + (y - sy) s
//! ```
//! The arithmetic runs in `f64`, so even `f32::MAX` inputs map to finite pixels that the clipper
//! then cuts down to the canvas.

use crate::Error;

/// Fraction of the fitted square left free on each side by [`Coords::Fit`].
pub const FIT_MARGIN: f32 = 0.1;

/// How the input points map into the viewport.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Coords {
    /// Model space (SPEC.md section 1): the unit square `[0, 1]^2` fills the viewport; a
    /// normalised face (size 0.45, centred at 0.5) covers about half of it and can move.
    Normalised,
    /// Pixel coordinates of a source image of this size; the whole image fills the viewport.
    Pixels {
        /// Source image width.
        width: f32,
        /// Source image height.
        height: f32,
    },
    /// Fit this face's bounding box (finite points only) with a [`FIT_MARGIN`] on every side.
    /// Per frame, so it removes all head translation and scale: for animations use
    /// [`Coords::fit_frames`] once for the whole sequence.
    Fit,
    /// An explicit source rectangle (same units as the points) that fills the viewport.
    Source {
        /// Left edge.
        x: f32,
        /// Top edge.
        y: f32,
        /// Width.
        width: f32,
        /// Height.
        height: f32,
    },
}

impl Coords {
    /// A [`Coords::Source`] square that fits the bounding box of all finite points of all
    /// `frames` (with [`FIT_MARGIN`]), so a sequence keeps its motion. Falls back to
    /// [`Coords::Normalised`] when no point is finite.
    pub fn fit_frames(frames: &[&[[f32; 2]]]) -> Coords {
        let mut b = Bounds::EMPTY;
        for f in frames {
            b.extend(f);
        }
        Coords::from_square(b.fit_square().map(|s| s.map(|v| v as f32)))
    }

    /// The [`Coords::Source`] square `[left, top, side]`, or [`Coords::Normalised`] for `None`: the
    /// form of `headmotion::Face::model_window` (the model's unit square in the face's coordinates).
    pub fn from_square(square: Option<[f32; 3]>) -> Coords {
        match square {
            Some([x, y, side]) => Coords::Source {
                x,
                y,
                width: side,
                height: side,
            },
            None => Coords::Normalised,
        }
    }
}

/// Target rectangle on the canvas in pixels. The source is letterboxed into it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Viewport {
    /// Left edge.
    pub x: f32,
    /// Top edge.
    pub y: f32,
    /// Width (> 0).
    pub width: f32,
    /// Height (> 0).
    pub height: f32,
}

impl Viewport {
    /// A viewport from its left, top, width and height.
    pub fn new(x: f32, y: f32, width: f32, height: f32) -> Self {
        Viewport {
            x,
            y,
            width,
            height,
        }
    }

    /// The whole of a `width` x `height` canvas.
    pub fn full(width: u32, height: u32) -> Self {
        Viewport {
            x: 0.0,
            y: 0.0,
            width: width as f32,
            height: height as f32,
        }
    }

    /// # Errors
    /// [`Error::InvalidViewport`] when a field is not finite or the size is not positive.
    pub fn validate(&self) -> Result<(), Error> {
        let r = [self.x, self.y, self.width, self.height];
        if r.iter().all(|v| v.is_finite()) && self.width > 0.0 && self.height > 0.0 {
            Ok(())
        } else {
            Err(Error::InvalidViewport { rect: r })
        }
    }
}

/// Bounding box of finite points, in `f64`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bounds {
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Bounds {
    pub(crate) const EMPTY: Bounds = Bounds {
        lo: [f64::INFINITY; 2],
        hi: [f64::NEG_INFINITY; 2],
    };

    pub(crate) fn extend(&mut self, points: &[[f32; 2]]) {
        for p in points {
            if p[0].is_finite() && p[1].is_finite() {
                for ((lo, hi), &v) in self.lo.iter_mut().zip(&mut self.hi).zip(p) {
                    *lo = lo.min(v as f64);
                    *hi = hi.max(v as f64);
                }
            }
        }
    }

    /// `[x, y, side]` of the square centred on the box with side `max(w, h) / (1 - 2 margin)`;
    /// a box of a single point gets side 1. `None` when the box is empty.
    pub(crate) fn fit_square(&self) -> Option<[f64; 3]> {
        if self.lo[0] > self.hi[0] {
            return None;
        }
        let size = (self.hi[0] - self.lo[0]).max(self.hi[1] - self.lo[1]);
        let size = if size > 0.0 { size } else { 1.0 };
        let side = size / (1.0 - 2.0 * FIT_MARGIN as f64);
        let cx = 0.5 * (self.lo[0] + self.hi[0]);
        let cy = 0.5 * (self.lo[1] + self.hi[1]);
        Some([cx - 0.5 * side, cy - 0.5 * side, side])
    }
}

/// The resolved map `p -> offset + p * scale` from input units to canvas pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Mapping {
    pub(crate) scale: f64,
    pub(crate) offset: [f64; 2],
}

impl Mapping {
    /// Resolves `coords` for these `points` into `viewport`. `Ok(None)` when `Coords::Fit`
    /// finds no finite point (nothing to draw).
    pub(crate) fn new(
        coords: Coords,
        viewport: Viewport,
        points: &[[f32; 2]],
    ) -> Result<Option<Mapping>, Error> {
        viewport.validate()?;
        let [sx, sy, sw, sh] = match coords {
            Coords::Normalised => [0.0, 0.0, 1.0, 1.0],
            Coords::Pixels { width, height } => {
                check_source([0.0, 0.0, width, height])?;
                [0.0, 0.0, width as f64, height as f64]
            }
            Coords::Source {
                x,
                y,
                width,
                height,
            } => {
                check_source([x, y, width, height])?;
                [x as f64, y as f64, width as f64, height as f64]
            }
            Coords::Fit => {
                let mut b = Bounds::EMPTY;
                b.extend(points);
                match b.fit_square() {
                    Some([x, y, side]) => [x, y, side, side],
                    None => return Ok(None),
                }
            }
        };
        let (vx, vy) = (viewport.x as f64, viewport.y as f64);
        let (vw, vh) = (viewport.width as f64, viewport.height as f64);
        let scale = (vw / sw).min(vh / sh);
        if !(scale.is_finite() && scale > 0.0) {
            // e.g. a Fit box spanning -f32::MAX..f32::MAX: nothing sensible to show.
            return Ok(None);
        }
        let offset = [
            vx + 0.5 * (vw - sw * scale) - sx * scale,
            vy + 0.5 * (vh - sh * scale) - sy * scale,
        ];
        Ok(Some(Mapping { scale, offset }))
    }

    /// Canvas position of `p`, `None` when `p` is not finite.
    #[inline]
    pub(crate) fn map(&self, p: [f32; 2]) -> Option<[f64; 2]> {
        if p[0].is_finite() && p[1].is_finite() {
            Some([
                self.offset[0] + p[0] as f64 * self.scale,
                self.offset[1] + p[1] as f64 * self.scale,
            ])
        } else {
            None
        }
    }
}

fn check_source(r: [f32; 4]) -> Result<(), Error> {
    if r.iter().all(|v| v.is_finite()) && r[2] > 0.0 && r[3] > 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidCoords { rect: r })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalised_square_is_letterboxed_and_centred() {
        let m = Mapping::new(
            Coords::Normalised,
            Viewport::new(10.0, 20.0, 200.0, 100.0),
            &[],
        )
        .unwrap()
        .unwrap();
        assert_eq!(m.scale, 100.0);
        assert_eq!(m.map([0.0, 0.0]), Some([60.0, 20.0]));
        assert_eq!(m.map([1.0, 1.0]), Some([160.0, 120.0]));
        assert_eq!(m.map([f32::NAN, 0.0]), None);
    }

    #[test]
    fn pixels_keep_aspect_ratio() {
        let m = Mapping::new(
            Coords::Pixels {
                width: 640.0,
                height: 480.0,
            },
            Viewport::full(320, 320),
            &[],
        )
        .unwrap()
        .unwrap();
        assert_eq!(m.scale, 0.5);
        assert_eq!(m.map([0.0, 0.0]), Some([0.0, 40.0]));
        assert_eq!(m.map([640.0, 480.0]), Some([320.0, 280.0]));
    }

    #[test]
    fn fit_puts_the_box_inside_the_margin() {
        let pts = [[100.0, 50.0], [300.0, 150.0], [f32::NAN, 1e9]];
        let m = Mapping::new(Coords::Fit, Viewport::full(100, 100), &pts)
            .unwrap()
            .unwrap();
        let a = m.map(pts[0]).unwrap();
        let b = m.map(pts[1]).unwrap();
        assert!(
            (a[0] - 10.0).abs() < 1e-5 && (b[0] - 90.0).abs() < 1e-5,
            "{a:?} {b:?}"
        );
        assert!(
            (a[1] - 30.0).abs() < 1e-5 && (b[1] - 70.0).abs() < 1e-5,
            "{a:?} {b:?}"
        );
        assert!(
            Mapping::new(Coords::Fit, Viewport::full(10, 10), &[[f32::NAN; 2]])
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn bad_rectangles_are_errors() {
        for v in [
            Viewport::new(0.0, 0.0, 0.0, 10.0),
            Viewport::new(0.0, 0.0, 10.0, -1.0),
            Viewport::new(f32::NAN, 0.0, 10.0, 10.0),
            Viewport::new(0.0, 0.0, f32::INFINITY, 10.0),
        ] {
            assert!(matches!(
                Mapping::new(Coords::Normalised, v, &[]),
                Err(Error::InvalidViewport { .. })
            ));
        }
        for c in [
            Coords::Pixels {
                width: 0.0,
                height: 10.0,
            },
            Coords::Pixels {
                width: f32::NAN,
                height: 10.0,
            },
            Coords::Source {
                x: 0.0,
                y: f32::INFINITY,
                width: 1.0,
                height: 1.0,
            },
        ] {
            assert!(matches!(
                Mapping::new(c, Viewport::full(10, 10), &[]),
                Err(Error::InvalidCoords { .. })
            ));
        }
    }

    #[test]
    fn fit_frames_covers_every_frame() {
        let a = [[0.0f32, 0.0], [1.0, 1.0]];
        let b = [[2.0f32, 0.0], [3.0, 1.0]];
        match Coords::fit_frames(&[&a, &b]) {
            Coords::Source {
                x,
                y,
                width,
                height,
            } => {
                assert_eq!(width, height);
                assert!(x < 0.0 && x + width > 3.0 && y < 0.0 && y + height > 1.0);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(Coords::fit_frames(&[]), Coords::Normalised);
    }
}
