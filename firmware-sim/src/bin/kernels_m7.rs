//! `kernels-m7`: the Cortex-M7 DSP int8 kernels against the scalar reference, bit for bit, on
//! the Cortex-M7 itself (QEMU `mps2-an500`), on random shapes from a fixed seed and at every
//! layer shape of SLCF-T.
//!
//! ```text
//! cargo build -p slcf-firmware --bin kernels-m7 --features m7 --target thumbv7em-none-eabihf --release
//! qemu-system-arm -M mps2-an500 -cpu cortex-m7 -m 16M -nographic \
//!   -semihosting-config enable=on,target=native -kernel kernels-m7
//! ```
//!
//! On the host the M7 kernels run through an exact emulation of `SMLAD`; this binary runs the
//! real DSP instructions. It is the kernels' conformance suite
//! (`slcf_core::kernels::conformance`) on `kernels::select()`, which must be the `m7-dsp` set,
//! then on the deliberately broken variant (`kernels::m7::M7_BROKEN`, some weight pairs with
//! their lanes swapped), which must fail: the run shows both that the kernels are exact and
//! that the suite catches a wrong one. It prints the suite's `kernel NAME: C cases, M
//! mismatches` lines, `kernels-m7: all N cases bit-exact`, then `kernels-m7: broken variant:
//! M mismatches in N cases (caught)`, and exits 0; any mismatch of the real kernels, or a
//! broken variant that passes, exits 1.
//!
//! Memory: the four 4 MiB activation buffers fill the 16 MiB PSRAM, the weight, word and
//! half-word buffers (3.1 MiB) sit in the 4 MiB RAM with the stack. No heap.
#![cfg_attr(target_os = "none", no_std)]
#![cfg_attr(target_os = "none", no_main)]

#[cfg(not(target_os = "none"))]
fn main() {
    eprintln!("kernels-m7 is firmware: build it with --target thumbv7em-none-eabihf");
    std::process::exit(2);
}

#[cfg(target_os = "none")]
#[path = "kernels_a53/cases.rs"]
#[allow(dead_code, unused_imports)]
mod cases;

#[cfg(target_os = "none")]
mod fw {
    use super::cases::{Bufs, Console};
    use cortex_m_rt::{entry, exception, ExceptionFrame};
    use slcf_core::config::SLCF_T;
    use slcf_core::kernels::{self, conformance, conformance::Plan, Kernels};
    use slcf_firmware::platform::semihosting;
    use slcf_firmware::region::Region;

    /// Exit status of a CPU exception.
    const EXIT_EXCEPTION: u32 = 4;

    #[link_section = ".psram.km_x"]
    static KM_X: Region<{ conformance::BIG }> = Region::new();
    #[link_section = ".psram.km_x2"]
    static KM_X2: Region<{ conformance::BIG }> = Region::new();
    #[link_section = ".psram.km_ref"]
    static KM_REF: Region<{ conformance::BIG }> = Region::new();
    #[link_section = ".psram.km_got"]
    static KM_GOT: Region<{ conformance::BIG }> = Region::new();
    static KM_W: Region<{ conformance::WEIGHTS }> = Region::new();
    static KM_U32: Region<{ conformance::WORDS * 4 }> = Region::new();
    static KM_U16A: Region<{ conformance::HALVES * 2 }> = Region::new();
    static KM_U16B: Region<{ conformance::HALVES * 2 }> = Region::new();

