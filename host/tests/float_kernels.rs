//! The host's fast f32 kernels (`slcf_host::float_kernels`) against the core's scalar f32
//! reference: every SLCF-S and SLCF-T layer shape and random shapes within a relative L2 error
//! of 1e-5, the class argmax on the reference's labels, bad input answered with the
//! reference's typed errors, and two real frames through the f32 engine with labels at least
//! 99.99 % equal (docs/kernels.md, "Fast f32 kernels": float reassociation makes bit-exactness
//! the wrong bar for these).
#![cfg(feature = "train")]

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use slcf_core::config::{Dims2, Dims3, LayerId, LAYERS, SLCF_S, SLCF_T};
use slcf_core::kernels::conformance::layer_input;
use slcf_core::kernels::{
    Buffer, Conv2dShape, Conv3dShape, ConvF32, FusionInput, FusionShape, KernelError, Kernels,
    PointwiseShape, OUTSIDE, REFERENCE,
};
use slcf_host::float_kernels::FAST_FLOAT;

/// The bar of the fast kernels against the reference, per layer.
const MAX_REL_L2: f64 = 1e-5;

fn values(rng: &mut StdRng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-scale..scale)).collect()
}

/// `||a - b|| / ||b||` (0 when both are 0).
fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let (mut num, mut den) = (0f64, 0f64);
    for (&x, &y) in a.iter().zip(b) {
        num += (x as f64 - y as f64).powi(2);
        den += (y as f64).powi(2);
    }
    if den == 0.0 {
        num.sqrt()
    } else {
        (num / den).sqrt()
    }
}

