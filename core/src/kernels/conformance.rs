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

/// Bytes of each big activation buffer of [`Bufs`].
pub const BIG: usize = 4 << 20;
/// Bytes of the weight buffer.
pub const WEIGHTS: usize = 64 << 10;
/// u32 entries (GDP's voxel-pixel table, the fusion gather map).
pub const WORDS: usize = 1 << 18;
/// u16 entries of each half-word buffer (depth prior + GDP table, voxel depths).
pub const HALVES: usize = 1 << 19;

/// Largest multiply-accumulate count of one random conv case (the reference runs it too).
const MAX_MACS: usize = 3_000_000;
/// Most output channels of a case (the per-channel parameter arrays).
pub const MAX_CHANNELS: usize = 64;
/// Mismatches printed in full per family.
const SHOW: u32 = 3;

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
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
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

/// A random 3D conv of family `kind`: 0 the shapes of the channel-interleaved row loops
/// (8/16/24/32 input channels, output channels a multiple of 4, 3x3x3), 1 short z rows (the
/// L3 pair kernel), 2 anything.
fn conv3d_geo(r: &mut Rng, kind: usize) -> Geo {
    let (cin, cout, k) = match kind {
        0 => (r.pick(&[8, 16, 24, 32]), 4 * r.usize_in(1, 8), 3),
        _ => (
            r.usize_in(1, 33),
            r.usize_in(1, 33),
            r.pick(&[1, 2, 3, 3, 3]),
        ),
    };
    let z = if kind == 1 {
        r.usize_in(1, 8)
    } else {
        r.usize_in(1, 40)
    };
    Geo {
        cin,
        cout,
        dims: [r.usize_in(1, 6), r.usize_in(1, 9), z],
        k,
        s: r.pick(&[1, 1, 2]),
        pad: r.usize_in(0, 2),
        dil: r.pick(&[1, 1, 2]),
    }
}

/// Cases per assembly row loop that a shape and its parameters select (8, 16, 24, 32 input
/// channels x z stride 1, 2; 24 channels share one loop), from the conditions of
/// `neon::chans::fits` (a shape may still decline on its tile size).
#[derive(Clone, Copy, Debug, Default)]
pub struct AsmHits(pub [[u32; 2]; 4]);

impl AsmHits {
    fn count(&mut self, g: &Geo, q: &Params) {
        let ci = match g.cin {
            8 => 0,
            16 => 1,
            24 => 2,
            32 => 3,
            _ => return,
        };
        let ok = g.k == 3
            && matches!(g.s, 1 | 2)
            && (g.cin >= 24 || g.dil == 1)
            && g.cout.is_multiple_of(4)
            && !q.declines;
        if let (true, Some(row)) = (ok, self.0.get_mut(ci)) {
            if let Some(n) = row.get_mut(g.s - 1) {
                *n += 1;
            }
        }
    }
}

fn shape3(g: &Geo) -> Option<Conv3dShape> {
    let [x, y, z] = g.dims;
    let sh = Conv3dShape::new(g.cin, g.cout, Dims3 { x, y, z }, g.k, g.s, g.pad, g.dil).ok()?;
    let fits = sh.output_len().checked_mul(sh.weights_per_out())? <= MAX_MACS
        && sh.input_len() <= BIG
        && sh.output_len() <= BIG
        && g.cout * sh.weights_per_out() <= WEIGHTS;
    fits.then_some(sh)
}

