//! SLCF-S (and any [`Config`]) as a burn module: the float reference of the core's graph.
//!
//! Layer names, shapes and weight layouts follow `slcf_core::config` exactly: every conv is a
//! `weight [cout][cin][k..]` plus `bias [cout]`, volumes are burn tensors `[1, C, X, Y, Z]` (the
//! core's `[c][x][y][z]`, z fastest), images `[1, C, rows, cols]`. In `f2`/`f1` the fused tensor
//! `up(u) + e` is concatenated first and the warped hidden state second.
//!
//! GDP and the warp are gathers with index tensors prepared on the host ([`FrameTensors`]):
//! the GDP weight `w(v)` comes from the depth prior and carries no gradient; warp indices that
//! fall outside the previous grid gather index 0 and are multiplied by a 0/1 mask.

use burn::module::{Module, Param};
use burn::tensor::activation::relu;
use burn::tensor::module::{conv2d, conv3d};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use slcf_core::config::{Config, ConvSpec, LayerId, LAYERS};
use slcf_core::model::quant::ActId;

use super::fake_quant::FakeQuant;
use super::fast::gather::{gather, GatherMaps};
use super::fast::{conv_op, OpSet};

/// One 2D conv (`c0..c3`, `lat1..lat3`) with its shape from the configuration.
#[derive(Module, Debug)]
pub struct Conv2 {
    /// Weights `[cout, cin, kh, kw]`.
    pub weight: Param<Tensor<4>>,
    /// Bias `[cout]`.
    pub bias: Param<Tensor<1>>,
    /// Stride, padding, dilation (same along both axes).
    pub geom: [usize; 3],
    /// ReLU epilogue.
    pub relu: bool,
    /// The fast fused op or burn's own conv + ReLU ([`OpSet`]).
    #[module(skip)]
    pub ops: OpSet,
}

/// One 3D conv (`e1 .. cls`) with its shape from the configuration.
#[derive(Module, Debug)]
pub struct Conv3 {
    /// Weights `[cout, cin, kx, ky, kz]`.
    pub weight: Param<Tensor<5>>,
    /// Bias `[cout]`.
    pub bias: Param<Tensor<1>>,
    /// Stride, padding, dilation (same along the three axes).
    pub geom: [usize; 3],
    /// ReLU epilogue.
    pub relu: bool,
    /// The fast fused op or burn's own conv + ReLU ([`OpSet`]).
    #[module(skip)]
    pub ops: OpSet,
}

/// He-normal weights (gain sqrt 2 for ReLU layers, 1 for linear ones: there is no normalisation
/// in SLCF-S, so activations must keep their scale through ~13 layers), drawn from `rng`
/// (Box-Muller) rather than burn's global RNG, so that a seed gives the same network whatever
/// else runs in the process.
fn init_weight<const D: usize>(
    spec: &ConvSpec,
    shape: [usize; D],
    rng: &mut StdRng,
    device: &Device,
) -> Param<Tensor<D>> {
    let fan_in = spec.weights_per_out().max(1) as f64;
    let gain = if spec.relu {
        core::f64::consts::SQRT_2
    } else {
        1.0
    };
    let std = gain / fan_in.sqrt();
    let n: usize = shape.iter().product();
    let mut v = Vec::with_capacity(n);
    while v.len() < n {
        let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.gen_range(0.0..1.0);
        let r = (-2.0 * u1.ln()).sqrt();
        let t = 2.0 * core::f64::consts::PI * u2;
        v.push((std * r * t.cos()) as f32);
        if v.len() < n {
            v.push((std * r * t.sin()) as f32);
        }
    }
    Param::from_tensor(Tensor::from_data(TensorData::new(v, shape), device))
}

