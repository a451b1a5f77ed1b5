//! [`Face`]: a reference face and its invertible mapping to model space (SPEC 2).
//!
//! From the face's 68 points (pixels or any units): bounding-box centre `(cx, cy)`, size
//! `s = max(width, height)`, `scale = face_size / s`, and
//! ```text
//! to_model:   u = 0.5 + (x - cx) * scale        v = 0.5 + (y - cy) * scale
//! from_model: x = cx + (u - 0.5) / scale        y = cy + (v - 0.5) / scale
//! ```
//! This is SPEC 2 with the reference face as the single observed frame (K = 1). A face built with
//! [`Face::normalised`] is already in model space and uses the identity mapping.
//!
//! The model's unit square seen in the face's coordinates ([`Face::model_window`], or
//! [`model_window`] for points that are not a checked face) is the square of side `s / face_size`
//! centred on `(cx, cy)`: drawing frames through it shows the motion at the model's scale.

use crate::error::Error;
pub use crate::landmarks::DEFAULT_FACE_SIZE;
use crate::landmarks::{Points, FRAME, N_POINTS};

/// 68 reference points plus the mapping between their coordinates and model space.
#[derive(Clone, Debug, PartialEq)]
pub struct Face {
    points: [[f32; 2]; N_POINTS],
    centre: [f32; 2],
    size: f32,
    face_size: f32,
    identity: bool,
}

pub use crate::limits::MIN_FLATNESS;

/// `sqrt(l_min / l_max)` of the points' 2x2 covariance (in f64): the standard deviation across the
/// thinnest direction over that along the widest; 0 for collinear points, 1 for a round cloud.
pub fn flatness(points: &[[f32; 2]; N_POINTS]) -> f32 {
    let n = N_POINTS as f64;
    let (mut mx, mut my) = (0.0f64, 0.0f64);
    for p in points {
        mx += p[0] as f64 / n;
        my += p[1] as f64 / n;
    }
    let (mut a, mut b, mut c) = (0.0f64, 0.0f64, 0.0f64);
    for p in points {
        let (x, y) = (p[0] as f64 - mx, p[1] as f64 - my);
        a += x * x;
        b += x * y;
        c += y * y;
    }
    let half = (a + c) / 2.0;
    let r = (((a - c) / 2.0).powi(2) + b * b).sqrt();
    let (lmax, lmin) = (half + r, (half - r).max(0.0));
    if lmax.is_nan() || lmax <= 0.0 {
        return 0.0;
    }
    (lmin / lmax).sqrt() as f32
}

fn validate(points: &[[f32; 2]; N_POINTS]) -> Result<([f32; 2], f32), Error> {
    if let Some(i) = points
        .iter()
        .position(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return Err(Error::BadFace(format!(
            "point {i} is NaN or infinite; pass 68 finite (x, y) points"
        )));
    }
    let (lo, hi) = bounds(points);
    let (centre, size) = centre_and_size(lo, hi);
    let magnitude = lo[0]
        .abs()
        .max(lo[1].abs())
        .max(hi[0].abs())
        .max(hi[1].abs())
        .max(1e-30);
    if size <= 1e-6 * magnitude || size < 1e-12 {
        return Err(Error::CoincidentFace { span: size });
    }
    if !size.is_finite() || !(DEFAULT_FACE_SIZE / size).is_normal() {
        return Err(Error::BadFace(format!(
            "the points span {size} units, too large to map; pass coordinates below 1e30"
        )));
    }
    let flatness = flatness(points);
    if flatness.is_nan() || flatness < MIN_FLATNESS {
        return Err(Error::FlatFace { flatness });
    }
    Ok((centre, size))
}