fn conv3d_case(
    k: &dyn Kernels,
    r: &mut Rng,
    b: &mut Bufs,
    c: &mut dyn Sink,
    t: [&mut Tally; 3],
    hits: &mut AsmHits,
) {
    let kind = r.index(3);
    let g = conv3d_geo(r, kind);
    let Some(sh) = shape3(&g) else { return };
    let Some(q) = Params::draw(r, g.cout, sh.weights_per_out(), b.w) else {
        return;
    };
    let w = b.w.get(..g.cout * sh.weights_per_out()).unwrap_or(&[]);
    let p = q.conv(w);
    let x = b.x.get_mut(..sh.input_len()).unwrap_or(&mut []);
    r.fill_i8(x, -128, 127);
    let (Some(want), Some(got)) = (
        b.want.get_mut(..sh.output_len()),
        b.got.get_mut(..sh.output_len()),
    ) else {
        return;
    };
    want.fill(0x55);
    got.fill(0x2A);
    let rw = REFERENCE.conv3d_i8(&sh, x, &p, want);
    let rg = k.conv3d_i8(&sh, x, &p, got);
    hits.count(&g, &q);
    let [t0, t1, t2] = t;
    let tally = match kind {
        0 => t0,
        1 => t1,
        _ => t2,
    };
    tally.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("{g} {}", Show(&q)),
    );
}

/// A row-window conv over a volume that is one column everywhere except in a few boxes.
fn rows_case(
    k: &dyn Kernels,
    r: &mut Rng,
    b: &mut Bufs,
    c: &mut dyn Sink,
    t: &mut Tally,
    hits: &mut AsmHits,
) {
    let kind = r.index(3);
    let mut g = conv3d_geo(r, kind);
    g.dims[2] = g.dims[2].min(20);
    let Some(sh) = shape3(&g) else { return };
    let Some(q) = Params::draw(r, g.cout, sh.weights_per_out(), b.w) else {
        return;
    };
    let w = b.w.get(..g.cout * sh.weights_per_out()).unwrap_or(&[]);
    let p = q.conv(w);
    let [dx, dy, dz] = g.dims;
    // The inactive column: the zero point everywhere, or random values.
    let mut vals = [q.zp_in as i8; super::rows::MAX_COLUMN];
    let nv = g.cin * dz;
    let Some(vals) = vals.get_mut(..nv) else {
        return;
    };
    if r.index(2) == 0 {
        r.fill_i8(vals, -128, 127);
    }
    let Some(col) = Column::from_values(g.cin, dz, vals) else {
        return;
    };
    let Some(x) = b.x.get_mut(..sh.input_len()) else {
        return;
    };
    let plane = dx * dy * dz;
    for (i, v) in x.iter_mut().enumerate() {
        *v = vals
            .get((i / plane.max(1)) * dz + i % dz.max(1))
            .copied()
            .unwrap_or(0);
    }
    for _ in 0..r.usize_in(0, 3) {
        let lo = [r.index(dx), r.index(dy), r.index(dz)];
        let hi = [
            r.usize_in(lo[0], dx - 1),
            r.usize_in(lo[1], dy - 1),
            r.usize_in(lo[2], dz - 1),
        ];
        let ch = r.index(g.cin);
        for ix in lo[0]..=hi[0] {
            for iy in lo[1]..=hi[1] {
                for iz in lo[2]..=hi[2] {
                    if let Some(v) = x.get_mut(((ch * dx + ix) * dy + iy) * dz + iz) {
                        *v = r.i32_in(-128, 127) as i8;
                    }
                }
            }
        }
    }
    let Ok(rows) = RowWindow::active(&sh, x, &p, &col) else {
        return;
    };
    let (Some(want), Some(got)) = (
        b.want.get_mut(..sh.output_len()),
        b.got.get_mut(..sh.output_len()),
    ) else {
        return;
    };
    want.fill(0x55);
    got.fill(0x2A);
    let rw = REFERENCE.conv3d_i8_rows(&sh, x, &p, &rows, want);
    let rg = k.conv3d_i8_rows(&sh, x, &p, &rows, got);
    hits.count(&g, &q);
    t.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("{g} {}", Show(&q)),
    );
}

