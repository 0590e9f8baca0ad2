//! The conformance suite of the int8 kernels: one `no_std`, heap-free set of case families
//! (shapes, parameter and data generators, one seeded RNG) that runs any [`Kernels`]
//! implementation and the scalar [`REFERENCE`] on the same inputs and compares the outputs
//! (and the results) bit for bit (`docs/kernels.md`).
//!
//! Every backend runs it: the x86 levels and the NEON kernels under their lane emulation in
//! this crate's unit tests, whatever `kernels::select()` returns and every x86 level in
//! `tests/tests/kernels_bitexact.rs`, and the real NEON kernels on a Cortex-A53 in the
//! firmware binary `kernels-a53` (`tests/tests/kernels_a53.rs` runs it in QEMU). The caller
//! provides the buffers ([`Bufs`], static regions on the target) and a [`Sink`] for the
//! report lines; [`run`] returns a [`Summary`] of cases and mismatches per family.
//!
//! The families, weighted towards the optimized paths and their fallbacks: 3D convs with
//! 8/16/24/32 input channels and output channels in multiples of 4 (the channel-interleaved
//! NEON row loops) next to odd counts, kernel 1/2/3, stride 1/2, padding 0-2, dilation 1/2,
//! short z rows (the NEON L3 pair kernel); row-window convs over sparse volumes; the 3x3/2
//! few-channel image conv, pointwise 2D convs; the fusion conv with a dense, gathered and
//! broadcast second input; the upsample-add (vector rows and the table path); the class conv
//! and argmax with ties; -128 weights and huge biases (the kernels decline), zero points at both
//! ends, multipliers and shifts from saturating to tiny; every layer shape of the SLCF-S and
//! SLCF-T configurations (realistic parameters); and the int8 GDP against its scalar twin.

use core::fmt;

use super::upsample::coarse_dims;
use super::{
    AddQuant, Column, Conv2dShape, Conv3dShape, ConvI8, FusionInput, FusionShape, Kernels,
    PointwiseShape, RowWindow, OUTSIDE, REFERENCE,
};
use crate::config::{Config, Dims2, Dims3, LayerId, LAYERS, SLCF_S};
use crate::gdp::{self, GdpQuant, NO_PIXEL};

/// The first input (`$input` values) and the reference's and the tested output (`$output`
/// values each) of a case, borrowed from the fields of the [`Bufs`] `$b` apart (its weights
/// may be borrowed too): `Some((x, want, got))`, `None` when one is larger than its buffer.
macro_rules! conv_io {
    ($b:expr, $input:expr, $output:expr) => {
        match (
            $b.x.get_mut(..$input),
            $b.want.get_mut(..$output),
            $b.got.get_mut(..$output),
        ) {
            (Some(x), Some(want), Some(got)) => Some((x, want, got)),
            _ => None,
        }
    };
}

mod cases;
mod layers;

pub use cases::AsmHits;
use cases::*;
use layers::*;
pub use layers::{layer_input, layer_lens};

/// Bytes of each big activation buffer of [`Bufs`].
pub const BIG: usize = 4 << 20;
/// Bytes of the weight buffer.
pub const WEIGHTS: usize = 64 << 10;
/// u32 entries (GDP's voxel-pixel table, the fusion gather map).
pub const WORDS: usize = 1 << 18;
/// u16 entries of each half-word buffer (depth prior + GDP table, voxel depths).
pub const HALVES: usize = 1 << 19;

/// The byte sizes of the eight regions of [`Raw`], in order (what a host run allocates).
pub const RAW_BYTES: [usize; 8] = [
    BIG,
    BIG,
    BIG,
    BIG,
    WEIGHTS,
    4 * WORDS,
    2 * HALVES,
    2 * HALVES,
];

/// Largest multiply-accumulate count of one random conv case (the reference runs it too).
const MAX_MACS: usize = 3_000_000;
/// Most output channels of a case (the per-channel parameter arrays).
pub const MAX_CHANNELS: usize = 64;
/// Mismatches printed in full per family.
const SHOW: u32 = 3;

