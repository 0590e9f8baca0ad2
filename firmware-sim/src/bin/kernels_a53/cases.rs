//! The random cases of `kernels-a53`: shapes, parameters and data from a fixed seed, the NEON
//! kernels (`kernels::select()`, which must be `neon`) and the scalar reference on the same
//! inputs, outputs compared byte for byte.
//!
//! The shape distributions follow the x86 tests (`tests/tests/kernels_bitexact.rs`,
//! `core/src/kernels/neon.rs`'s tests), weighted towards the NEON fast paths and their
//! fallbacks: 8/16/24/32 input channels and output channels in multiples of 4 (the
//! channel-interleaved assembly row loops) next to odd counts, kernel 1/2/3, stride 1/2,
//! padding 0-2, dilation 1/2, short z rows (the L3 pair kernel), the 3x3/2 few-channel image
//! conv, pointwise 2D convs, row windows over sparse volumes, -128 weights and huge biases
//! (the kernels decline), zero points at both ends, multipliers and shifts from saturating to
//! tiny.

use core::fmt::{self, Write as _};

use slcf_core::config::{Config, Dims2, Dims3, SLCF_S};
use slcf_core::gdp::{self, GdpQuant, NO_PIXEL};
use slcf_core::kernels::upsample::coarse_dims;
use slcf_core::kernels::{
    self, AddQuant, Column, Conv2dShape, Conv3dShape, ConvI8, FusionInput, FusionShape, Kernels,
    PointwiseShape, RowWindow, OUTSIDE, REFERENCE,
};
use slcf_firmware::platform::semihosting;

/// Bytes of each big activation buffer.
pub const BIG: usize = 4 << 20;
/// Bytes of the weight buffer.
pub const WEIGHTS: usize = 64 << 10;
/// u32 entries (GDP's voxel-pixel table, the fusion gather map).
pub const WORDS: usize = 1 << 18;
/// u16 entries of each half-word buffer (depth prior + GDP table, voxel depths).
pub const HALVES: usize = 1 << 19;

/// The seed of every run.
const SEED: u64 = 0x05EE_DA53;
/// Largest multiply-accumulate count of one conv case (the reference runs it too).
const MAX_MACS: usize = 3_000_000;
/// Most output channels of a case (the per-channel parameter arrays).
const MAXC: usize = 64;
/// Draws per kernel (a draw without a valid shape within the size limits is no case).
const N3: usize = 1200;
const NROWS: usize = 500;
const N2: usize = 1000;
const NFUSION: usize = 600;
const NADD: usize = 600;
const NCLASS: usize = 500;
const NGDP: usize = 24;
/// Mismatches printed in full per kernel family.
const SHOW: u32 = 3;

/// The static buffers, typed.
pub struct Bufs {
    x: &'static mut [i8],
    x2: &'static mut [i8],
    want: &'static mut [i8],
    got: &'static mut [i8],
    w: &'static mut [i8],
    words: &'static mut [u32],
    ha: &'static mut [u16],
    hb: &'static mut [u16],
}

/// The raw regions of [`Bufs::new`].
type Raw = (
    &'static mut [u8],
    &'static mut [u8],
    &'static mut [u8],
    &'static mut [u8],
    &'static mut [u8],
    &'static mut [u8],
    &'static mut [u8],
    &'static mut [u8],
);

impl Bufs {
    /// Views the regions; `None` when one is misaligned for its element type.
    pub fn new((x, x2, want, got, w, words, ha, hb): Raw) -> Option<Self> {
        use bytemuck::try_cast_slice_mut as cast;
        Some(Bufs {
            x: cast(x).ok()?,
            x2: cast(x2).ok()?,
            want: cast(want).ok()?,
            got: cast(got).ok()?,
            w: cast(w).ok()?,
            words: cast(words).ok()?,
            ha: cast(ha).ok()?,
            hb: cast(hb).ok()?,
        })
    }
}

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

