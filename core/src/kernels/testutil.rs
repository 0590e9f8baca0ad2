//! Test helpers: the allocating volume generators (on the one seeded PRNG of
//! [`super::conformance`]) and exact (i128) references of the requantization primitives,
//! written independently of the implementations in `requant`.

/// `full` natively, `miri` under Miri, which interprets every operation (here about 10^5
/// times slower than the optimized test build): the case count of a random-shape test.
pub const fn cases(full: usize, miri: usize) -> usize {
    if cfg!(miri) {
        miri
    } else {
        full
    }
}

/// Most multiply-accumulates of one random case under Miri (a few seconds interpreted).
pub const MIRI_MACS: usize = 8_000;

/// True under Miri when a case of `macs` multiply-accumulates is over [`MIRI_MACS`]: such a
/// case is skipped there (natively never), so the interpreted run keeps the small shapes of
/// the same random stream.
pub fn too_big_for_miri(macs: usize) -> bool {
    cfg!(miri) && macs > MIRI_MACS
}

pub use super::conformance::Rng;

/// Owned int8 conv parameters (what a test draws), lent to the kernels by [`Self::conv`].
pub struct OwnedConv {
    /// Weights, in the layer's weight layout.
    pub w: Vec<i8>,
    /// Folded biases, one per output channel.
    pub bias: Vec<i32>,
    /// Q31 multipliers, one per output channel.
    pub mult: Vec<i32>,
    /// Right shifts, one per output channel.
    pub shift: Vec<i32>,
    /// Input zero point.
    pub zp_in: i32,
    /// Output zero point.
    pub zp_out: i32,
    /// Whether the conv applies ReLU.
    pub relu: bool,
}

impl OwnedConv {
    /// The borrowed parameters the kernels take.
    pub fn conv(&self) -> crate::kernels::ConvI8<'_> {
        crate::kernels::ConvI8 {
            weights: &self.w,
            bias: &self.bias,
            mult: &self.mult,
            shift: &self.shift,
            zp_in: self.zp_in,
            zp_out: self.zp_out,
            relu: self.relu,
        }
    }

    /// The exact requantized output of channel `co` for the accumulator `acc`.
    pub fn requant(&self, co: usize, acc: i64) -> i8 {
        requant_exact(acc, self.mult[co], self.shift[co], self.zp_out, self.relu)
    }
}

/// The second input of a fusion conv materialized as a dense `[cb][vox]` tensor, for its
/// gathered (`src` through `map`, `outside` where the map says
/// [`OUTSIDE`](crate::kernels::OUTSIDE)) and broadcast (`bc[j]` everywhere in channel `j`)
/// forms: `(gathered, broadcast)`.
pub fn materialized<T: Copy>(
    src: &[T],
    bc: &[T],
    map: &[u32],
    vox: usize,
    outside: T,
) -> (Vec<T>, Vec<T>) {
    let cb = bc.len();
    let gathered = (0..cb * vox)
        .map(|i| {
            let (j, v) = (i / vox, i % vox);
            if map[v] == crate::kernels::OUTSIDE {
                outside
            } else {
                src[j * vox + map[v] as usize]
            }
        })
        .collect();
    let broadcast = (0..cb * vox).map(|i| bc[i / vox]).collect();
    (gathered, broadcast)
}

/// The owned requantization vectors of one random int8 conv (one entry per output channel).
pub struct RqVecs {
    /// Folded biases.
    pub bias: Vec<i32>,
    /// Q31 multipliers.
    pub mult: Vec<i32>,
    /// Right shifts.
    pub shift: Vec<i32>,
}

impl RqVecs {
    /// `cout` biases from `bias`, then `cout` multipliers in `[2^29, i32::MAX]`, then `cout`
    /// shifts in `shifts` (inclusive): the draw order of the kernel tests that use it.
    pub fn random(
        r: &mut Rng,
        cout: usize,
        mut bias: impl FnMut(&mut Rng) -> i32,
        (lo, hi): (i32, i32),
    ) -> Self {
        let bias = (0..cout).map(|_| bias(r)).collect();
        let mult = (0..cout).map(|_| r.i32_in(1 << 29, i32::MAX)).collect();
        let shift = (0..cout).map(|_| r.i32_in(lo, hi)).collect();
        Self { bias, mult, shift }
    }

    /// The conv parameters over `weights` with these vectors.
    pub fn conv<'a>(
        &'a self,
        weights: &'a [i8],
        zp_in: i32,
        zp_out: i32,
        relu: bool,
    ) -> crate::kernels::ConvI8<'a> {
        crate::kernels::ConvI8 {
            weights,
            bias: &self.bias,
            mult: &self.mult,
            shift: &self.shift,
            zp_in,
            zp_out,
            relu,
        }
    }
}

