//! The optimized int8 kernels equal the scalar reference bit for bit, through the public
//! `Kernels` interface, at every layer shape of SLCF-S and SLCF-T and on random shapes; for
//! every implementation this machine has (AVX2 and AVX-512 VNNI on x86-64, and whatever
//! `kernels::select()` returns).

use slcf_core::config::{Config, Dims2, Dims3, LayerId, LAYERS, SLCF_S, SLCF_T};
use slcf_core::kernels::requant::{quantize_multiplier, AddQuant};
use slcf_core::kernels::upsample::coarse_dims;
use slcf_core::kernels::{
    self, Conv2dShape, Conv3dShape, ConvI8, FusionInput, FusionShape, Kernels, PointwiseShape,
    OUTSIDE, REFERENCE,
};

/// Every implementation to check against the reference.
fn implementations() -> Vec<&'static dyn Kernels> {
    let mut v: Vec<&'static dyn Kernels> = vec![kernels::select()];
    #[cfg(target_arch = "x86_64")]
    {
        if let Some(k) = kernels::x86::avx2() {
            v.push(k);
        }
        if let Some(k) = kernels::x86::avx512_vnni() {
            v.push(k);
        }
    }
    v
}

use slcf_tests::SplitMix64 as Rng;

struct Params {
    w: Vec<i8>,
    bias: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i32>,
    zp_in: i32,
    zp_out: i32,
    relu: bool,
}

impl Params {
    fn new(r: &mut Rng, cout: usize, per_out: usize) -> Self {
        let (mut mult, mut shift) = (vec![], vec![]);
        for _ in 0..cout {
            let e = -(r.range(40, 160) as f64) / 10.0;
            let (m, s) = quantize_multiplier(2f64.powf(e)).unwrap();
            mult.push(m);
            shift.push(s);
        }
        let zps = [-128, 127, -5, 0, 33];
        Params {
            w: r.i8s(cout * per_out),
            bias: (0..cout).map(|_| r.range(-50_000, 50_000) as i32).collect(),
            mult,
            shift,
            zp_in: zps[(r.next_u64() % 5) as usize],
            zp_out: zps[(r.next_u64() % 5) as usize],
            relu: r.next_u64().is_multiple_of(2),
        }
    }
    fn conv(&self) -> ConvI8<'_> {
        ConvI8 {
            weights: &self.w,
            bias: &self.bias,
            mult: &self.mult,
            shift: &self.shift,
            zp_in: self.zp_in,
            zp_out: self.zp_out,
            relu: self.relu,
        }
    }
}

