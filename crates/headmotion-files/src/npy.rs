//! NumPy `.npy` arrays through the `npyz` crate: reading any real-number array into `f32` and writing
//! `float32` arrays. (The `.npz` container is a zip of `.npy` members, opened in [`crate::faces`].)
//!
//! Read: little- or big-endian `f2`/`f4`/`f8`, signed and unsigned integers and booleans (converted to
//! `f32`), C order only (a Fortran-order array is refused with the fix). Every malformed file is an
//! error with a reason that says what to do, never a panic.
//! Written by [`write_f32`]: `<f4`, C order, format version 1.0 (as `np.save`).

use std::io::Write;

use npyz::{DType, TypeChar, WriterBuilder};

/// A decoded array: shape plus data converted to `f32`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// Dimensions, outermost first; an empty shape is a scalar holding one value.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values in C (row-major) order.
    pub data: Vec<f32>,
}

/// What to do about an array this reader cannot use.
const SAVE_AS: &str = "save it with `np.save(path, np.ascontiguousarray(a, dtype=np.float32))`";

/// Parse a complete `.npy` file held in memory. Errors are human-readable reasons that end with a fix.
pub fn parse(bytes: &[u8]) -> Result<NpyArray, String> {
    check_header_numbers(bytes)?;
    let mut cursor = std::io::Cursor::new(bytes);
    let header = npyz::NpyHeader::from_reader(&mut cursor)
        .map_err(|e| format!("not a readable .npy file ({e}); {SAVE_AS}"))?;
    let data_start = cursor.position() as usize;
    let npy = npyz::NpyFile::with_header(header, &bytes[data_start.min(bytes.len())..]);
    if npy.order() == npyz::Order::Fortran {
        return Err(format!("fortran-order arrays are not supported; {SAVE_AS}"));
    }
    let ty = match npy.dtype() {
        DType::Plain(t) => t,
        other => {
            return Err(format!(
                "unsupported .npy dtype {} (a structured array); {SAVE_AS}",
                other.descr()
            ))
        }
    };
    let size = ty.size_field();
    let supported = match ty.type_char() {
        TypeChar::Float => matches!(size, 2 | 4 | 8),
        TypeChar::Int | TypeChar::Uint => matches!(size, 1 | 2 | 4 | 8),
        TypeChar::Bool => size == 1,
        _ => false,
    };
    if !supported {
        return Err(format!("unsupported .npy dtype {ty}; {SAVE_AS}"));
    }
    let shape: Vec<usize> = npy
        .shape()
        .iter()
        .map(|&d| usize::try_from(d))
        .collect::<Result<_, _>>()
        .map_err(|_| format!("the .npy shape {:?} is too large; {SAVE_AS}", npy.shape()))?;
    let count = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| format!("the .npy shape {shape:?} is too large; {SAVE_AS}"))?;
    let need = count.checked_mul(size as usize);
    let have = bytes.len() - data_start.min(bytes.len());
    if need.is_none_or(|n| n > have) {
        return Err(format!(
            "truncated .npy data: shape {shape:?} of {ty} needs {} bytes, the file has {have}; \
             the file is cut short, {SAVE_AS}",
            need.map_or_else(|| "too many".to_string(), |n| n.to_string())
        ));
    }
    let read = |e: std::io::Error| format!("cannot read the .npy data ({e}); {SAVE_AS}");
    let data: Vec<f32> = match (ty.type_char(), size) {
        (TypeChar::Float, 2) => npy
            .into_vec::<npyz::half::f16>()
            .map_err(read)?
            .into_iter()
            .map(f32::from)
            .collect(),
        (TypeChar::Float, 4) => npy.into_vec::<f32>().map_err(read)?,
        (TypeChar::Float, 8) => convert(npy.into_vec::<f64>().map_err(read)?, |v| v as f32),
        (TypeChar::Int, 1) => convert(npy.into_vec::<i8>().map_err(read)?, f32::from),
        (TypeChar::Int, 2) => convert(npy.into_vec::<i16>().map_err(read)?, f32::from),
        (TypeChar::Int, 4) => convert(npy.into_vec::<i32>().map_err(read)?, |v| v as f32),
        (TypeChar::Int, _) => convert(npy.into_vec::<i64>().map_err(read)?, |v| v as f32),
        (TypeChar::Uint, 1) => convert(npy.into_vec::<u8>().map_err(read)?, f32::from),
        (TypeChar::Uint, 2) => convert(npy.into_vec::<u16>().map_err(read)?, f32::from),
        (TypeChar::Uint, 4) => convert(npy.into_vec::<u32>().map_err(read)?, |v| v as f32),
        (TypeChar::Uint, _) => convert(npy.into_vec::<u64>().map_err(read)?, |v| v as f32),
        _ => convert(npy.into_vec::<bool>().map_err(read)?, |b| {
            f32::from(u8::from(b))
        }),
    };
    if data.len() != count {
        return Err(format!(
            "the .npy data holds {} values, its shape {shape:?} needs {count}; {SAVE_AS}",
            data.len()
        ));
    }
    Ok(NpyArray { shape, data })
}