/// One step of SplitMix64 (Steele et al. 2014) on `state`: the next 64 random bits. The
/// generator of [`Rng`], and of the host tests and benches that keep their own helpers
/// around it.
pub fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64: small, seeded, identical on every platform; the one generator of the kernel
/// tests.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// The generator of `seed` (mixed, so that small seeds give unrelated streams).
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    /// The generator whose state is `state` (the stream of [`Plan::seed`]).
    pub const fn from_state(state: u64) -> Self {
        Rng(state)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        splitmix64(&mut self.0)
    }
    /// Uniform in `0..n` (0 for `n == 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        match n {
            0 => 0,
            _ => self.next_u64() % n,
        }
    }
    /// Uniform in `0..n` (0 for `n == 0`).
    pub fn index(&mut self, n: usize) -> usize {
        self.below(n as u64) as usize
    }
    /// Uniform in `lo..=hi` (`lo` when `hi < lo`).
    pub fn usize_in(&mut self, lo: usize, hi: usize) -> usize {
        lo + self.index(hi.saturating_sub(lo) + 1)
    }
    /// Uniform in `lo..=hi`.
    pub fn i32_in(&mut self, lo: i32, hi: i32) -> i32 {
        let span = (i64::from(hi) - i64::from(lo) + 1).max(1) as u64;
        (i64::from(lo) + (self.next_u64() % span) as i64) as i32
    }
    /// Any i32, with extra weight on the extremes.
    pub fn i32_any(&mut self) -> i32 {
        match self.below(16) {
            0 => i32::MIN,
            1 => i32::MAX,
            _ => self.next_u64() as i32,
        }
    }
    /// Uniform in `[lo, hi)`.
    pub fn f64_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    /// Uniform f32 in `[-1, 1)`.
    pub fn f32_sym(&mut self) -> f32 {
        self.f64_in(-1.0, 1.0) as f32
    }
    /// One of `xs` (the default value for an empty slice).
    pub fn pick<T: Copy + Default>(&mut self, xs: &[T]) -> T {
        let i = self.index(xs.len());
        xs.get(i).copied().unwrap_or_default()
    }
    /// Fills with uniform f32 in `[-1, 1)`.
    pub fn fill_f32(&mut self, xs: &mut [f32]) {
        xs.iter_mut().for_each(|x| *x = self.f32_sym());
    }
    /// Fills with uniform i8 in `lo..=hi`.
    pub fn fill_i8(&mut self, xs: &mut [i8], lo: i8, hi: i8) {
        for x in xs {
            *x = self.i32_in(i32::from(lo), i32::from(hi)) as i8;
        }
    }
    /// A zero point: either end of the range or anything.
    pub fn zp(&mut self) -> i32 {
        match self.index(4) {
            0 => -128,
            1 => 127,
            _ => self.i32_in(-128, 127),
        }
    }
}

/// The buffers of a run, typed (on the target: static regions; on a host: vectors).
pub struct Bufs<'a> {
    x: &'a mut [i8],
    x2: &'a mut [i8],
    want: &'a mut [i8],
    got: &'a mut [i8],
    w: &'a mut [i8],
    words: &'a mut [u32],
    ha: &'a mut [u16],
    hb: &'a mut [u16],
}

/// The raw regions of [`Bufs::new`]: four of [`BIG`] bytes (two inputs, the reference's and
/// the tested output), [`WEIGHTS`] bytes, `4 *` [`WORDS`] bytes and two of `2 *` [`HALVES`]
/// bytes.
pub type Raw<'a> = (
    &'a mut [u8],
    &'a mut [u8],
    &'a mut [u8],
    &'a mut [u8],
    &'a mut [u8],
    &'a mut [u8],
    &'a mut [u8],
    &'a mut [u8],
);

