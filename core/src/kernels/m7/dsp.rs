//! The DSP-extension code of the Cortex-M7 kernels: `SMLAD` and the pair packing they are
//! built on, and their inline-assembly loops (the conv's segment dot product, the row
//! widening, the row requantization, the depth prior's two-lane max/min). On
//! `target_arch = "arm"` (Armv7E-M) they are inline assembly (the `core::arch` intrinsics are
//! not stable); elsewhere an exact emulation or the plain loop, so that the kernels'
//! algorithms run (and are tested against the reference) on the development host too.
//!
//! A *pair* is a `u32` holding two i16 lanes: bits 0-15 the low lane, bits 16-31 the high one.

/// `acc + lo(a) * lo(b) + hi(a) * hi(b)` with the lanes as i16 and the sum wrapping in i32:
/// `SMLAD`. The kernels' sums stay below 2^30 in magnitude (`docs/kernels.md`), so the
/// wrap never happens in practice; it is specified only so the emulation is total.
#[inline(always)]
pub(crate) fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    #[cfg(target_arch = "arm")]
    {
        let r: i32;
        // SAFETY: SMLAD reads and writes registers only (it may set the Q flag, which
        // nothing here reads).
        unsafe {
            core::arch::asm!(
                "smlad {r}, {a}, {b}, {acc}",
                r = lateout(reg) r,
                a = in(reg) a,
                b = in(reg) b,
                acc = in(reg) acc,
                options(pure, nomem, nostack),
            );
        }
        r
    }
    #[cfg(not(target_arch = "arm"))]
    {
        let lo = i32::from(a as u16 as i16) * i32::from(b as u16 as i16);
        let hi = i32::from((a >> 16) as u16 as i16) * i32::from((b >> 16) as u16 as i16);
        acc.wrapping_add(lo).wrapping_add(hi)
    }
}

/// The pair `(lo, hi)`. Plain integer code: the compiler emits `PKHBT` (or `ORR` with a
/// shift) on Armv7E-M.
#[inline(always)]
pub(crate) fn pair(lo: i16, hi: i16) -> u32 {
    u32::from(lo as u16) | (u32::from(hi as u16) << 16)
}

