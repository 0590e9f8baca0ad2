//! `fw-m7`: the slcf firmware for a Cortex-M7 (QEMU `mps2-an500`), running SLCF-T.
//!
//! ```text
//! cargo build -p slcf-firmware --bin fw-m7 --features m7 --target thumbv7em-none-eabihf --release
//! qemu-system-arm -M mps2-an500 -cpu cortex-m7 -m 16M -nographic \
//!   -semihosting-config enable=on,target=native -icount shift=0 -kernel fw-m7
//! ```
//!
//! cortex-m-rt does the boot (vector table, `.data`/`.bss`, FPU on, stack painted with
//! `paint-stack`). Memory: code in the 4 MiB code SSRAM, `.data`/`.bss`/arena/stack in the
//! 4 MiB RAM, model and receive buffers in the 16 MiB PSRAM (`link/m7-memory.x`). Timing: the
//! CMSDK APB timer 0, 32-bit down-counter at the 25 MHz system clock, reported in nanoseconds
//! (40 ns resolution; under `-icount shift=0` QEMU's virtual nanosecond is one instruction).
//! The busy pin is LED 0 of the board's FPGA I/O block.
#![cfg_attr(target_os = "none", no_std)]
#![cfg_attr(target_os = "none", no_main)]

#[cfg(not(target_os = "none"))]
fn main() {
    eprintln!("fw-m7 is firmware: build it with --target thumbv7em-none-eabihf");
    std::process::exit(2);
}

#[cfg(target_os = "none")]
mod fw {
    use cortex_m_rt::{entry, exception, ExceptionFrame};
    use slcf_core::config::{Config, SLCF_T};
    use slcf_firmware::clock::Monotonic;
    use slcf_firmware::platform::board::{self, FnPin};
    use slcf_firmware::platform::session::{self, Parts, EXIT_EXCEPTION};
    use slcf_firmware::platform::stack::PaintedStack;
    use slcf_firmware::wire::TickUnit;

    /// The configuration this firmware runs.
    const CFG: Config = SLCF_T;

    // The regions: the arena in on-chip RAM, the model (SLCF-T int8 with per-channel initial
    // states is a few tens of KB) and the receive buffers (the largest LiDAR scan accepted: an
    // HDL-64E scan has about 120k points) in the PSRAM.
    slcf_firmware::frame_regions!(
        cfg: CFG,
        model: 512 << 10,
        points: 131_072,
        sections: [".psram.model", ".psram.image", ".psram.depth", ".psram.points"],
    );

    /// CMSDK APB timer 0 of the MPS2 (CTRL, VALUE, RELOAD at +0, +4, +8).
    const TIMER0: usize = 0x4000_0000;
    /// The timer counts at the 25 MHz system clock: 40 ns per tick.
    const NS_PER_TICK: u64 = 40;

    struct Timer0;

    impl Timer0 {
        fn start() -> Self {
            let base = TIMER0 as *mut u32;
            // SAFETY: CMSDK timer registers of the board (device memory).
            unsafe {
                base.add(0).write_volatile(0);
                base.add(2).write_volatile(u32::MAX);
                base.add(1).write_volatile(u32::MAX);
                base.add(0).write_volatile(1);
            }
            Timer0
        }
        fn ticks(&self) -> u32 {
            // SAFETY: reads the timer's VALUE register.
            let v = unsafe { (TIMER0 as *const u32).add(1).read_volatile() };
            u32::MAX - v
        }
    }

    impl Monotonic for Timer0 {
        fn now(&mut self) -> u64 {
            u64::from(self.ticks()) * NS_PER_TICK
        }
        fn unit(&self) -> TickUnit {
            TickUnit::Nanoseconds
        }
        fn resolution(&self) -> u32 {
            NS_PER_TICK as u32
        }
    }

    /// The per-stage profile clock: timer 0 in nanoseconds (one instruction each under
    /// `-icount shift=0`, at the timer's 40 ns resolution).
    fn stage_ns() -> u64 {
        Timer0.now()
    }

    struct TimerDelay;

    impl embedded_hal::delay::DelayNs for TimerDelay {
        fn delay_ns(&mut self, ns: u32) {
            let t = Timer0;
            let start = t.ticks();
            let n = u64::from(ns).div_ceil(NS_PER_TICK);
            while u64::from(t.ticks().wrapping_sub(start)) < n {}
        }
    }

    /// LED 0 of the MPS2 FPGA I/O block (FPGAIO LED register at 0x4002_8000) as the busy pin.
    fn led_pin() -> FnPin<impl FnMut(bool)> {
        FnPin(|high: bool| {
            let reg = FPGAIO_LED as *mut u32;
            // SAFETY: the FPGAIO LED register (device memory); bit 0 only.
            unsafe {
                let v = reg.read_volatile();
                reg.write_volatile(if high { v | 1 } else { v & !1 });
            }
        })
    }

    const FPGAIO_LED: usize = 0x4002_8000;

    extern "C" {
        static _stack_end: u8;
        static _stack_start: u8;
    }

    #[exception]
    unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
        defmt::error!("hard fault at pc {=u32:#x}", ef.pc());
        board::exception_exit(c"fw-m7: hard fault\n")
    }

    #[exception]
    unsafe fn DefaultHandler(irq: i16) {
        defmt::error!("unexpected exception {=i16}", irq);
        board::exit(EXIT_EXCEPTION)
    }

    #[entry]
    fn main() -> ! {
        let mut clock = Timer0::start();
        let t0 = clock.now();
        // SAFETY: main runs once, so the regions are taken once.
        let (arena, model, image, depth, points) = unsafe { take_regions() };
        // SAFETY: cortex-m-rt's symbols delimiting the stack, painted by `paint-stack`.
        let stack = unsafe {
            PaintedStack::new(
                core::ptr::addr_of!(_stack_end) as usize,
                core::ptr::addr_of!(_stack_start) as usize,
            )
        };
        let parts = Parts {
            cfg: CFG,
            model,
            arena,
            bufs: board::frame_buffers(image, depth, points),
            busy: led_pin(),
            delay: TimerDelay,
            clock: Timer0,
            stack,
            stage_clock: Some(stage_ns),
        };
        let code = session::run(parts);
        let t1 = clock.now();
        defmt::println!(
            "exit {=u32}: {=u64} ns since boot",
            code,
            t1.wrapping_sub(t0)
        );
        board::exit(code)
    }
}