impl<'a> Bufs<'a> {
    /// Views the regions; `None` when one is misaligned for its element type or shorter than
    /// its size.
    pub fn new((x, x2, want, got, w, words, ha, hb): Raw<'a>) -> Option<Self> {
        use bytemuck::try_cast_slice_mut as cast;
        let b = Bufs {
            x: cast(x).ok()?,
            x2: cast(x2).ok()?,
            want: cast(want).ok()?,
            got: cast(got).ok()?,
            w: cast(w).ok()?,
            words: cast(words).ok()?,
            ha: cast(ha).ok()?,
            hb: cast(hb).ok()?,
        };
        let big = [&b.x, &b.x2, &b.want, &b.got]
            .iter()
            .all(|s| s.len() >= BIG);
        let ok = big
            && b.w.len() >= WEIGHTS
            && b.words.len() >= WORDS
            && b.ha.len() >= HALVES
            && b.hb.len() >= HALVES;
        ok.then_some(b)
    }
}

/// Where a run's lines go (the semihosting console, stderr, a string).
pub trait Sink {
    /// Writes one line.
    fn line(&mut self, args: fmt::Arguments<'_>);
}

/// Draws per family (a draw without a valid shape within the size limits is no case; a
/// family with 0 draws is not run and not reported).
#[derive(Clone, Copy, Debug)]
pub struct Plan {
    /// The generator's initial state.
    pub seed: u64,
    /// Random 3D convs.
    pub conv3d: usize,
    /// Random row-window 3D convs.
    pub rows: usize,
    /// Random 2D convs.
    pub conv2d: usize,
    /// Random fusion convs.
    pub fusion: usize,
    /// Random small upsample-adds.
    pub add: usize,
    /// Upsample-adds large enough for the table path.
    pub add_large: usize,
    /// Random class convs + argmax.
    pub class: usize,
    /// Random GDP configurations (the first is SLCF-S's).
    pub gdp: usize,
    /// The configurations whose every layer shape (and the two upsample-adds) is a case.
    pub layers: &'static [Config],
}

impl Plan {
    /// The full suite (the `kernels-a53` run).
    pub const FULL: Plan = Plan {
        seed: 0x05EE_DA53,
        conv3d: 1200,
        rows: 500,
        conv2d: 1000,
        fusion: 600,
        add: 600,
        add_large: 4,
        class: 500,
        gdp: 24,
        layers: &[crate::config::SLCF_T],
    };

    /// The same families with every random draw count divided by `d` (at least 1 each).
    pub fn divided(&self, d: usize) -> Plan {
        let f = |n: usize| n.div_ceil(d.max(1));
        Plan {
            conv3d: f(self.conv3d),
            rows: f(self.rows),
            conv2d: f(self.conv2d),
            fusion: f(self.fusion),
            add: f(self.add),
            add_large: f(self.add_large),
            class: f(self.class),
            gdp: f(self.gdp),
            ..*self
        }
    }
}

/// Number of families of a [`Summary`].
pub const FAMILIES: usize = 20;

/// The result of [`run`].
#[derive(Clone, Debug)]
pub struct Summary {
    /// The tested implementation's name.
    pub name: &'static str,
    /// Cases and mismatches per family (those of `run` order; a family that was not run has
    /// an empty name).
    pub families: [Tally; FAMILIES],
    /// Cases per NEON assembly row loop the shapes select (see [`AsmHits`]).
    pub asm: AsmHits,
}

impl Summary {
    /// The families that ran.
    pub fn ran(&self) -> impl Iterator<Item = &Tally> {
        self.families.iter().filter(|t| !t.name.is_empty())
    }
    /// All cases.
    pub fn cases(&self) -> u32 {
        self.ran().map(|t| t.cases).sum()
    }
    /// Mismatching cases.
    pub fn mismatches(&self) -> u32 {
        self.ran().map(|t| t.bad).sum()
    }
    /// Families that ran without a single case (their generator never made a valid shape).
    pub fn empty(&self) -> u32 {
        self.ran().map(|t| u32::from(t.cases == 0)).sum()
    }
    /// True when every family ran cases and every case was bit-exact.
    pub fn passed(&self) -> bool {
        self.mismatches() == 0 && self.empty() == 0
    }