/// The conv's inner loop: adds to `acc = [acc(z, a), acc(z, b), acc(z + 1, a), acc(z + 1, b)]`
/// the products of `n` consecutive segments (`t_len` words apart, from `x`) with their packed
/// weights (6 words each, from `w`): per segment and tap `k`, the entries `x[D k]` (output z)
/// and `x[S + D k]` (output z + 1) times the weight pairs `w[2 k]` (channel a) and
/// `w[2 k + 1]` (channel b).
///
/// On Armv7E-M this is one loop of inline assembly: 6 `LDR`, 3 `LDRD` (post-indexed), 12
/// `SMLAD` and 3 loop instructions per segment, about one instruction per MAC, with every
/// value in a register (the compiler's own code spilled accumulators to the stack).
///
/// # Safety
///
/// For every segment `s < n`, `x + s t_len + [0, S + 2 D]` and `w + 6 s + [0, 6)` must be
/// readable `u32`s (aligned), and `n >= 1`.
#[inline(always)]
pub(crate) unsafe fn segments_2x2<const S: usize, const D: usize>(
    x: *const u32,
    w: *const u32,
    n: usize,
    t_len: usize,
    acc: [i32; 4],
) -> [i32; 4] {
    #[cfg(target_arch = "arm")]
    {
        let [mut a0, mut a1, mut a2, mut a3] = acc;
        // SAFETY: the caller guarantees every address read (see above); the loop runs n >= 1
        // times and writes only the named registers.
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {x0}, [{xp}]",
                "ldr {x1}, [{xp}, #{o_s}]",
                "ldrd {wa}, {wb}, [{wp}], #8",
                "smlad {a0}, {x0}, {wa}, {a0}",
                "smlad {a1}, {x0}, {wb}, {a1}",
                "smlad {a2}, {x1}, {wa}, {a2}",
                "smlad {a3}, {x1}, {wb}, {a3}",
                "ldr {x0}, [{xp}, #{o_d}]",
                "ldr {x1}, [{xp}, #{o_sd}]",
                "ldrd {wa}, {wb}, [{wp}], #8",
                "smlad {a0}, {x0}, {wa}, {a0}",
                "smlad {a1}, {x0}, {wb}, {a1}",
                "smlad {a2}, {x1}, {wa}, {a2}",
                "smlad {a3}, {x1}, {wb}, {a3}",
                "ldr {x0}, [{xp}, #{o_2d}]",
                "ldr {x1}, [{xp}, #{o_s2d}]",
                "ldrd {wa}, {wb}, [{wp}], #8",
                "smlad {a0}, {x0}, {wa}, {a0}",
                "smlad {a1}, {x0}, {wb}, {a1}",
                "smlad {a2}, {x1}, {wa}, {a2}",
                "smlad {a3}, {x1}, {wb}, {a3}",
                "add {xp}, {xp}, {ts}",
                "subs {n}, {n}, #1",
                "bne 2b",
                xp = inout(reg) x => _,
                wp = inout(reg) w => _,
                n = inout(reg) n => _,
                ts = in(reg) t_len * 4,
                a0 = inout(reg) a0,
                a1 = inout(reg) a1,
                a2 = inout(reg) a2,
                a3 = inout(reg) a3,
                x0 = out(reg) _,
                x1 = out(reg) _,
                wa = out(reg) _,
                wb = out(reg) _,
                o_s = const 4 * S,
                o_d = const 4 * D,
                o_sd = const 4 * (S + D),
                o_2d = const 8 * D,
                o_s2d = const 4 * (S + 2 * D),
                options(nostack, readonly),
            );
        }
        [a0, a1, a2, a3]
    }
    #[cfg(not(target_arch = "arm"))]
    {
        let [mut a0, mut a1, mut a2, mut a3] = acc;
        let (mut xp, mut wp) = (x, w);
        for _ in 0..n {
            for k in 0..3 {
                // SAFETY: the caller guarantees these reads (see above).
                let (p, q, wa, wb) = unsafe {
                    (
                        *xp.add(D * k),
                        *xp.add(S + D * k),
                        *wp.add(2 * k),
                        *wp.add(2 * k + 1),
                    )
                };
                a0 = smlad(p, wa, a0);
                a1 = smlad(p, wb, a1);
                a2 = smlad(q, wa, a2);
                a3 = smlad(q, wb, a3);
            }
            xp = xp.wrapping_add(t_len);
            wp = wp.wrapping_add(6);
        }
        [a0, a1, a2, a3]
    }
}

