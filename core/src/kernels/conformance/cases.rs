//! The case families of the conformance suite: one random case of each family (shapes,
//! parameters and data from the suite's [`Rng`]), run on the kernels under test and the
//! reference, the outputs compared bit for bit into the family's [`Tally`].

use super::*;

/// A random 3D conv of family `kind`: 0 the shapes of the channel-interleaved row loops
/// (8/16/24/32 input channels, output channels a multiple of 4, 3x3x3), 1 short z rows (the
/// L3 pair kernel), 2 anything.
pub(super) fn conv3d_geo(r: &mut Rng, kind: usize) -> Geo {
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

pub(super) fn shape3(g: &Geo) -> Option<Conv3dShape> {
    let [x, y, z] = g.dims;
    let sh = Conv3dShape::new(g.cin, g.cout, Dims3 { x, y, z }, g.k, g.s, g.pad, g.dil).ok()?;
    let fits = sh.output_len().checked_mul(sh.weights_per_out())? <= MAX_MACS
        && sh.input_len() <= BIG
        && sh.output_len() <= BIG
        && g.cout * sh.weights_per_out() <= WEIGHTS;
    fits.then_some(sh)
}

pub(super) fn conv3d_case(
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
pub(super) fn rows_case(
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
    let mut vals = [q.zp_in as i8; crate::kernels::rows::MAX_COLUMN];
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
pub(super) fn conv2d_case(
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
pub(super) fn fusion_case(
    k: &dyn Kernels,
    r: &mut Rng,
    b: &mut Bufs,
    c: &mut dyn Sink,
    t: [&mut Tally; 3],
) {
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
pub(super) fn class_case(
    k: &dyn Kernels,
    r: &mut Rng,
    b: &mut Bufs,
    c: &mut dyn Sink,
    t: &mut Tally,
) {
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
pub(super) fn add_quant(r: &mut Rng) -> Option<AddQuant> {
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
pub(super) fn add_case(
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
pub(super) fn gdp_case(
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