/// SplitMix64 (the generator of the x86 tests): small, seeded, identical everywhere.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (0 for `n == 0`).
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
    /// Uniform in `lo..=hi`.
    fn range(&mut self, lo: usize, hi: usize) -> usize {
        lo + self.below(hi.saturating_sub(lo) + 1)
    }
    /// Uniform in `lo..=hi`.
    fn i32_in(&mut self, lo: i32, hi: i32) -> i32 {
        let span = (i64::from(hi) - i64::from(lo) + 1).max(1) as u64;
        (i64::from(lo) + (self.next() % span) as i64) as i32
    }
    /// One of `xs` (`0` for an empty slice).
    fn pick(&mut self, xs: &[usize]) -> usize {
        let i = self.below(xs.len());
        xs.get(i).copied().unwrap_or(0)
    }
    fn fill_i8(&mut self, xs: &mut [i8], lo: i8, hi: i8) {
        for x in xs {
            *x = self.i32_in(i32::from(lo), i32::from(hi)) as i8;
        }
    }
    /// A zero point: either end of the range or anything.
    fn zp(&mut self) -> i32 {
        match self.below(4) {
            0 => -128,
            1 => 127,
            _ => self.i32_in(-128, 127),
        }
    }
}

/// Cases and mismatches of one kernel family.
struct Tally {
    name: &'static str,
    cases: u32,
    bad: u32,
}

