//! Log macros of the firmware: defmt on the targets (feature `defmt`), nothing elsewhere.
//!
//! Frame telemetry uses `fw_println!` (defmt's `println!`, never filtered by `DEFMT_LOG`, so a
//! plain `cargo build` logs it); problems use `fw_warn!` (also unfiltered: a rejected frame is
//! always worth a line). Without the `defmt` feature the
//! macros evaluate nothing but still borrow their arguments, so the call sites type-check and
//! raise no unused-variable warnings on the host.

#[cfg(feature = "defmt")]
macro_rules! fw_println {
    ($($t:tt)*) => { ::defmt::println!($($t)*) };
}

#[cfg(feature = "defmt")]
macro_rules! fw_warn {
    ($($t:tt)*) => { ::defmt::println!($($t)*) };
}

#[cfg(not(feature = "defmt"))]
macro_rules! fw_println {
    ($fmt:literal $(, $arg:expr)* $(,)?) => {{ $( let _ = &$arg; )* }};
}

#[cfg(not(feature = "defmt"))]
macro_rules! fw_warn {
    ($fmt:literal $(, $arg:expr)* $(,)?) => {{ $( let _ = &$arg; )* }};
}
