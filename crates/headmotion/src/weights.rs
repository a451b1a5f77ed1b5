//! The weights file, as one module (its former layout): the model description of [`crate::config`], the
//! reader and writer of [`crate::format`], [`TensorSet`] and the f16 codec of [`crate::kernels::codec`].
//! New code imports from those modules.

pub use crate::config::*;
pub use crate::format::*;
pub use crate::kernels::codec::{f16_to_f32, f32_to_f16, Dtype};
pub use crate::tensors::TensorSet;
