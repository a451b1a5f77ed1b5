//! Landmark conventions (SPEC 1): 68 points in iBUG/dlib order, frames as interleaved `[x0, y0, x1, y1, ...]`.

/// Points per face.
pub const N_POINTS: usize = 68;
/// Floats per frame of positions (`68 * 2`, interleaved x, y).
pub const FRAME: usize = 2 * N_POINTS;
/// Floats per generator input token `X = [P, V]` (positions then velocities).
pub const TOKEN: usize = 2 * FRAME;
/// Frames per second of every stream.
pub const FPS: f32 = 25.0;
/// The default model-space face size (`norm.face_size` of SPEC 7): the side of the reference face's
/// bounding box in model space, where the model's unit square is the whole view.
pub const DEFAULT_FACE_SIZE: f32 = 0.45;
/// Most characters the command line and the viewer animate together (the crate itself sets no limit).
pub const MAX_CHARACTERS: usize = 256;

/// One face: 68 `[x, y]` points in iBUG/dlib order.
pub type Points = [[f32; 2]; N_POINTS];

/// Mirror permutation (an involution): a horizontally flipped face is `x -> 1 - x`, then
/// `new[i] = old[MIRROR[i]]`. Identical to `training.data.MIRROR`.
pub const MIRROR: [usize; N_POINTS] = mirror();

const fn mirror() -> [usize; N_POINTS] {
    let mut m = [0usize; N_POINTS];
    let mut i = 0;
    while i < N_POINTS {
        m[i] = i;
        i += 1;
    }
    let pairs: [(usize, usize); 29] = [
        (0, 16),
        (1, 15),
        (2, 14),
        (3, 13),
        (4, 12),
        (5, 11),
        (6, 10),
        (7, 9), // jaw, chin 8 fixed
        (17, 26),
        (18, 25),
        (19, 24),
        (20, 23),
        (21, 22), // brows
        (31, 35),
        (32, 34), // nose base, 33 and the bridge fixed
        (36, 45),
        (37, 44),
        (38, 43),
        (39, 42),
        (40, 47),
        (41, 46), // eyes
        (48, 54),
        (49, 53),
        (50, 52),
        (55, 59),
        (56, 58), // outer lips, 51 and 57 fixed
        (60, 64),
        (61, 63),
        (65, 67), // inner lips, 62 and 66 fixed
    ];
    let mut k = 0;
    while k < pairs.len() {
        let (a, b) = pairs[k];
        m[a] = b;
        m[b] = a;
        k += 1;
    }
    m
}

/// Mirrors a normalised frame: `x -> 1 - x`, then re-indexes points with [`MIRROR`].
pub fn mirror_frame(frame: &[f32; FRAME]) -> [f32; FRAME] {
    let mut out = [0.0; FRAME];
    for i in 0..N_POINTS {
        let j = MIRROR[i];
        out[2 * i] = 1.0 - frame[2 * j];
        out[2 * i + 1] = frame[2 * j + 1];
    }
    out
}

/// A synthetic but plausible neutral face (68 points, normalised, centred at (0.5, 0.5), size ~0.45):
/// for benchmarks, examples and tests when no real face is at hand.
pub fn template_face() -> [[f32; 2]; N_POINTS] {
    let mut p = [[0.0f32; 2]; N_POINTS];
    let (cx, cy) = (0.5f32, 0.5f32);
    // jaw: lower half ellipse from the right temple (image left) to the left temple
    for (i, q) in p.iter_mut().enumerate().take(17) {
        let a = std::f32::consts::PI * i as f32 / 16.0;
        *q = [cx - 0.2 * a.cos(), cy + 0.02 + 0.205 * a.sin()];
    }
    for i in 0..5 {
        let t = i as f32 / 4.0;
        p[17 + i] = [
            cx - 0.17 + 0.13 * t,
            cy - 0.13 - 0.03 * (std::f32::consts::PI * t).sin(),
        ];
        p[26 - i] = [1.0 - p[17 + i][0], p[17 + i][1]];
    }
    for i in 0..4 {
        p[27 + i] = [cx, cy - 0.1 + 0.035 * i as f32];
    }
    for i in 0..5 {
        p[31 + i] = [
            cx - 0.045 + 0.0225 * i as f32,
            cy + 0.05 + 0.01 * (1.0 - ((i as f32 - 2.0).abs() / 2.0)),
        ];
    }
    let eye = |c: f32, out: &mut [[f32; 2]]| {
        let d = [
            (-0.045, 0.0),
            (-0.02, -0.015),
            (0.01, -0.015),
            (0.035, 0.0),
            (0.01, 0.012),
            (-0.02, 0.012),
        ];
        for (k, (dx, dy)) in d.iter().enumerate() {
            out[k] = [c + dx, cy - 0.07 + dy];
        }
    };
    eye(cx - 0.095, &mut p[36..42]);
    eye(cx + 0.085, &mut p[42..48]);
    for i in 0..12 {
        let a = 2.0 * std::f32::consts::PI * i as f32 / 12.0;
        p[48 + i] = [cx - 0.07 * a.cos(), cy + 0.12 - 0.035 * a.sin()];
    }
    for i in 0..8 {
        let a = 2.0 * std::f32::consts::PI * i as f32 / 8.0;
        p[60 + i] = [cx - 0.05 * a.cos(), cy + 0.12 - 0.012 * a.sin()];
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_is_an_involution_with_the_documented_fixed_points() {
        for i in 0..N_POINTS {
            assert_eq!(MIRROR[MIRROR[i]], i);
        }
        let fixed: Vec<usize> = (0..N_POINTS).filter(|&i| MIRROR[i] == i).collect();
        assert_eq!(fixed, vec![8, 27, 28, 29, 30, 33, 51, 57, 62, 66]);
    }

    #[test]
    fn template_face_is_finite_and_inside_the_unit_square() {
        for q in template_face() {
            assert!(
                q[0] > 0.2 && q[0] < 0.8 && q[1] > 0.2 && q[1] < 0.8,
                "{q:?}"
            );
        }
    }
}
