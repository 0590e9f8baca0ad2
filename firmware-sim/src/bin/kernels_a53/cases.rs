//! The cases of `kernels-a53`: the kernels' conformance suite
//! (`slcf_core::kernels::conformance`, the same families, generators and RNG as the host
//! tests) on the NEON kernels (`kernels::select()`, which must be `neon`), its full plan from
//! its fixed seed, the report on the semihosting console.

use core::fmt::{self, Write as _};

use slcf_core::kernels;
use slcf_core::kernels::conformance::{self, Plan, Sink};
pub use slcf_core::kernels::conformance::{Bufs, BIG, HALVES, WEIGHTS, WORDS};
use slcf_firmware::platform::semihosting;

/// Lines on the semihosting console (formatted on the stack, no heap).
pub struct Console {
    buf: [u8; 400],
    len: usize,
}

impl fmt::Write for Console {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for &b in s.as_bytes() {
            // Room for the newline and the NUL; a longer line is cut.
            if self.len + 2 < self.buf.len() && b != 0 {
                if let Some(d) = self.buf.get_mut(self.len) {
                    *d = b;
                    self.len += 1;
                }
            }
        }
        Ok(())
    }
}

impl Console {
    /// An empty console line buffer.
    pub const fn new() -> Self {
        Console {
            buf: [0; 400],
            len: 0,
        }
    }

    /// Prints one line.
    pub fn line(&mut self, args: fmt::Arguments<'_>) {
        self.len = 0;
        let _ = self.write_fmt(args);
        let n = self.len;
        if let Some(t) = self.buf.get_mut(n..n + 2) {
            t.copy_from_slice(b"\n\0");
        }
        if let Ok(s) = core::ffi::CStr::from_bytes_until_nul(&self.buf) {
            semihosting::write0(s);
        }
    }
}

impl Sink for Console {
    fn line(&mut self, args: fmt::Arguments<'_>) {
        Console::line(self, args);
    }
}

/// Runs every case; returns the exit status (0: all bit-exact).
pub fn run_all(b: &mut Bufs<'static>, c: &mut Console) -> u32 {
    let k = kernels::select();
    let plan = Plan::FULL;
    c.line(format_args!(
        "kernels-a53: implementation {}, seed {:#x}",
        k.name(),
        plan.seed
    ));
    if k.name() != "neon" {
        c.line(format_args!(
            "kernels-a53: kernels::select() is not the NEON set"
        ));
        return 1;
    }
    let s = conformance::run(k, b, &plan, c);
    s.report("kernels-a53", c);
    u32::from(!s.passed())
}
