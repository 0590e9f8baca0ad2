//! `kernels-a53`: the NEON int8 kernels against the scalar reference, bit for bit, on the
//! Cortex-A53 itself (QEMU `virt`), on random shapes from a fixed seed.
//!
//! ```text
//! cargo build -p slcf-firmware --bin kernels-a53 --features a53 --target aarch64-unknown-none \
//!   --release --config 'target.aarch64-unknown-none.rustflags=["-C","target-feature=-strict-align"]'
//! qemu-system-aarch64 -M virt -cpu cortex-a53 -m 512M -nographic -nic none \
//!   -semihosting-config enable=on,target=native -kernel kernels-a53
//! ```
//!
//! On x86 the NEON kernels are tested through a lane emulation (their inline assembly cannot
//! run there); this binary runs the real intrinsics and assembly row loops. It is the
//! kernels' conformance suite (`slcf_core::kernels::conformance`, the one the host tests run
//! on every backend) with its full plan ([`cases`]): for every int8 entry point the NEON
//! `Kernels` implementation overrides (`conv2d_i8`, `conv3d_i8`, `conv3d_i8_rows`,
//! `fusion1x1_i8`, `add_upsampled_i8`, `class_argmax_i8`), at random shapes and at every
//! layer shape of SLCF-T, and for the 8-channel NEON GDP loop (`gdp::gdp_int8` against
//! `gdp::gdp_int8_scalar`), it runs the NEON path and the reference on the same inputs and
//! compares the outputs byte for byte. It prints one line per case family on the semihosting console,
//! `kernel NAME: C cases, M mismatches` (and the shape of the first mismatches), then
//! `kernels-a53: all N cases bit-exact` and exits 0, or exits 1 after any mismatch.
//!
//! Boot: the same as `fw-a53` (core 0, EL1, FP/SIMD on, identity-mapped MMU with Normal
//! cacheable RAM and alignment checks off, so the build may drop `+strict-align` like the
//! firmware's), minus the stack painting. No heap: the buffers are static regions.
#![cfg_attr(target_os = "none", no_std)]
#![cfg_attr(target_os = "none", no_main)]

#[cfg(not(target_os = "none"))]
fn main() {
    eprintln!("kernels-a53 is firmware: build it with --target aarch64-unknown-none");
    std::process::exit(2);
}

#[cfg(target_os = "none")]
#[path = "kernels_a53/cases.rs"]
mod cases;

#[cfg(target_os = "none")]
mod fw {
    use super::cases::{self, Bufs, Console};
    use slcf_firmware::platform::semihosting::{self, File, Mode};
    use slcf_firmware::region::Region;

    /// Exit status of a CPU exception.
    const EXIT_EXCEPTION: u32 = 4;

    #[no_mangle]
    static KA_X: Region<{ cases::BIG }> = Region::new();
    #[no_mangle]
    static KA_X2: Region<{ cases::BIG }> = Region::new();
    #[no_mangle]
    static KA_REF: Region<{ cases::BIG }> = Region::new();
    #[no_mangle]
    static KA_GOT: Region<{ cases::BIG }> = Region::new();
    #[no_mangle]
    static KA_W: Region<{ cases::WEIGHTS }> = Region::new();
    #[no_mangle]
    static KA_U32: Region<{ cases::WORDS * 4 }> = Region::new();
    #[no_mangle]
    static KA_U16A: Region<{ cases::HALVES * 2 }> = Region::new();
    #[no_mangle]
    static KA_U16B: Region<{ cases::HALVES * 2 }> = Region::new();

    core::arch::global_asm!(include_str!("a53_boot.s"));

    /// Any CPU exception: report on the semihosting console and exit non-zero.
    #[no_mangle]
    extern "C" fn a53_exception(kind: u64, esr: u64, elr: u64, far: u64) -> ! {
        let mut c = Console::new();
        c.line(format_args!(
            "kernels-a53: CPU exception {kind}: esr {esr:#x} elr {elr:#x} far {far:#x}"
        ));
        semihosting::exit(EXIT_EXCEPTION)
    }

    #[no_mangle]
    extern "C" fn a53_main() -> ! {
        // A panic's location goes to the defmt log (decode with `defmt-print -e ELF`).
        let log = File::open(c"defmt.bin", Mode::WriteBinary).ok();
        if let Some(f) = &log {
            slcf_firmware::platform::logger::init(f.handle());
        }
        // SAFETY: a53_main runs once; each region is taken exactly once here.
        let raw = unsafe {
            (
                KA_X.take(),
                KA_X2.take(),
                KA_REF.take(),
                KA_GOT.take(),
                KA_W.take(),
                KA_U32.take(),
                KA_U16A.take(),
                KA_U16B.take(),
            )
        };
        let mut c = Console::new();
        let code = match Bufs::new(raw) {
            Some(mut b) => cases::run_all(&mut b, &mut c),
            None => {
                c.line(format_args!("kernels-a53: misaligned buffers"));
                2
            }
        };
        drop(log);
        semihosting::exit(code)
    }
}
