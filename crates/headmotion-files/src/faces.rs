//! Reading a reference face (68 landmarks) from json, npy or a landmark npz.
//!
//! Accepted files (see docs/SPEC.md section 1 for the point order):
//! - `.json`: a list of 68 `[x, y]` pairs, a flat list of 136 numbers, or an object with a
//!   `"points"` (or `"landmarks"`, or `"face"`) member holding either;
//! - `.npy`: float32/float64 of shape `(68, 2)`, `(136,)` or a sequence `(T, 68, 2)`;
//! - `.npz`: the shared landmark format, array `landmarks` `(T, 68, 2)` float32 with NaN where no
//!   face was found.
//!
//! For sequences the first frame whose 68 points are all finite is used, unless a frame index is
//! given. Coordinates are returned as stored (pixels or normalised); the generator normalises.

use std::io::Read;
use std::path::Path;

use crate::error::{bad, io, Error};
use crate::npy;

pub use headmotion::landmarks::Points;

/// The mean face of the shared real data set: every clip's frames normalised (docs/SPEC.md
/// section 2: bounding-box centre at (0.5, 0.5), size 0.45), averaged per clip, then averaged
/// over the 138 clips and re-normalised. Model-space coordinates.
#[rustfmt::skip]
#[allow(clippy::approx_constant)] // 0.4342 is a coordinate, not log10(e)
pub const MEAN_FACE: Points = [
    [0.2792, 0.3748], [0.2837, 0.4342], [0.2925, 0.4926], [0.3053, 0.5498], [0.3268, 0.6029],
    [0.3605, 0.6495], [0.4041, 0.6877], [0.4543, 0.7170], [0.5113, 0.7250], [0.5668, 0.7137],
    [0.6138, 0.6816], [0.6543, 0.6413], [0.6848, 0.5929], [0.7030, 0.5386], [0.7129, 0.4809],
    [0.7189, 0.4226], [0.7208, 0.3636], [0.3216, 0.3214], [0.3474, 0.2929], [0.3860, 0.2816],
    [0.4271, 0.2846], [0.4650, 0.2991], [0.5361, 0.2964], [0.5735, 0.2801], [0.6137, 0.2750],
    [0.6522, 0.2844], [0.6786, 0.3114], [0.5024, 0.3450], [0.5038, 0.3812], [0.5052, 0.4172],
    [0.5066, 0.4546], [0.4626, 0.4872], [0.4841, 0.4936], [0.5068, 0.4989], [0.5289, 0.4924],
    [0.5494, 0.4850], [0.3676, 0.3601], [0.3912, 0.3454], [0.4192, 0.3443], [0.4443, 0.3607],
    [0.4188, 0.3665], [0.3909, 0.3677], [0.5592, 0.3575], [0.5838, 0.3399], [0.6115, 0.3395],
    [0.6349, 0.3529], [0.6131, 0.3618], [0.5856, 0.3621], [0.4258, 0.5749], [0.4540, 0.5514],
    [0.4854, 0.5396], [0.5073, 0.5443], [0.5293, 0.5385], [0.5603, 0.5488], [0.5881, 0.5702],
    [0.5622, 0.6012], [0.5329, 0.6158], [0.5089, 0.6191], [0.4850, 0.6172], [0.4542, 0.6045],
    [0.4397, 0.5743], [0.4856, 0.5616], [0.5077, 0.5624], [0.5298, 0.5603], [0.5742, 0.5703],
    [0.5308, 0.5840], [0.5081, 0.5874], [0.4856, 0.5855],
];

/// Largest face file read (json, npy or npz, checked from the file's metadata before reading) and
/// largest array decompressed from an npz: 16 MiB, 30,000 frames of a `(T, 68, 2)` float32 sequence
/// (20 minutes at 25 fps; the longest clip of the shared data is 2.7 MB).
pub const MAX_FACE_FILE_BYTES: u64 = 16 << 20;

