//! The 68 iBUG/dlib landmarks grouped into the drawn regions (`docs/SPEC.md` section 1).
//!
//! ```text
//! jaw 0-16            right brow 17-21      left brow 22-26
//! nose bridge 27-30   nose base 31-35 (optionally joined to the tip 30)
//! right eye 36-41     left eye 42-47        (closed loops)
//! outer lips 48-59    inner lips 60-67      (closed loops)
//! ```
//! "Right" is the subject's right, which is image-left.

/// Number of landmarks of one face.
pub const LANDMARKS: usize = 68;

/// The part of the face a region belongs to; each part has one colour in [`crate::Style`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Part {
    /// Jaw line (0-16).
    Jaw,
    /// Both brows (17-26).
    Brows,
    /// Nose bridge and base (27-35).
    Nose,
    /// Both eyes (36-47).
    Eyes,
    /// Outer and inner lips (48-67).
    Lips,
}

impl Part {
    /// Every part, in drawing order.
    pub const ALL: [Part; 5] = [Part::Jaw, Part::Brows, Part::Nose, Part::Eyes, Part::Lips];
}

/// One drawn polyline: landmark indices in order, closed (last joined to first) or open.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    /// Short name, e.g. `"right_eye"`.
    pub name: &'static str,
    /// Which part's colour it uses.
    pub part: Part,
    /// Landmark indices in drawing order.
    pub indices: &'static [usize],
    /// Whether the last point joins back to the first.
    pub closed: bool,
}

const JAW: [usize; 17] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16];
const RIGHT_BROW: [usize; 5] = [17, 18, 19, 20, 21];
const LEFT_BROW: [usize; 5] = [22, 23, 24, 25, 26];
const NOSE_BRIDGE: [usize; 4] = [27, 28, 29, 30];
const NOSE_BASE: [usize; 5] = [31, 32, 33, 34, 35];
const NOSE_BASE_JOINED: [usize; 6] = [30, 31, 32, 33, 34, 35];
const RIGHT_EYE: [usize; 6] = [36, 37, 38, 39, 40, 41];
const LEFT_EYE: [usize; 6] = [42, 43, 44, 45, 46, 47];
const OUTER_LIPS: [usize; 12] = [48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59];
const INNER_LIPS: [usize; 8] = [60, 61, 62, 63, 64, 65, 66, 67];

/// Right eye, a closed loop (36-41).
pub const RIGHT_EYE_REGION: Region = Region {
    name: "right_eye",
    part: Part::Eyes,
    indices: &RIGHT_EYE,
    closed: true,
};
/// Left eye, a closed loop (42-47).
pub const LEFT_EYE_REGION: Region = Region {
    name: "left_eye",
    part: Part::Eyes,
    indices: &LEFT_EYE,
    closed: true,
};
/// Outer lips, a closed loop (48-59).
pub const OUTER_LIPS_REGION: Region = Region {
    name: "outer_lips",
    part: Part::Lips,
    indices: &OUTER_LIPS,
    closed: true,
};
/// Inner lips, a closed loop (60-67).
pub const INNER_LIPS_REGION: Region = Region {
    name: "inner_lips",
    part: Part::Lips,
    indices: &INNER_LIPS,
    closed: true,
};

/// The nine drawn regions. With `join_nose` the nose base is the closed loop 30-31-...-35-30
/// (the nostrils hang from the tip); without it the open polyline 31-35.
pub fn regions(join_nose: bool) -> [Region; 9] {
    let nose_base = if join_nose {
        Region {
            name: "nose_base",
            part: Part::Nose,
            indices: &NOSE_BASE_JOINED,
            closed: true,
        }
    } else {
        Region {
            name: "nose_base",
            part: Part::Nose,
            indices: &NOSE_BASE,
            closed: false,
        }
    };
    [
        Region {
            name: "jaw",
            part: Part::Jaw,
            indices: &JAW,
            closed: false,
        },
        Region {
            name: "right_brow",
            part: Part::Brows,
            indices: &RIGHT_BROW,
            closed: false,
        },
        Region {
            name: "left_brow",
            part: Part::Brows,
            indices: &LEFT_BROW,
            closed: false,
        },
        Region {
            name: "nose_bridge",
            part: Part::Nose,
            indices: &NOSE_BRIDGE,
            closed: false,
        },
        nose_base,
        RIGHT_EYE_REGION,
        LEFT_EYE_REGION,
        OUTER_LIPS_REGION,
        INNER_LIPS_REGION,
    ]
}

/// Converts one interleaved frame `x0, y0, x1, y1, ...` (`[f32; 136]`, SPEC.md section 1) into
/// 68 points.
///
/// # Errors
/// [`crate::Error::WrongPointCount`] when `frame` does not hold exactly 136 numbers.
pub fn points_from_interleaved(frame: &[f32]) -> Result<[[f32; 2]; LANDMARKS], crate::Error> {
    if frame.len() != 2 * LANDMARKS {
        return Err(crate::Error::WrongPointCount {
            got: frame.len() / 2,
        });
    }
    let mut out = [[0.0; 2]; LANDMARKS];
    for (p, xy) in out.iter_mut().zip(frame.chunks_exact(2)) {
        *p = [xy[0], xy[1]];
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_cover_every_landmark_once_in_order() {
        for join in [false, true] {
            let mut seen = [0u32; LANDMARKS];
            for r in regions(join) {
                for &i in r.indices {
                    seen[i] += 1;
                }
                assert!(r.indices.windows(2).all(|w| w[1] == w[0] + 1), "{}", r.name);
            }
            for (i, &n) in seen.iter().enumerate() {
                let expected = if join && i == 30 { 2 } else { 1 };
                assert_eq!(n, expected, "landmark {i} join_nose={join}");
            }
        }
    }

    #[test]
    fn interleaved_conversion_checks_length() {
        let frame: Vec<f32> = (0..136).map(|i| i as f32).collect();
        let p = points_from_interleaved(&frame).unwrap();
        assert_eq!(p[0], [0.0, 1.0]);
        assert_eq!(p[67], [134.0, 135.0]);
        assert!(matches!(
            points_from_interleaved(&frame[..134]),
            Err(crate::Error::WrongPointCount { got: 67 })
        ));
    }
}
