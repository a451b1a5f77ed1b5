//! Shared test data: the committed reference face and a deterministic head motion.
#![allow(dead_code)]

use std::path::PathBuf;

/// `crates/headmotion-render/tests/<rel>`.
pub fn test_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join(rel)
}

/// The committed reference face: one dlib frame normalised per SPEC.md section 2
/// (`tests/data/reference_face.json`, 68 points in [0, 1]).
pub fn reference_face() -> Vec<[f32; 2]> {
    let path = test_path("data/reference_face.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let v: serde_json::Value = serde_json::from_str(&text).expect("reference face json");
    let pts: Vec<[f32; 2]> = v["points"]
        .as_array()
        .expect("points array")
        .iter()
        .map(|p| {
            [
                p[0].as_f64().expect("x") as f32,
                p[1].as_f64().expect("y") as f32,
            ]
        })
        .collect();
    assert_eq!(pts.len(), 68);
    pts
}

/// The face rotated by `angle` radians about `(0.5, 0.5)`, scaled by `scale` and moved by `shift`.
pub fn transform(face: &[[f32; 2]], angle: f32, scale: f32, shift: [f32; 2]) -> Vec<[f32; 2]> {
    let (s, c) = angle.sin_cos();
    face.iter()
        .map(|p| {
            let (x, y) = (p[0] - 0.5, p[1] - 0.5);
            [
                0.5 + shift[0] + scale * (c * x - s * y),
                0.5 + shift[1] + scale * (s * x + c * y),
            ]
        })
        .collect()
}

/// Frame `t` of `n` of a smooth nod-and-sway loop of the reference face.
pub fn moving_face(face: &[[f32; 2]], t: usize, n: usize) -> Vec<[f32; 2]> {
    let ph = t as f32 / n as f32 * std::f32::consts::TAU;
    transform(
        face,
        0.25 * ph.sin(),
        1.0 + 0.1 * (2.0 * ph).sin(),
        [0.12 * ph.sin(), 0.06 * (2.0 * ph).cos()],
    )
}
