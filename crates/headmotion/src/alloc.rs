//! Fallible allocation: zeroed buffers whose refusal is an error value, not an abort (the lowest layer:
//! it imports nothing of the crate).

/// An allocation of `bytes` bytes was refused (or its size overflows); `?` turns it into
/// `Error::OutOfMemory`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct OutOfMemory {
    /// The bytes asked for (`usize::MAX` when the size overflowed).
    pub bytes: usize,
}

/// Allocates `n` zeroed numbers (lazily zeroed pages from the allocator), or [`OutOfMemory`] instead of
/// aborting when the allocation is refused (the crate's `Error::OutOfMemory` through `?`).
pub(crate) fn try_zeroed<T: Zeroed>(n: usize) -> Result<Vec<T>, OutOfMemory> {
    let bytes = n.saturating_mul(std::mem::size_of::<T>());
    if n == 0 {
        return Ok(Vec::new());
    }
    let layout = std::alloc::Layout::array::<T>(n).map_err(|_| OutOfMemory { bytes })?;
    // SAFETY: the layout has a non-zero size; a non-null result is `n` zeroed, aligned `T`s (all-zero
    // bits are a valid `T`, the promise of `Zeroed`) owned by the global allocator with exactly this
    // layout, which is what `Vec::from_raw_parts` requires.
    unsafe {
        let p = std::alloc::alloc_zeroed(layout) as *mut T;
        if p.is_null() {
            return Err(OutOfMemory { bytes });
        }
        Ok(Vec::from_raw_parts(p, n, n))
    }
}

/// Plain numbers whose all-zero bit pattern is a valid value (zero), for [`try_zeroed`].
pub(crate) trait Zeroed: Copy {}
impl Zeroed for f32 {}
impl Zeroed for u16 {}
impl Zeroed for i8 {}