    /// Prints the asm row loop counts, one `kernel NAME: C cases, M mismatches` line per
    /// family, then `PREFIX: all N cases bit-exact` or `PREFIX: FAILED: ...`.
    pub fn report(&self, prefix: &str, c: &mut dyn Sink) {
        let [h8, h16, h24, h32] = self.asm.0;
        c.line(format_args!(
            "asm row loops selected: 8 ch s1 {} s2 {}, 16 ch s1 {} s2 {}, 24 ch {}, 32 ch s1 {} s2 {}",
            h8[0],
            h8[1],
            h16[0],
            h16[1],
            h24[0] + h24[1],
            h32[0],
            h32[1]
        ));
        for t in self.ran() {
            c.line(format_args!(
                "kernel {}: {} cases, {} mismatches",
                t.name, t.cases, t.bad
            ));
        }
        let (cases, bad, empty) = (self.cases(), self.mismatches(), self.empty());
        if self.passed() {
            c.line(format_args!("{prefix}: all {cases} cases bit-exact"));
        } else {
            c.line(format_args!(
                "{prefix}: FAILED: {bad} of {cases} cases mismatch, {empty} families without cases"
            ));
        }
    }
}

/// Cases and mismatches of one case family.
#[derive(Clone, Copy, Debug)]
pub struct Tally {
    /// The family: the kernel, and in parentheses the kind of shapes.
    pub name: &'static str,
    /// Cases run.
    pub cases: u32,
    /// Cases whose output (or result) differs from the reference's.
    pub bad: u32,
}

impl Tally {
    const fn new(name: &'static str) -> Self {
        Tally {
            name,
            cases: 0,
            bad: 0,
        }
    }
    /// Prefills `want` and `got` with different bytes, runs `run` with the reference into
    /// `want` and with `k` into `got`, and counts the case.
    fn compare<E: PartialEq>(
        &mut self,
        c: &mut dyn Sink,
        k: &dyn Kernels,
        (want, got): (&mut [i8], &mut [i8]),
        what: fmt::Arguments<'_>,
        run: impl Fn(&dyn Kernels, &mut [i8]) -> Result<(), E>,
    ) {
        want.fill(0x55);
        got.fill(0x2A);
        let rw = run(&REFERENCE, want);
        let rg = run(k, got);
        self.check(c, diff(&rw, &rg, want, got), what);
    }

    /// Counts a case; prints the first mismatches with `what` (the case's shape).
    fn check(&mut self, c: &mut dyn Sink, diff: Option<Diff>, what: fmt::Arguments<'_>) {
        self.cases += 1;
        let Some(d) = diff else { return };
        self.bad += 1;
        if self.bad <= SHOW {
            c.line(format_args!(
                "MISMATCH {} case {}: {what}: {d}",
                self.name,
                self.cases - 1
            ));
        }
    }
}

/// How two outputs differ.
pub enum Diff {
    /// The two calls returned different results.
    Result,
    /// `count` bytes differ, the first at `at` (`want` by the reference, `got` by the
    /// implementation under test).
    Bytes {
        /// First differing byte.
        at: usize,
        /// Differing bytes.
        count: usize,
        /// The reference's byte at `at`.
        want: i8,
        /// The byte under test at `at`.
        got: i8,
    },
}

impl fmt::Display for Diff {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Diff::Result => f.write_str("different results"),
            Diff::Bytes {
                at,
                count,
                want,
                got,
            } => write!(
                f,
                "{count} bytes differ, first at {at}: reference {want}, optimized {got}"
            ),
        }
    }
}

