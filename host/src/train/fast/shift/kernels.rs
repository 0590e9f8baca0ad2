//! The block kernels of the shift convolution: each written once as a body and compiled twice
//! by [`simd_twins`], for AVX2 + FMA (chosen at run time) and as its portable twin; both use
//! fused multiply-adds in the same order, so they agree bit for bit (a test checks it).

use super::{BLOCK, CB, WB};

/// For a kernel body `$body(args)`: `$avx2`, the body compiled for AVX2 + FMA (x86-64 only);
/// `$portable`, the body for any CPU (the twin: same operations, same order); and `$pick`, the
/// one this CPU runs best given `simd` ([`has_simd`]).
macro_rules! simd_twins {
    ($body:ident => $avx2:ident, $portable:ident, $pick:ident($($a:ident: $t:ty),* $(,)?)) => {
        #[doc = concat!("[`", stringify!($body), "`] compiled for AVX2 + FMA.")]
        ///
        /// # Safety
        /// The CPU must support AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn $avx2($($a: $t),*) {
            $body($($a),*)
        }

        #[doc = concat!(
            "`", stringify!($body), "` for any CPU: the AVX2 kernel's twin (same operations, ",
            "same order)."
        )]
        #[allow(clippy::too_many_arguments)]
        pub fn $portable($($a: $t),*) {
            $body($($a),*)
        }

        #[doc = concat!(
            "The `", stringify!($body), "` kernel this CPU runs best (AVX2 + FMA when `simd`, ",
            "else the portable twin)."
        )]
        #[allow(clippy::too_many_arguments)]
        pub(super) fn $pick($($a: $t,)* simd: bool) {
            #[cfg(target_arch = "x86_64")]
            if simd {
                // SAFETY: `simd` is only true when AVX2 and FMA were detected ([`has_simd`]).
                return unsafe { $avx2($($a),*) };
            }
            let _ = simd;
            $portable($($a),*)
        }
    };
}

/// One block: `acc[c][j] += sum_ci sum_t w[ci][t][c] * src[ci * cstride + q(j) + offs[t]]`,
/// `offs[t]` the tap's class plane plus shift ([`Plan::offsets`]), `w` `[ci][t][CB]`, and the
/// block's 16 flat indices `q(j) = p + j` for `j < 8`, `p + half + j - 8` for the other 8
/// (`half = 8`: 16 consecutive indices; the row length: two rows of 8). Does nothing when an
/// index would fall outside `src` or `w` (the callers' plans never do that; the check runs
/// once per block, not per load).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn block_body(
    offs: &[usize],
    src: &[f32],
    cstride: usize,
    cin: usize,
    w: &[f32],
    p: usize,
    half: usize,
    acc: &mut [[f32; BLOCK]; CB],
) {
    const H: usize = BLOCK / 2;
    let nt = offs.len();
    let max_off = offs.iter().copied().max().unwrap_or(0);
    let reach = half.max(H) + H;
    if cin == 0 || (cin - 1) * cstride + p + max_off + reach > src.len() || w.len() < cin * nt * CB
    {
        return;
    }
    // Accumulate in a local (registers), not through the reference.
    let mut a = *acc;
    for ci in 0..cin {
        let base = ci * cstride + p;
        let wc = ci * nt * CB;
        for (t, &off) in offs.iter().enumerate() {
            // SAFETY: `base + off + half + H <= src.len()`, `base + off + H <= src.len()` and
            // `wc + t * CB + CB <= w.len()` by the check above (`ci < cin`, `off <= max_off`,
            // `t < nt`).
            let (x0, x1, wt) = unsafe {
                (
                    &*(src.as_ptr().add(base + off) as *const [f32; H]),
                    &*(src.as_ptr().add(base + off + half) as *const [f32; H]),
                    &*(w.as_ptr().add(wc + t * CB) as *const [f32; CB]),
                )
            };
            for c in 0..CB {
                let wv = wt[c];
                for j in 0..H {
                    a[c][j] = x0[j].mul_add(wv, a[c][j]);
                }
                for j in 0..H {
                    a[c][H + j] = x1[j].mul_add(wv, a[c][H + j]);
                }
            }
        }
    }
    *acc = a;
}