/// The shared methods of [`Conv2`] and [`Conv3`] (`$d`-dimensional tensors, `$n` spatial axes,
/// burn's `$conv` as the reference op): `new` from the layer's spec (weights of
/// `$shape(spec)`), `forward` and `forward_q`.
macro_rules! conv_layer {
    ($layer:ident, $d:literal, $n:literal, $conv:path, $shape:expr, $layout:literal) => {
        impl $layer {
            fn new(spec: &ConvSpec, rng: &mut StdRng, device: &Device) -> Self {
                let w = init_weight(spec, $shape(spec), rng, device);
                $layer {
                    weight: w,
                    bias: Param::from_tensor(Tensor::zeros([spec.cout], device)),
                    geom: [spec.stride, spec.pad, spec.dil],
                    relu: spec.relu,
                    ops: OpSet::default(),
                }
            }

            #[doc = concat!("Applies the conv (and ReLU when configured) to `", $layout, "`.")]
            pub fn forward(&self, x: Tensor<$d>) -> Tensor<$d> {
                self.forward_q(x, None)
            }

            /// [`Self::forward`] with the weights on the int8 grid when `q` asks for it (QAT).
            pub fn forward_q(&self, x: Tensor<$d>, q: Option<&FakeQuant>) -> Tensor<$d> {
                #[cfg(test)]
                trace::applied(&self.weight, self.geom, x.dims().to_vec());
                let [s, p, d] = self.geom;
                let w = match q {
                    Some(q) => q.weight(self.weight.val()),
                    None => self.weight.val(),
                };
                if self.ops == OpSet::Fast {
                    return conv_op::conv(x, w, self.bias.val(), self.geom, self.relu);
                }
                let options = ConvOptions::new([s; $n], [p; $n], [d; $n], 1);
                let y = $conv(x, w, Some(self.bias.val()), options);
                if self.relu {
                    relu(y)
                } else {
                    y
                }
            }
        }
    };
}

conv_layer!(
    Conv2,
    4,
    2,
    conv2d,
    |s: &ConvSpec| [s.cout, s.cin, s.k, s.k],
    "[1, cin, h, w]"
);
conv_layer!(
    Conv3,
    5,
    3,
    conv3d,
    |s: &ConvSpec| [s.cout, s.cin, s.k, s.k, s.k],
    "[1, cin, x, y, z]"
);

impl Conv3 {
    /// [`Self::forward_q`] on `cat([a, b], 1)`; the fast op reads `a` and `b` in place.
    pub fn forward_cat_q(&self, a: Tensor<5>, b: Tensor<5>, q: Option<&FakeQuant>) -> Tensor<5> {
        if self.ops != OpSet::Fast {
            return self.forward_q(Tensor::cat(vec![a, b], 1), q);
        }
        #[cfg(test)]
        {
            let (mut d, [_, cb, ..]) = (a.dims().to_vec(), b.dims());
            if let Some(c) = d.get_mut(1) {
                *c += cb;
            }
            trace::applied(&self.weight, self.geom, d);
        }
        let w = match q {
            Some(q) => q.weight(self.weight.val()),
            None => self.weight.val(),
        };
        conv_op::conv_cat(a, b, w, self.bias.val(), self.geom, self.relu)
    }
}

/// The network: 2D encoder, laterals, 3D U-Net with two recurrent fusions, head, classifier.
#[derive(Module, Debug)]
pub struct SlcfNet {
    /// Image encoder conv 0 (stride 2).
    pub c0: Conv2,
    /// Image encoder conv 1 (stride 4 features).
    pub c1: Conv2,
    /// Image encoder conv 2 (stride 8).
    pub c2: Conv2,
    /// Image encoder conv 3 (stride 16).
    pub c3: Conv2,
    /// Lateral 1x1 on c1.
    pub lat1: Conv2,
    /// Lateral 1x1 on c2.
    pub lat2: Conv2,
    /// Lateral 1x1 on c3.
    pub lat3: Conv2,
    /// 3D encoder at L1.
    pub e1: Conv3,
    /// L1 -> L2.
    pub d1: Conv3,
    /// 3D encoder at L2.
    pub e2: Conv3,
    /// L2 -> L3.
    pub d2: Conv3,
    /// Dilated conv at L3.
    pub e3: Conv3,
    /// L3 conv before the x2 upsample.
    pub u3: Conv3,
    /// Fusion at L2 (new h2).
    pub f2: Conv3,
    /// L2 conv before the x2 upsample.
    pub u2: Conv3,
    /// Fusion at L1 (new h1).
    pub f1: Conv3,
    /// Head at L1.
    pub hd: Conv3,
    /// Class 1x1.
    pub cls: Conv3,
    /// Learned initial h1: `[ch0]` (per channel) or `[ch0, L1]` (full).
    pub h1_init: Param<Tensor<2>>,
    /// Learned initial h2: `[ch1]` or `[ch1, L2]`.
    pub h2_init: Param<Tensor<2>>,
    /// Training-only auxiliary 2D semantic head (`slcf train --aux2d`): one linear 1x1 conv
    /// `lat -> classes` shared by the three lateral maps, so that what the GDP lifts into the
    /// volume is linearly decodable to classes (docs/training.md, "Auxiliary 2D loss"). Not
    /// part of the network's graph: never exported ([`Self::named_tensors`]), `None` in a
    /// network loaded from a model file.
    pub aux: Option<Conv2>,
}