/// `d[k] = pair(r0[k] - zp, r1[k] - zp)` for every `k < d.len()` (where `r0` or `r1` is
/// shorter, the rest of `d` is left as it is): two input rows of int8 widened and interleaved
/// into the pairs the conv loop reads.
///
/// On Armv7E-M four entries take one inline-assembly step: two word loads, four `SXTB16`
/// (sign-extend bytes 0 and 2, or 1 and 3, to two i16 lanes), four `SSUB16` (the zero point
/// from both lanes, exact: `|x - zp| <= 255`) and four `PKHBT`/`PKHTB` (one lane from each
/// row); elsewhere the plain loop.
pub(crate) fn interleave_rows(d: &mut [u32], r0: &[i8], r1: &[i8], zp: i16) {
    let n = d.len().min(r0.len()).min(r1.len());
    let (d, r0, r1) = (&mut d[..n], &r0[..n], &r1[..n]);
    #[cfg(target_arch = "arm")]
    let done = {
        let quads = n / 4;
        if quads > 0 {
            let z = pair(zp, zp);
            // SAFETY: the loop reads `4 quads <= n` bytes of `r0` and `r1` (unaligned word
            // loads, allowed on Armv7-M normal memory) and writes `4 quads` words of `d`.
            unsafe {
                core::arch::asm!(
                    "2:",
                    "ldr {a}, [{p0}], #4",
                    "ldr {b}, [{p1}], #4",
                    "sxtb16 {ae}, {a}",
                    "sxtb16 {a}, {a}, ror #8",
                    "sxtb16 {be}, {b}",
                    "sxtb16 {b}, {b}, ror #8",
                    "ssub16 {ae}, {ae}, {z}",
                    "ssub16 {a}, {a}, {z}",
                    "ssub16 {be}, {be}, {z}",
                    "ssub16 {b}, {b}, {z}",
                    "pkhbt {t}, {ae}, {be}, lsl #16",
                    "str {t}, [{dp}]",
                    "pkhbt {t}, {a}, {b}, lsl #16",
                    "str {t}, [{dp}, #4]",
                    "pkhtb {t}, {be}, {ae}, asr #16",
                    "str {t}, [{dp}, #8]",
                    "pkhtb {t}, {b}, {a}, asr #16",
                    "str {t}, [{dp}, #12]",
                    "adds {dp}, #16",
                    "subs {q}, {q}, #1",
                    "bne 2b",
                    p0 = inout(reg) r0.as_ptr() => _,
                    p1 = inout(reg) r1.as_ptr() => _,
                    dp = inout(reg) d.as_mut_ptr() => _,
                    q = inout(reg) quads => _,
                    z = in(reg) z,
                    a = out(reg) _,
                    b = out(reg) _,
                    ae = out(reg) _,
                    be = out(reg) _,
                    t = out(reg) _,
                    options(nostack),
                );
            }
        }
        4 * quads
    };
    #[cfg(not(target_arch = "arm"))]
    let done = 0;
    for ((o, &x), &y) in d.iter_mut().zip(r0).zip(r1).skip(done) {
        *o = pair(i16::from(x) - zp, i16::from(y) - zp);
    }
}

/// `to[x] = max(a[x], b[x])` (`max`) or `min(a[x], b[x])` over the common length: the
/// element-wise step of the depth prior's morphology, two u16 lanes per instruction on
/// Armv7E-M (`USUB16` sets a GE flag per lane where `a >= b`, unsigned; `SEL` then picks `a`
/// or `b` per lane), the plain loop elsewhere.
pub fn minmax_u16(to: &mut [u16], a: &[u16], b: &[u16], max: bool) {
    let n = to.len().min(a.len()).min(b.len());
    let (to, a, b) = (&mut to[..n], &a[..n], &b[..n]);
    // SAFETY: `to`, `a` and `b` have `n` elements each; `to` is exclusive and does not
    // overlap the other two.
    let done = unsafe { minmax_pairs(to.as_mut_ptr(), a.as_ptr(), b.as_ptr(), n / 2, max) };
    for ((t, &x), &y) in to.iter_mut().zip(a).zip(b).skip(done) {
        *t = if max { x.max(y) } else { x.min(y) };
    }
}

/// [`minmax_u16`] in place: `d[x] = op(d[x], s[x])`.
pub fn minmax_u16_inplace(d: &mut [u16], s: &[u16], max: bool) {
    let n = d.len().min(s.len());
    let (d, s) = (&mut d[..n], &s[..n]);
    let dp = d.as_mut_ptr();
    // SAFETY: `d` and `s` have `n` elements each; the loop reads each word of `d` before it
    // writes it (the same address), so reading and writing through `dp` is the in-place form.
    let done = unsafe { minmax_pairs(dp, dp.cast_const(), s.as_ptr(), n / 2, max) };
    for (t, &y) in d.iter_mut().zip(s).skip(done) {
        *t = if max { (*t).max(y) } else { (*t).min(y) };
    }
}