/// The four 2D families: the 3x3/2 few-channel image conv, pointwise, 8/16/24/32 channels,
/// anything.
fn conv2d_case(
    k: &dyn Kernels,
    r: &mut Rng,
    b: &mut Bufs,
    c: &mut dyn Sink,
    t: [&mut Tally; 4],
    hits: &mut AsmHits,
) {
    let kind = r.index(4);
    let (g, h, w) = match kind {
        0 => (
            Geo {
                cin: r.usize_in(1, 5),
                cout: r.usize_in(1, 20),
                dims: [1, 0, 0],
                k: 3,
                s: 2,
                pad: 1,
                dil: 1,
            },
            r.usize_in(1, 24),
            r.usize_in(1, 160),
        ),
        1 => (
            Geo {
                cin: r.usize_in(1, 48),
                cout: r.usize_in(1, 48),
                dims: [1, 0, 0],
                k: 1,
                s: 1,
                pad: 0,
                dil: 1,
            },
            r.usize_in(1, 12),
            r.usize_in(1, 64),
        ),
        2 => (
            Geo {
                cin: r.pick(&[8, 16, 24, 32]),
                cout: 4 * r.usize_in(1, 8),
                dims: [1, 0, 0],
                k: 3,
                s: r.pick(&[1, 2]),
                pad: r.pick(&[1, 1, 0, 2]),
                dil: r.pick(&[1, 1, 1, 2]),
            },
            r.usize_in(1, 8),
            r.usize_in(1, 130),
        ),
        _ => (
            Geo {
                cin: r.usize_in(1, 20),
                cout: r.usize_in(1, 20),
                dims: [1, 0, 0],
                k: r.pick(&[1, 2, 3]),
                s: r.usize_in(1, 3),
                pad: r.usize_in(0, 2),
                dil: r.usize_in(1, 2),
            },
            r.usize_in(1, 9),
            r.usize_in(1, 60),
        ),
    };
    let g = Geo {
        dims: [1, h, w],
        ..g
    };
    let Ok(sh) = Conv2dShape::new(g.cin, g.cout, Dims2 { h, w }, g.k, g.s, g.pad, g.dil) else {
        return;
    };
    let fits = sh.output_len().saturating_mul(sh.weights_per_out()) <= MAX_MACS
        && sh.input_len() <= BIG
        && sh.output_len() <= BIG
        && g.cout * sh.weights_per_out() <= WEIGHTS;
    if !fits {
        return;
    }
    let Some(q) = Params::draw(r, g.cout, sh.weights_per_out(), b.w) else {
        return;
    };
    let wts = b.w.get(..g.cout * sh.weights_per_out()).unwrap_or(&[]);
    let p = q.conv(wts);
    let Some(x) = b.x.get_mut(..sh.input_len()) else {
        return;
    };
    r.fill_i8(x, -128, 127);
    let (Some(want), Some(got)) = (
        b.want.get_mut(..sh.output_len()),
        b.got.get_mut(..sh.output_len()),
    ) else {
        return;
    };
    want.fill(0x55);
    got.fill(0x2A);
    let rw = REFERENCE.conv2d_i8(&sh, x, &p, want);
    let rg = k.conv2d_i8(&sh, x, &p, got);
    hits.count(&g, &q);
    let [t0, t1, t2, t3] = t;
    let tally = match kind {
        0 => t0,
        1 => t1,
        2 => t2,
        _ => t3,
    };
    tally.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("{g} {}", Show(&q)),
    );
}