fn layer_input(cfg: &Config, id: LayerId) -> Result<Dims2, Dims3> {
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

#[test]
fn every_layer_of_both_configurations_is_bit_exact() {
    let mut r = Rng(11);
    for cfg in [SLCF_S, SLCF_T] {
        for id in LAYERS {
            let spec = cfg.conv(id);
            let q = Params::new(&mut r, spec.cout, spec.weights_per_out());
            let p = q.conv();
            let name = format!("l1_scale {} {}", cfg.l1_scale, id.name());
            match (layer_input(&cfg, id), id) {
                (Err(d), LayerId::Cls) => {
                    let s = PointwiseShape::new(spec.cin, spec.cout, d.len()).unwrap();
                    let x = r.i8s(spec.cin * d.len());
                    let mut want = vec![0u8; d.len()];
                    REFERENCE.class_argmax_i8(&s, &x, &p, &mut want).unwrap();
                    for k in implementations() {
                        let mut got = vec![0xAAu8; d.len()];
                        k.class_argmax_i8(&s, &x, &p, &mut got).unwrap();
                        assert!(got == want, "{} {name}", k.name());
                    }
                }
                (Err(d), LayerId::F1 | LayerId::F2) => {
                    let c = spec.cin / 2;
                    let n = d.len();
                    let s = FusionShape::new(c, c, spec.cout, n).unwrap();
                    let a = r.i8s(c * n);
                    let h = r.i8s(c * n);
                    let init = r.i8s(c);
                    let map: Vec<u32> = (0..n)
                        .map(|v| {
                            if v % 50 < 3 {
                                OUTSIDE
                            } else {
                                ((v + 97) % n) as u32
                            }
                        })
                        .collect();
                    for b in [
                        FusionInput::Gather { src: &h, map: &map },
                        FusionInput::Dense(&h),
                        FusionInput::Broadcast(&init),
                    ] {
                        let mut want = vec![0i8; spec.cout * n];
                        REFERENCE.fusion1x1_i8(&s, &a, b, &p, &mut want).unwrap();
                        for k in implementations() {
                            let mut got = vec![0x55i8; spec.cout * n];
                            k.fusion1x1_i8(&s, &a, b, &p, &mut got).unwrap();
                            assert!(got == want, "{} {name}", k.name());
                        }
                    }
                }
                (Ok(d), _) => {
                    let s = Conv2dShape::from_spec(&spec, d).unwrap();
                    let x = r.i8s(s.input_len());
                    let mut want = vec![0i8; s.output_len()];
                    REFERENCE.conv2d_i8(&s, &x, &p, &mut want).unwrap();
                    for k in implementations() {
                        let mut got = vec![0x55i8; s.output_len()];
                        k.conv2d_i8(&s, &x, &p, &mut got).unwrap();
                        assert!(got == want, "{} {name}", k.name());
                    }
                }
                (Err(d), _) => {
                    let s = Conv3dShape::from_spec(&spec, d).unwrap();
                    let x = r.i8s(s.input_len());
                    let mut want = vec![0i8; s.output_len()];
                    REFERENCE.conv3d_i8(&s, &x, &p, &mut want).unwrap();
                    for k in implementations() {
                        let mut got = vec![0x55i8; s.output_len()];
                        k.conv3d_i8(&s, &x, &p, &mut got).unwrap();
                        assert!(got == want, "{} {name}", k.name());
                    }
                }
            }
        }
        // The two upsample-adds.
        for level in [0usize, 1] {
            let fine = cfg.grid(level);
            let ch = cfg.ch[level] as usize;
            let q = AddQuant::from_scales(0.04, -9, 0.07, 12, 0.09, -30).unwrap();
            let acc = r.i8s(ch * fine.len());
            let src = r.i8s(ch * coarse_dims(fine).len());
            let mut want = acc.clone();
            REFERENCE
                .add_upsampled_i8(ch, fine, &mut want, &src, &q)
                .unwrap();
            for k in implementations() {
                let mut got = acc.clone();
                k.add_upsampled_i8(ch, fine, &mut got, &src, &q).unwrap();
                assert!(got == want, "{} add at level {level}", k.name());
            }
        }
    }
}

#[test]
fn random_conv_shapes_are_bit_exact() {
    let mut r = Rng(12);
    let mut tried = 0;
    while tried < 150 {
        let cin = r.range(1, 33) as usize;
        let cout = r.range(1, 33) as usize;
        let k = [1, 3, 3][(r.next_u64() % 3) as usize];
        let s = r.range(1, 3) as usize;
        let pad = r.range(0, 2) as usize;
        let dil = r.range(1, 2) as usize;
        let d = Dims3 {
            x: r.range(1, 6) as usize,
            y: r.range(1, 9) as usize,
            z: r.range(1, 40) as usize,
        };
        let Ok(shape) = Conv3dShape::new(cin, cout, d, k, s, pad, dil) else {
            continue;
        };
        tried += 1;
        let q = Params::new(&mut r, cout, shape.weights_per_out());
        let x = r.i8s(shape.input_len());
        let mut want = vec![0i8; shape.output_len()];
        REFERENCE
            .conv3d_i8(&shape, &x, &q.conv(), &mut want)
            .unwrap();
        for k in implementations() {
            let mut got = vec![0x55i8; shape.output_len()];
            k.conv3d_i8(&shape, &x, &q.conv(), &mut got).unwrap();
            assert!(got == want, "{} {shape:?}", k.name());
        }
    }
}
