//! The fixed limits the crate checks its inputs against and the format versions it reads: the numbers
//! its error messages quote ([`crate::Error`]), kept at the bottom of the crate so the error type needs
//! nothing above it. Each is also exported where it applies ([`crate::face::MIN_FLATNESS`],
//! [`crate::slow::MAX_COEFFICIENT`], [`crate::format::READ_VERSIONS`]).

/// Every `version` this crate reads (a version-1 file is a version-2 file with `state = "landmarks"`).
pub const READ_VERSIONS: [&str; 2] = ["1", "2"];

/// The least flatness a face may have ([`crate::face::flatness`]): its spread across its thinnest
/// direction at least 5% of that along its widest (a real face, even in profile, is above 0.3; the
/// template face is 0.8).
pub const MIN_FLATNESS: f32 = 0.05;

/// The largest `|A_p[i, c]|` of a slow layer the loader accepts (a bound against garbage, not a
/// stability test: the exporter checks the spectral radius).
pub const MAX_COEFFICIENT: f32 = 10.0;
