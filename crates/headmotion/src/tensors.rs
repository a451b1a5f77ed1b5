//! The currency between the file reader and the networks: named tensors, each a shape and its f32
//! values (row-major).

use std::collections::BTreeMap;

/// Tensors by name: shape and f32 values (row-major).
pub type TensorSet = BTreeMap<String, (Vec<usize>, Vec<f32>)>;
