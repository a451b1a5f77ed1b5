//! A minimal reader and writer for NumPy `.npy` arrays (format versions 1, 2 and 3).
//!
//! Only what landmark files need: little-endian `f4`/`f8` (and integer types converted to
//! `f32`), C order. The header is a Python dict literal such as
//! `{'descr': '<f4', 'fortran_order': False, 'shape': (68, 2), }`.
//!
//! Layout written by [`write_f32`]: magic `\x93NUMPY`, version 1.0, a little-endian `u16`
//! header length, the header padded with spaces to a multiple of 64 bytes and ended by `\n`,
//! then the raw `<f4` data in row-major order.

use std::io::Write;

/// A decoded array: shape plus data converted to `f32`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// Dimensions, outermost first; an empty shape is a scalar holding one value.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values in C (row-major) order.
    pub data: Vec<f32>,
}

/// Element types this reader understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dtype {
    F4,
    F8,
    F2,
    I1,
    U1,
    I2,
    I4,
    I8,
}

impl Dtype {
    fn size(self) -> usize {
        match self {
            Dtype::I1 | Dtype::U1 => 1,
            Dtype::F2 | Dtype::I2 => 2,
            Dtype::F4 | Dtype::I4 => 4,
            Dtype::F8 | Dtype::I8 => 8,
        }
    }
}

/// Parse a complete `.npy` file held in memory. Errors are human-readable reasons.
pub fn parse(bytes: &[u8]) -> Result<NpyArray, String> {
    const MAGIC: &[u8] = b"\x93NUMPY";
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err("not a .npy file (the magic bytes \\x93NUMPY are missing)".into());
    }
    let major = bytes[6];
    let (header_len, header_start): (usize, usize) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated .npy header".into());
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => {
            return Err(format!(
                "unsupported .npy format version {v} (expected 1, 2 or 3)"
            ))
        }
    };
    let data_start = header_start
        .checked_add(header_len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| "truncated .npy header".to_string())?;
    let header = std::str::from_utf8(&bytes[header_start..data_start])
        .map_err(|_| "the .npy header is not text".to_string())?;

    let descr = dict_value(header, "descr").ok_or("the .npy header has no 'descr'")?;
    let descr = descr.trim().trim_matches(|c| c == '\'' || c == '"');
    let (endian, code) = descr.split_at(descr.len().min(1));
    let (little, code) = match endian {
        "<" | "|" | "=" => (true, code),
        ">" => (false, code),
        _ => (true, descr),
    };
    if !little && !matches!(code, "i1" | "u1" | "b1") {
        return Err(format!(
            "big-endian arrays ({descr}) are not supported; re-save as little-endian"
        ));
    }
    let dtype = match code {
        "f4" => Dtype::F4,
        "f8" => Dtype::F8,
        "f2" => Dtype::F2,
        "i1" | "b1" => Dtype::I1,
        "u1" => Dtype::U1,
        "i2" => Dtype::I2,
        "i4" => Dtype::I4,
        "i8" => Dtype::I8,
        _ => {
            return Err(format!(
                "unsupported .npy dtype {descr:?}; save as float32 or float64"
            ))
        }
    };
    let fortran =
        dict_value(header, "fortran_order").ok_or("the .npy header has no 'fortran_order'")?;
    if fortran.trim().starts_with("True") {
        return Err(
            "fortran-order arrays are not supported; save with np.ascontiguousarray".into(),
        );
    }
    let shape_text = dict_value(header, "shape").ok_or("the .npy header has no 'shape'")?;
    let shape = parse_shape(shape_text)?;
    let count = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or("the .npy shape is too large")?;
    let need = count
        .checked_mul(dtype.size())
        .ok_or("the .npy shape is too large")?;
    let raw = &bytes[data_start..];
    if raw.len() < need {
        return Err(format!(
            "truncated .npy data: shape {shape:?} needs {need} bytes, the file has {}",
            raw.len()
        ));
    }
    let raw = &raw[..need];
    let data: Vec<f32> = match dtype {
        Dtype::F4 => raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Dtype::F8 => raw
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
            .collect(),
        Dtype::F2 => raw
            .chunks_exact(2)
            .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        Dtype::I1 => raw.iter().map(|&b| b as i8 as f32).collect(),
        Dtype::U1 => raw.iter().map(|&b| b as f32).collect(),
        Dtype::I2 => raw
            .chunks_exact(2)
            .map(|c| i16::from_le_bytes([c[0], c[1]]) as f32)
            .collect(),
        Dtype::I4 => raw
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32)
            .collect(),
        Dtype::I8 => raw
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
            .collect(),
    };
    Ok(NpyArray { shape, data })
}

