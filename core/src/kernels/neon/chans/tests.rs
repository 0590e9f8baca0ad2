//! Unit tests of `chans` (a file of their own so the module reads without them).
use super::super::super::testutil::{cases, Rng};
use super::super::super::{reference_i8, rows::fill_outside};
use super::interleave::transpose8;
use super::*;
use crate::config::Dims3;
use crate::kernels::shapes::Conv3dShape;

/// [`conv_chans`] over its arguments.
fn run_chans(g: &Geom, input: &[i8], p: &ConvI8<'_>, rows: &RowWindow, out: &mut [i8]) -> bool {
    conv_chans(&ConvCall { g, input, p, rows }, out)
}

/// Random conv parameters in the kernel's range: weights in -127..=127 (a quarter of the
/// cases in -3..=3, so that large biases stay within the exactness bound), multipliers of
/// 2^29 and more, shifts 4 to 14.
struct Params {
    w: Vec<i8>,
    bias: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i32>,
}

impl Params {
    fn random(r: &mut Rng, cout: usize, weights: usize) -> Params {
        let mut w = vec![0i8; weights];
        r.fill_i8(&mut w, -127, 127);
        if r.below(4) == 0 {
            r.fill_i8(&mut w, -3, 3);
        }
        Params {
            w,
            bias: (0..cout).map(|_| r.i32_in(-1 << 22, 1 << 22)).collect(),
            mult: (0..cout).map(|_| r.i32_in(1 << 29, i32::MAX)).collect(),
            shift: (0..cout).map(|_| r.i32_in(4, 14)).collect(),
        }
    }

    /// The conv with zero points at their extremes or random, ReLU or not.
    fn conv(&self, r: &mut Rng) -> ConvI8<'_> {
        let any = r.i32_in(-128, 127);
        ConvI8 {
            weights: &self.w,
            bias: &self.bias,
            mult: &self.mult,
            shift: &self.shift,
            zp_in: r.pick(&[-128, 127, any]),
            zp_out: r.i32_in(-128, 127),
            relu: r.below(2) == 0,
        }
    }
}

/// A random conv [`fits`] takes (8, 16 or 32 input channels, 4 to 16 output channels,
/// strides 1 and 2, dilations 1 and 2, padding 0 to 2, z outputs a multiple of 4), or
/// `None`.
fn shape(r: &mut Rng) -> Option<Conv3dShape> {
    let cin = r.pick(&[8, 16, 32]);
    let cout = 4 * r.usize_in(1, 4);
    let (s, pad) = (r.pick(&[1, 2]), r.usize_in(0, 2));
    let dims = Dims3 {
        x: r.usize_in(1, 4),
        y: r.usize_in(1, 6),
        z: r.pick(&[4, 8, 16, 6, 12]),
    };
    let d = r.pick(&[1, 1, 2]);
    let sh = Conv3dShape::new(cin, cout, dims, 3, s, pad, d).ok()?;
    fits(sh.geom()).then_some(sh)
}

/// Every shape the interleaved kernel takes, with and without a row window, bit for bit
/// against the reference; weights in -127..=127 (the kernel's range), the zero points at
/// their extremes and biases up to the exactness bound.
#[test]
fn interleaved_conv_matches_reference() {
    let mut r = Rng::new(0xC4A5);
    let (mut n, mut windowed) = (0, 0);
    while n < cases(200, 12) {
        let Some(sh) = shape(&mut r) else { continue };
        let g = *sh.geom();
        let q = Params::random(&mut r, g.cout, sh.weight_len());
        let p = q.conv(&mut r);
        let zp_in = p.zp_in;
        let dims = Dims3 {
            x: g.ax[0].n_in,
            y: g.ax[1].n_in,
            z: g.ax[2].n_in,
        };
        let (col, x) = r.column_volume(g.cin, dims, zp_in as i8, 3);
        let rows = if r.below(2) == 0 {
            RowWindow::all()
        } else {
            windowed += 1;
            RowWindow::active(&sh, &x, &p, &col).unwrap()
        };
        let mut want = vec![0i8; sh.output_len()];
        reference_i8::conv3d_rows(&sh, &x, &p, &rows, &mut want).unwrap();
        let mut got = vec![0x55i8; sh.output_len()];
        assert!(run_chans(&g, &x, &p, &rows, &mut got), "{sh:?}");
        fill_outside(&g, &rows, &mut got);
        assert_eq!(got, want, "{sh:?}");
        n += 1;
    }
    assert!(windowed > 0);
}

