//! The x86 levels on every layer of the SLCF-S and SLCF-T networks (realistic parameters,
//! sparse inputs for the row windows), bit for bit against the reference.

use super::*;

/// The row-window conv on every 3D conv shape of SLCF-S and SLCF-T, sparse inputs.
#[test]
#[cfg_attr(miri, ignore)]
fn row_window_network_convs_match_the_full_reference() {
    let mut r = Rng::new(710);
    for cfg in [SLCF_S, SLCF_T] {
        for id in LAYERS {
            let spec = cfg.conv(id);
            let Err(d) = layer_input(&cfg, id) else {
                continue;
            };
            if matches!(id, LayerId::F1 | LayerId::F2 | LayerId::Cls) {
                continue;
            }
            let shape = Conv3dShape::from_spec(&spec, d).unwrap();
            let mut q = random_params(&mut r, spec.cout, spec.weights_per_out(), false);
            for (m, s) in q.mult.iter_mut().zip(q.shift.iter_mut()) {
                (*m, *s) = quantize_multiplier(2f64.powf(r.f64_in(-14.0, -6.0))).unwrap();
            }
            let (col, x) = r.column_volume(spec.cin, d, q.zp_in as i8, 6);
            let what = format!("{} {}", cfg.l1_scale, id.name());
            assert_eq!(
                check_rows(&shape, &x, &col, &q, &what),
                levels().len(),
                "{what}"
            );
        }
    }
}

/// Every conv layer of SLCF-S and SLCF-T, with realistic parameters, on the SIMD path.
#[test]
// Full network layers (10^8 MACs; years interpreted): the random and tiny shapes cover the
// same kernels under Miri.
#[cfg_attr(miri, ignore)]
fn every_network_conv_matches_reference_and_runs_simd() {
    let mut r = Rng::new(703);
    for cfg in [SLCF_S, SLCF_T] {
        for id in LAYERS {
            let spec = cfg.conv(id);
            if matches!(id, LayerId::F1 | LayerId::F2 | LayerId::Cls) {
                continue; // per-voxel kernels: tested below
            }
            let mut q = random_params(&mut r, spec.cout, spec.weights_per_out(), false);
            for (m, s) in q.mult.iter_mut().zip(q.shift.iter_mut()) {
                (*m, *s) = quantize_multiplier(2f64.powf(r.f64_in(-14.0, -6.0))).unwrap();
            }
            let what = format!("{} {}", cfg.l1_scale, id.name());
            let n = match layer_input(&cfg, id) {
                Ok(d) => {
                    let s = Conv2dShape::from_spec(&spec, d).unwrap();
                    let x = rand_i8(&mut r, s.input_len());
                    check_conv2d(&s, &x, &q, &what)
                }
                Err(d) => {
                    let s = Conv3dShape::from_spec(&spec, d).unwrap();
                    let x = rand_i8(&mut r, s.input_len());
                    check_conv3d(&s, &x, &q, &what)
                }
            };
            assert_eq!(n, levels().len(), "{what} fell back to the reference");
        }
    }
}

#[test]
// SLCF-S's full 1:2 and 1:4 grids (hours interpreted): the random and tiny shapes cover the
// same kernels under Miri.
#[cfg_attr(miri, ignore)]
fn network_per_voxel_layers_match_reference() {
    let mut r = Rng::new(707);
    let cfg = SLCF_S;
    for level in [0usize, 1] {
        let d = cfg.grid(level);
        let c = cfg.ch[level] as usize;
        let vox = d.len();
        let shape = FusionShape::new(c, c, c, vox).unwrap();
        let a = rand_i8(&mut r, c * vox);
        let src = rand_i8(&mut r, c * vox);
        let map: Vec<u32> = (0..vox)
            .map(|v| {
                if v % 97 < 5 {
                    OUTSIDE
                } else {
                    ((v + 33) % vox) as u32
                }
            })
            .collect();
        let mut q = random_params(&mut r, c, 2 * c, false);
        for (m, s) in q.mult.iter_mut().zip(q.shift.iter_mut()) {
            (*m, *s) = quantize_multiplier(2f64.powf(r.f64_in(-12.0, -7.0))).unwrap();
        }
        let b = FusionInput::Gather {
            src: &src,
            map: &map,
        };
        let mut want = vec![0i8; c * vox];
        reference_i8::fusion1x1(&shape, &a, b, &q.conv(), &mut want).unwrap();
        let fine = cfg.grid(level);
        let coarse = crate::kernels::upsample::coarse_dims(fine);
        let up_ch = cfg.ch[level] as usize;
        let aq = AddQuant::from_scales(0.05, -3, 0.08, 10, 0.1, -20).unwrap();
        let acc0 = rand_i8(&mut r, up_ch * fine.len());
        let usrc = rand_i8(&mut r, up_ch * coarse.len());
        let mut want_add = acc0.clone();
        reference_i8::add_upsampled(up_ch, fine, &mut want_add, &usrc, &aq).unwrap();
        for k in levels() {
            let mut got = vec![0i8; c * vox];
            assert!(k.fusion_i8(&shape, &a, b, &q.conv(), &mut got).unwrap());
            assert!(got == want, "{} f{}", k.name(), level + 1);
            let mut got_add = acc0.clone();
            assert!(k.add_i8(up_ch, fine, &mut got_add, &usrc, &aq).unwrap());
            assert!(got_add == want_add, "{} add{}", k.name(), level + 1);
        }
    }
    let spec = cfg.conv(LayerId::Cls);
    let vox = cfg.grid(0).len();
    let shape = PointwiseShape::new(spec.cin, spec.cout, vox).unwrap();
    let x = rand_i8(&mut r, spec.cin * vox);
    let mut q = random_params(&mut r, spec.cout, spec.cin, false);
    for (m, s) in q.mult.iter_mut().zip(q.shift.iter_mut()) {
        (*m, *s) = quantize_multiplier(2f64.powf(r.f64_in(-12.0, -9.0))).unwrap();
    }
    let mut want = vec![0u8; vox];
    reference_i8::class_argmax(&shape, &x, &q.conv(), &mut want).unwrap();
    for k in levels() {
        let mut got = vec![0u8; vox];
        assert!(k.class_i8(&shape, &x, &q.conv(), &mut got).unwrap());
        assert!(got == want, "{} cls", k.name());
    }
}
