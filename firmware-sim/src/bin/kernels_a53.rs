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
//! run there); this binary runs the real intrinsics and assembly row loops. For every int8
//! entry point the NEON `Kernels` implementation overrides (`conv2d_i8`, `conv3d_i8`,
//! `conv3d_i8_rows`, `fusion1x1_i8`, `add_upsampled_i8`, `class_argmax_i8`) and for the
//! 8-channel NEON GDP loop (`gdp::gdp_int8` against `gdp::gdp_int8_scalar`), it draws shapes
//! and data ([`cases`]), runs the NEON path and the reference on the same inputs and compares
//! the outputs byte for byte. It prints one line per case family on the semihosting console,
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

    core::arch::global_asm!(
        r#"
        .section .text.boot, "ax"
        .global _start
    _start:
        mrs     x0, mpidr_el1
        and     x0, x0, #0xff
        cbnz    x0, 9f
        mrs     x0, CurrentEL
        lsr     x0, x0, #2
        cmp     x0, #3
        b.eq    3f
        cmp     x0, #2
        b.eq    2f
        b       1f
    3:  // EL3 -> EL1: EL1 is AArch64 and non-secure.
        mov     x0, #(1 << 10) | (1 << 0)
        msr     scr_el3, x0
        mov     x0, #0x3c5
        msr     spsr_el3, x0
        adr     x0, 1f
        msr     elr_el3, x0
        eret
    2:  // EL2 -> EL1: EL1 is AArch64, may use the counters.
        mov     x0, #(1 << 31)
        msr     hcr_el2, x0
        mov     x0, #3
        msr     cnthctl_el2, x0
        msr     cntvoff_el2, xzr
        mov     x0, #0x3c5
        msr     spsr_el2, x0
        adr     x0, 1f
        msr     elr_el2, x0
        eret
    1:  // EL1.
        mov     x0, #(3 << 20)
        msr     cpacr_el1, x0
        isb
        ldr     x0, =__stack_top
        mov     sp, x0
        ldr     x0, =__vectors
        msr     vbar_el1, x0
        ldr     x0, =__bss_start
        ldr     x1, =__bss_end
    4:  cmp     x0, x1
        b.hs    7f
        stp     xzr, xzr, [x0], #16
        b       4b
    7:  // MMU: MAIR attr0 = device nGnRnE, attr1 = normal write-back RW-allocate.
        mov     x0, #0xff00
        msr     mair_el1, x0
        // TCR: T0SZ = 25 (39-bit VA, level-1 start), inner/outer WB WA, inner shareable,
        // 4 KiB granule, TTBR1 walks disabled, 32-bit PA.
        ldr     x0, =(25 | (1 << 8) | (1 << 10) | (3 << 12) | (1 << 23))
        msr     tcr_el1, x0
        ldr     x0, =__pagetable
        msr     ttbr0_el1, x0
        dsb     sy
        tlbi    vmalle1
        dsb     sy
        isb
        mrs     x0, sctlr_el1
        orr     x0, x0, #(1 << 0)
        orr     x0, x0, #(1 << 2)
        orr     x0, x0, #(1 << 12)
        bic     x0, x0, #(1 << 1)       // A = 0: no alignment fault on Normal memory
        msr     sctlr_el1, x0
        isb
        bl      ka_main
    9:  wfe
        b       9b

        .section .data.pagetable, "aw"
        .balign 4096
    __pagetable:
        // 1 GiB blocks: 0x0000_0000 device (AttrIndx 0, AF, PXN|UXN), 0x4000_0000 normal
        // (AttrIndx 1, AF, inner shareable); the rest unmapped.
        .quad 0x0000000000000000 | (1 << 10) | (3 << 53) | 1
        .quad 0x0000000040000000 | (1 << 10) | (3 << 8) | (1 << 2) | 1
        .fill 510, 8, 0

        .section .text.vectors, "ax"
        .balign 2048
    __vectors:
        .irp i, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15
        .balign 128
        mov     x0, #\i
        b       __exception
        .endr
    __exception:
        mrs     x1, esr_el1
        mrs     x2, elr_el1
        mrs     x3, far_el1
        bl      ka_exception
        b       9b
        "#
    );

    /// Any CPU exception: report on the semihosting console and exit non-zero.
    #[no_mangle]
    extern "C" fn ka_exception(kind: u64, esr: u64, elr: u64, far: u64) -> ! {
        let mut c = Console::new();
        c.line(format_args!(
            "kernels-a53: CPU exception {kind}: esr {esr:#x} elr {elr:#x} far {far:#x}"
        ));
        semihosting::exit(EXIT_EXCEPTION)
    }

    #[no_mangle]
    extern "C" fn ka_main() -> ! {
        // A panic's location goes to the defmt log (decode with `defmt-print -e ELF`).
        let log = File::open(c"defmt.bin", Mode::WriteBinary).ok();
        if let Some(f) = &log {
            slcf_firmware::platform::logger::init(f.handle());
        }
        // SAFETY: ka_main runs once; each region is taken exactly once here.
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