/// The text after `'key':` in a header dict, up to the next top-level comma.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let needle_a = format!("'{key}'");
    let needle_b = format!("\"{key}\"");
    let at = header.find(&needle_a).or_else(|| header.find(&needle_b))?;
    let rest = &header[at + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?;
    let mut depth = 0i32;
    for (i, ch) in rest.char_indices() {
        match ch {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth <= 0 => return Some(&rest[..i]),
            _ => {}
        }
    }
    Some(rest)
}

fn parse_shape(text: &str) -> Result<Vec<usize>, String> {
    let inner = text
        .trim()
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| format!("bad .npy shape {text:?}"))?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.trim_end_matches('L')
                .parse::<usize>()
                .map_err(|_| format!("bad .npy shape {text:?}"))
        })
        .collect()
}

/// IEEE half to single precision.
fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) & 1) as u32;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = if exp == 0 {
        if frac == 0 {
            sign << 31
        } else {
            // subnormal: value = frac * 2^-24
            let v = frac as f32 * (1.0 / 16_777_216.0);
            return if sign == 1 { -v } else { v };
        }
    } else if exp == 0x1f {
        (sign << 31) | 0x7f80_0000 | (frac << 13)
    } else {
        (sign << 31) | ((exp + 112) << 23) | (frac << 13)
    };
    f32::from_bits(bits)
}

/// Write `data` with `shape` as a version-1.0 little-endian float32 `.npy`.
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
    let dims = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {dims}, }}");
    // magic (6) + version (2) + length (2) + header + '\n' must be a multiple of 64.
    let total = 10 + header.len() + 1;
    let pad = (64 - total % 64) % 64;
    header.extend(std::iter::repeat_n(' ', pad));
    header.push('\n');
    let len = u16::try_from(header.len()).map_err(|_| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "npy header too long")
    })?;
    out.write_all(b"\x93NUMPY\x01\x00")?;
    out.write_all(&len.to_le_bytes())?;
    out.write_all(header.as_bytes())?;
    let mut buf = Vec::with_capacity(data.len() * 4);
    for v in data {
        buf.extend_from_slice(&v.to_le_bytes());
    }
    out.write_all(&buf)
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn one_dim_shape_has_trailing_comma() {
        let mut bytes = Vec::new();
        write_f32(&mut bytes, &[3], &[1.0, 2.0, 3.0]).unwrap();
        let text = String::from_utf8_lossy(&bytes[10..]);
        assert!(text.contains("(3,)"), "{text}");
        assert_eq!(parse(&bytes).unwrap().shape, vec![3]);
    }

    #[test]
    fn parses_f8_written_by_numpy() {
        // np.save(f, np.array([[1.5, -2.0]], dtype=np.float64)) — header built by hand the same way.
        let mut header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 2), }".to_string();
        let pad = (64 - (10 + header.len() + 1) % 64) % 64;
        header.extend(std::iter::repeat_n(' ', pad));
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(&1.5f64.to_le_bytes());
        bytes.extend_from_slice(&(-2.0f64).to_le_bytes());
        let arr = parse(&bytes).unwrap();
        assert_eq!(arr.shape, vec![1, 2]);
        assert_eq!(arr.data, vec![1.5, -2.0]);
    }

    #[test]
    fn rejects_garbage_and_truncation() {
        assert!(parse(b"hello world, not numpy").is_err());
        let mut bytes = Vec::new();
        write_f32(&mut bytes, &[68, 2], &[0.0; 136]).unwrap();
        let err = parse(&bytes[..bytes.len() - 4]).unwrap_err();
        assert!(err.contains("truncated"), "{err}");
        assert!(parse(&bytes[..12]).is_err());
        assert!(write_f32(Vec::new(), &[2, 2], &[0.0; 3]).is_err());
    }

    #[test]
    fn half_precision() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert!(f16_to_f32(0x7e00).is_nan());
    }
}
