//! Statically reserved memory regions handed out as `&'static mut` slices.
//!
//! The firmware's big buffers (arena, model, image, depth, points) are `static` regions placed
//! by the linker script in `.bss` or in a `NOLOAD` section (external PSRAM on the M7). A region
//! is exactly its bytes (rounded up to its alignment), so the ELF symbol size of the arena is
//! what the budget test compares with `plan::arena_len`. The bytes start uninitialized (no
//! startup code has to clear them) and [`Region::take`] zeroes them before handing them out.

use core::cell::UnsafeCell;
use core::mem::MaybeUninit;

/// 16-byte alignment marker (the model file's tensor alignment; enough for u16/f32 views).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(16))]
pub struct Align16;

/// `N` bytes of static memory aligned like `A` (`u8`: no alignment, exact size `N`).
#[repr(C)]
pub struct Region<const N: usize, A = Align16> {
    _align: [A; 0],
    bytes: UnsafeCell<MaybeUninit<[u8; N]>>,
}

// SAFETY: the bytes are only reachable through the `&mut` returned by `take`, whose contract
// allows a single call per region.
unsafe impl<const N: usize, A> Sync for Region<N, A> {}

impl<const N: usize, A> Region<N, A> {
    /// An uninitialized region (lands in `.bss`, or in the `#[link_section]` given).
    pub const fn new() -> Self {
        Self {
            _align: [],
            bytes: UnsafeCell::new(MaybeUninit::uninit()),
        }
    }

    /// Bytes of the region.
    pub const fn len(&self) -> usize {
        N
    }

    /// True for a zero-length region.
    pub const fn is_empty(&self) -> bool {
        N == 0
    }

    /// The region as a mutable slice, zeroed.
    ///
    /// # Safety
    /// Call at most once per region over the whole program (the firmware's `main` takes each
    /// region once at boot), so that no two `&mut` to the bytes exist.
    // Interior mutability through the UnsafeCell; the single-call contract makes it unique.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn take(&'static self) -> &'static mut [u8] {
        let p = self.bytes.get().cast::<u8>();
        // SAFETY: the caller guarantees this is the only reference ever created to the bytes;
        // the pointer comes from a live static, valid for N bytes; they are initialized here
        // before the slice is made.
        unsafe {
            p.write_bytes(0, N);
            core::slice::from_raw_parts_mut(p, N)
        }
    }
}

impl<const N: usize, A> Default for Region<N, A> {
    fn default() -> Self {
        Self::new()
    }
}

/// Declares a firmware binary's static regions for configuration `cfg`, `#[no_mangle]` so the
/// budget tools find them by name: `SLCF_ARENA` (exactly `plan::arena_len(cfg)` bytes, no
/// alignment padding), `SLCF_MODEL` (`model` bytes), `SLCF_IMAGE` and `SLCF_DEPTH` (the
/// configuration's RGB image, 3 bytes a pixel, and u16 depth image) and `SLCF_POINTS`
/// (`points` LiDAR points of 16 bytes), the last four each in a link section when `sections`
/// names them; and `unsafe fn take_regions()`, which hands the five out, in that order, once.
#[macro_export]
macro_rules! frame_regions {
    (
        cfg: $cfg:expr,
        model: $model:expr,
        points: $points:expr
        $(, sections: [$model_s:literal, $image_s:literal, $depth_s:literal, $points_s:literal])?
        $(,)?
    ) => {
        /// The inference arena: exactly `plan::arena_len` bytes (the budget test reads it).
        #[no_mangle]
        static SLCF_ARENA: $crate::region::Region<{ ::slcf_core::plan::arena_len(&$cfg) }, u8> =
            $crate::region::Region::new();
        /// The model file.
        #[no_mangle]
        $(#[link_section = $model_s])?
        static SLCF_MODEL: $crate::region::Region<{ $model }> = $crate::region::Region::new();
        /// The received RGB image.
        #[no_mangle]
        $(#[link_section = $image_s])?
        static SLCF_IMAGE: $crate::region::Region<{ $cfg.image().len() * 3 }> =
            $crate::region::Region::new();
        /// The received depth image (u16 a pixel).
        #[no_mangle]
        $(#[link_section = $depth_s])?
        static SLCF_DEPTH: $crate::region::Region<{ $cfg.image().len() * 2 }> =
            $crate::region::Region::new();
        /// The received LiDAR scan (4 f32 a point).
        #[no_mangle]
        $(#[link_section = $points_s])?
        static SLCF_POINTS: $crate::region::Region<{ $points * 16 }> =
            $crate::region::Region::new();

        /// The regions as `(arena, model, image, depth, points)`, zeroed.
        ///
        /// # Safety
        ///
        /// Called at most once (each region is handed out once).
        #[allow(clippy::type_complexity)]
        unsafe fn take_regions() -> (
            &'static mut [u8],
            &'static mut [u8],
            &'static mut [u8],
            &'static mut [u8],
            &'static mut [u8],
        ) {
            // SAFETY: the caller calls this once, so each region is taken once.
            unsafe {
                (
                    SLCF_ARENA.take(),
                    SLCF_MODEL.take(),
                    SLCF_IMAGE.take(),
                    SLCF_DEPTH.take(),
                    SLCF_POINTS.take(),
                )
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    static R: Region<100> = Region::new();
    static B: Region<101, u8> = Region::new();

    #[test]
    fn sizes_and_alignment() {
        // SAFETY: taken once in this test only.
        let a = unsafe { R.take() };
        assert_eq!(a.len(), 100);
        assert!(a.iter().all(|&b| b == 0));
        assert_eq!(a.as_ptr() as usize % 16, 0);
        assert_eq!(core::mem::size_of::<Region<100>>(), 112);
        assert_eq!(core::mem::size_of::<Region<101, u8>>(), 101);
        assert_eq!(B.len(), 101);
    }
}