/// The first `2 pairs` elements of [`minmax_u16`] (`to` may equal `a`); returns how many it
/// wrote (0 off the target: the callers' loops do all of them).
///
/// # Safety
///
/// `to`, `a`, `b` valid for `2 pairs` u16 each (`to` for writes); `to` may equal `a` but not
/// otherwise overlap `a` or `b`.
#[inline(always)]
unsafe fn minmax_pairs(
    to: *mut u16,
    a: *const u16,
    b: *const u16,
    pairs: usize,
    max: bool,
) -> usize {
    #[cfg(target_arch = "arm")]
    {
        /// The loop, with `SEL`'s operand order choosing max (`x, y`) or min (`y, x`).
        macro_rules! sel_loop {
            ($sel:literal) => {
                // SAFETY: the caller guarantees the `2 pairs` elements of each pointer (word
                // accesses at 2-byte alignment: unaligned accesses are allowed on Armv7-M
                // normal memory); only the GE flags and the named registers change.
                unsafe {
                    core::arch::asm!(
                        "2:",
                        "ldr {x}, [{pa}], #4",
                        "ldr {y}, [{pb}], #4",
                        "usub16 {t}, {x}, {y}",
                        $sel,
                        "str {t}, [{pt}], #4",
                        "subs {n}, {n}, #1",
                        "bne 2b",
                        pa = inout(reg) a => _,
                        pb = inout(reg) b => _,
                        pt = inout(reg) to => _,
                        n = inout(reg) pairs => _,
                        x = out(reg) _,
                        y = out(reg) _,
                        t = out(reg) _,
                        options(nostack),
                    )
                }
            };
        }
        if pairs == 0 {
            return 0;
        }
        if max {
            sel_loop!("sel {t}, {x}, {y}");
        } else {
            sel_loop!("sel {t}, {y}, {x}");
        }
        2 * pairs
    }
    #[cfg(not(target_arch = "arm"))]
    {
        let _ = (to, a, b, pairs, max);
        0
    }
}

/// The constants of the fast exact requantization of one output channel (no left shift, a
/// right shift `r` in `1..=22`): `out = max(clamp(((hm + 2^(r-1) - [hm < 0]) >> r) + zp,
/// -128, 127), lo)` with `hm = (v m + 2^30) >> 31` and `v = acc + bias`, every addition
/// saturating ([`FastRq::new`] states why this is the reference's value).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct FastRq {
    /// Bias added (saturating) to the sum.
    pub bias: i32,
    /// Q31 multiplier (`>= 0`).
    pub mult: i32,
    /// Right shift, `1..=22`.
    pub right: u32,
    /// Output zero point.
    pub zp: i32,
    /// Lower clamp (-128, or `zp` with ReLU).
    pub lo: i32,
}

impl FastRq {
    /// The constants of output channel `co` of `p` (`lo`: -128, or `zp_out` with ReLU), or
    /// `None` when its shift is outside `1..=22` (a left shift, or a very small multiplier):
    /// such a channel takes the reference.
    ///
    /// Why the form is exact: the high multiply is the reference's expression (a multiplier is
    /// validated `>= 0`, so gemmlowp's one saturating case `i32::MIN * i32::MIN` cannot occur),
    /// and the rounding right shift is gemmlowp's identity `(x + 2^(r-1) - [x < 0]) >> r`
    /// (round half away from zero) with a saturating addition: where that saturates
    /// (`x > 2^31 - 2^(r-1)`), both it and the exact quotient are at least `2^(31-r) - 1 >=
    /// 511` and clamp to 127 alike.
    pub(crate) fn new(p: &crate::kernels::ConvI8<'_>, co: usize, lo: i32) -> Option<Self> {
        let shift = *p.shift.get(co)?;
        if !(1..=22).contains(&shift) {
            return None;
        }
        Some(FastRq {
            bias: *p.bias.get(co)?,
            mult: *p.mult.get(co)?,
            right: shift as u32,
            zp: p.zp_out,
            lo,
        })
    }