/// The fusion conv with a dense, gathered or broadcast second input.
fn fusion_case(k: &dyn Kernels, r: &mut Rng, b: &mut Bufs, c: &mut dyn Sink, t: [&mut Tally; 3]) {
    let (mut ca, mut cb) = (r.usize_in(1, 72), r.usize_in(1, 72));
    if r.index(8) != 0 {
        ca = ca.min(128 - cb);
        cb = cb.min(128 - ca);
    }
    let cout = r.usize_in(1, 48);
    let vox = if r.index(4) != 0 {
        8 * r.usize_in(1, 160)
    } else {
        r.usize_in(1, 1300)
    };
    let Ok(sh) = FusionShape::new(ca, cb, cout, vox) else {
        return;
    };
    if (ca + cb) * cout > WEIGHTS || cout * vox > BIG || vox > WORDS {
        return;
    }
    let Some(q) = Params::draw(r, cout, ca + cb, b.w) else {
        return;
    };
    let p = q.conv(b.w.get(..cout * (ca + cb)).unwrap_or(&[]));
    let (Some(a), Some(src)) = (b.x.get_mut(..ca * vox), b.x2.get_mut(..cb * vox)) else {
        return;
    };
    r.fill_i8(a, -128, 127);
    r.fill_i8(src, -128, 127);
    let Some(map) = b.words.get_mut(..vox) else {
        return;
    };
    for m in map.iter_mut() {
        *m = if r.index(8) == 0 {
            OUTSIDE
        } else {
            r.index(vox) as u32
        };
    }
    let mode = r.index(3);
    let input = match mode {
        0 => FusionInput::Dense(&*src),
        1 => FusionInput::Gather {
            src: &*src,
            map: &*map,
        },
        _ => FusionInput::Broadcast(src.get(..cb).unwrap_or(&[])),
    };
    let (Some(want), Some(got)) = (b.want.get_mut(..cout * vox), b.got.get_mut(..cout * vox))
    else {
        return;
    };
    want.fill(0x55);
    got.fill(0x2A);
    let rw = REFERENCE.fusion1x1_i8(&sh, a, input, &p, want);
    let rg = k.fusion1x1_i8(&sh, a, input, &p, got);
    let [t0, t1, t2] = t;
    let tally = match mode {
        0 => t0,
        1 => t1,
        _ => t2,
    };
    tally.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("ca {ca} cb {cb} cout {cout} voxels {vox} {}", Show(&q)),
    );
}

/// The class conv + argmax.
fn class_case(k: &dyn Kernels, r: &mut Rng, b: &mut Bufs, c: &mut dyn Sink, t: &mut Tally) {
    let cin = if r.index(2) == 0 {
        8
    } else {
        r.usize_in(1, 70)
    };
    let cls = r.usize_in(1, 34);
    let vox = if r.index(4) != 0 {
        8 * r.usize_in(1, 200)
    } else {
        r.usize_in(1, 1600)
    };
    let Ok(sh) = PointwiseShape::new(cin, cls, vox) else {
        return;
    };
    if cin * cls > WEIGHTS || cin * vox > BIG || vox > BIG {
        return;
    }
    let Some(mut q) = Params::draw(r, cls, cin, b.w) else {
        return;
    };
    // A third of the cases: one multiplier and shift for every class, and half the classes
    // copies of an earlier one, so that logits and keys tie (the smallest class must win).
    if r.index(3) == 0 {
        let (m, sh) = (q.mult[0], q.shift[0]);
        q.mult.iter_mut().for_each(|x| *x = m);
        q.shift.iter_mut().for_each(|x| *x = sh);
        for co in 1..cls {
            if r.index(2) == 0 {
                let from = r.index(co);
                b.w.copy_within(from * cin..(from + 1) * cin, co * cin);
                q.bias[co] = q.bias[from];
            }
        }
    }
    let p = q.conv(b.w.get(..cls * cin).unwrap_or(&[]));
    let Some(x) = b.x.get_mut(..cin * vox) else {
        return;
    };
    r.fill_i8(x, -128, 127);
    let (Some(want), Some(got)) = (b.want.get_mut(..vox), b.got.get_mut(..vox)) else {
        return;
    };
    want.fill(0x55);
    got.fill(0x2A);
    let (Ok(lw), Ok(lg)) = (
        bytemuck::try_cast_slice_mut::<i8, u8>(want),
        bytemuck::try_cast_slice_mut::<i8, u8>(got),
    ) else {
        return;
    };
    let rw = REFERENCE.class_argmax_i8(&sh, x, &p, lw);
    let rg = k.class_argmax_i8(&sh, x, &p, lg);
    let (want, got) = (
        bytemuck::cast_slice::<u8, i8>(lw),
        bytemuck::cast_slice::<u8, i8>(lg),
    );
    t.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("cin {cin} classes {cls} voxels {vox} {}", Show(&q)),
    );
}