/// Compares results and bytes.
fn diff<E: PartialEq>(
    rw: &Result<(), E>,
    rg: &Result<(), E>,
    want: &[i8],
    got: &[i8],
) -> Option<Diff> {
    if rw != rg {
        return Some(Diff::Result);
    }
    let mut first = None;
    let mut count = 0;
    for (i, (&a, &b)) in want.iter().zip(got).enumerate() {
        if a != b {
            count += 1;
            first.get_or_insert((i, a, b));
        }
    }
    if want.len() != got.len() {
        return Some(Diff::Result);
    }
    first.map(|(at, want, got)| Diff::Bytes {
        at,
        count,
        want,
        got,
    })
}

/// Per-channel int8 conv parameters of a case (the weights live in [`Bufs`]'s weight buffer).
pub struct Params {
    /// Bias per output channel.
    pub bias: [i32; MAX_CHANNELS],
    /// Q31 multiplier per output channel.
    pub mult: [i32; MAX_CHANNELS],
    /// Right shift per output channel.
    pub shift: [i32; MAX_CHANNELS],
    /// Output channels.
    pub n: usize,
    /// Input zero point.
    pub zp_in: i32,
    /// Output zero point.
    pub zp_out: i32,
    /// ReLU epilogue.
    pub relu: bool,
    /// -128 weights or biases that may saturate: the NEON channel-interleaved kernels
    /// decline.
    pub declines: bool,
}

impl Params {
    /// Draws `cout` channels' parameters and `cout * per_out` weights into `w`; `None` when
    /// they do not fit.
    pub fn draw(r: &mut Rng, cout: usize, per_out: usize, w: &mut [i8]) -> Option<Self> {
        if cout > MAX_CHANNELS {
            return None;
        }
        // 1 case in 8 with -128 weights, 1 in 16 with biases that may saturate (the NEON
        // kernels decline both: the fallbacks are checked too).
        let wlo = if r.index(8) == 0 { -128 } else { -127 };
        r.fill_i8(w.get_mut(..cout.checked_mul(per_out)?)?, wlo, 127);
        let huge = r.index(16) == 0;
        let mut q = Params {
            bias: [0; MAX_CHANNELS],
            mult: [0; MAX_CHANNELS],
            shift: [0; MAX_CHANNELS],
            n: cout,
            zp_in: r.zp(),
            zp_out: r.zp(),
            relu: r.index(2) == 0,
            declines: wlo == -128 || huge,
        };
        for c in 0..cout {
            let b = if huge {
                r.next_u64() as i32
            } else if r.index(2) == 0 {
                r.i32_in(-50_000, 50_000)
            } else {
                r.i32_in(-1 << 20, 1 << 20)
            };
            let (m, s) = match r.index(8) {
                0 => (r.i32_in(0, i32::MAX), r.i32_in(-31, 31)),
                1 => (r.i32_in(1 << 30, i32::MAX), r.i32_in(-6, 4)),
                // Right shifts of 0-3 with a small multiplier: most outputs in range and
                // every rounding step visible (half the values of a shift of 1 are ties).
                2 | 3 => {
                    let s = r.i32_in(0, 3);
                    (r.i32_in(1 << (19 + s), 1 << (23 + s)), s)
                }
                _ => (r.i32_in(1 << 30, i32::MAX), r.i32_in(4, 18)),
            };
            if let (Some(bb), Some(mm), Some(ss)) =
                (q.bias.get_mut(c), q.mult.get_mut(c), q.shift.get_mut(c))
            {
                (*bb, *mm, *ss) = (b, m, s);
            }
        }
        Some(q)
    }

    /// The conv parameters over weights `w`.
    pub fn conv<'a>(&'a self, w: &'a [i8]) -> ConvI8<'a> {
        let n = self.n.min(MAX_CHANNELS);
        ConvI8 {
            weights: w,
            bias: self.bias.get(..n).unwrap_or(&[]),
            mult: self.mult.get(..n).unwrap_or(&[]),
            shift: self.shift.get(..n).unwrap_or(&[]),
            zp_in: self.zp_in,
            zp_out: self.zp_out,
            relu: self.relu,
        }
    }
}

