//! The `render` command's reading step: an `.npy` of frames made elsewhere, shaped `(T, 68, 2)` (one
//! character) or `(K, T, 68, 2)` (K characters), as the streams
//! [`crate::export::StreamWriter`] draws (`streams[k][t]`).

use crate::faces::Points;

/// The frames of a complete `.npy` file held in memory, `streams[k][t]` frame `t` of character `k`.
///
/// # Errors
/// A human-readable reason (the caller prefixes the file name): the `.npy` reader's own reasons
/// ([`crate::npy::parse`]), a shape other than `(T,68,2)` / `(K,T,68,2)`, no frames (`T` or `K` zero),
/// or a NaN / infinite value anywhere.
pub fn frames_from_npy(bytes: &[u8]) -> Result<Vec<Vec<Points>>, String> {
    let arr = crate::npy::parse(bytes)?;
    let (k, t) = match arr.shape.as_slice() {
        [t, 68, 2] => (1, *t),
        [k, t, 68, 2] => (*k, *t),
        other => {
            return Err(format!(
                "expected frames shaped (T,68,2) or (K,T,68,2), found {other:?}"
            ))
        }
    };
    if k == 0 || t == 0 {
        return Err("no frames to draw".into());
    }
    if arr.data.iter().any(|v| !v.is_finite()) {
        return Err("the frames hold NaN/inf; drop those frames before drawing".into());
    }
    Ok(arr
        .data
        .chunks_exact(t * 136)
        .map(|c| {
            c.chunks_exact(136)
                .map(|f| {
                    let mut p = [[0.0f32; 2]; 68];
                    for (q, xy) in p.iter_mut().zip(f.chunks_exact(2)) {
                        *q = [xy[0], xy[1]];
                    }
                    p
                })
                .collect()
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A float32 `.npy` (version 1) of `shape` holding `data`.
    fn npy(shape: &[usize], data: &[f32]) -> Vec<u8> {
        let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
        let shape = if dims.len() == 1 {
            format!("({},)", dims[0])
        } else {
            format!("({})", dims.join(", "))
        };
        let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        for v in data {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    #[test]
    fn one_and_several_characters() {
        let data: Vec<f32> = (0..2 * 3 * 136).map(|i| i as f32).collect();
        let one = frames_from_npy(&npy(&[6, 68, 2], &data)).unwrap();
        assert_eq!((one.len(), one[0].len()), (1, 6));
        let two = frames_from_npy(&npy(&[2, 3, 68, 2], &data)).unwrap();
        assert_eq!((two.len(), two[0].len()), (2, 3));
        assert_eq!(two[1][0][0], [408.0, 409.0]); // character 1, frame 0, point 0
        assert_eq!(one[0][3], two[1][0]); // the same frame, read as (6,68,2) and (2,3,68,2)
    }

    #[test]
    fn bad_shapes_empty_and_non_finite_frames_are_refused() {
        let e = frames_from_npy(&npy(&[68, 2], &[0.0; 136])).unwrap_err();
        assert_eq!(
            e,
            "expected frames shaped (T,68,2) or (K,T,68,2), found [68, 2]"
        );
        let e = frames_from_npy(&npy(&[0, 68, 2], &[])).unwrap_err();
        assert_eq!(e, "no frames to draw");
        let mut data = [0.0f32; 136];
        data[7] = f32::NAN;
        let e = frames_from_npy(&npy(&[1, 68, 2], &data)).unwrap_err();
        assert!(e.contains("NaN/inf"), "{e}");
    }
}