/// Host-prepared, per-frame input tensors of the network.
#[derive(Clone, Debug)]
pub struct FrameTensors {
    /// `(rgb - 128) / 128`, `[1, 3, rows, cols]`.
    pub image: Tensor<4>,
    /// Flat index into lateral `s`'s `h*w` map for every L1 voxel (0 outside the FoV).
    pub lat_index: [Tensor<1, Int>; 3],
    /// GDP weight per L1 voxel `[1, L1]` (0 outside the FoV); no gradient.
    pub gdp_weight: Tensor<2>,
    /// Warp of h1 (`[L1]` previous-voxel index, 0 where outside) and its 0/1 mask `[1, L1]`;
    /// `None` on the first frame of a sequence (learned initial state).
    pub warp1: Option<(Tensor<1, Int>, Tensor<2>)>,
    /// Warp of h2 (`[L2]`, mask `[1, L2]`).
    pub warp2: Option<(Tensor<1, Int>, Tensor<2>)>,
    /// The same GDP gather on the host (lateral indices, weights) for the fast ops.
    pub gdp_maps: std::sync::Arc<GatherMaps>,
    /// The same warps on the host (index, 0/1 mask) for the fast ops, h1 then h2.
    pub warp_maps: Option<[std::sync::Arc<GatherMaps>; 2]>,
}

/// Output of one frame: logits at L1 and the new hidden states.
#[derive(Clone, Debug)]
pub struct FrameOutput {
    /// Class logits `[1, classes, X1, Y1, Z1]`.
    pub logits: Tensor<5>,
    /// New h1 `[1, ch0, X1, Y1, Z1]`.
    pub h1: Tensor<5>,
    /// New h2 `[1, ch1, X2, Y2, Z2]`.
    pub h2: Tensor<5>,
    /// The auxiliary head's class logits on each lateral map, `[1, classes, h_s, w_s]` for
    /// `s` = 0, 1, 2 (strides 4, 8, 16); empty when the network has no head.
    pub aux: Vec<Tensor<4>>,
}

/// Nearest-neighbour x2 upsampling of `[1, C, X, Y, Z]` (reshape + expand; burn has no 3D
/// interpolate).
pub fn up2(x: Tensor<5>) -> Tensor<5> {
    let [n, c, a, b, d] = x.dims();
    x.reshape([n * c * a, 1, b, 1, d, 1])
        .expand([n * c * a, 2, b, 2, d, 2])
        .reshape([n, c, a, 2, b, 2, d, 2])
        .reshape([n, c, 2 * a, 2 * b, 2 * d])
}

impl SlcfNet {
    /// A freshly initialised network for `cfg` on `device` (seed 0).
    pub fn new(cfg: &Config, device: &Device) -> Self {
        Self::new_seeded(cfg, device, 0)
    }