/// Random add parameters: multipliers from a quarter to one, shifts mostly as
/// `AddQuant::from_scales` makes them, sometimes negative (the saturating left shifts); or
/// (a quarter of the cases) coarse input terms, `(x - zp) 2^20` scaled by about `2^-20`, and
/// an output left shift: then every rounding step of the terms shows in the output.
fn add_quant(r: &mut Rng) -> Option<AddQuant> {
    let q = if r.index(4) == 0 {
        let term = |r: &mut Rng| (r.i32_in(1 << 10, 1 << 13), r.i32_in(0, 3));
        let ((mult_a, shift_a), (mult_b, shift_b)) = (term(r), term(r));
        AddQuant {
            zp_a: r.zp(),
            mult_a,
            shift_a,
            zp_b: r.zp(),
            mult_b,
            shift_b,
            mult_out: r.i32_in(1 << 30, i32::MAX),
            shift_out: r.i32_in(-3, 0),
            zp_out: r.zp(),
        }
    } else {
        let neg = r.index(6) == 0;
        let sh = |r: &mut Rng, lo: i32, hi: i32| {
            if neg && r.index(2) == 0 {
                r.i32_in(-3, -1)
            } else {
                r.i32_in(lo, hi)
            }
        };
        AddQuant {
            zp_a: r.zp(),
            mult_a: r.i32_in(1 << 29, i32::MAX),
            shift_a: sh(r, 0, 3),
            zp_b: r.zp(),
            mult_b: r.i32_in(1 << 29, i32::MAX),
            shift_b: sh(r, 0, 3),
            mult_out: r.i32_in(1 << 30, i32::MAX),
            shift_out: sh(r, 12, 22),
            zp_out: r.zp(),
        }
    };
    q.validate().ok().map(|()| q)
}

/// The upsample-add: small volumes (rows of a multiple of 8 take the vector path), or a
/// volume large enough for the table path.
fn add_case(
    k: &dyn Kernels,
    r: &mut Rng,
    b: &mut Bufs,
    c: &mut dyn Sink,
    t: &mut Tally,
    large: bool,
) {
    let (ch, fine) = if large {
        (
            8,
            Dims3 {
                x: 16,
                y: 32,
                z: r.pick(&[64, 66]),
            },
        )
    } else {
        let z = if r.index(3) != 0 {
            8 * r.usize_in(1, 4)
        } else {
            r.usize_in(1, 24)
        };
        (
            r.usize_in(1, 9),
            Dims3 {
                x: r.usize_in(1, 12),
                y: r.usize_in(1, 12),
                z,
            },
        )
    };
    let Some(q) = add_quant(r) else { return };
    let n = ch * fine.x * fine.y * fine.z;
    let cd = coarse_dims(fine);
    let ns = ch * cd.x * cd.y * cd.z;
    let (Some(src), Some(want), Some(got)) =
        (b.x2.get_mut(..ns), b.want.get_mut(..n), b.got.get_mut(..n))
    else {
        return;
    };
    r.fill_i8(src, -128, 127);
    r.fill_i8(want, -128, 127);
    got.copy_from_slice(want);
    let rw = REFERENCE.add_upsampled_i8(ch, fine, want, src, &q);
    let rg = k.add_upsampled_i8(ch, fine, got, src, &q);
    t.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("channels {ch} fine {}x{}x{} {q:?}", fine.x, fine.y, fine.z),
    );
}