/// Most decimal digits the header's numbers (outside quoted strings) may hold together: their product,
/// and so every product `npyz` forms from them (element count, strides), stays below `10^19 < 2^64`.
const MAX_HEADER_DIGITS: usize = 19;

/// Refuses headers whose numbers could overflow `npyz`'s unchecked shape products (a debug build of
/// `npyz` panics on `'shape': (99999999999, 99999999999)`; found by the first unit test, see
/// `fuzz/README.md`). Counts digits outside quotes (at most 19) and inside each quoted string (at most 6:
/// no dtype this reader takes has a size of more digits).
/// Deepest bracket nesting accepted in a header (`{'descr': [('x', '<f4', (2,))], ...}` is 4 deep).
const MAX_HEADER_DEPTH: usize = 4;

fn check_header_numbers(bytes: &[u8]) -> Result<(), String> {
    let len = match bytes.get(6) {
        Some(1) if bytes.len() >= 10 => u16::from_le_bytes([bytes[8], bytes[9]]) as usize,
        Some(2 | 3) if bytes.len() >= 12 => {
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize
        }
        _ => return Ok(()), // not a header npyz reads: it reports the error
    };
    let start: usize = if bytes[6] == 1 { 10 } else { 12 };
    // npyz allocates the declared header length before reading it (fuzz finding face_npy/oom-a198442):
    // a length past the end of the file is a truncated file, refused before any allocation
    if start.saturating_add(len) > bytes.len() {
        return Err(format!(
            "truncated .npy header: it declares {len} bytes, the file has {}; {SAVE_AS}",
            bytes.len().saturating_sub(start)
        ));
    }
    let header = &bytes[start.min(bytes.len())..start.saturating_add(len).min(bytes.len())];
    let (mut digits, mut quote, mut quoted_len) = (0usize, None, 0usize);
    let mut depth = 0usize;
    for &b in header {
        // npyz's header grammar backtracks on nested brackets (fuzz finding face_npy/slow-unit-7b58399:
        // a 257-byte header of `[[[[...` took 1.5 s in a release build);
        // a real header nests at most a dict, a list of fields and a tuple, so deeper is refused here
        if quote.is_none() {
            match b {
                b'(' | b'[' | b'{' => {
                    depth += 1;
                    if depth > MAX_HEADER_DEPTH {
                        return Err(format!(
                            "malformed .npy header: brackets nested more than {MAX_HEADER_DEPTH} deep; {SAVE_AS}"
                        ));
                    }
                }
                b')' | b']' | b'}' => depth = depth.saturating_sub(1),
                _ => {}
            }
        }
        match quote {
            Some(q) if b == q => quote = None,
            Some(_) if b.is_ascii_digit() => {
                quoted_len += 1;
                if quoted_len > 6 {
                    return Err(format!("the .npy header has an oversized dtype; {SAVE_AS}"));
                }
            }
            Some(_) => {}
            None if b == b'\'' || b == b'"' => {
                quote = Some(b);
                quoted_len = 0;
            }
            None if b.is_ascii_alphanumeric() && !b.is_ascii_alphabetic() => digits += 1,
            None => {}
        }
        if digits > MAX_HEADER_DIGITS {
            return Err(format!(
                "the .npy header's shape is too large (more than {MAX_HEADER_DIGITS} digits); {SAVE_AS}"
            ));
        }
    }
    Ok(())
}