    /// The int8 output of the sum `acc` (the scalar form of [`requant_pairs`]).
    #[inline(always)]
    pub(crate) fn apply(&self, acc: i32) -> i8 {
        let v = acc.saturating_add(self.bias);
        let hm = ((i64::from(v) * i64::from(self.mult) + (1 << 30)) >> 31) as i32;
        let t = hm.saturating_add(1 << (self.right - 1)) + (hm >> 31);
        (t >> self.right)
            .saturating_add(self.zp)
            .clamp(-128, 127)
            .max(self.lo) as i8
    }
}

/// `out[2 k] = q.apply(acc[k][j])` and `out[2 k + 1] = q.apply(acc[k][2 + j])` for `k <
/// out.len() / 2` (and one more even output at an odd length): one output channel's row
/// from the `[z a, z b, z+1 a, z+1 b]` sums of the conv loop (`j`: 0 for channel a, 1 for
/// b). On Armv7E-M the pairs of outputs are one inline-assembly loop of 16 instructions per
/// output (`SMLAL`, `QADD`, `SSAT`), every constant in a register.
pub(crate) fn requant_pairs(out: &mut [i8], acc: &[[i32; 4]], j: usize, q: &FastRq) {
    let j = j & 1;
    let pairs = (out.len() / 2).min(acc.len());
    #[cfg(target_arch = "arm")]
    if pairs > 0 {
        // SAFETY: the loop reads `acc[k][j]` and `acc[k][2 + j]` for `k < pairs <= acc.len()`
        // and writes `out[..2 pairs]`, `2 pairs <= out.len()`; it changes only the named
        // registers and the flags.
        unsafe {
            /// One output: load the sum at `$src`, requantize it, store it and step `po`.
            macro_rules! one_output {
                ($src:literal) => {
                    concat!(
                        "ldr {v}, ",
                        $src,
                        "\n",
                        "qadd {v}, {v}, {bias}\n",
                        "mov {l}, #0x40000000\n",
                        "mov {h}, #0\n",
                        "smlal {l}, {h}, {v}, {m}\n",
                        "lsl {v}, {h}, #1\n",
                        "orr {v}, {v}, {l}, lsr #31\n",
                        "qadd {l}, {v}, {c}\n",
                        "add {l}, {l}, {v}, asr #31\n",
                        "asr {l}, {l}, {r}\n",
                        "qadd {l}, {l}, {zp}\n",
                        "ssat {l}, #8, {l}\n",
                        "cmp {l}, {lb}\n",
                        "it lt\n",
                        "movlt {l}, {lb}\n",
                        "strb {l}, [{po}], #1",
                    )
                };
            }
            core::arch::asm!(
                "2:",
                one_output!("[{pa}]"),
                one_output!("[{pa}, #8]"),
                "add {pa}, {pa}, #16",
                "subs {n}, {n}, #1",
                "bne 2b",
                pa = inout(reg) acc.as_ptr().cast::<i32>().wrapping_add(j) => _,
                po = inout(reg) out.as_mut_ptr() => _,
                n = inout(reg) pairs => _,
                bias = in(reg) q.bias,
                m = in(reg) q.mult,
                c = in(reg) 1i32 << (q.right - 1),
                r = in(reg) q.right,
                zp = in(reg) q.zp,
                lb = in(reg) q.lo,
                v = out(reg) _,
                l = out(reg) _,
                h = out(reg) _,
                options(nostack),
            );
        }
    }
    #[cfg(not(target_arch = "arm"))]
    for (o, a) in out.chunks_exact_mut(2).zip(acc) {
        if let [o0, o1] = o {
            *o0 = q.apply(a[j]);
            *o1 = q.apply(a[2 + j]);
        }
    }
    if out.len() % 2 == 1 {
        if let (Some(o), Some(a)) = (out.get_mut(2 * pairs), acc.get(pairs)) {
            *o = q.apply(a[j]);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    /// The fast requantization (scalar and row forms) equals the reference's wherever it is
    /// used (right shifts 1..=22), edges included.
    #[test]
    fn fast_requantization_is_the_reference() {
        use crate::kernels::conformance::Rng;
        use crate::kernels::requant::requantize_i8;
        use crate::kernels::ConvI8;
        let mut r = Rng::new(0x5eed_f457);
        let edges = [
            i32::MIN,
            i32::MIN + 1,
            -(1 << 30),
            -1,
            0,
            1,
            1 << 30,
            i32::MAX - 1,
            i32::MAX,
        ];
        for i in 0..400_000u32 {
            let shift = r.i32_in(1, 22);
            let mult = if i % 7 == 0 {
                i32::MAX
            } else {
                r.i32_in(1 << 30, i32::MAX)
            };
            let bias = if i % 5 == 0 {
                edges[r.index(edges.len())]
            } else {
                r.i32_in(-(1 << 20), 1 << 20)
            };
            let zp = r.i32_in(-128, 127);
            let lo = if i % 2 == 0 { -128 } else { zp };
            let acc = match i % 4 {
                0 => edges[r.index(edges.len())],
                1 => r.i32_any(),
                _ => r.i32_in(-(1 << 22), 1 << 22),
            };
            let (w, b, m, s) = ([0i8], [bias], [mult], [shift]);
            let p = ConvI8 {
                weights: &w,
                bias: &b,
                mult: &m,
                shift: &s,
                zp_in: 0,
                zp_out: zp,
                relu: lo == zp,
            };
            let q = FastRq::new(&p, 0, lo).expect("a fast channel");
            let want = requantize_i8(acc.saturating_add(bias), mult, shift, zp, lo);
            assert_eq!(
                q.apply(acc),
                want,
                "acc {acc} bias {bias} m {mult} s {shift} zp {zp} lo {lo}"
            );
            let sums = [[acc, 0, acc, 0]; 2];
            let mut row = [0i8; 3];
            requant_pairs(&mut row, &sums, 0, &q);
            assert_eq!(row, [want; 3]);
        }
        let p = ConvI8 {
            weights: &[0],
            bias: &[0],
            mult: &[1 << 30],
            shift: &[-1],
            zp_in: 0,
            zp_out: 0,
            relu: false,
        };
        assert!(
            FastRq::new(&p, 0, -128).is_none(),
            "a left shift is not fast"
        );
    }

    #[test]
    fn interleaved_rows_are_the_widened_pairs() {
        let r0: Vec<i8> = (0..23).map(|i| (i * 37 % 256) as u8 as i8).collect();
        let r1: Vec<i8> = (0..23).map(|i| (i * 91 % 256 + 3) as u8 as i8).collect();
        for zp in [-128i16, -5, 0, 77, 127] {
            for n in [0usize, 1, 3, 4, 5, 8, 23] {
                let mut d = [0xdead_beefu32; 24];
                interleave_rows(&mut d[..n], &r0, &r1, zp);
                for k in 0..n {
                    let want = pair(i16::from(r0[k]) - zp, i16::from(r1[k]) - zp);
                    assert_eq!(d[k], want, "zp {zp} n {n} k {k}");
                }
                assert!(d[n..].iter().all(|&w| w == 0xdead_beef));
            }
        }
    }

    #[test]
    fn smlad_sums_both_lane_products() {
        let a = pair(-255, 255);
        let b = pair(-128, 127);
        assert_eq!(smlad(a, b, 7), 7 + 255 * 128 + 255 * 127);
        assert_eq!(smlad(pair(3, -4), pair(5, 6), -1), -1 + 15 - 24);
        // The lanes are independent: a pair with one zero lane is one product.
        assert_eq!(smlad(pair(0, -9), pair(100, 11), 0), -99);
    }
}