/// GDP on a random configuration (image size, grid scale, lateral channels: 8 takes the
/// NEON voxel loop), random FoV tables and depths.
fn gdp_case(
    k: &dyn Kernels,
    r: &mut Rng,
    b: &mut Bufs,
    c: &mut dyn Sink,
    t: &mut Tally,
    first: bool,
) {
    // The first case is SLCF-S's own shape; then smaller images and grids.
    let (img_div, l1_scale) = if first {
        (1, 2)
    } else {
        (r.pick(&[2, 4, 4]) as u8, r.pick(&[4, 8, 8]) as u8)
    };
    let lat: u16 = if r.index(5) == 0 {
        r.pick(&[4, 16]) as u16
    } else {
        8
    };
    let sigma_m = 1.0 + r.index(50) as f32 * 0.1;
    let no_prior_weight = [1.0f32, 0.5, 0.0].get(r.index(3)).copied().unwrap_or(1.0);
    let cfg = Config {
        img_div,
        l1_scale,
        lat,
        ch: [lat, SLCF_S.ch[1], SLCF_S.ch[2]],
        sigma_m,
        no_prior_weight,
        ..SLCF_S
    };
    let img = cfg.image();
    let img_len = img.h * img.w;
    let grid = cfg.grid(0);
    let n = grid.x * grid.y * grid.z;
    let c_lat = usize::from(lat);
    let Ok(lut_len) = gdp::lut_len(sigma_m) else {
        return;
    };
    let lens = [0, 1, 2].map(|s| {
        let d = cfg.lateral_dims(s);
        c_lat * d.h * d.w
    });
    let (depth, rest) = b.ha.split_at_mut(img_len.min(HALVES));
    let (Some(lut), Some(vox_depth), Some(vox_pix)) = (
        rest.get_mut(..lut_len),
        b.hb.get_mut(..n),
        b.words.get_mut(..n),
    ) else {
        return;
    };
    if gdp::build_lut(sigma_m, no_prior_weight, lut).is_err() {
        return;
    }
    let (l0, rest) = b.x.split_at_mut(lens[0].min(BIG));
    let (l1, rest) = rest.split_at_mut(lens[1].min(rest.len()));
    let Some(l2) = rest.get_mut(..lens[2]) else {
        return;
    };
    for l in [&mut *l0, &mut *l1, &mut *l2] {
        r.fill_i8(l, -128, 127);
    }
    for d in depth.iter_mut() {
        *d = if r.index(11) == 0 {
            0
        } else {
            r.usize_in(500, 20_000) as u16
        };
    }
    for (p, z) in vox_pix.iter_mut().zip(vox_depth.iter_mut()) {
        if r.index(3) == 0 {
            *p = NO_PIXEL;
            *z = r.usize_in(0, 20_000) as u16;
        } else {
            let px = r.index(img_len);
            *p = px as u32;
            let d = i32::from(depth.get(px).copied().unwrap_or(0));
            *z = (d + r.i32_in(-3000, 3000)).clamp(0, 65_535) as u16;
        }
    }
    let q = GdpQuant {
        lut,
        lat_zp: r.zp(),
        out_zp: r.zp(),
        multiplier: r.i32_in(1 << 30, i32::MAX),
        shift: if r.index(6) == 0 {
            r.i32_in(-2, 31)
        } else {
            r.i32_in(10, 22)
        },
    };
    let (Some(want), Some(got)) = (b.want.get_mut(..c_lat * n), b.got.get_mut(..c_lat * n)) else {
        return;
    };
    want.fill(0x55);
    got.fill(0x2A);
    let lat3 = [&*l0, &*l1, &*l2];
    let rw = gdp::gdp_int8_scalar(&cfg, &q, lat3, depth, vox_pix, vox_depth, want);
    let rg = k.gdp_int8(&cfg, &q, lat3, depth, vox_pix, vox_depth, got);
    if rw.is_err() && rw == rg {
        return; // a configuration GDP rejects (both the same way): not a case
    }
    t.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!(
            "img_div {img_div} l1_scale {l1_scale} lat {lat} sigma {sigma_m} npw {no_prior_weight} lat_zp {} out_zp {} mult {} shift {}",
            q.lat_zp, q.out_zp, q.multiplier, q.shift
        ),
    );
}

impl Params {
    /// Parameters as a quantizer makes them, for the layer cases: weights in -127..=127,
    /// multipliers of `2^-16 .. 2^-4`, moderate biases, zero points from a small set; `None`
    /// when they do not fit.
    pub fn realistic(r: &mut Rng, cout: usize, per_out: usize, w: &mut [i8]) -> Option<Self> {
        if cout > MAX_CHANNELS {
            return None;
        }
        r.fill_i8(w.get_mut(..cout.checked_mul(per_out)?)?, -127, 127);
        let zps = [-128, 127, -5, 0, 33];
        let mut q = Params {
            bias: [0; MAX_CHANNELS],
            mult: [0; MAX_CHANNELS],
            shift: [0; MAX_CHANNELS],
            n: cout,
            zp_in: r.pick(&zps),
            zp_out: r.pick(&zps),
            relu: r.below(2) == 0,
            declines: false,
        };
        for c in 0..cout {
            let e = -(r.usize_in(40, 160) as f64) / 10.0;
            let (m, s) = super::requant::quantize_multiplier(libm::exp2(e)).ok()?;
            if let (Some(bb), Some(mm), Some(ss)) =
                (q.bias.get_mut(c), q.mult.get_mut(c), q.shift.get_mut(c))
            {
                (*bb, *mm, *ss) = (r.i32_in(-50_000, 50_000), m, s);
            }
        }
        Some(q)
    }
}

