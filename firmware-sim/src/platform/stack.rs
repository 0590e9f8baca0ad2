//! Stack high-water by painting: the boot code fills the stack region with [`PAINT`] before
//! any Rust code runs; the deepest word no longer holding it marks the most stack ever used.

use crate::clock::StackProbe;

/// The paint word (cortex-m-rt's `paint-stack` uses the same value).
pub const PAINT: u32 = 0xCCCC_CCCC;

/// A painted stack `[bottom, top)` growing down from `top`.
pub struct PaintedStack {
    bottom: usize,
    top: usize,
}

impl PaintedStack {
    /// # Safety
    /// `[bottom, top)` must be the stack region, 4-byte aligned, painted with [`PAINT`] at boot,
    /// and readable.
    pub const unsafe fn new(bottom: usize, top: usize) -> Self {
        Self { bottom, top }
    }

    /// Bytes of the stack region.
    pub fn size(&self) -> usize {
        self.top.saturating_sub(self.bottom)
    }
}

impl StackProbe for PaintedStack {
    fn stack_high_water(&mut self) -> u32 {
        let mut p = self.bottom;
        while p < self.top {
            // SAFETY: `p` is inside the readable, aligned stack region (constructor contract);
            // a volatile read of the region below the live stack reads plain memory.
            let w = unsafe { core::ptr::read_volatile(p as *const u32) };
            if w != PAINT {
                break;
            }
            p += 4;
        }
        u32::try_from(self.top - p).unwrap_or(u32::MAX)
    }
}
