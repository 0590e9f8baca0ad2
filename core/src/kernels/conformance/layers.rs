//! The layer cases of the conformance suite: every layer shape of a configuration with
//! realistic parameters ([`Params::realistic`]), and the layer input sizes.

use super::*;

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
            let (m, s) = crate::kernels::requant::quantize_multiplier(libm::exp2(e)).ok()?;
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

/// The input and output lengths (values) of layer `id` of `cfg` as a plain conv of its spec
/// (the fusion convs' input counts both halves); `None` when the spec does not fit the grid.
pub fn layer_lens(cfg: &Config, id: LayerId) -> Option<(usize, usize)> {
    let spec = cfg.conv(id);
    match layer_input(cfg, id) {
        Ok(d) => Conv2dShape::from_spec(&spec, d)
            .ok()
            .map(|s| (s.input_len(), s.output_len())),
        Err(d) => Conv3dShape::from_spec(&spec, d)
            .ok()
            .map(|s| (s.input_len(), s.output_len())),
    }
}

/// The layer families: conv2d, conv3d, fusion (all three second inputs), class, add.
pub(super) type LayerTallies = [Tally; 5];

/// Every layer shape of `cfg` (the fusion convs with each kind of second input) and its two
/// upsample-adds, with [`Params::realistic`] parameters.
pub(super) fn layer_cases(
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
                let Some((x, want, got)) = conv_io!(b, spec.cin * d.len(), d.len()) else {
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
                let Some((x, want, got)) = conv_io!(b, s.input_len(), s.output_len()) else {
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
                let Some((x, want, got)) = conv_io!(b, s.input_len(), s.output_len()) else {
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