/// The geometry of a conv case, for the mismatch report.
#[derive(Clone, Copy)]
struct Geo {
    cin: usize,
    cout: usize,
    dims: [usize; 3],
    k: usize,
    s: usize,
    pad: usize,
    dil: usize,
}

impl fmt::Display for Geo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [x, y, z] = self.dims;
        write!(
            f,
            "cin {} cout {} in {x}x{y}x{z} k {} s {} pad {} dil {}",
            self.cin, self.cout, self.k, self.s, self.pad, self.dil
        )
    }
}

/// The parameters of a case, for the mismatch report.
struct Show<'a>(&'a Params);

impl fmt::Display for Show<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let q = self.0;
        write!(
            f,
            "zp_in {} zp_out {} relu {} mult0 {} shift0 {}",
            q.zp_in,
            q.zp_out,
            q.relu,
            q.mult.first().copied().unwrap_or(0),
            q.shift.first().copied().unwrap_or(0)
        )
    }
}

/// Runs the families of `plan` on `k` and the reference; the first mismatches of each family
/// go to `c` as `MISMATCH` lines.
pub fn run(k: &dyn Kernels, b: &mut Bufs, plan: &Plan, c: &mut dyn Sink) -> Summary {
    let mut r = Rng::from_state(plan.seed);
    let name = |n: usize, name: &'static str| Tally::new(if n > 0 { name } else { "" });
    let mut t3 = [
        name(plan.conv3d, "conv3d_i8 (8/16/24/32 channels in, 3x3x3)"),
        name(plan.conv3d, "conv3d_i8 (z <= 8)"),
        name(plan.conv3d, "conv3d_i8 (other)"),
    ];
    let mut hits = AsmHits::default();
    let mut rows = name(plan.rows, "conv3d_i8_rows");
    let mut t2 = [
        name(plan.conv2d, "conv2d_i8 (3x3/2/p1, 1-5 channels)"),
        name(plan.conv2d, "conv2d_i8 (pointwise)"),
        name(plan.conv2d, "conv2d_i8 (8/16/24/32 channels, 3x3)"),
        name(plan.conv2d, "conv2d_i8 (other)"),
    ];
    let mut tf = [
        name(plan.fusion, "fusion1x1_i8 (dense)"),
        name(plan.fusion, "fusion1x1_i8 (gather)"),
        name(plan.fusion, "fusion1x1_i8 (broadcast)"),
    ];
    let mut add = name(plan.add, "add_upsampled_i8");
    let mut add_large = name(plan.add_large, "add_upsampled_i8 (large)");
    let mut class = name(plan.class, "class_argmax_i8");
    let mut gdp_t = name(plan.gdp, "gdp_int8");
    let nl = plan.layers.len();
    let mut tl = [
        name(nl, "conv2d_i8 (layers)"),
        name(nl, "conv3d_i8 (layers)"),
        name(nl, "fusion1x1_i8 (layers)"),
        name(nl, "class_argmax_i8 (layers)"),
        name(nl, "add_upsampled_i8 (layers)"),
    ];

    for _ in 0..plan.conv3d {
        let [a, z, o] = &mut t3;
        conv3d_case(k, &mut r, b, c, [a, z, o], &mut hits);
    }
    for _ in 0..plan.rows {
        rows_case(k, &mut r, b, c, &mut rows, &mut hits);
    }
    for _ in 0..plan.conv2d {
        let [a, p, q, o] = &mut t2;
        conv2d_case(k, &mut r, b, c, [a, p, q, o], &mut hits);
    }
    for _ in 0..plan.fusion {
        let [d, g, br] = &mut tf;
        fusion_case(k, &mut r, b, c, [d, g, br]);
    }
    for _ in 0..plan.add {
        add_case(k, &mut r, b, c, &mut add, false);
    }
    for _ in 0..plan.add_large {
        add_case(k, &mut r, b, c, &mut add_large, true);
    }
    for _ in 0..plan.class {
        class_case(k, &mut r, b, c, &mut class);
    }
    for i in 0..plan.gdp {
        gdp_case(k, &mut r, b, c, &mut gdp_t, i == 0);
    }
    for cfg in plan.layers {
        layer_cases(k, &mut r, b, c, cfg, &mut tl);
    }

    let [a3, b3, c3] = t3;
    let [a2, b2, c2, d2] = t2;
    let [af, bf, cf] = tf;
    let [l0, l1, l2, l3, l4] = tl;
    Summary {
        name: k.name(),
        families: [
            a3, b3, c3, rows, a2, b2, c2, d2, af, bf, cf, add, add_large, class, gdp_t, l0, l1, l2,
            l3, l4,
        ],
        asm: hits,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::SLCF_T;
    use std::string::String;
    use std::vec::Vec;

    /// The report lines of a run.
    struct Lines(String);

    impl Sink for Lines {
        fn line(&mut self, args: fmt::Arguments<'_>) {
            use fmt::Write as _;
            let _ = writeln!(self.0, "{args}");
        }
    }

    /// Runs `plan` on `k` with heap buffers: the summary and the report lines.
    fn run_on(k: &dyn Kernels, plan: &Plan) -> (Summary, Lines) {
        let mut v: [Vec<u32>; 8] = RAW_BYTES.map(|n| std::vec![0u32; n / 4]);
        let [x, x2, want, got, w, words, ha, hb] = v
            .each_mut()
            .map(|b| bytemuck::cast_slice_mut(b.as_mut_slice()));
        let mut b = Bufs::new((x, x2, want, got, w, words, ha, hb)).unwrap();
        let mut lines = Lines(String::new());
        let s = run(k, &mut b, plan, &mut lines);
        (s, lines)
    }

    /// Runs `plan` on `k`; fails on any mismatch or empty family.
    fn conforms(k: &dyn Kernels, plan: &Plan) {
        let (s, mut lines) = run_on(k, plan);
        s.report(k.name(), &mut lines);
        std::eprint!("{}", lines.0);
        assert!(s.passed(), "{}", lines.0);
        assert!(s.cases() > 0);
    }

    /// The NEON kernels through their lane emulation (half of the target's random
    /// draws, SLCF-T's layers; the target runs them all in `kernels-a53`).
    #[test]
    fn neon_emulation_conforms() {
        let plan = Plan {
            gdp: 0,
            ..Plan::FULL.divided(if cfg!(miri) { 200 } else { 2 })
        };
        conforms(&super::super::neon::NEON, &plan);
    }

    /// The Cortex-M7 DSP kernels through their exact `SMLAD` emulation (half of the target's
    /// random draws, the layers of both configurations; `kernels-m7` runs the real
    /// instructions), and the deliberately broken variant, which the suite must catch.
    #[test]
    fn m7_emulation_conforms_and_the_broken_variant_fails() {
        let plan = Plan {
            gdp: 0,
            layers: &[SLCF_S, SLCF_T],
            ..Plan::FULL.divided(if cfg!(miri) { 200 } else { 2 })
        };
        conforms(&super::super::m7::M7, &plan);
        let (s, lines) = run_on(&super::super::m7::M7_BROKEN, &plan.divided(4));
        assert!(!s.passed(), "the broken M7 variant passed:\n{}", lines.0);
        assert!(s.mismatches() > 0);
    }

    /// Every x86 level this CPU has, on the whole suite and the layers of both configurations.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn x86_levels_conform() {
        let levels = [super::super::x86::avx2(), super::super::x86::avx512_vnni()];
        if levels.iter().all(Option::is_none) {
            crate::test_skip("no AVX2 on this CPU: the x86 conformance run is vacuous");
        }
        let plan = Plan {
            gdp: 0,
            layers: &[SLCF_S, SLCF_T],
            ..Plan::FULL
        };
        for k in levels.into_iter().flatten() {
            conforms(k, &plan);
        }
    }
}