    /// A freshly initialised network, weights drawn from an RNG seeded with `seed` (layers in
    /// [`LAYERS`] order); biases and initial states start at 0.
    pub fn new_seeded(cfg: &Config, device: &Device, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let rng = &mut rng;
        let c2 = |id: LayerId, rng: &mut StdRng| Conv2::new(&cfg.conv(id), rng, device);
        let c3 = |id: LayerId, rng: &mut StdRng| Conv3::new(&cfg.conv(id), rng, device);
        let init = |level: usize| {
            let c = cfg.ch[level] as usize;
            let n = cfg.init_len(level) / c;
            Param::from_tensor(Tensor::zeros([c, n], device))
        };
        SlcfNet {
            c0: c2(LayerId::C0, rng),
            c1: c2(LayerId::C1, rng),
            c2: c2(LayerId::C2, rng),
            c3: c2(LayerId::C3, rng),
            lat1: c2(LayerId::Lat1, rng),
            lat2: c2(LayerId::Lat2, rng),
            lat3: c2(LayerId::Lat3, rng),
            e1: c3(LayerId::E1, rng),
            d1: c3(LayerId::D1, rng),
            e2: c3(LayerId::E2, rng),
            d2: c3(LayerId::D2, rng),
            e3: c3(LayerId::E3, rng),
            u3: c3(LayerId::U3, rng),
            f2: c3(LayerId::F2, rng),
            u2: c3(LayerId::U2, rng),
            f1: c3(LayerId::F1, rng),
            hd: c3(LayerId::Hd, rng),
            cls: c3(LayerId::Cls, rng),
            h1_init: init(0),
            h2_init: init(1),
            aux: None,
        }
    }

    /// Adds the auxiliary 2D head ([`Self::aux`]), weights drawn from an RNG seeded with
    /// `seed`, bias 0.
    pub fn with_aux(mut self, cfg: &Config, device: &Device, seed: u64) -> Self {
        let spec = ConvSpec {
            dims: 2,
            cin: cfg.lat as usize,
            cout: cfg.classes as usize,
            k: 1,
            stride: 1,
            pad: 0,
            dil: 1,
            relu: false,
        };
        let mut rng = StdRng::seed_from_u64(seed ^ 0xa0c2_d5e1);
        let mut head = Conv2::new(&spec, &mut rng, device);
        head.ops = self.ops();
        self.aux = Some(head);
        self
    }

    /// Selects the implementation of every conv ([`OpSet`]; a new network uses the fast ops).
    pub fn with_ops(mut self, ops: OpSet) -> Self {
        for c in [
            &mut self.c0,
            &mut self.c1,
            &mut self.c2,
            &mut self.c3,
            &mut self.lat1,
            &mut self.lat2,
            &mut self.lat3,
        ] {
            c.ops = ops;
        }
        for c in [
            &mut self.e1,
            &mut self.d1,
            &mut self.e2,
            &mut self.d2,
            &mut self.e3,
            &mut self.u3,
            &mut self.f2,
            &mut self.u2,
            &mut self.f1,
            &mut self.hd,
            &mut self.cls,
        ] {
            c.ops = ops;
        }
        if let Some(a) = self.aux.as_mut() {
            a.ops = ops;
        }
        self
    }

    /// `up2(u) + e` (the skip connections): the fused op with [`OpSet::Fast`].
    fn up2_add(&self, u: Tensor<5>, e: Tensor<5>) -> Tensor<5> {
        match self.ops() {
            OpSet::Fast => super::fast::up_add::up2_add(u, e),
            OpSet::Burn => up2(u) + e,
        }
    }

    /// The implementation the convs use (that of `e1`; [`Self::with_ops`] sets all alike).
    pub fn ops(&self) -> OpSet {
        self.e1.ops
    }

    /// Sets the classifier bias (e.g. to log class priors, so that training starts from the
    /// class distribution instead of uniform logits).
    pub fn with_cls_bias(mut self, bias: &[f32], device: &Device) -> Self {
        let t = Tensor::<1>::from_data(TensorData::new(bias.to_vec(), [bias.len()]), device);
        self.cls.bias = Param::from_tensor(t);
        self
    }

