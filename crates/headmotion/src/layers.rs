//! Pieces the two networks share: a linear layer and a LayerNorm taken from a [`TensorSet`] by name,
//! the row blocks a step is cut into, and the tap through which parity tests read every stage.

use crate::kernels::linear::PackedLinear;
use crate::tensors::TensorSet;

/// A tap receives `(stage, values (rows, n))` after each labelled stage of a step.
pub type Tap<'a> = Option<&'a mut dyn FnMut(&str, &[f32])>;

/// The packed linear layer `NAME.weight (out, in)`, `NAME.bias (out)` of `t` (names and shapes were
/// validated by the reader).
pub(crate) fn lin(t: &TensorSet, name: &str) -> PackedLinear {
    let (ws, w) = &t[&format!("{name}.weight")];
    let (_, b) = &t[&format!("{name}.bias")];
    PackedLinear::pack(w, b, ws[0], ws[1])
}

/// The LayerNorm gain and bias `NAME.weight`, `NAME.bias` of `t`.
pub(crate) fn ln(t: &TensorSet, name: &str) -> (Vec<f32>, Vec<f32>) {
    (
        t[&format!("{name}.weight")].1.clone(),
        t[&format!("{name}.bias")].1.clone(),
    )
}

/// Rows that one block of a generator step carries through the whole network before the next block
/// starts (a multiple of 2: whole pairs). A crowd's activations for all rows outgrow the caches (a
/// 1,024-character crowd holds about 8 MB of gates alone); a block keeps its LSTM inputs, gates and MLP
/// activations in L1/L2 while each layer's weights stream from L2 once per block. The kernels give every
/// row the same bits whatever the batch (see [`linear`](crate::kernels::linear)), so blocking changes
/// speed only. 96 was the fastest of 32, 96, 192 and unblocked at 1,024 and 4,096 shipped-RNN characters
/// (7.8 against 9.2 us per character unblocked at 4,096: `reports/bench/blocks.txt`, from `headmotion
/// bench --block-rows`). The Transformer uses the same.
pub const BLOCK_ROWS: usize = 96;

/// `(first row, rows)` of each block of at most `block` rows covering `0 .. rows`.
pub(crate) fn row_blocks(rows: usize, block: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..rows)
        .step_by(block.max(1))
        .map(move |r0| (r0, block.min(rows - r0)))
}
