//! Flush-to-zero for the duration of a step: [`FlushDenormals`].
//!
//! Subnormal floats (|x| < 1.2e-38) make x86 arithmetic tens of times slower. They appear when gates
//! saturate (`exp` of a large negative number in the sigmoid/tanh/softmax) and then flow through
//! every later multiply-add: a free-running random-weight RNN measured 0.11 ms per pair-step over its
//! first 0.05 s and 0.47 ms averaged over 2 s. Setting MXCSR's FTZ (bit 15) and DAZ (bit 6) bits
//! treats them as zero, as game engines and audio code do; values that are normal floats are
//! unaffected, so the parity fixtures and the batch bit-identity hold as before. The guard restores
//! the caller's MXCSR on drop, so the host program's floating-point environment is untouched
//! (reference: Intel SDM vol. 1, 10.2.3 "MXCSR Control and Status Register").

/// Sets FTZ and DAZ while alive (x86-64), restores the previous MXCSR on drop; a no-op elsewhere.
pub struct FlushDenormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

impl FlushDenormals {
    /// FTZ (bit 15) | DAZ (bit 6).
    pub const BITS: u32 = (1 << 15) | (1 << 6);

    /// Turns flush-to-zero on for this thread until the guard is dropped.
    #[allow(clippy::new_without_default)]
    pub fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let saved = read_mxcsr();
            write_mxcsr(saved | Self::BITS);
            FlushDenormals { saved }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            FlushDenormals {}
        }
    }
}

impl Drop for FlushDenormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        write_mxcsr(self.saved);
    }
}

/// The current MXCSR (x86-64).
#[cfg(target_arch = "x86_64")]
pub fn read_mxcsr() -> u32 {
    let mut v: u32 = 0;
    // SAFETY: `stmxcsr` stores the 32-bit MXCSR to the given, valid, writable address.
    unsafe {
        std::arch::asm!("stmxcsr [{}]", in(reg) &mut v as *mut u32, options(nostack, preserves_flags))
    };
    v
}

#[cfg(target_arch = "x86_64")]
fn write_mxcsr(v: u32) {
    // SAFETY: `ldmxcsr` loads MXCSR from a valid address; callers only set FTZ/DAZ or restore a value
    // read from MXCSR itself, so no reserved bit is set. Not `readonly`/`nomem`: the asm stays a memory
    // barrier, so the kernels' loads and stores are not moved across the change of mode.
    unsafe {
        std::arch::asm!("ldmxcsr [{}]", in(reg) &v as *const u32, options(nostack, preserves_flags))
    };
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    #[test]
    fn flushes_inside_and_restores_after() {
        let before = read_mxcsr();
        // fresh black boxes each time, so the compiler cannot reuse a product computed under FTZ
        let sub = || {
            std::hint::black_box(std::hint::black_box(1e-30f32) * std::hint::black_box(1e-10f32))
        };
        {
            let _g = FlushDenormals::new();
            assert_eq!(read_mxcsr() & FlushDenormals::BITS, FlushDenormals::BITS);
            // 1e-30 * 1e-10 = 1e-40 is subnormal: flushed to zero under FTZ
            assert_eq!(sub(), 0.0);
            assert_eq!(std::hint::black_box(2.0f32) * 3.0, 6.0);
        }
        assert_eq!(read_mxcsr(), before);
        if before & FlushDenormals::BITS == 0 {
            assert!(sub() > 0.0, "subnormals are back after the guard");
        }
    }
}