    #[exception]
    unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
        let mut c = Console::new();
        c.line(format_args!("kernels-m7: hard fault at pc {:#x}", ef.pc()));
        semihosting::exit(EXIT_EXCEPTION)
    }

    #[exception]
    unsafe fn DefaultHandler(irq: i16) {
        let mut c = Console::new();
        c.line(format_args!("kernels-m7: unexpected exception {irq}"));
        semihosting::exit(EXIT_EXCEPTION)
    }

    /// The plan on the M7: a quarter of the full suite's random draws (the emulator runs the
    /// reference beside every case) and every SLCF-T layer shape; the GDP has no M7 kernel.
    const PLAN: Plan = Plan {
        gdp: 0,
        layers: &[SLCF_T],
        seed: 0x05EE_D0E7,
        ..Plan::FULL
    };

    fn run(b: &mut Bufs<'static>, c: &mut Console) -> u32 {
        let k = kernels::select();
        let plan = PLAN.divided(4);
        c.line(format_args!(
            "kernels-m7: implementation {}, seed {:#x}",
            k.name(),
            plan.seed
        ));
        if k.name() != "m7-dsp" {
            c.line(format_args!(
                "kernels-m7: kernels::select() is not the M7 DSP set"
            ));
            return 1;
        }
        let s = conformance::run(k, b, &plan, c);
        let minmax_bad = minmax_cases(c);
        s.report("kernels-m7", c);
        let broken: &dyn Kernels = &kernels::m7::M7_BROKEN;
        let mut quiet = Quiet;
        let sb = conformance::run(broken, b, &PLAN.divided(16), &mut quiet);
        let caught = !sb.passed() && sb.mismatches() > 0;
        c.line(format_args!(
            "kernels-m7: broken variant: {} mismatches in {} cases ({})",
            sb.mismatches(),
            sb.cases(),
            if caught { "caught" } else { "NOT caught" }
        ));
        u32::from(!s.passed() || !caught || minmax_bad > 0)
    }

    /// The depth prior's two-lane u16 max/min (`kernels::m7::dsp::minmax_u16`, in place and
    /// not) against the scalar `max`/`min` on random rows of every length 0..70 and offsets
    /// 0..3 (unaligned word accesses); prints its family line and returns the mismatches.
    fn minmax_cases(c: &mut Console) -> u32 {
        use slcf_core::kernels::m7::dsp::{minmax_u16, minmax_u16_inplace};
        let mut rng = conformance::Rng::new(0x00DE_97A0);
        let (mut cases, mut bad) = (0u32, 0u32);
        let mut a = [0u16; 80];
        let mut b = [0u16; 80];
        for n in 0..70usize {
            for off in 0..3usize {
                for max in [true, false] {
                    for v in a.iter_mut().chain(b.iter_mut()) {
                        *v = rng.next_u64() as u16;
                    }
                    let (x, y) = (&a[off..off + n], &b[..n]);
                    let mut out = [0u16; 80];
                    minmax_u16(&mut out[off..off + n], x, y, max);
                    let mut inplace = [0u16; 80];
                    inplace[..n].copy_from_slice(x);
                    minmax_u16_inplace(&mut inplace[..n], y, max);
                    let want = |i: usize| if max { x[i].max(y[i]) } else { x[i].min(y[i]) };
                    cases += 1;
                    if (0..n).any(|i| out[off + i] != want(i) || inplace[i] != want(i)) {
                        bad += 1;
                    }
                }
            }
        }
        c.line(format_args!(
            "kernel minmax_u16 (depth prior): {cases} cases, {bad} mismatches"
        ));
        bad
    }

    /// Drops the broken run's per-case lines (only its totals are printed).
    struct Quiet;

    impl conformance::Sink for Quiet {
        fn line(&mut self, _args: core::fmt::Arguments<'_>) {}
    }

    #[entry]
    fn main() -> ! {
        // SAFETY: main runs once; each region is taken exactly once here.
        let raw = unsafe {
            (
                KM_X.take(),
                KM_X2.take(),
                KM_REF.take(),
                KM_GOT.take(),
                KM_W.take(),
                KM_U32.take(),
                KM_U16A.take(),
                KM_U16B.take(),
            )
        };
        let mut c = Console::new();
        let code = match Bufs::new(raw) {
            Some(mut b) => run(&mut b, &mut c),
            None => {
                c.line(format_args!("kernels-m7: misaligned buffers"));
                2
            }
        };
        semihosting::exit(code)
    }
}