    /// The learned initial state of level 0 (h1) or 1 (h2), broadcast to `[1, c, X, Y, Z]`.
    fn initial(&self, p: &Param<Tensor<2>>, dims: [usize; 3]) -> Tensor<5> {
        let v = p.val();
        let [c, n] = v.dims();
        if n == 1 {
            v.reshape([1, c, 1, 1, 1])
                .expand([1, c, dims[0], dims[1], dims[2]])
        } else {
            v.reshape([1, c, dims[0], dims[1], dims[2]])
        }
    }

    /// The GDP with burn's operations: three selects, their sum, times the weight (`[1, lat,
    /// ..L1]`; the op comparison's reference forward reuses it).
    pub fn gdp_burn(cfg: &Config, lats: [Tensor<4>; 3], f: &FrameTensors) -> Tensor<5> {
        let g1 = cfg.grid(0);
        let mut g: Option<Tensor<2>> = None;
        for (lat, idx) in lats.into_iter().zip(f.lat_index.iter()) {
            let [_, c, h, w] = lat.dims();
            let v = lat.reshape([c, h * w]).select(1, idx.clone());
            g = Some(match g {
                None => v,
                Some(acc) => acc + v,
            });
        }
        let lat = cfg.lat as usize;
        let g = match g {
            Some(g) => g.mul(f.gdp_weight.clone()),
            None => Tensor::zeros([lat, g1.len()], &f.image.device()),
        };
        g.reshape([1, lat, g1.x, g1.y, g1.z])
    }

    /// The warp of both hidden states: the fused gather with [`OpSet::Fast`] (when the host
    /// maps are there and fit), burn's select + mul otherwise.
    fn warp_both(
        &self,
        (h1, h2): (Tensor<5>, Tensor<5>),
        f: &FrameTensors,
        (i1, m1): &(Tensor<1, Int>, Tensor<2>),
        (i2, m2): &(Tensor<1, Int>, Tensor<2>),
    ) -> (Tensor<5>, Tensor<5>) {
        if let (OpSet::Fast, Some([w1, w2])) = (self.ops(), &f.warp_maps) {
            let (d1, d2) = (h1.dims(), h2.dims());
            if let (Some(a), Some(b)) = (
                gather(vec![h1.clone()], w1, d1),
                gather(vec![h2.clone()], w2, d2),
            ) {
                return (a, b);
            }
        }
        (Self::warp(h1, i1, m1), Self::warp(h2, i2, m2))
    }

    /// Gathers the previous hidden state `[1, c, X, Y, Z]` through a warp map.
    fn warp(h: Tensor<5>, idx: &Tensor<1, Int>, mask: &Tensor<2>) -> Tensor<5> {
        let [n, c, a, b, d] = h.dims();
        h.reshape([c, a * b * d])
            .select(1, idx.clone())
            .mul(mask.clone())
            .reshape([n, c, a, b, d])
    }

    /// Runs one frame. `prev` is the previous frame's `(h1, h2)`, or `None` for the first frame
    /// of a sequence (then the learned initial state is used instead of the warp).
    pub fn forward(
        &self,
        cfg: &Config,
        f: &FrameTensors,
        prev: Option<(Tensor<5>, Tensor<5>)>,
    ) -> FrameOutput {
        self.forward_q(cfg, f, prev, None)
    }