fn convert<T>(v: Vec<T>, f: impl Fn(T) -> f32) -> Vec<f32> {
    v.into_iter().map(f).collect()
}

/// Write `data` with `shape` as a little-endian float32 `.npy` (C order).
///
/// `data.len()` must equal the product of `shape`; otherwise an `InvalidInput` error is returned.
pub fn write_f32(mut out: impl Write, shape: &[usize], data: &[f32]) -> std::io::Result<()> {
    let count: usize = shape.iter().product();
    if count != data.len() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!(
                "npy shape {shape:?} holds {count} values, got {}",
                data.len()
            ),
        ));
    }
    let mut w = begin_f32(&mut out, shape)?;
    w.extend(data.iter().copied())?;
    w.finish()
}

/// Writes the header of a C-order float32 `.npy` of `shape` to `out` and returns the writer that
/// takes its values one by one ([`npyz::NpyWriter::push`]; `finish` checks the count).
///
/// # Errors
/// When writing the header fails.
pub fn begin_f32<W: Write>(out: W, shape: &[usize]) -> std::io::Result<npyz::NpyWriter<f32, W>> {
    let dims: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    npyz::WriteOptions::<f32>::new()
        .default_dtype()
        .shape(&dims)
        .writer(out)
        .begin_nd()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An `.npy` file with a hand-written header (as `np.save` lays it out) and raw data.
    pub(crate) fn npy_with_header(header: &str, data: &[u8]) -> Vec<u8> {
        let mut h = header.to_string();
        let pad = (64 - (10 + h.len() + 1) % 64) % 64;
        h.extend(std::iter::repeat_n(' ', pad));
        h.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(h.len() as u16).to_le_bytes());
        bytes.extend_from_slice(h.as_bytes());
        bytes.extend_from_slice(data);
        bytes
    }

    #[test]
    fn roundtrip_f32() {
        let data: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
        let mut bytes = Vec::new();
        write_f32(&mut bytes, &[2, 3, 4], &data).unwrap();
        assert_eq!(
            (bytes.len() - data.len() * 4) % 64,
            0,
            "header is 64-aligned"
        );
        let arr = parse(&bytes).unwrap();
        assert_eq!(arr.shape, vec![2, 3, 4]);
        assert_eq!(arr.data, data);
    }

    #[test]
    fn deeply_nested_headers_are_refused_before_the_backtracking_parser() {
        // fuzz finding face_npy/slow-unit-7b58399 (a 257-byte header of nested brackets took 1.5 s in
        // npyz's backtracking grammar): refused by the pre-scan with a named error
        let deep = format!(
            "{{'descr': '<f4', 'fortran_order': False, 'shape': {}2{} }}",
            "[".repeat(40),
            "]".repeat(40)
        );
        let e = parse(&npy_with_header(&deep, &[])).unwrap_err();
        assert!(e.contains("nested more than 4 deep"), "{e}");
        // brackets inside strings do not count, and a structured dtype (depth 4) still reaches npyz,
        // which names it as unsupported
        let quoted = "{'descr': '<f4', 'fortran_order': False, 'shape': (1,), 'x': '[[[[[[[['}";
        assert_eq!(
            parse(&npy_with_header(quoted, &[0; 4])).unwrap().shape,
            vec![1]
        );
        let structured = "{'descr': [('x', '<f4', (2,))], 'fortran_order': False, 'shape': (1,), }";
        let e = parse(&npy_with_header(structured, &[0; 8])).unwrap_err();
        assert!(e.contains("structured"), "{e}");
    }

    #[test]
    fn one_dim_shape_has_trailing_comma() {
        let mut bytes = Vec::new();
        write_f32(&mut bytes, &[3], &[1.0, 2.0, 3.0]).unwrap();
        let text = String::from_utf8_lossy(&bytes[10..]);
        assert!(text.contains("(3,") && !text.contains("(3)"), "{text}");
        assert_eq!(parse(&bytes).unwrap().shape, vec![3]);
    }

    #[test]
    fn parses_f8_f2_ints_and_big_endian_written_by_numpy() {
        // np.save(f, np.array([[1.5, -2.0]], dtype=np.float64)) — header built by hand the same way.
        let mut d = 1.5f64.to_le_bytes().to_vec();
        d.extend_from_slice(&(-2.0f64).to_le_bytes());
        let arr = parse(&npy_with_header(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 2), }",
            &d,
        ))
        .unwrap();
        assert_eq!((arr.shape, arr.data), (vec![1, 2], vec![1.5, -2.0]));
        let arr = parse(&npy_with_header(
            "{'descr': '<f2', 'fortran_order': False, 'shape': (2,), }",
            &[0x00, 0x3c, 0x00, 0xc0],
        ))
        .unwrap();
        assert_eq!(arr.data, vec![1.0, -2.0]);
        let arr = parse(&npy_with_header(
            "{'descr': '>i2', 'fortran_order': False, 'shape': (2,), }",
            &[0x00, 0x07, 0xff, 0xfe],
        ))
        .unwrap();
        assert_eq!(arr.data, vec![7.0, -2.0]);
        let arr = parse(&npy_with_header(
            "{'descr': '|u1', 'fortran_order': False, 'shape': (), }",
            &[200],
        ))
        .unwrap();
        assert_eq!((arr.shape, arr.data), (vec![], vec![200.0]));
    }

    #[test]
    fn rejects_garbage_truncation_and_unsupported_arrays_with_a_fix() {
        assert!(parse(b"hello world, not numpy").is_err());
        let mut bytes = Vec::new();
        write_f32(&mut bytes, &[68, 2], &[0.0; 136]).unwrap();
        let err = parse(&bytes[..bytes.len() - 4]).unwrap_err();
        assert!(err.contains("truncated"), "{err}");
        assert!(parse(&bytes[..12]).is_err());
        assert!(write_f32(Vec::new(), &[2, 2], &[0.0; 3]).is_err());
        for header in [
            "{'descr': '<f4', 'fortran_order': True, 'shape': (2,), }",
            "{'descr': '<c8', 'fortran_order': False, 'shape': (1,), }",
            "{'descr': '|O', 'fortran_order': False, 'shape': (1,), }",
            "{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (1,), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999, 99999999999), }",
            "{'descr': '\u{e9}f4', 'fortran_order': False, 'shape': (2,), }",
        ] {
            let err = parse(&npy_with_header(header, &[0; 16])).unwrap_err();
            assert!(err.contains("np.save"), "{header}: {err}");
        }
    }

    #[test]
    fn a_header_length_past_the_end_is_refused_before_allocating() {
        // fuzz finding (face_npy, oom): version 3, header length 19.5 MB in a 75-byte file
        let bytes = include_bytes!(
            "../../headmotion-cli/tests/fuzz_regressions/npy-v3-huge-header-length-oom.npy"
        );
        let err = parse(bytes).unwrap_err();
        assert!(err.contains("truncated .npy header"), "{err}");
    }

    #[test]
    fn a_multibyte_character_in_descr_is_an_error_not_a_panic() {
        // issue 17: the hand-written reader split the descr string at byte 1 and panicked here
        let bytes = npy_with_header(
            "{'descr': '\u{e9}', 'fortran_order': False, 'shape': (68, 2), }",
            &[0; 544],
        );
        assert!(parse(&bytes).is_err());
    }
}