/// The input of layer `id` of `cfg`: an image-side 2D grid (`Ok`) or a voxel grid (`Err`).
pub fn layer_input(cfg: &Config, id: LayerId) -> Result<Dims2, Dims3> {
    match id {
        LayerId::C0 => Ok(cfg.image()),
        LayerId::C1 => Ok(cfg.enc_dims(0)),
        LayerId::C2 | LayerId::Lat1 => Ok(cfg.enc_dims(1)),
        LayerId::C3 | LayerId::Lat2 => Ok(cfg.enc_dims(2)),
        LayerId::Lat3 => Ok(cfg.enc_dims(3)),
        LayerId::E1 | LayerId::D1 | LayerId::F1 | LayerId::Hd | LayerId::Cls => Err(cfg.grid(0)),
        LayerId::E2 | LayerId::D2 | LayerId::F2 | LayerId::U2 => Err(cfg.grid(1)),
        LayerId::E3 | LayerId::U3 => Err(cfg.grid(2)),
    }
}

/// The layer families: conv2d, conv3d, fusion (all three second inputs), class, add.
type LayerTallies = [Tally; 5];

/// Every layer shape of `cfg` (the fusion convs with each kind of second input) and its two
/// upsample-adds, with [`Params::realistic`] parameters.
fn layer_cases(
    k: &dyn Kernels,
    r: &mut Rng,
    b: &mut Bufs,
    c: &mut dyn Sink,
    cfg: &Config,
    t: &mut LayerTallies,
) {
    let [t2, t3, tf, tc, ta] = t;
    for id in LAYERS {
        let spec = cfg.conv(id);
        let per_out = spec.weights_per_out();
        let Some(q) = Params::realistic(r, spec.cout, per_out, b.w) else {
            continue;
        };
        let p = q.conv(b.w.get(..spec.cout * per_out).unwrap_or(&[]));
        let what = format_args!("l1_scale {} {} {}", cfg.l1_scale, id.name(), Show(&q));
        match (layer_input(cfg, id), id) {
            (Err(d), LayerId::Cls) => {
                let Ok(s) = PointwiseShape::new(spec.cin, spec.cout, d.len()) else {
                    continue;
                };
                let (Some(x), Some(want), Some(got)) = (
                    b.x.get_mut(..spec.cin * d.len()),
                    b.want.get_mut(..d.len()),
                    b.got.get_mut(..d.len()),
                ) else {
                    continue;
                };
                r.fill_i8(x, -128, 127);
                want.fill(0x55);
                got.fill(0x2A);
                let lw: &mut [u8] = bytemuck::cast_slice_mut(want);
                let lg: &mut [u8] = bytemuck::cast_slice_mut(got);
                let rw = REFERENCE.class_argmax_i8(&s, x, &p, lw);
                let rg = k.class_argmax_i8(&s, x, &p, lg);
                let (want, got) = (bytemuck::cast_slice(lw), bytemuck::cast_slice(lg));
                tc.check(c, diff(&rw, &rg, want, got), what);
            }
            (Err(d), LayerId::F1 | LayerId::F2) => {
                let (ch, n) = (spec.cin / 2, d.len());
                let Ok(s) = FusionShape::new(ch, ch, spec.cout, n) else {
                    continue;
                };
                let (Some(a), Some(h), Some(map)) = (
                    b.x.get_mut(..ch * n),
                    b.x2.get_mut(..ch * n),
                    b.words.get_mut(..n),
                ) else {
                    continue;
                };
                r.fill_i8(a, -128, 127);
                r.fill_i8(h, -128, 127);
                for (v, m) in map.iter_mut().enumerate() {
                    *m = if v % 50 < 3 {
                        OUTSIDE
                    } else {
                        ((v + 97) % n) as u32
                    };
                }
                let (a, h, map) = (&*a, &*h, &*map);
                let init = h.get(..ch).unwrap_or(&[]);
                for second in [
                    FusionInput::Gather { src: h, map },
                    FusionInput::Dense(h),
                    FusionInput::Broadcast(init),
                ] {
                    let (Some(want), Some(got)) = (
                        b.want.get_mut(..spec.cout * n),
                        b.got.get_mut(..spec.cout * n),
                    ) else {
                        continue;
                    };
                    let run =
                        |k: &dyn Kernels, out: &mut [i8]| k.fusion1x1_i8(&s, a, second, &p, out);
                    tf.compare(c, k, (want, got), what, run);
                }
            }
            (Ok(d), _) => {
                let Ok(s) = Conv2dShape::from_spec(&spec, d) else {
                    continue;
                };
                let (Some(x), Some(want), Some(got)) = (
                    b.x.get_mut(..s.input_len()),
                    b.want.get_mut(..s.output_len()),
                    b.got.get_mut(..s.output_len()),
                ) else {
                    continue;
                };
                r.fill_i8(x, -128, 127);
                let run = |k: &dyn Kernels, out: &mut [i8]| k.conv2d_i8(&s, x, &p, out);
                t2.compare(c, k, (want, got), what, run);
            }
            (Err(d), _) => {
                let Ok(s) = Conv3dShape::from_spec(&spec, d) else {
                    continue;
                };
                let (Some(x), Some(want), Some(got)) = (
                    b.x.get_mut(..s.input_len()),
                    b.want.get_mut(..s.output_len()),
                    b.got.get_mut(..s.output_len()),
                ) else {
                    continue;
                };
                r.fill_i8(x, -128, 127);
                let run = |k: &dyn Kernels, out: &mut [i8]| k.conv3d_i8(&s, x, &p, out);
                t3.compare(c, k, (want, got), what, run);
            }
        }
    }
    for level in [0usize, 1] {
        let fine = cfg.grid(level);
        let ch = usize::from(cfg.ch[level]);
        let Ok(q) = AddQuant::from_scales(0.04, -9, 0.07, 12, 0.09, -30) else {
            continue;
        };
        let (n, ns) = (ch * fine.len(), ch * coarse_dims(fine).len());
        let (Some(src), Some(want), Some(got)) =
            (b.x2.get_mut(..ns), b.want.get_mut(..n), b.got.get_mut(..n))
        else {
            continue;
        };
        r.fill_i8(src, -128, 127);
        r.fill_i8(want, -128, 127);
        got.copy_from_slice(want);
        let rw = REFERENCE.add_upsampled_i8(ch, fine, want, src, &q);
        let rg = k.add_upsampled_i8(ch, fine, got, src, &q);
        let what = format_args!("l1_scale {} add at level {level}", cfg.l1_scale);
        ta.check(c, diff(&rw, &rg, want, got), what);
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

    /// Runs `plan` on `k` with heap buffers; fails on any mismatch or empty family.
    fn conforms(k: &dyn Kernels, plan: &Plan) {
        let sizes = [
            BIG,
            BIG,
            BIG,
            BIG,
            WEIGHTS,
            4 * WORDS,
            2 * HALVES,
            2 * HALVES,
        ];
        let mut v: [Vec<u32>; 8] = sizes.map(|n| std::vec![0u32; n / 4]);
        let [x, x2, want, got, w, words, ha, hb] = v
            .each_mut()
            .map(|b| bytemuck::cast_slice_mut(b.as_mut_slice()));
        let mut b = Bufs::new((x, x2, want, got, w, words, ha, hb)).unwrap();
        let mut lines = Lines(String::new());
        let s = run(k, &mut b, plan, &mut lines);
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
