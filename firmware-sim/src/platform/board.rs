//! Board glue shared by the firmware binaries (`fw-a53`, `fw-m7`): the busy pin over a drive
//! function, the receive buffers cut from the binaries' static regions, and the exits that
//! flush the defmt log first.

use core::convert::Infallible;

use embedded_hal::digital::{ErrorType, OutputPin};

use super::semihosting;
use super::session::EXIT_IO;
use crate::rx::FrameBuffers;

/// An output pin that `F` drives (`true` = high) and that cannot fail: each board's busy pin
/// is its register write wrapped in this.
pub struct FnPin<F>(pub F);

impl<F: FnMut(bool)> ErrorType for FnPin<F> {
    type Error = Infallible;
}

impl<F: FnMut(bool)> OutputPin for FnPin<F> {
    fn set_low(&mut self) -> Result<(), Infallible> {
        (self.0)(false);
        Ok(())
    }
    fn set_high(&mut self) -> Result<(), Infallible> {
        (self.0)(true);
        Ok(())
    }
}

/// The receive buffers over the binary's image, depth and points regions (depth as u16, points
/// as f32); exits with [`EXIT_IO`] when a region is not aligned for its element type.
pub fn frame_buffers<'a>(
    image: &'a mut [u8],
    depth: &'a mut [u8],
    points: &'a mut [u8],
) -> FrameBuffers<'a> {
    let (Ok(depth), Ok(points)) = (
        bytemuck::try_cast_slice_mut::<u8, u16>(depth),
        bytemuck::try_cast_slice_mut::<u8, f32>(points),
    ) else {
        semihosting::exit(EXIT_IO)
    };
    FrameBuffers {
        image,
        depth,
        points,
    }
}

/// Flushes the defmt log, then ends the program with exit status `code`.
#[cfg(feature = "defmt")]
pub fn exit(code: u32) -> ! {
    super::logger::flush();
    semihosting::exit(code)
}

/// A CPU exception: flushes the log (which holds the handler's report), writes `message` to
/// the semihosting console and exits with [`super::session::EXIT_EXCEPTION`].
#[cfg(feature = "defmt")]
pub fn exception_exit(message: &core::ffi::CStr) -> ! {
    super::logger::flush();
    semihosting::write0(message);
    semihosting::exit(super::session::EXIT_EXCEPTION)
}