/// Load a face from `path` by extension; `frame` picks a frame of a sequence file (npz or a
/// `(T, 68, 2)` npy). For single-face files `frame` must be `None` or `Some(0)`.
///
/// # Errors
/// [`Error::Io`] when the file cannot be read, [`Error::NotAFile`] for a directory or device,
/// [`Error::TooLarge`] above [`MAX_FACE_FILE_BYTES`], [`Error::UnknownFormat`] for another extension,
/// [`Error::BadFile`] for malformed content or non-finite points, [`Error::NoFace`] when no frame
/// of a sequence has a face, [`Error::BadFaceFrame`] when `frame` is out of range or has NaNs.
pub fn load_face(path: &Path, frame: Option<usize>) -> Result<Points, Error> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    match ext.as_str() {
        "json" => {
            let text = String::from_utf8(read_limited(path)?)
                .map_err(|_| bad(path, "not valid json (the file is not UTF-8 text)"))?;
            let pts = parse_json_face(&text).map_err(|r| bad(path, r))?;
            single(path, pts, frame)
        }
        "npy" => {
            let bytes = read_limited(path)?;
            let arr = npy::parse(&bytes).map_err(|r| bad(path, r))?;
            from_array(path, &arr, frame)
        }
        "npz" => {
            let arr = read_npz_array(path, "landmarks")?;
            from_array(path, &arr, frame)
        }
        _ => Err(Error::UnknownFormat {
            path: path.to_path_buf(),
            expected: ".json, .npy or .npz",
        }),
    }
}

/// Fails with [`Error::NotAFile`] for a directory or device (a symlink to `/dev/zero` included) and
/// [`Error::TooLarge`] above [`MAX_FACE_FILE_BYTES`], from the metadata alone; returns the open file.
fn open_limited(path: &Path) -> Result<std::fs::File, Error> {
    let meta = std::fs::metadata(path).map_err(|e| io(path, e))?;
    if !meta.is_file() {
        return Err(Error::NotAFile {
            path: path.to_path_buf(),
        });
    }
    if meta.len() > MAX_FACE_FILE_BYTES {
        return Err(Error::TooLarge {
            path: path.to_path_buf(),
            bytes: meta.len(),
            limit: MAX_FACE_FILE_BYTES,
        });
    }
    std::fs::File::open(path).map_err(|e| io(path, e))
}

/// The whole file, after [`open_limited`]'s checks (reading at most one byte past the limit, in case
/// the file grew since).
fn read_limited(path: &Path) -> Result<Vec<u8>, Error> {
    let mut bytes = Vec::new();
    open_limited(path)?
        .take(MAX_FACE_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| io(path, e))?;
    if bytes.len() as u64 > MAX_FACE_FILE_BYTES {
        return Err(Error::TooLarge {
            path: path.to_path_buf(),
            bytes: bytes.len() as u64,
            limit: MAX_FACE_FILE_BYTES,
        });
    }
    Ok(bytes)
}

fn single(path: &Path, pts: Points, frame: Option<usize>) -> Result<Points, Error> {
    match frame {
        None | Some(0) => Ok(pts),
        Some(k) => Err(Error::BadFaceFrame {
            path: path.to_path_buf(),
            frame: k,
            reason: "the file holds a single face (frame 0 only)".into(),
        }),
    }
}

/// Parse the json forms listed in the module doc.
pub fn parse_json_face(text: &str) -> Result<Points, String> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("not valid json ({e})"))?;
    let list = match &value {
        serde_json::Value::Object(map) => map
            .get("points")
            .or_else(|| map.get("landmarks"))
            .or_else(|| map.get("face"))
            .ok_or(
                "the json object has no \"points\" (or \"landmarks\" / \"face\") list of 68 [x, y]",
            )?,
        other => other,
    };
    let items = list
        .as_array()
        .ok_or("expected a list of 68 [x, y] points")?;
    let mut flat = Vec::with_capacity(136);
    if items.len() == 136 && items.iter().all(|v| v.is_number()) {
        flat.extend(items.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)));
    } else {
        if items.len() != 68 {
            return Err(format!(
                "expected 68 [x, y] points, found {} entries",
                items.len()
            ));
        }
        for (i, p) in items.iter().enumerate() {
            let xy = p
                .as_array()
                .filter(|a| a.len() == 2)
                .ok_or_else(|| format!("point {i} is not an [x, y] pair"))?;
            for v in xy {
                flat.push(
                    v.as_f64()
                        .ok_or_else(|| format!("point {i} has a non-number"))?,
                );
            }
        }
    }
    let flat: Vec<f32> = flat.into_iter().map(|v| v as f32).collect();
    to_points(&flat).ok_or_else(|| "the points must be finite numbers".to_string())
}