    /// [`Self::forward`] with the int8 engine's quantization simulated when `q` is given
    /// (quantization-aware training; [`FakeQuant`]): weights on their int8 grid, every
    /// activation quantize-dequantized where the engine stores it — the 2D features, the
    /// laterals, GDP's output, each 3D conv's output, the two adds and the hidden states
    /// (the warped or initial ones included, which the engine holds in int8). The logits are
    /// left in float: the int8 argmax compares them exactly.
    pub fn forward_q(
        &self,
        cfg: &Config,
        f: &FrameTensors,
        prev: Option<(Tensor<5>, Tensor<5>)>,
        q: Option<&FakeQuant>,
    ) -> FrameOutput {
        let a5 = |x: Tensor<5>, id: ActId| match q {
            Some(q) => q.act(x, id),
            None => x,
        };
        let a4 = |x: Tensor<4>, id: ActId| match q {
            Some(q) => q.act(x, id),
            None => x,
        };
        let g1 = cfg.grid(0);
        let g2 = cfg.grid(1);
        let x0 = a4(self.c0.forward_q(f.image.clone(), q), ActId::C0);
        let x1 = a4(self.c1.forward_q(x0, q), ActId::C1);
        let x2 = a4(self.c2.forward_q(x1.clone(), q), ActId::C2);
        let x3 = a4(self.c3.forward_q(x2.clone(), q), ActId::C3);
        let lats = [
            a4(self.lat1.forward_q(x1, q), ActId::Lat),
            a4(self.lat2.forward_q(x2, q), ActId::Lat),
            a4(self.lat3.forward_q(x3, q), ActId::Lat),
        ];
        let aux = match &self.aux {
            Some(head) => lats.iter().map(|l| head.forward(l.clone())).collect(),
            None => Vec::new(),
        };
        let lat = cfg.lat as usize;
        let fused = match self.ops() {
            OpSet::Fast => gather(lats.to_vec(), &f.gdp_maps, [1, lat, g1.x, g1.y, g1.z]),
            OpSet::Burn => None,
        };
        let g = match fused {
            Some(g) => a5(g, ActId::Gdp),
            None => a5(Self::gdp_burn(cfg, lats, f), ActId::Gdp),
        };
        let e1 = a5(self.e1.forward_q(g, q), ActId::E1);
        let d1 = a5(self.d1.forward_q(e1.clone(), q), ActId::D1);
        let e2 = a5(self.e2.forward_q(d1, q), ActId::E2);
        let d2 = a5(self.d2.forward_q(e2.clone(), q), ActId::D2);
        let e3 = a5(self.e3.forward_q(d2, q), ActId::E3);
        let u3 = a5(self.u3.forward_q(e3, q), ActId::U3);
        let s2 = a5(self.up2_add(u3, e2), ActId::H2);
        let (h1p, h2p) = match (prev, &f.warp1, &f.warp2) {
            (Some(h), Some(w1), Some(w2)) => self.warp_both(h, f, w1, w2),
            _ => (
                self.initial(&self.h1_init, [g1.x, g1.y, g1.z]),
                self.initial(&self.h2_init, [g2.x, g2.y, g2.z]),
            ),
        };
        let (h1p, h2p) = (a5(h1p, ActId::H1), a5(h2p, ActId::H2));
        let h2 = a5(self.f2.forward_cat_q(s2, h2p, q), ActId::H2);
        let u2 = a5(self.u2.forward_q(h2.clone(), q), ActId::U2);
        let s1 = a5(self.up2_add(u2, e1), ActId::H1);
        let h1 = a5(self.f1.forward_cat_q(s1, h1p, q), ActId::H1);
        let hd = a5(self.hd.forward_q(h1.clone(), q), ActId::Hd);
        let logits = self.cls.forward_q(hd, q);
        FrameOutput {
            logits,
            h1,
            h2,
            aux,
        }
    }

    /// Every weight tensor in the core's naming: `("e1.w", shape, values)`, `("e1.b", ..)`, ...
    /// then `h1.init`, `h2.init`, in [`LAYERS`] order (what the model file stores).
    pub fn named_tensors(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let mut out = Vec::new();
        for id in LAYERS {
            let (w, b) = self.layer_tensors(id);
            out.push((format!("{}.w", id.name()), w.0, w.1));
            out.push((format!("{}.b", id.name()), b.0, b.1));
        }
        for (name, p) in [("h1.init", &self.h1_init), ("h2.init", &self.h2_init)] {
            let v = p.val();
            let dims = v.dims().to_vec();
            out.push((name.to_string(), dims, tensor_vec(v.into_data())));
        }
        out
    }

