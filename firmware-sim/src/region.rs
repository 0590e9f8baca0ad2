//! Statically reserved memory regions handed out once as `&'static mut` slices.
//!
//! The firmware's big buffers (arena, image, depth, points, model) are `static` regions placed
//! by the linker script (`.bss` or a dedicated section). [`Region::take`] gives the one mutable
//! borrow of a region; a second call returns `None`, so no two `&mut` can alias.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, Ordering};

/// `N` bytes of static memory, aligned to 64 bytes (the arena plan's alignment).
#[repr(C, align(64))]
pub struct Region<const N: usize> {
    bytes: UnsafeCell<[u8; N]>,
    taken: AtomicBool,
}

// SAFETY: the bytes are only reachable through the single `&mut` returned by `take`, which the
// `taken` flag hands out at most once; the flag itself is atomic.
unsafe impl<const N: usize> Sync for Region<N> {}

impl<const N: usize> Region<N> {
    /// A zero-initialized region (lands in `.bss`, or in the section given by
    /// `#[link_section]`).
    pub const fn new() -> Self {
        Self { bytes: UnsafeCell::new([0; N]), taken: AtomicBool::new(false) }
    }

    /// Bytes of the region.
    pub const fn len(&self) -> usize {
        N
    }

    /// True for a zero-length region.
    pub const fn is_empty(&self) -> bool {
        N == 0
    }

    /// The region as a mutable slice, filled with `fill`; `None` after the first call.
    pub fn take(&'static self, fill: u8) -> Option<&'static mut [u8]> {
        if self.taken.swap(true, Ordering::AcqRel) {
            return None;
        }
        // SAFETY: `taken` was false, so this is the only reference ever created to the bytes;
        // the pointer comes from a live static and is valid and aligned for `[u8; N]`.
        let bytes = unsafe { &mut *self.bytes.get() };
        bytes.fill(fill);
        Some(&mut bytes[..])
    }
}

impl<const N: usize> Default for Region<N> {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    static R: Region<100> = Region::new();

    #[test]
    fn taken_once() {
        let a = R.take(7).unwrap();
        assert_eq!(a.len(), 100);
        assert!(a.iter().all(|&b| b == 7));
        assert_eq!(a.as_ptr() as usize % 64, 0);
        assert!(R.take(0).is_none());
    }
}