/// The valid 2-output-channel conv of the parameter-error tests (weights `w`, zero biases,
/// multiplier 0.5 and shift 3, zero points 0, ReLU): each test varies one field of it.
pub fn two_channel_conv(w: &[i8]) -> crate::kernels::ConvI8<'_> {
    crate::kernels::ConvI8 {
        weights: w,
        bias: &[0, 0],
        mult: &[1 << 30, 1 << 30],
        shift: &[3, 3],
        zp_in: 0,
        zp_out: 0,
        relu: true,
    }
}

/// The allocating generators of the unit tests (the `no_std` ones are in
/// [`super::conformance`]).
impl Rng {
    /// A random conv geometry `(kernel, stride, padding, dilation)` from `{1, 2, 3}`, `{1, 2}`,
    /// `{0, 1, 2}`, `{1, 2}`, drawn in that order.
    pub fn kspd(&mut self) -> (usize, usize, usize, usize) {
        (
            self.pick(&[1, 2, 3]),
            self.pick(&[1, 2]),
            self.pick(&[0, 1, 2]),
            self.pick(&[1, 2]),
        )
    }

    /// The sizes `(ca, cb, cout, voxels)` of a random fusion conv of the reference tests:
    /// channels in `1..=9`, voxels in `129..=700` every 5th case (the vector paths), else
    /// `1..=100`; drawn in that order.
    pub fn fusion_dims(&mut self, case: usize) -> (usize, usize, usize, usize) {
        let (ca, cb, cout) = (
            self.usize_in(1, 9),
            self.usize_in(1, 9),
            self.usize_in(1, 9),
        );
        let vox = if case.is_multiple_of(5) {
            self.usize_in(129, 700)
        } else {
            self.usize_in(1, 100)
        };
        (ca, cb, cout, vox)
    }

    /// A random warp map of `vox` voxels onto a grid of as many: a quarter of the entries
    /// [`OUTSIDE`](crate::kernels::OUTSIDE), the others any voxel.
    pub fn gather_map(&mut self, vox: usize) -> Vec<u32> {
        (0..vox)
            .map(|_| {
                if self.below(4) == 0 {
                    crate::kernels::OUTSIDE
                } else {
                    self.below(vox as u64) as u32
                }
            })
            .collect()
    }

    /// `AddQuant::from_scales` of random scales in `a`, `b` and `out` (the two inputs' and the
    /// output's, inclusive ranges) and random zero points, drawn in argument order; `None`
    /// when the scales are out of the add's range.
    pub fn add_quant(
        &mut self,
        a: (f64, f64),
        b: (f64, f64),
        out: (f64, f64),
    ) -> Option<crate::kernels::AddQuant> {
        crate::kernels::AddQuant::from_scales(
            self.f64_in(a.0, a.1),
            self.i32_in(-128, 127),
            self.f64_in(b.0, b.1),
            self.i32_in(-128, 127),
            self.f64_in(out.0, out.1),
            self.i32_in(-128, 127),
        )
        .ok()
    }

