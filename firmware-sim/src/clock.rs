//! Timing sources of the frame loop: a monotonic counter for measuring a step, and a probe for
//! memory high-water marks.

use crate::wire::TickUnit;

/// A free-running monotonic counter (instructions, cycles or nanoseconds).
pub trait Monotonic {
    /// The current count; wraps only after far longer than a frame.
    fn now(&mut self) -> u64;
    /// What the count counts.
    fn unit(&self) -> TickUnit;
    /// Granularity of the count (1 = exact).
    fn resolution(&self) -> u32 {
        1
    }
}

/// Measures how much stack the firmware has used (painted-stack scan on the targets).
pub trait StackProbe {
    /// Bytes of stack used since boot; 0 when not measured.
    fn stack_high_water(&mut self) -> u32;
}

/// A probe for platforms that do not measure the stack.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoStackProbe;

impl StackProbe for NoStackProbe {
    fn stack_high_water(&mut self) -> u32 {
        0
    }
}