/// Interleaved `x0, y0, ...` (136 values) to points; `None` when a value is not finite.
fn to_points(flat: &[f32]) -> Option<Points> {
    if flat.len() != 136 || flat.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut pts = [[0.0f32; 2]; 68];
    for (p, xy) in pts.iter_mut().zip(flat.chunks_exact(2)) {
        *p = [xy[0], xy[1]];
    }
    Some(pts)
}

fn from_array(path: &Path, arr: &npy::NpyArray, frame: Option<usize>) -> Result<Points, Error> {
    match arr.shape.as_slice() {
        [68, 2] | [136] => {
            let pts = to_points(&arr.data)
                .ok_or_else(|| bad(path, "the points must be finite numbers"))?;
            single(path, pts, frame)
        }
        [t, 68, 2] => {
            let t = *t;
            let frames: Vec<&[f32]> = arr.data.chunks_exact(136).collect();
            match frame {
                Some(k) if k >= t => Err(Error::BadFaceFrame {
                    path: path.to_path_buf(),
                    frame: k,
                    reason: format!("the sequence has {t} frames (0..{})", t.saturating_sub(1)),
                }),
                Some(k) => to_points(frames[k]).ok_or_else(|| Error::BadFaceFrame {
                    path: path.to_path_buf(),
                    frame: k,
                    reason: "no face was found in that frame (NaN landmarks)".into(),
                }),
                None => frames
                    .iter()
                    .find_map(|f| to_points(f))
                    .ok_or_else(|| Error::NoFace {
                        path: path.to_path_buf(),
                    }),
            }
        }
        other => Err(bad(
            path,
            format!("expected landmarks of shape (68, 2) or (T, 68, 2), found {other:?}"),
        )),
    }
}

/// Read the array `name` (`name.npy` inside the zip) of an `.npz` file.
///
/// # Errors
/// [`Error::Io`] when unreadable, [`Error::BadFile`] when it is not a zip, has no such member, or
/// the member is not a valid `.npy`.
pub fn read_npz_array(path: &Path, name: &str) -> Result<npy::NpyArray, Error> {
    npz_array_from_reader(open_limited(path)?, name, path)
}

/// [`read_npz_array`] on an `.npz` held in memory; `path` only names the file in errors.
///
/// # Errors
/// As [`read_npz_array`].
pub fn npz_array_from_bytes(bytes: &[u8], name: &str, path: &Path) -> Result<npy::NpyArray, Error> {
    npz_array_from_reader(std::io::Cursor::new(bytes), name, path)
}

fn npz_array_from_reader(
    reader: impl std::io::Read + std::io::Seek,
    name: &str,
    path: &Path,
) -> Result<npy::NpyArray, Error> {
    let mut zip = zip::ZipArchive::new(reader)
        .map_err(|e| bad(path, format!("not a valid .npz (zip) file ({e})")))?;
    let member = format!("{name}.npy");
    let mut entry = zip.by_name(&member).map_err(|_| {
        bad(
            path,
            format!("the .npz has no '{name}' array; expected the shared landmark format"),
        )
    })?;
    let too_large = |bytes| Error::TooLarge {
        path: path.to_path_buf(),
        bytes,
        limit: MAX_FACE_FILE_BYTES,
    };
    if entry.size() > MAX_FACE_FILE_BYTES {
        return Err(too_large(entry.size()));
    }
    // the declared size can lie (a zip bomb): read at most the limit, reserve at most 16 MB up front
    let mut bytes = Vec::with_capacity(entry.size().min(1 << 24) as usize);
    (&mut entry)
        .take(MAX_FACE_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| bad(path, format!("cannot decompress '{member}' ({e}); the .npz is damaged, re-save it with np.savez")))?;
    if bytes.len() as u64 > MAX_FACE_FILE_BYTES {
        return Err(too_large(bytes.len() as u64));
    }
    npy::parse(&bytes).map_err(|r| bad(path, format!("'{member}': {r}")))
}