    /// A `[cin][x][y][z]` volume that is `zp` except in up to `boxes` random boxes of random
    /// values (one channel each): the input of the row-window (FoV saving) tests.
    pub fn sparse_i8(
        &mut self,
        cin: usize,
        d: crate::config::Dims3,
        zp: i8,
        boxes: usize,
    ) -> Vec<i8> {
        let mut x = vec![zp; cin * d.x * d.y * d.z];
        for _ in 0..self.usize_in(0, boxes) {
            let lo = [
                self.usize_in(0, d.x - 1),
                self.usize_in(0, d.y - 1),
                self.usize_in(0, d.z - 1),
            ];
            let hi = [
                self.usize_in(lo[0], d.x - 1),
                self.usize_in(lo[1], d.y - 1),
                self.usize_in(lo[2], d.z - 1),
            ];
            let c = self.usize_in(0, cin - 1);
            for ix in lo[0]..=hi[0] {
                for iy in lo[1]..=hi[1] {
                    for iz in lo[2]..=hi[2] {
                        x[((c * d.x + ix) * d.y + iy) * d.z + iz] = self.i32_in(-128, 127) as i8;
                    }
                }
            }
        }
        x
    }
    /// A random 3D conv of the row-window tests: `1..=cmax` channels in and out, kernel 1 or
    /// 3, stride 1 or 2, padding 0 to 2, dilation 1 or 2, input `1..=max` along each axis;
    /// `None` for a combination without output (or, under Miri, over its MAC budget).
    pub fn window_conv(
        &mut self,
        cmax: usize,
        max: crate::config::Dims3,
    ) -> Option<(super::shapes::Conv3dShape, crate::config::Dims3)> {
        let (cin, cout) = (self.usize_in(1, cmax), self.usize_in(1, cmax));
        let (k, s, pad, d) = (
            self.pick(&[1, 3, 3]),
            self.pick(&[1, 1, 2]),
            self.usize_in(0, 2),
            self.pick(&[1, 2]),
        );
        let dims = crate::config::Dims3 {
            x: self.usize_in(1, max.x),
            y: self.usize_in(1, max.y),
            z: self.usize_in(1, max.z),
        };
        let sh = super::shapes::Conv3dShape::new(cin, cout, dims, k, s, pad, d).ok()?;
        (!too_big_for_miri(sh.output_len() * sh.weights_per_out())).then_some((sh, dims))
    }
    /// A random inactive column `[cin][z]` for the row-window tests: the zero point
    /// everywhere (GDP's case) or random values (a later encoder conv's case), and a volume
    /// that is that column everywhere except in up to `boxes` random boxes.
    pub fn column_volume(
        &mut self,
        cin: usize,
        d: crate::config::Dims3,
        zp: i8,
        boxes: usize,
    ) -> (super::rows::Column, Vec<i8>) {
        let mut vals = vec![zp; cin * d.z];
        if self.below(2) == 0 {
            self.fill_i8(&mut vals, -128, 127);
        }
        let col = super::rows::Column::from_values(cin, d.z, &vals).expect("small column");
        let mut x = self.sparse_i8(cin, d, 0, boxes);
        for (i, v) in x.iter_mut().enumerate() {
            if *v == 0 {
                *v = vals[(i / (d.x * d.y * d.z)) * d.z + i % d.z];
            }
        }
        (col, x)
    }
}

/// `floor(a * b / 2^31 + 1/2)` saturated: gemmlowp's high multiply (ties towards +inf).
pub fn srdhm_exact(a: i32, b: i32) -> i32 {
    let p = a as i128 * b as i128;
    (p + (1i128 << 30))
        .div_euclid(1i128 << 31)
        .clamp(i32::MIN as i128, i32::MAX as i128) as i32
}

/// `x / 2^e` rounded half away from zero (`e < 0`: no shift).
pub fn rdbpot_exact(x: i32, e: i32) -> i32 {
    let e = e.max(0) as u32;
    let n = 1i128 << e;
    let ax = (x as i128).abs();
    let q = (2 * ax + n) / (2 * n);
    (if x < 0 { -q } else { q }) as i32
}

/// The requantization composed from the exact pieces (right shift `s`, negative = left).
pub fn mbqm_exact(x: i32, m: i32, s: i32) -> i32 {
    if s >= 0 {
        rdbpot_exact(srdhm_exact(x, m), s)
    } else {
        let shifted = ((x as i128) << (-s) as u32).clamp(i32::MIN as i128, i32::MAX as i128);
        srdhm_exact(shifted as i32, m)
    }
}

/// Requantize to int8 with the exact pieces: `clamp(mbqm + zp, lo, 127)`.
pub fn requant_exact(acc: i64, m: i32, s: i32, zp: i32, relu: bool) -> i8 {
    let acc = acc.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
    let lo = if relu { zp } else { -128 };
    (mbqm_exact(acc, m, s) as i64 + zp as i64).clamp(lo as i64, 127) as i8
}

/// CPU time of the calling thread in seconds (Linux `schedstat`; wall time elsewhere is not
/// comparable on a shared machine), or `None` if unavailable.
pub fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns as f64 * 1e-9)
}

/// Runs `f` `reps` times and prints wall and thread-CPU time per run and GMAC/s (on CPU time).
pub fn report_speed(what: &str, macs: f64, reps: usize, mut f: impl FnMut()) {
    f();
    let (t, c) = (std::time::Instant::now(), thread_cpu_seconds());
    for _ in 0..reps {
        f();
    }
    let wall = t.elapsed().as_secs_f64() / reps as f64;
    let cpu = c
        .zip(thread_cpu_seconds())
        .map(|(a, b)| (b - a) / reps as f64)
        .unwrap_or(wall);
    println!(
        "{what}: {:.1} ms CPU ({:.1} ms wall), {:.2} GMAC/s",
        cpu * 1e3,
        wall * 1e3,
        macs / cpu / 1e9
    );
}
