//! `fw-a53`: the slcf firmware for a Cortex-A53 (QEMU `virt`), running SLCF-S.
//!
//! ```text
//! cargo build -p slcf-firmware --bin fw-a53 --features a53 --target aarch64-unknown-none --release \
//!   --config 'target.aarch64-unknown-none.rustflags=["-C","target-feature=-strict-align"]'
//! qemu-system-aarch64 -M virt -cpu cortex-a53 -m 512M -nographic -nic none \
//!   -semihosting-config enable=on,target=native -icount shift=0 -kernel fw-a53
//! ```
//!
//! Boot (`_start`, in `a53_boot.s`, shared with `kernels-a53`): core 0 only; drop from EL3 or
//! EL2 to EL1 if entered there; FP/SIMD on (`CPACR_EL1.FPEN`, the target's code uses NEON
//! registers); stack; exception vectors; `.bss` zeroed; the stack painted for the high-water
//! probe; an identity-mapped MMU (RAM normal write-back cacheable, the low 1 GiB of
//! peripherals device memory) with caches on and alignment checking off; then `a53_main`. No
//! Rust code runs before the MMU is on, which is why
//! the firmware may be built without the target's default `+strict-align` (the `--config`
//! above: unaligned vector loads instead of byte loads). Files and the exit status go through semihosting
//! (`slcf_firmware::platform::session`). Timing: the PMU cycle counter, which QEMU advances by
//! one per instruction under `-icount shift=0` (cross-checked against the 32-bit
//! `INST_RETIRED` event counter). The busy pin is GPIO 0 of the board's PL061.
#![cfg_attr(target_os = "none", no_std)]
#![cfg_attr(target_os = "none", no_main)]

#[cfg(not(target_os = "none"))]
fn main() {
    eprintln!("fw-a53 is firmware: build it with --target aarch64-unknown-none");
    std::process::exit(2);
}

#[cfg(target_os = "none")]
mod fw {
    use slcf_core::config::{Config, SLCF_S};
    use slcf_firmware::clock::Monotonic;
    use slcf_firmware::platform::board::{self, FnPin};
    use slcf_firmware::platform::session::{self, Parts};
    use slcf_firmware::platform::stack::PaintedStack;
    use slcf_firmware::wire::TickUnit;

    /// The configuration this firmware runs.
    const CFG: Config = SLCF_S;

    // The regions, in .bss: the model (SLCF-S int8 with full learned initial states is about
    // 2.7 MB) and the largest LiDAR scan accepted (an HDL-64E scan has about 120k points).
    slcf_firmware::frame_regions!(cfg: CFG, model: 4 << 20, points: 131_072);

    core::arch::global_asm!(include_str!("a53_boot.s"));

    /// Any CPU exception: report on the semihosting console and exit non-zero.
    #[no_mangle]
    extern "C" fn a53_exception(kind: u64, esr: u64, elr: u64, far: u64) -> ! {
        defmt::error!(
            "exception {=u64}: esr {=u64:#x} elr {=u64:#x} far {=u64:#x}",
            kind,
            esr,
            elr,
            far
        );
        board::exception_exit(c"fw-a53: CPU exception\n")
    }

    /// PMU counters: cycle counter (64 bit) and event counter 0 = INST_RETIRED (32 bit).
    struct Pmu;

    impl Pmu {
        fn start() -> Self {
            // SAFETY: PMU system registers, accessible at EL1; enabling counters has no effect
            // on memory.
            unsafe {
                core::arch::asm!(
                    "msr pmevtyper0_el0, {ev}",
                    "msr pmccfiltr_el0, xzr",
                    "msr pmcntenset_el0, {en}",
                    "msr pmcr_el0, {cr}",
                    "isb",
                    ev = in(reg) 0x08u64,
                    en = in(reg) (1u64 << 31) | 1,
                    cr = in(reg) 0b111u64,
                    options(nostack)
                );
            }
            Pmu
        }
        fn instructions_lo32(&self) -> u32 {
            let v: u64;
            // SAFETY: reads a PMU counter.
            unsafe {
                core::arch::asm!("isb", "mrs {}, pmevcntr0_el0", out(reg) v, options(nostack))
            };
            v as u32
        }
    }