impl Tally {
    const fn new(name: &'static str) -> Self {
        Tally {
            name,
            cases: 0,
            bad: 0,
        }
    }
    /// Counts a case; prints the first mismatches with `what` (the case's shape).
    fn check(&mut self, c: &mut Console, diff: Option<Diff>, what: fmt::Arguments<'_>) {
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
enum Diff {
    /// The two calls returned different results.
    Result,
    /// `count` bytes differ, the first at `at` (`want` by the reference, `got` by NEON).
    Bytes {
        at: usize,
        count: usize,
        want: i8,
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
                "{count} bytes differ, first at {at}: reference {want}, neon {got}"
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

/// Per-channel conv parameters (weights in [`Bufs::w`]).
struct Q {
    bias: [i32; MAXC],
    mult: [i32; MAXC],
    shift: [i32; MAXC],
    n: usize,
    zp_in: i32,
    zp_out: i32,
    relu: bool,
    /// -128 weights or biases that may saturate: the channel-interleaved kernels decline.
    declines: bool,
}

impl Q {
    /// Draws `cout` channels' parameters and `cout * per_out` weights into `w`; `None` when
    /// they do not fit.
    fn draw(r: &mut Rng, cout: usize, per_out: usize, w: &mut [i8]) -> Option<Self> {
        if cout > MAXC {
            return None;
        }
        // 1 case in 8 with -128 weights, 1 in 16 with biases that may saturate (the NEON
        // kernels decline both: the fallbacks are checked too).
        let wlo = if r.below(8) == 0 { -128 } else { -127 };
        r.fill_i8(w.get_mut(..cout.checked_mul(per_out)?)?, wlo, 127);
        let huge = r.below(16) == 0;
        let mut q = Q {
            bias: [0; MAXC],
            mult: [0; MAXC],
            shift: [0; MAXC],
            n: cout,
            zp_in: r.zp(),
            zp_out: r.zp(),
            relu: r.below(2) == 0,
            declines: wlo == -128 || huge,
        };
        for c in 0..cout {
            let b = if huge {
                r.next() as i32
            } else if r.below(2) == 0 {
                r.i32_in(-50_000, 50_000)
            } else {
                r.i32_in(-1 << 20, 1 << 20)
            };
            let (m, s) = match r.below(8) {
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

    fn conv<'a>(&'a self, w: &'a [i8]) -> ConvI8<'a> {
        let n = self.n.min(MAXC);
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
struct P<'a>(&'a Q);

impl fmt::Display for P<'_> {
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
        0 => (r.pick(&[8, 16, 24, 32]), 4 * r.range(1, 8), 3),
        _ => (r.range(1, 33), r.range(1, 33), r.pick(&[1, 2, 3, 3, 3])),
    };
    let z = if kind == 1 {
        r.range(1, 8)
    } else {
        r.range(1, 40)
    };
    Geo {
        cin,
        cout,
        dims: [r.range(1, 6), r.range(1, 9), z],
        k,
        s: r.pick(&[1, 1, 2]),
        pad: r.range(0, 2),
        dil: r.pick(&[1, 1, 2]),
    }
}

/// Cases per assembly row loop that a shape and its parameters select (8, 16, 24, 32 input
/// channels x z stride 1, 2; 24 channels share one loop), from the conditions of
/// `neon::chans::fits` (a shape may still decline on its tile size).
#[derive(Default)]
struct AsmHits([[u32; 2]; 4]);

impl AsmHits {
    fn count(&mut self, g: &Geo, q: &Q) {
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

/// The implementation under test.
fn neon() -> &'static dyn Kernels {
    kernels::select()
}

fn conv3d_case(r: &mut Rng, b: &mut Bufs, c: &mut Console, t: [&mut Tally; 3], hits: &mut AsmHits) {
    let kind = r.below(3);
    let g = conv3d_geo(r, kind);
    let Some(sh) = shape3(&g) else { return };
    let Some(q) = Q::draw(r, g.cout, sh.weights_per_out(), b.w) else {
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
    let rg = neon().conv3d_i8(&sh, x, &p, got);
    hits.count(&g, &q);
    let [t0, t1, t2] = t;
    let tally = match kind {
        0 => t0,
        1 => t1,
        _ => t2,
    };
    tally.check(c, diff(&rw, &rg, want, got), format_args!("{g} {}", P(&q)));
}

/// A row-window conv over a volume that is one column everywhere except in a few boxes.
fn rows_case(r: &mut Rng, b: &mut Bufs, c: &mut Console, t: &mut Tally, hits: &mut AsmHits) {
    let kind = r.below(3);
    let mut g = conv3d_geo(r, kind);
    g.dims[2] = g.dims[2].min(20);
    let Some(sh) = shape3(&g) else { return };
    let Some(q) = Q::draw(r, g.cout, sh.weights_per_out(), b.w) else {
        return;
    };
    let w = b.w.get(..g.cout * sh.weights_per_out()).unwrap_or(&[]);
    let p = q.conv(w);
    let [dx, dy, dz] = g.dims;
    // The inactive column: the zero point everywhere, or random values.
    let mut vals = [q.zp_in as i8; slcf_core::kernels::rows::MAX_COLUMN];
    let nv = g.cin * dz;
    let Some(vals) = vals.get_mut(..nv) else {
        return;
    };
    if r.below(2) == 0 {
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
    for _ in 0..r.range(0, 3) {
        let lo = [r.below(dx), r.below(dy), r.below(dz)];
        let hi = [
            r.range(lo[0], dx - 1),
            r.range(lo[1], dy - 1),
            r.range(lo[2], dz - 1),
        ];
        let ch = r.below(g.cin);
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
    let rg = neon().conv3d_i8_rows(&sh, x, &p, &rows, got);
    hits.count(&g, &q);
    t.check(c, diff(&rw, &rg, want, got), format_args!("{g} {}", P(&q)));
}

/// The four 2D families: the 3x3/2 few-channel image conv, pointwise, 8/16/24/32 channels,
/// anything.
fn conv2d_case(r: &mut Rng, b: &mut Bufs, c: &mut Console, t: [&mut Tally; 4], hits: &mut AsmHits) {
    let kind = r.below(4);
    let (g, h, w) = match kind {
        0 => (
            Geo {
                cin: r.range(1, 5),
                cout: r.range(1, 20),
                dims: [1, 0, 0],
                k: 3,
                s: 2,
                pad: 1,
                dil: 1,
            },
            r.range(1, 24),
            r.range(1, 160),
        ),
        1 => (
            Geo {
                cin: r.range(1, 48),
                cout: r.range(1, 48),
                dims: [1, 0, 0],
                k: 1,
                s: 1,
                pad: 0,
                dil: 1,
            },
            r.range(1, 12),
            r.range(1, 64),
        ),
        2 => (
            Geo {
                cin: r.pick(&[8, 16, 24, 32]),
                cout: 4 * r.range(1, 8),
                dims: [1, 0, 0],
                k: 3,
                s: r.pick(&[1, 2]),
                pad: r.pick(&[1, 1, 0, 2]),
                dil: r.pick(&[1, 1, 1, 2]),
            },
            r.range(1, 8),
            r.range(1, 130),
        ),
        _ => (
            Geo {
                cin: r.range(1, 20),
                cout: r.range(1, 20),
                dims: [1, 0, 0],
                k: r.pick(&[1, 2, 3]),
                s: r.range(1, 3),
                pad: r.range(0, 2),
                dil: r.range(1, 2),
            },
            r.range(1, 9),
            r.range(1, 60),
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
    let Some(q) = Q::draw(r, g.cout, sh.weights_per_out(), b.w) else {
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
    let rg = neon().conv2d_i8(&sh, x, &p, got);
    hits.count(&g, &q);
    let [t0, t1, t2, t3] = t;
    let tally = match kind {
        0 => t0,
        1 => t1,
        2 => t2,
        _ => t3,
    };
    tally.check(c, diff(&rw, &rg, want, got), format_args!("{g} {}", P(&q)));
}

/// The fusion conv with a dense, gathered or broadcast second input.
fn fusion_case(r: &mut Rng, b: &mut Bufs, c: &mut Console, t: [&mut Tally; 3]) {
    let (mut ca, mut cb) = (r.range(1, 72), r.range(1, 72));
    if r.below(8) != 0 {
        ca = ca.min(128 - cb);
        cb = cb.min(128 - ca);
    }
    let cout = r.range(1, 48);
    let vox = if r.below(4) != 0 {
        8 * r.range(1, 160)
    } else {
        r.range(1, 1300)
    };
    let Ok(sh) = FusionShape::new(ca, cb, cout, vox) else {
        return;
    };
    if (ca + cb) * cout > WEIGHTS || cout * vox > BIG || vox > WORDS {
        return;
    }
    let Some(q) = Q::draw(r, cout, ca + cb, b.w) else {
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
        *m = if r.below(8) == 0 {
            OUTSIDE
        } else {
            r.below(vox) as u32
        };
    }
    let mode = r.below(3);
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
    let rg = neon().fusion1x1_i8(&sh, a, input, &p, got);
    let [t0, t1, t2] = t;
    let tally = match mode {
        0 => t0,
        1 => t1,
        _ => t2,
    };
    tally.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("ca {ca} cb {cb} cout {cout} voxels {vox} {}", P(&q)),
    );
}

/// The class conv + argmax.
fn class_case(r: &mut Rng, b: &mut Bufs, c: &mut Console, t: &mut Tally) {
    let cin = if r.below(2) == 0 { 8 } else { r.range(1, 70) };
    let cls = r.range(1, 34);
    let vox = if r.below(4) != 0 {
        8 * r.range(1, 200)
    } else {
        r.range(1, 1600)
    };
    let Ok(sh) = PointwiseShape::new(cin, cls, vox) else {
        return;
    };
    if cin * cls > WEIGHTS || cin * vox > BIG || vox > BIG {
        return;
    }
    let Some(mut q) = Q::draw(r, cls, cin, b.w) else {
        return;
    };
    // A third of the cases: one multiplier and shift for every class, and half the classes
    // copies of an earlier one, so that logits and keys tie (the smallest class must win).
    if r.below(3) == 0 {
        let (m, sh) = (q.mult[0], q.shift[0]);
        q.mult.iter_mut().for_each(|x| *x = m);
        q.shift.iter_mut().for_each(|x| *x = sh);
        for co in 1..cls {
            if r.below(2) == 0 {
                let from = r.below(co);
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
    let rg = neon().class_argmax_i8(&sh, x, &p, lg);
    let (want, got) = (
        bytemuck::cast_slice::<u8, i8>(lw),
        bytemuck::cast_slice::<u8, i8>(lg),
    );
    t.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("cin {cin} classes {cls} voxels {vox} {}", P(&q)),
    );
}

/// Random add parameters: multipliers from a quarter to one, shifts mostly as
/// `AddQuant::from_scales` makes them, sometimes negative (the saturating left shifts); or
/// (a quarter of the cases) coarse input terms, `(x - zp) 2^20` scaled by about `2^-20`, and
/// an output left shift: then every rounding step of the terms shows in the output.
fn add_quant(r: &mut Rng) -> Option<AddQuant> {
    let q = if r.below(4) == 0 {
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
        let neg = r.below(6) == 0;
        let sh = |r: &mut Rng, lo: i32, hi: i32| {
            if neg && r.below(2) == 0 {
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
fn add_case(r: &mut Rng, b: &mut Bufs, c: &mut Console, t: &mut Tally, large: bool) {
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
        let z = if r.below(3) != 0 {
            8 * r.range(1, 4)
        } else {
            r.range(1, 24)
        };
        (
            r.range(1, 9),
            Dims3 {
                x: r.range(1, 12),
                y: r.range(1, 12),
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
    let rg = neon().add_upsampled_i8(ch, fine, got, src, &q);
    t.check(
        c,
        diff(&rw, &rg, want, got),
        format_args!("channels {ch} fine {}x{}x{} {q:?}", fine.x, fine.y, fine.z),
    );
}

/// GDP on a random configuration (image size, grid scale, lateral channels: 8 takes the
/// NEON voxel loop), random FoV tables and depths.
fn gdp_case(r: &mut Rng, b: &mut Bufs, c: &mut Console, t: &mut Tally, first: bool) {
    // The first case is SLCF-S's own shape; then smaller images and grids.
    let (img_div, l1_scale) = if first {
        (1, 2)
    } else {
        (r.pick(&[2, 4, 4]) as u8, r.pick(&[4, 8, 8]) as u8)
    };
    let lat: u16 = if r.below(5) == 0 {
        r.pick(&[4, 16]) as u16
    } else {
        8
    };
    let sigma_m = 1.0 + r.below(50) as f32 * 0.1;
    let no_prior_weight = [1.0f32, 0.5, 0.0].get(r.below(3)).copied().unwrap_or(1.0);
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
        *d = if r.below(11) == 0 {
            0
        } else {
            r.range(500, 20_000) as u16
        };
    }
    for (p, z) in vox_pix.iter_mut().zip(vox_depth.iter_mut()) {
        if r.below(3) == 0 {
            *p = NO_PIXEL;
            *z = r.range(0, 20_000) as u16;
        } else {
            let px = r.below(img_len);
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
        shift: if r.below(6) == 0 {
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
    let rg = gdp::gdp_int8(&cfg, &q, lat3, depth, vox_pix, vox_depth, got);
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

/// Runs every case; returns the exit status (0: all bit-exact).
pub fn run_all(b: &mut Bufs, c: &mut Console) -> u32 {
    let k = neon();
    c.line(format_args!(
        "kernels-a53: implementation {}, seed {SEED:#x}",
        k.name()
    ));
    if k.name() != "neon" {
        c.line(format_args!(
            "kernels-a53: kernels::select() is not the NEON set"
        ));
        return 1;
    }
    let mut r = Rng(SEED);
    let mut t3 = [
        Tally::new("conv3d_i8 (8/16/24/32 channels in, 3x3x3)"),
        Tally::new("conv3d_i8 (z <= 8)"),
        Tally::new("conv3d_i8 (other)"),
    ];
    let mut hits = AsmHits::default();
    let mut rows = Tally::new("conv3d_i8_rows");
    let mut t2 = [
        Tally::new("conv2d_i8 (3x3/2/p1, 1-5 channels)"),
        Tally::new("conv2d_i8 (pointwise)"),
        Tally::new("conv2d_i8 (8/16/24/32 channels, 3x3)"),
        Tally::new("conv2d_i8 (other)"),
    ];
    let mut tf = [
        Tally::new("fusion1x1_i8 (dense)"),
        Tally::new("fusion1x1_i8 (gather)"),
        Tally::new("fusion1x1_i8 (broadcast)"),
    ];
    let mut add = Tally::new("add_upsampled_i8");
    let mut add_large = Tally::new("add_upsampled_i8 (large)");
    let mut class = Tally::new("class_argmax_i8");
    let mut gdp_t = Tally::new("gdp_int8");

    for _ in 0..N3 {
        let [a, z, o] = &mut t3;
        conv3d_case(&mut r, b, c, [a, z, o], &mut hits);
    }
    for _ in 0..NROWS {
        rows_case(&mut r, b, c, &mut rows, &mut hits);
    }
    for _ in 0..N2 {
        let [a, p, q, o] = &mut t2;
        conv2d_case(&mut r, b, c, [a, p, q, o], &mut hits);
    }
    for _ in 0..NFUSION {
        let [d, g, br] = &mut tf;
        fusion_case(&mut r, b, c, [d, g, br]);
    }
    for _ in 0..NADD {
        add_case(&mut r, b, c, &mut add, false);
    }
    for _ in 0..4 {
        add_case(&mut r, b, c, &mut add_large, true);
    }
    for _ in 0..NCLASS {
        class_case(&mut r, b, c, &mut class);
    }
    for i in 0..NGDP {
        gdp_case(&mut r, b, c, &mut gdp_t, i == 0);
    }

    let all = t3
        .iter()
        .chain(core::iter::once(&rows))
        .chain(t2.iter())
        .chain(tf.iter())
        .chain([&add, &add_large, &class, &gdp_t]);
    let [h8, h16, h24, h32] = hits.0;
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
    let (mut cases, mut bad, mut empty) = (0u32, 0u32, 0u32);
    for t in all {
        c.line(format_args!(
            "kernel {}: {} cases, {} mismatches",
            t.name, t.cases, t.bad
        ));
        cases += t.cases;
        bad += t.bad;
        empty += u32::from(t.cases == 0);
    }
    if bad == 0 && empty == 0 {
        c.line(format_args!("kernels-a53: all {cases} cases bit-exact"));
        0
    } else {
        c.line(format_args!(
            "kernels-a53: FAILED: {bad} of {cases} cases mismatch, {empty} families without cases"
        ));
        1
    }
}