/// Write 68 points as a json list of `[x, y]` pairs (the format [`load_face`] reads).
pub fn face_to_json(points: &Points) -> String {
    let list: Vec<serde_json::Value> = points
        .iter()
        .map(|p| serde_json::json!([p[0], p[1]]))
        .collect();
    serde_json::Value::Array(list).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_face_is_normalised() {
        let face = headmotion::Face::from_points(&MEAN_FACE).unwrap();
        let (size, (cx, cy, _)) = (face.size(), face.mapping());
        assert!((size - 0.45).abs() < 1e-3, "size {size}");
        assert!((cx - 0.5).abs() < 1e-3);
        assert!((cy - 0.5).abs() < 1e-3);
        // chin (8) below the nose tip (30) below the eyes (36, 45); subject's right eye is image-left
        assert!(MEAN_FACE[8][1] > MEAN_FACE[30][1] && MEAN_FACE[30][1] > MEAN_FACE[36][1]);
        assert!(MEAN_FACE[36][0] < MEAN_FACE[45][0]);
    }

    #[test]
    fn json_forms() {
        let list = face_to_json(&MEAN_FACE);
        assert_eq!(parse_json_face(&list).unwrap(), MEAN_FACE);
        let obj = format!("{{\"points\": {list}}}");
        assert_eq!(parse_json_face(&obj).unwrap(), MEAN_FACE);
        let flat_obj = format!(
            "{{\"about\": \"x\", \"face\": {}}}",
            serde_json::to_string(&MEAN_FACE.iter().flatten().collect::<Vec<_>>()).unwrap()
        );
        assert_eq!(parse_json_face(&flat_obj).unwrap(), MEAN_FACE);
        let flat: Vec<f32> = MEAN_FACE.iter().flatten().copied().collect();
        let flat = serde_json::to_string(&flat).unwrap();
        assert_eq!(parse_json_face(&flat).unwrap(), MEAN_FACE);
        for bad in [
            "",
            "{}",
            "[1,2,3]",
            "[[1,2]]",
            "{\"points\": 3}",
            "[[1, \"a\"]]",
        ] {
            assert!(parse_json_face(bad).is_err(), "{bad}");
        }
        let short = serde_json::to_string(&vec![[0.0, 0.0]; 67]).unwrap();
        assert!(parse_json_face(&short).unwrap_err().contains("68"));
    }

    #[test]
    fn sequence_frame_choice() {
        let mut data = vec![f32::NAN; 136];
        data.extend(MEAN_FACE.iter().flatten().map(|v| v * 100.0));
        data.extend(MEAN_FACE.iter().flatten());
        let arr = npy::NpyArray {
            shape: vec![3, 68, 2],
            data,
        };
        let p = Path::new("x.npy");
        assert_eq!(
            from_array(p, &arr, None).unwrap()[0][0],
            MEAN_FACE[0][0] * 100.0
        );
        assert_eq!(from_array(p, &arr, Some(2)).unwrap(), MEAN_FACE);
        assert!(matches!(
            from_array(p, &arr, Some(0)),
            Err(Error::BadFaceFrame { .. })
        ));
        assert!(matches!(
            from_array(p, &arr, Some(3)),
            Err(Error::BadFaceFrame { .. })
        ));
        let empty = npy::NpyArray {
            shape: vec![1, 68, 2],
            data: vec![f32::NAN; 136],
        };
        assert!(matches!(
            from_array(p, &empty, None),
            Err(Error::NoFace { .. })
        ));
        let wrong = npy::NpyArray {
            shape: vec![5, 2],
            data: vec![0.0; 10],
        };
        assert!(matches!(
            from_array(p, &wrong, None),
            Err(Error::BadFile { .. })
        ));
    }
}