/// Long rows in tiles (the 2D convs' case: 8 to 32 input channels, widths up to 200,
/// strides 1 and 2, dilations 1 and 2, widths not a multiple of 4), bit for bit against
/// the reference 2D conv.
#[test]
fn tiled_rows_match_reference() {
    use crate::config::Dims2;
    use crate::kernels::shapes::Conv2dShape;
    let mut r = Rng::new(0x711E);
    let (mut n, mut tiled) = (0, 0);
    while n < cases(60, 6) {
        let cin = r.pick(&[8, 16, 24, 32]);
        let cout = 4 * r.usize_in(1, 6);
        let (s, pad, d) = (r.pick(&[1, 2]), r.usize_in(0, 2), r.pick(&[1, 1, 2]));
        let dims = Dims2 {
            h: r.usize_in(1, 5),
            w: r.usize_in(5, 200),
        };
        let Ok(sh) = Conv2dShape::new(cin, cout, dims, 3, s, pad, d) else {
            continue;
        };
        let g = *sh.geom();
        if !fits(&g) {
            continue;
        }
        if tile(&g) < g.ax[2].n_out {
            tiled += 1;
        }
        let q = Params::random(&mut r, cout, sh.weight_len());
        let p = q.conv(&mut r);
        let mut x = vec![0i8; sh.input_len()];
        r.fill_i8(&mut x, -128, 127);
        let mut want = vec![0i8; sh.output_len()];
        reference_i8::conv2d(&sh, &x, &p, &mut want).unwrap();
        let mut got = vec![0x55i8; sh.output_len()];
        assert!(run_chans(&g, &x, &p, &RowWindow::all(), &mut got), "{sh:?}");
        assert_eq!(got, want, "{sh:?}");
        n += 1;
    }
    assert!(tiled > 0);
}

/// A -128 weight or a bias beyond the exactness bound: the kernel declines (and the NEON
/// conv then gives the reference's result through another kernel).
#[test]
fn declines_outside_its_exact_range() {
    let sh = Conv3dShape::new(8, 4, Dims3 { x: 2, y: 3, z: 8 }, 3, 1, 1, 1).unwrap();
    let g = *sh.geom();
    let mut x = vec![0i8; sh.input_len()];
    Rng::new(5).fill_i8(&mut x, -128, 127);
    let mut w = vec![1i8; sh.weight_len()];
    let (mult, shift) = (vec![1 << 30; 4], vec![8; 4]);
    let mut bias = vec![0i32; 4];
    let p = |w: &[i8], bias: &[i32]| -> (bool, Vec<i8>) {
        let p = ConvI8 {
            weights: w,
            bias,
            mult: &mult,
            shift: &shift,
            zp_in: 3,
            zp_out: -2,
            relu: false,
        };
        let mut got = vec![0i8; sh.output_len()];
        let ran = run_chans(&g, &x, &p, &RowWindow::all(), &mut got);
        let mut want = vec![0i8; sh.output_len()];
        reference_i8::conv3d(&sh, &x, &p, &mut want).unwrap();
        let mut via = vec![0i8; sh.output_len()];
        super::super::conv3d_i8(&sh, &x, &p, &mut via).unwrap();
        assert_eq!(via, want);
        (ran, got)
    };
    assert!(p(&w, &bias).0);
    w[17] = i8::MIN;
    assert!(!p(&w, &bias).0);
    w[17] = 1;
    bias[2] = i32::MAX - 100;
    assert!(!p(&w, &bias).0);
}

/// `transpose` moves byte `z` of channel row `c` (rows `plane` apart) to `dst[z][c]`.
fn check_transpose<const C: usize, const N: usize>(
    transpose: unsafe fn(*const i8, usize, &mut [[i8; C]; N]),
    plane: usize,
) {
    let src: Vec<i8> = (0..C * plane).map(|i| (i * 7 % 251) as i8).collect();
    let mut d = [[0i8; C]; N];
    // SAFETY: `C` rows of `plane >= N` bytes, `plane` apart.
    unsafe { transpose(src.as_ptr(), plane, &mut d) };
    for (z, dz) in d.iter().enumerate() {
        let want: [i8; C] = core::array::from_fn(|c| src[c * plane + z]);
        assert_eq!(*dz, want, "{C}x{N} plane {plane} voxel {z}");
    }
}

#[test]
fn interleaves_transpose() {
    for extra in [0, 5] {
        check_transpose(lanes::interleave8x16, 16 + extra);
        check_transpose(lanes::interleave16x8, 8 + extra);
        check_transpose(lanes::interleave32x4, 4 + extra);
    }
    check_transpose(lanes::interleave32x4, 37);
}

#[test]
fn transpose8_transposes() {
    let v: [[i8; 8]; 8] = core::array::from_fn(|i| core::array::from_fn(|j| (i * 8 + j) as i8));
    let t = transpose8(v.map(|r| lanes::ld8(&r)));
    for (i, ti) in t.iter().enumerate() {
        assert_eq!(
            lanes::lanes8(*ti),
            core::array::from_fn(|j| v[j][i]),
            "row {i}"
        );
    }
}