/// The lengths and the two implementations of one conv shape (2D or 3D).
trait ConvCase {
    fn lens(&self) -> (usize, usize, usize, usize);
    fn run(&self, k: &dyn Kernels, x: &[f32], p: &ConvF32<'_>, out: &mut [f32]);
}

impl ConvCase for Conv3dShape {
    fn lens(&self) -> (usize, usize, usize, usize) {
        (
            self.input_len(),
            self.weight_len(),
            self.cout(),
            self.output_len(),
        )
    }
    fn run(&self, k: &dyn Kernels, x: &[f32], p: &ConvF32<'_>, out: &mut [f32]) {
        k.conv3d_f32(self, x, p, out).unwrap();
    }
}

impl ConvCase for Conv2dShape {
    fn lens(&self) -> (usize, usize, usize, usize) {
        (
            self.input_len(),
            self.weight_len(),
            self.cout(),
            self.output_len(),
        )
    }
    fn run(&self, k: &dyn Kernels, x: &[f32], p: &ConvF32<'_>, out: &mut [f32]) {
        k.conv2d_f32(self, x, p, out).unwrap();
    }
}

/// One conv through both implementations on random data; returns the relative L2 error
/// (asserts the bar).
fn check_conv(rng: &mut StdRng, s: &dyn ConvCase, relu: bool, what: &str) -> f64 {
    let (nx, nw, nb, ny) = s.lens();
    let x = values(rng, nx, 1.0);
    let w = values(rng, nw, 0.3);
    let b = values(rng, nb, 0.5);
    let p = ConvF32 {
        weights: &w,
        bias: &b,
        relu,
    };
    let mut want = vec![0f32; ny];
    let mut got = vec![f32::NAN; ny];
    s.run(&REFERENCE, &x, &p, &mut want);
    s.run(&FAST_FLOAT, &x, &p, &mut got);
    let e = rel_l2(&got, &want);
    assert!(e <= MAX_REL_L2, "{what}: relative L2 {e:e}");
    e
}

/// The fusion conv with each kind of second input (dense, gathered with OUTSIDE entries,
/// broadcast).
fn check_fusion(rng: &mut StdRng, s: &FusionShape, relu: bool, what: &str) -> f64 {
    let vox = s.voxels();
    let a = values(rng, s.ca() * vox, 1.0);
    let src = values(rng, s.cb() * vox, 1.0);
    let map: Vec<u32> = (0..vox)
        .map(|_| {
            if rng.gen_bool(0.2) {
                OUTSIDE
            } else {
                rng.gen_range(0..vox as u32)
            }
        })
        .collect();
    let init = values(rng, s.cb(), 1.0);
    let w = values(rng, s.weight_len(), 0.3);
    let bias = values(rng, s.cout(), 0.5);
    let p = ConvF32 {
        weights: &w,
        bias: &bias,
        relu,
    };
    let mut worst = 0f64;
    for b in [
        FusionInput::Dense(&src),
        FusionInput::Gather {
            src: &src,
            map: &map,
        },
        FusionInput::Broadcast(&init),
    ] {
        let mut want = vec![0f32; s.cout() * vox];
        let mut got = vec![f32::NAN; s.cout() * vox];
        REFERENCE.fusion1x1_f32(s, &a, b, &p, &mut want).unwrap();
        FAST_FLOAT.fusion1x1_f32(s, &a, b, &p, &mut got).unwrap();
        let e = rel_l2(&got, &want);
        assert!(e <= MAX_REL_L2, "{what} ({b:?}): relative L2 {e:e}");
        worst = worst.max(e);
    }
    worst
}

/// The class conv's argmax: the labels equal the reference's wherever the reference's top-2
/// logit margin is above the two kernels' possible rounding difference.
fn check_class(rng: &mut StdRng, s: &PointwiseShape, relu: bool, what: &str) {
    let vox = s.voxels();
    let x = values(rng, s.cin() * vox, 1.0);
    let w = values(rng, s.cin() * s.cout(), 0.3);
    let b = values(rng, s.cout(), 0.5);
    let p = ConvF32 {
        weights: &w,
        bias: &b,
        relu,
    };
    let mut want = vec![0u8; vox];
    let mut got = vec![255u8; vox];
    REFERENCE.class_argmax_f32(s, &x, &p, &mut want).unwrap();
    FAST_FLOAT.class_argmax_f32(s, &x, &p, &mut got).unwrap();
    let mut logits = vec![0f32; s.cout() * vox];
    slcf_core::kernels::reference_f32::class_logits(s, &x, &p, 0..vox, &mut logits).unwrap();
    let mut differ = 0;
    for v in 0..vox {
        if got[v] != want[v] {
            let (a, b) = (
                logits[got[v] as usize * vox + v],
                logits[want[v] as usize * vox + v],
            );
            assert!(
                (a - b).abs() <= 1e-4,
                "{what}: voxel {v}: {} vs {}",
                got[v],
                want[v]
            );
            differ += 1;
        }
    }
    assert!(
        differ * 10_000 <= vox,
        "{what}: {differ} of {vox} labels differ"
    );
}

/// Every conv, fusion and class layer of SLCF-S and SLCF-T, at its real size.
#[test]
fn every_slcf_s_and_slcf_t_layer_is_within_the_bar() {
    let mut rng = StdRng::seed_from_u64(7);
    for (cfg, name) in [(SLCF_S, "SLCF-S"), (SLCF_T, "SLCF-T")] {
        for id in LAYERS {
            let spec = cfg.conv(id);
            let what = format!("{name} {}", id.name());
            match (layer_input(&cfg, id), id) {
                (Ok(d), _) => {
                    let s = Conv2dShape::from_spec(&spec, d).unwrap();
                    let e = check_conv(&mut rng, &s, spec.relu, &what);
                    println!("{what}: relative L2 {e:.2e}");
                }
                (Err(d), LayerId::F1 | LayerId::F2) => {
                    let half = spec.cin / 2;
                    let s = FusionShape::new(half, spec.cin - half, spec.cout, d.len()).unwrap();
                    let e = check_fusion(&mut rng, &s, spec.relu, &what);
                    println!("{what}: relative L2 {e:.2e} (worst of dense, gather, broadcast)");
                }
                (Err(d), LayerId::Cls) => {
                    let s = PointwiseShape::new(spec.cin, spec.cout, d.len()).unwrap();
                    check_class(&mut rng, &s, spec.relu, &what);
                }
                (Err(d), _) => {
                    let s = Conv3dShape::from_spec(&spec, d).unwrap();
                    let e = check_conv(&mut rng, &s, spec.relu, &what);
                    println!("{what}: relative L2 {e:.2e}");
                }
            }
        }
    }
}

/// Random shapes: kernel sizes 1-3, strides 1-3, paddings 0-2, dilations 1-2, odd sizes.
#[test]
fn random_shapes_are_within_the_bar() {
    let mut rng = StdRng::seed_from_u64(11);
    let mut done = 0;
    while done < 120 {
        let k = rng.gen_range(1..=3);
        let stride = rng.gen_range(1..=3);
        let pad = rng.gen_range(0..=2);
        let dil = rng.gen_range(1..=2);
        let (cin, cout) = (rng.gen_range(1..=9), rng.gen_range(1..=13));
        let relu = rng.gen_bool(0.5);
        let what = format!("k{k} s{stride} p{pad} d{dil} {cin}->{cout}");
        if rng.gen_bool(0.5) {
            let d = Dims3 {
                x: rng.gen_range(1..=9),
                y: rng.gen_range(1..=9),
                z: rng.gen_range(1..=21),
            };
            let Ok(s) = Conv3dShape::new(cin, cout, d, k, stride, pad, dil) else {
                continue;
            };
            check_conv(&mut rng, &s, relu, &format!("3D {d:?} {what}"));
        } else {
            let d = Dims2 {
                h: rng.gen_range(1..=17),
                w: rng.gen_range(1..=40),
            };
            let Ok(s) = Conv2dShape::new(cin, cout, d, k, stride, pad, dil) else {
                continue;
            };
            check_conv(&mut rng, &s, relu, &format!("2D {d:?} {what}"));
        }
        done += 1;
    }
    for _ in 0..20 {
        let vox = rng.gen_range(1..=300);
        let (ca, cb, cout) = (
            rng.gen_range(1..=9),
            rng.gen_range(1..=9),
            rng.gen_range(1..=9),
        );
        let s = FusionShape::new(ca, cb, cout, vox).unwrap();
        let relu = rng.gen_bool(0.5);
        check_fusion(&mut rng, &s, relu, &format!("fusion {s:?}"));
        let s = PointwiseShape::new(ca, rng.gen_range(2..=20), vox).unwrap();
        let relu = rng.gen_bool(0.5);
        check_class(&mut rng, &s, relu, &format!("class {s:?}"));
    }
}

/// Slices of the wrong length and a gather map entry outside the source get the reference's
/// typed errors, and nothing panics.
#[test]
fn bad_input_gets_the_references_errors() {
    let s = Conv3dShape::new(2, 3, Dims3 { x: 4, y: 4, z: 4 }, 3, 1, 1, 1).unwrap();
    let (x, w, b) = (
        vec![0f32; s.input_len()],
        vec![0f32; s.weight_len()],
        [0f32; 3],
    );
    let short_w = ConvF32 {
        weights: &w[1..],
        bias: &b,
        relu: true,
    };
    let mut out = vec![0f32; s.output_len()];
    let err = FAST_FLOAT.conv3d_f32(&s, &x, &short_w, &mut out);
    assert_eq!(err, REFERENCE.conv3d_f32(&s, &x, &short_w, &mut out));
    assert!(matches!(
        err,
        Err(KernelError::Len {
            buffer: Buffer::Weights,
            ..
        })
    ));
    let p = ConvF32 {
        weights: &w,
        bias: &b,
        relu: false,
    };
    let err = FAST_FLOAT.conv3d_f32(&s, &x[1..], &p, &mut out);
    assert!(matches!(
        err,
        Err(KernelError::Len {
            buffer: Buffer::Input,
            ..
        })
    ));
    let f = FusionShape::new(2, 2, 3, 8).unwrap();
    let (a, src) = (vec![0f32; 16], vec![0f32; 16]);
    let map = [0, 1, 2, 3, 4, 5, 6, 8];
    let (fw, fb) = (vec![0f32; f.weight_len()], [0f32; 3]);
    let fp = ConvF32 {
        weights: &fw,
        bias: &fb,
        relu: false,
    };
    let mut out = vec![0f32; 24];
    let b = FusionInput::Gather {
        src: &src,
        map: &map,
    };
    let err = FAST_FLOAT.fusion1x1_f32(&f, &a, b, &fp, &mut out);
    assert_eq!(err, Err(KernelError::GatherIndex { voxel: 7 }));
    let c = PointwiseShape::new(2, 3, 8).unwrap();
    let cp = ConvF32 {
        weights: &fw[..6],
        ..fp
    };
    let mut labels = [0u8; 7];
    let err = FAST_FLOAT.class_argmax_f32(&c, &a, &cp, &mut labels);
    assert!(matches!(
        err,
        Err(KernelError::Len {
            buffer: Buffer::Labels,
            ..
        })
    ));
}

mod common;

/// The shipped f32 model on two consecutive real frames of sequence 09 (state carried): the
/// engine with the fast kernels gives at least 99.99 % of the reference engine's labels.
#[test]
fn two_real_frames_give_the_reference_labels() {
    use slcf_core::graph::Engine;
    use slcf_core::plan::arena_len;
    use slcf_host::frames::SequenceInputs;
    use slcf_host::kitti::Dataset;
    use slcf_host::model_io::LoadedModel;

    let Some(root) = common::kitti_root("float kernels on real frames") else {
        return;
    };
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/slcf-s.f32.slcf");
    let loaded = LoadedModel::load(&path).unwrap();
    let model = loaded.file();
    let cfg = *model.config();
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let frames: Vec<_> = [0u32, 1]
        .iter()
        .map(|&f| seq.load(&cfg, f).unwrap())
        .collect();
    let run = |k: &'static dyn Kernels| {
        let mut arena = vec![0u8; arena_len(&cfg)];
        let mut eng = Engine::new(model, &mut arena, &seq.camera).unwrap();
        eng.set_kernels(k);
        frames
            .iter()
            .enumerate()
            .map(|(i, f)| eng.step(&f.inputs(i == 0)).unwrap().to_vec())
            .collect::<Vec<_>>()
    };
    let want = run(&REFERENCE);
    let got = run(&FAST_FLOAT);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        let same = g.iter().zip(w).filter(|(a, b)| a == b).count();
        let share = same as f64 / w.len() as f64;
        println!(
            "frame {i}: {same} of {} labels equal ({:.4} %)",
            w.len(),
            100.0 * share
        );
        assert!(share >= 0.9999, "frame {i}: {:.4} % equal", 100.0 * share);
    }
}