simd_twins!(block_body => block_avx2, block_portable, block(
    offs: &[usize],
    src: &[f32],
    cstride: usize,
    cin: usize,
    w: &[f32],
    p: usize,
    half: usize,
    acc: &mut [[f32; BLOCK]; CB],
));

/// Weight-gradient block: `acc[c][l] += sum_j dyt[c][8 j + l] * xs[8 j + l]`, `dyt` the
/// [`WB`] output-gradient rows of one tile side by side (`n = xs.len()` floats each, a
/// multiple of 8), `xs` one input channel's window shifted by one tap. Does nothing when the
/// lengths disagree (one check per call, not per load).
#[inline(always)]
fn dw_body(dyt: &[f32], xs: &[f32], acc: &mut [[f32; 8]; WB]) {
    let n = xs.len();
    if !n.is_multiple_of(8) || dyt.len() < WB * n {
        return;
    }
    let mut a = *acc;
    for j in (0..n).step_by(8) {
        // SAFETY: `j + 8 <= n = xs.len()` and `c * n + j + 8 <= WB * n <= dyt.len()`.
        let xv = unsafe { &*(xs.as_ptr().add(j) as *const [f32; 8]) };
        for (c, ac) in a.iter_mut().enumerate() {
            // SAFETY: `c < WB`, so `c * n + j + 8 <= WB * n <= dyt.len()` (checked above).
            let dv = unsafe { &*(dyt.as_ptr().add(c * n + j) as *const [f32; 8]) };
            for l in 0..8 {
                ac[l] = dv[l].mul_add(xv[l], ac[l]);
            }
        }
    }
    *acc = a;
}

simd_twins!(dw_body => dw_avx2, dw_portable, dw_block(
    dyt: &[f32],
    xs: &[f32],
    acc: &mut [[f32; 8]; WB],
));

/// Two taps' weight-gradient blocks at once: [`dw_body`] for `xs0` into `acc[0]` and for
/// `xs1` into `acc[1]`, four channels at a time so that each output-gradient load feeds two
/// fused multiply-adds (6 loads per 8 FMAs instead of 9). Every lane sums in the same order
/// with the same operations as [`dw_body`], so the result is bit for bit the same.
#[inline(always)]
fn dw2_body(dyt: &[f32], xs0: &[f32], xs1: &[f32], acc: &mut [[[f32; 8]; WB]; 2]) {
    let n = xs0.len();
    if !n.is_multiple_of(8) || xs1.len() != n || dyt.len() < WB * n {
        return;
    }
    for h in 0..WB / 4 {
        let mut a0: [[f32; 8]; 4] = core::array::from_fn(|c| acc[0][4 * h + c]);
        let mut a1: [[f32; 8]; 4] = core::array::from_fn(|c| acc[1][4 * h + c]);
        for j in (0..n).step_by(8) {
            // SAFETY: `j + 8 <= n = xs0.len() = xs1.len()`, and for `c < 4`
            // `(4 h + c) n + j + 8 <= WB n <= dyt.len()`.
            let (x0, x1) = unsafe {
                (
                    &*(xs0.as_ptr().add(j) as *const [f32; 8]),
                    &*(xs1.as_ptr().add(j) as *const [f32; 8]),
                )
            };
            for c in 0..4 {
                // SAFETY: `(4 h + c) n + j + 8 <= WB n <= dyt.len()` (the bound stated above).
                let dv = unsafe { &*(dyt.as_ptr().add((4 * h + c) * n + j) as *const [f32; 8]) };
                for l in 0..8 {
                    a0[c][l] = dv[l].mul_add(x0[l], a0[c][l]);
                    a1[c][l] = dv[l].mul_add(x1[l], a1[c][l]);
                }
            }
        }
        for c in 0..4 {
            acc[0][4 * h + c] = a0[c];
            acc[1][4 * h + c] = a1[c];
        }
    }
}

simd_twins!(dw2_body => dw2_avx2, dw2_portable, dw2_block(
    dyt: &[f32],
    xs0: &[f32],
    xs1: &[f32],
    acc: &mut [[[f32; 8]; WB]; 2],
));

/// Whether this CPU runs the AVX2 + FMA kernel.
pub fn has_simd() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