    impl Monotonic for Pmu {
        fn now(&mut self) -> u64 {
            let v: u64;
            // SAFETY: reads the PMU cycle counter.
            unsafe { core::arch::asm!("isb", "mrs {}, pmccntr_el0", out(reg) v, options(nostack)) };
            v
        }
        fn unit(&self) -> TickUnit {
            TickUnit::Cycles
        }
    }

    /// The PMU cycle counter as a plain function (the engine's per-stage profile; under
    /// `-icount shift=0` one cycle per instruction).
    fn cycles() -> u64 {
        Pmu.now()
    }

    /// Busy-wait delay on the generic timer (CNTVCT_EL0 at CNTFRQ_EL0).
    struct TimerDelay;

    impl embedded_hal::delay::DelayNs for TimerDelay {
        fn delay_ns(&mut self, ns: u32) {
            let (freq, start): (u64, u64);
            // SAFETY: reads the generic timer registers.
            unsafe {
                core::arch::asm!("mrs {}, cntfrq_el0", "isb", "mrs {}, cntvct_el0", out(reg) freq, out(reg) start, options(nostack));
            }
            let ticks = u64::from(ns) * freq / 1_000_000_000;
            loop {
                let now: u64;
                // SAFETY: reads the virtual counter.
                unsafe {
                    core::arch::asm!("isb", "mrs {}, cntvct_el0", out(reg) now, options(nostack))
                };
                if now.wrapping_sub(start) >= ticks {
                    break;
                }
            }
        }
    }

    /// GPIO pin `bit` of the PL061 at 0x0903_0000 (QEMU virt) as the busy output.
    fn pl061_pin(bit: u32) -> FnPin<impl FnMut(bool)> {
        let dir = (PL061 + 0x400) as *mut u32;
        // SAFETY: PL061 GPIODIR register of the virt board (device memory, mapped).
        unsafe { dir.write_volatile(dir.read_volatile() | (1 << bit)) };
        FnPin(move |high: bool| {
            // The data register is addressed through a mask in address bits [9:2].
            let reg = (PL061 + ((1usize << bit) << 2)) as *mut u32;
            // SAFETY: masked PL061 GPIODATA write, touches only this pin.
            unsafe { reg.write_volatile(if high { 1 << bit } else { 0 }) };
        })
    }

    const PL061: usize = 0x0903_0000;

    extern "C" {
        static __stack_bottom: u8;
        static __stack_top: u8;
    }

    #[no_mangle]
    extern "C" fn a53_main() -> ! {
        let mut pmu = Pmu::start();
        let (c0, i0) = (pmu.now(), pmu.instructions_lo32());
        // SAFETY: a53_main runs once, so the regions are taken once.
        let (arena, model, image, depth, points) = unsafe { take_regions() };
        // SAFETY: linker-script symbols delimiting the stack region, painted by `_start`.
        let stack = unsafe {
            PaintedStack::new(
                core::ptr::addr_of!(__stack_bottom) as usize,
                core::ptr::addr_of!(__stack_top) as usize,
            )
        };
        let parts = Parts {
            cfg: CFG,
            model,
            arena,
            bufs: board::frame_buffers(image, depth, points),
            busy: pl061_pin(0),
            delay: TimerDelay,
            clock: Pmu,
            stack,
            stage_clock: Some(cycles),
        };
        let code = session::run(parts);
        let (c1, i1) = (pmu.now(), pmu.instructions_lo32());
        // Under -icount shift=0 the two agree: cycles mod 2^32 == retired instructions.
        defmt::println!(
            "exit {=u32}: {=u64} cycles, {=u32} instructions (mod 2^32) since boot",
            code,
            c1.wrapping_sub(c0),
            i1.wrapping_sub(i0)
        );
        board::exit(code)
    }
}