    #[allow(clippy::type_complexity)]
    fn layer_tensors(&self, id: LayerId) -> ((Vec<usize>, Vec<f32>), (Vec<usize>, Vec<f32>)) {
        let b = |b: &Param<Tensor<1>>| {
            let b = b.val();
            (b.dims().to_vec(), tensor_vec(b.into_data()))
        };
        match self.layer(id) {
            LayerRef::Two(c) => {
                let w = c.weight.val();
                ((w.dims().to_vec(), tensor_vec(w.into_data())), b(&c.bias))
            }
            LayerRef::Three(c) => {
                let w = c.weight.val();
                ((w.dims().to_vec(), tensor_vec(w.into_data())), b(&c.bias))
            }
        }
    }

    /// The conv of the network that is layer `id`.
    pub fn layer(&self, id: LayerId) -> LayerRef<'_> {
        use LayerRef::{Three, Two};
        match id {
            LayerId::C0 => Two(&self.c0),
            LayerId::C1 => Two(&self.c1),
            LayerId::C2 => Two(&self.c2),
            LayerId::C3 => Two(&self.c3),
            LayerId::Lat1 => Two(&self.lat1),
            LayerId::Lat2 => Two(&self.lat2),
            LayerId::Lat3 => Two(&self.lat3),
            LayerId::E1 => Three(&self.e1),
            LayerId::D1 => Three(&self.d1),
            LayerId::E2 => Three(&self.e2),
            LayerId::D2 => Three(&self.d2),
            LayerId::E3 => Three(&self.e3),
            LayerId::U3 => Three(&self.u3),
            LayerId::F2 => Three(&self.f2),
            LayerId::U2 => Three(&self.u2),
            LayerId::F1 => Three(&self.f1),
            LayerId::Hd => Three(&self.hd),
            LayerId::Cls => Three(&self.cls),
        }
    }
}

/// One conv of the network ([`SlcfNet::layer`]).
#[derive(Clone, Copy, Debug)]
pub enum LayerRef<'n> {
    /// A 2D conv (`c0..c3`, `lat1..lat3`).
    Two(&'n Conv2),
    /// A 3D conv (`e1 .. cls`).
    Three(&'n Conv3),
}

/// The values of a float tensor as `Vec<f32>` (converting the dtype when needed).
pub fn tensor_vec(d: TensorData) -> Vec<f32> {
    match d.try_to_vec::<f32>() {
        Ok(v) => v,
        Err(_) => d.convert::<f32>().try_to_vec::<f32>().unwrap_or_default(),
    }
}

/// Test-only record of the convs a forward applies, in order (what [`tests`] compares with the
/// engine's stage list).
#[cfg(test)]
mod trace {
    use std::cell::RefCell;

    use burn::module::{Param, ParamId};
    use burn::tensor::Tensor;

    /// One conv applied: its weight parameter and shape, `[stride, pad, dil]`, its input's dims.
    #[derive(Clone, Debug, PartialEq)]
    pub struct Applied {
        /// The weight parameter's id.
        pub weight: ParamId,
        /// The weight's dims `[cout, cin, k..]`.
        pub weight_dims: Vec<usize>,
        /// Stride, padding, dilation.
        pub geom: [usize; 3],
        /// The input's dims `[1, cin, ..]`.
        pub input: Vec<usize>,
    }

    thread_local! {
        static LOG: RefCell<Option<Vec<Applied>>> = const { RefCell::new(None) };
    }

    /// Starts recording on this thread.
    pub fn start() {
        LOG.with(|l| *l.borrow_mut() = Some(Vec::new()));
    }

    /// Stops recording and returns what was applied since [`start`].
    pub fn take() -> Vec<Applied> {
        LOG.with(|l| l.borrow_mut().take().unwrap_or_default())
    }

    /// Records a conv applied (when recording).
    pub fn applied<const D: usize>(w: &Param<Tensor<D>>, geom: [usize; 3], input: Vec<usize>) {
        LOG.with(|l| {
            if let Some(v) = l.borrow_mut().as_mut() {
                v.push(Applied {
                    weight: w.id,
                    weight_dims: w.val().dims().to_vec(),
                    geom,
                    input,
                });
            }
        });
    }
}

#[cfg(test)]
mod tests;