/// The bounding box of `points`, `(lo, hi)` per axis; NaN coordinates are passed over (an axis
/// without a number keeps `lo = f32::MAX`, `hi = f32::MIN`).
fn bounds(points: &Points) -> ([f32; 2], [f32; 2]) {
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in points {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// The centre `(cx, cy)` and the larger side `s` of the box `(lo, hi)` (SPEC 2).
fn centre_and_size(lo: [f32; 2], hi: [f32; 2]) -> ([f32; 2], f32) {
    let centre = [lo[0] * 0.5 + hi[0] * 0.5, lo[1] * 0.5 + hi[1] * 0.5];
    (centre, (hi[0] - lo[0]).max(hi[1] - lo[1]))
}

/// `[left, top, side]` of the square of side `size / face_size` (`face_size` at least 1e-3) centred
/// on `centre`; `None` unless the side is finite and positive.
fn window(centre: [f32; 2], size: f32, face_size: f32) -> Option<[f32; 3]> {
    let side = size / face_size.max(1e-3);
    if !(side.is_finite() && side > 0.0) {
        return None;
    }
    Some([centre[0] - side / 2.0, centre[1] - side / 2.0, side])
}

/// [`Face::model_window`] of a face on `points` mapped with `face_size`, without the checks of
/// [`Face::from_points`]: for drawing frames as they come (a stream framed on its first frame).
/// NaN coordinates are passed over; `None` when the points span nothing or too much to map
/// (`face_size` is taken as at least 1e-3).
pub fn model_window(points: &Points, face_size: f32) -> Option<[f32; 3]> {
    let (lo, hi) = bounds(points);
    let (centre, size) = centre_and_size(lo, hi);
    window(centre, size, face_size)
}

impl Face {
    /// A face in pixel (or any) coordinates, normalised with the default face size 0.45.
    ///
    /// Errors: [`Error::BadFace`] if a point is non-finite or the points span more than f32 can map,
    /// [`Error::CoincidentFace`] if all points (nearly) coincide (an all-zero face),
    /// [`Error::FlatFace`] if they lie (nearly) on a line ([`MIN_FLATNESS`]).
    pub fn from_points(points: &[[f32; 2]; N_POINTS]) -> Result<Face, Error> {
        let (centre, size) = validate(points)?;
        Ok(Face {
            points: *points,
            centre,
            size,
            face_size: DEFAULT_FACE_SIZE,
            identity: false,
        })
    }

    /// [`Face::from_points`] from glam points (the type the frames are also offered as,
    /// [`crate::Crowd::frame_vec2`]): a slice (a `Vec<Vec2>` or a `[Vec2; 68]`) of 68 points.
    ///
    /// Errors: [`Error::BadFace`] if there are not 68 points, then as [`Face::from_points`].
    pub fn from_vec2(points: &[glam::Vec2]) -> Result<Face, Error> {
        let points: &[glam::Vec2; N_POINTS] = points.try_into().map_err(|_| {
            Error::BadFace(format!(
                "{} points given; pass the {N_POINTS} points of the iBUG/dlib scheme",
                points.len()
            ))
        })?;
        Face::from_points(&points.map(|p| p.to_array()))
    }

    /// A face already in model space (every coordinate in `[0, 1]`): the identity mapping.
    ///
    /// Errors: as [`Face::from_points`], and [`Error::BadFace`] if a point is outside `[0, 1]`.
    pub fn normalised(points: &[[f32; 2]; N_POINTS]) -> Result<Face, Error> {
        let (centre, size) = validate(points)?;
        if let Some(i) = points
            .iter()
            .position(|p| !(0.0..=1.0).contains(&p[0]) || !(0.0..=1.0).contains(&p[1]))
        {
            return Err(Error::BadFace(format!(
                "point {i} = {:?} is outside [0, 1]; use `Face::from_points` for pixel coordinates",
                points[i]
            )));
        }
        Ok(Face {
            points: *points,
            centre,
            size,
            face_size: DEFAULT_FACE_SIZE,
            identity: true,
        })
    }

    /// The same face mapped to a model whose faces have size `face_size` (no effect on normalised faces).
    /// Non-finite or non-positive sizes keep the current one.
    pub fn with_face_size(mut self, face_size: f32) -> Face {
        if face_size.is_finite() && face_size > 0.0 {
            self.face_size = face_size;
        }
        self
    }

    /// The points as given.
    pub fn points(&self) -> &[[f32; 2]; N_POINTS] {
        &self.points
    }

    /// True for a face built with [`Face::normalised`].
    pub fn is_normalised(&self) -> bool {
        self.identity
    }

    /// `(cx, cy, scale)` of the mapping (`(0.5, 0.5, 1)` for normalised faces).
    pub fn mapping(&self) -> (f32, f32, f32) {
        if self.identity {
            (0.5, 0.5, 1.0)
        } else {
            (self.centre[0], self.centre[1], self.face_size / self.size)
        }
    }

    /// The larger side `s` of the points' bounding box, in the face's coordinates (SPEC 2).
    pub fn size(&self) -> f32 {
        self.size
    }

    /// The model's unit square in the face's coordinates, `[left, top, side]`: the square of side
    /// `s / face_size` centred on the bounding box's centre, so frames drawn through it move at the
    /// model's scale with the reference face covering `face_size` of the side; `[0, 0, 1]` for a
    /// normalised face. `None` when the side overflows f32 (a face of about 1e35 units or more).
    pub fn model_window(&self) -> Option<[f32; 3]> {
        if self.identity {
            Some([0.0, 0.0, 1.0])
        } else {
            window(self.centre, self.size, self.face_size)
        }
    }

    /// A point in the face's coordinates to model space.
    pub fn to_model(&self, p: [f32; 2]) -> [f32; 2] {
        let (cx, cy, s) = self.mapping();
        [0.5 + (p[0] - cx) * s, 0.5 + (p[1] - cy) * s]
    }

    /// A model-space point back to the face's coordinates (the inverse of [`Face::to_model`]).
    pub fn from_model(&self, p: [f32; 2]) -> [f32; 2] {
        let (cx, cy, s) = self.mapping();
        [cx + (p[0] - 0.5) / s, cy + (p[1] - 0.5) / s]
    }

    /// The face in model space as one interleaved frame (136 floats).
    pub fn model_frame(&self) -> [f32; FRAME] {
        let mut f = [0.0; FRAME];
        for (i, p) in self.points.iter().enumerate() {
            let q = self.to_model(*p);
            f[2 * i] = q[0];
            f[2 * i + 1] = q[1];
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::landmarks::template_face;

    #[test]
    fn mapping_is_invertible_and_centres_the_face() {
        let px: Vec<[f32; 2]> = template_face()
            .iter()
            .map(|p| [p[0] * 640.0 + 13.0, p[1] * 480.0 - 7.0])
            .collect();
        let face = Face::from_points(&px.clone().try_into().unwrap()).unwrap();
        let m = face.model_frame();
        let (mut lo, mut hi) = ([9f32; 2], [-9f32; 2]);
        for i in 0..N_POINTS {
            for a in 0..2 {
                lo[a] = lo[a].min(m[2 * i + a]);
                hi[a] = hi[a].max(m[2 * i + a]);
            }
        }
        assert!(
            ((lo[0] + hi[0]) / 2.0 - 0.5).abs() < 1e-5
                && ((lo[1] + hi[1]) / 2.0 - 0.5).abs() < 1e-5
        );
        assert!(((hi[0] - lo[0]).max(hi[1] - lo[1]) - 0.45).abs() < 1e-5);
        for p in &px {
            let back = face.from_model(face.to_model(*p));
            assert!((back[0] - p[0]).abs() < 1e-3 && (back[1] - p[1]).abs() < 1e-3);
        }
    }

    #[test]
    fn model_window_is_the_unit_square_mapped_back() {
        let px = template_face().map(|p| [p[0] * 640.0 + 13.0, p[1] * 480.0 - 7.0]);
        let face = Face::from_points(&px).unwrap().with_face_size(0.6);
        let [x, y, side] = face.model_window().unwrap();
        assert_eq!(model_window(&px, 0.6), Some([x, y, side]));
        let (lo, hi) = (face.from_model([0.0, 0.0]), face.from_model([1.0, 1.0]));
        for (a, b) in [(x, lo[0]), (y, lo[1]), (x + side, hi[0]), (y + side, hi[1])] {
            assert!((a - b).abs() < 1e-3, "{a} {b}");
        }
        assert!((face.size() * face.mapping().2 - 0.6).abs() < 1e-6);
        let unit = Face::normalised(&template_face()).unwrap();
        assert_eq!(unit.model_window(), Some([0.0, 0.0, 1.0]));
        assert_eq!(model_window(&[[1.0, 1.0]; N_POINTS], 0.45), None);
        assert_eq!(model_window(&[[f32::NAN, 1.0]; N_POINTS], 0.45), None);
    }

    #[test]
    fn bad_faces_are_errors() {
        let mut p = template_face();
        assert!(Face::normalised(&p).is_ok());
        p[3][1] = f32::NAN;
        assert!(matches!(Face::from_points(&p), Err(Error::BadFace(_))));
        assert!(matches!(
            Face::from_points(&[[5.0, 5.0]; N_POINTS]),
            Err(Error::CoincidentFace { .. })
        ));
        let e = Face::from_points(&[[0.0, 0.0]; N_POINTS]).unwrap_err();
        assert!(matches!(e, Error::CoincidentFace { .. }), "{e:?}");
        assert!(e.to_string().contains("coincide"), "{e}");
        assert!(matches!(
            Face::from_points(&[[1e38, -1e38]; N_POINTS]),
            Err(Error::CoincidentFace { .. })
        ));
        let mut q = template_face();
        q[0][0] = 1.5;
        assert!(matches!(Face::normalised(&q), Err(Error::BadFace(_))));
        let mut big = template_face();
        big[0] = [-3e38, 0.0];
        big[1] = [3e38, 0.0];
        assert!(Face::from_points(&big).is_err(), "width overflows");
    }

    #[test]
    fn collinear_and_flat_faces_are_flat_face_errors() {
        let t = template_face();
        assert!(flatness(&t) > 0.5, "{}", flatness(&t));
        // all 68 points on a line, along an axis and on a diagonal
        let line: [[f32; 2]; N_POINTS] = std::array::from_fn(|i| [i as f32 * 3.0, 40.0]);
        let diag: [[f32; 2]; N_POINTS] = std::array::from_fn(|i| [i as f32, 2.0 * i as f32 + 1.0]);
        // the template squashed to 1% of its height: near-zero area
        let squashed = t.map(|p| [p[0] * 500.0, 300.0 + p[1] * 5.0]);
        for (what, p) in [("line", line), ("diagonal", diag), ("squashed", squashed)] {
            let e = Face::from_points(&p).unwrap_err();
            assert!(matches!(e, Error::FlatFace { .. }), "{what}: {e:?}");
            assert!(e.to_string().contains("on a line"), "{e}");
        }
        // the same squashed to 20% is a (strange) face, accepted
        assert!(Face::from_points(&t.map(|p| [p[0] * 500.0, p[1] * 100.0])).is_ok());
    }
}
