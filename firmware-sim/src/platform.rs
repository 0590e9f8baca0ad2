//! Bare-metal support shared by the two firmware binaries (`target_os = "none"` only):
//! semihosting calls and files, the defmt global logger, the painted-stack probe, the board
//! glue (busy pin, receive buffers, exits) and the panic handler.
//!
//! Semihosting is how the emulated boards talk to the outside world here: QEMU runs with
//! `-semihosting-config enable=on,target=native`, and paths are relative to QEMU's working
//! directory. On silicon the same [`crate::app`] loop runs over a UART instead.

pub mod board;
pub mod semihosting;
pub mod session;
pub mod stack;

#[cfg(feature = "defmt")]
pub mod logger;

/// Exit status of a panic.
pub const EXIT_PANIC: u32 = 101;

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    #[cfg(feature = "defmt")]
    {
        match info.location() {
            Some(l) => defmt::error!("panic at {=str}:{=u32}", l.file(), l.line()),
            None => defmt::error!("panic"),
        }
        logger::flush();
    }
    #[cfg(not(feature = "defmt"))]
    let _ = info;
    semihosting::exit(EXIT_PANIC)
}