/// The float GDP: bit for bit the reference's output on random maps, pixels (a fifth outside
/// the FoV) and depths, for SLCF-S and SLCF-T; a pixel outside the image gets its error.
#[test]
fn gdp_f32_equals_the_reference_bit_for_bit() {
    let mut rng = StdRng::seed_from_u64(3);
    for mut cfg in [SLCF_S, SLCF_T] {
        cfg.sigma_m = 1.0;
        let c = usize::from(cfg.lat);
        let img = cfg.image();
        let n = cfg.grid(0).len();
        let lat: Vec<Vec<f32>> = (0..3)
            .map(|s| values(&mut rng, c * cfg.lateral_dims(s).len(), 2.0))
            .collect();
        let depth: Vec<u16> = (0..img.len())
            .map(|_| {
                if rng.gen_bool(0.1) {
                    0
                } else {
                    rng.gen_range(256..256 * 60)
                }
            })
            .collect();
        let mut pix: Vec<u32> = (0..n)
            .map(|_| {
                if rng.gen_bool(0.2) {
                    slcf_core::gdp::NO_PIXEL
                } else {
                    rng.gen_range(0..img.len() as u32)
                }
            })
            .collect();
        let vd: Vec<u16> = (0..n).map(|_| rng.gen_range(256..256 * 60)).collect();
        let l = [&lat[0][..], &lat[1][..], &lat[2][..]];
        let mut want = vec![0f32; c * n];
        let mut got = vec![f32::NAN; c * n];
        REFERENCE
            .gdp_f32(&cfg, l, &depth, &pix, &vd, &mut want)
            .unwrap();
        FAST_FLOAT
            .gdp_f32(&cfg, l, &depth, &pix, &vd, &mut got)
            .unwrap();
        assert!(
            got.iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "GDP differs from the reference"
        );
        pix[17] = img.len() as u32;
        let bad = FAST_FLOAT.gdp_f32(&cfg, l, &depth, &pix, &vd, &mut got);
        assert_eq!(
            bad,
            REFERENCE.gdp_f32(&cfg, l, &depth, &pix, &vd, &mut want)
        );
        assert!(bad.is_err());
        assert!(FAST_FLOAT
            .gdp_f32(&cfg, l, &depth[1..], &pix, &vd, &mut got)
            .is_err());
    }
}
