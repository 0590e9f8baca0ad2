//! The per-frame stage list, described once as data: [`FRAME`].
//!
//! Every engine precision runs this one list (`graph/runner.rs`), in order, each op naming its
//! layer or stage, the arena buffers it reads and writes ([`BufId`], or a slot of a hidden-state
//! double buffer), where its input dimensions come from, and the activations ([`ActId`]) it
//! reads and writes (their quantizations in int8, what the [`Probe`](super::Probe) receives).
//! The memory plan's schedule ([`Step`]) and buffer lifetimes are checked against it in the
//! tests below, and the training net (`host/src/train/net.rs`) in its own tests; the network
//! itself is `docs/conventions.md` "Network" and `crate::config`.

use crate::config::{Config, Dims2, LayerId};
use crate::model::ActId;
use crate::plan::{BufId, Step};

use super::engine::{LayerOrStage, Stage};

/// A buffer an op reads or writes: one of the plan, or a slot of a hidden-state double buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Buf {
    /// A buffer of the plan.
    At(BufId),
    /// The previous frame's hidden state of a level (0: h1, 1: h2).
    Prev(u8),
    /// The hidden state of a level this frame writes (0: h1, 1: h2).
    New(u8),
}

impl Buf {
    /// The buffer of the plan, given whether the `b` slots hold the previous states.
    pub const fn id(self, prev_is_b: bool) -> BufId {
        match (self, prev_is_b) {
            (Buf::At(b), _) => b,
            (Buf::Prev(0), false) | (Buf::New(0), true) => BufId::H1a,
            (Buf::Prev(0), true) | (Buf::New(0), false) => BufId::H1b,
            (Buf::Prev(_), false) | (Buf::New(_), true) => BufId::H2a,
            (Buf::Prev(_), true) | (Buf::New(_), false) => BufId::H2b,
        }
    }
}

/// The input of a 2D conv: the network image or the output of encoder conv `i`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Map {
    /// The network input image ([`Config::image`]).
    Image,
    /// The output of encoder conv `i` ([`Config::enc_dims`]).
    Enc(u8),
}

impl Map {
    /// The map's dimensions under `cfg`.
    pub const fn dims(self, cfg: &Config) -> Dims2 {
        match self {
            Map::Image => cfg.image(),
            Map::Enc(i) => cfg.enc_dims(i as usize),
        }
    }
}

/// One conv layer of the list: its weights, its input and output buffers and activations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv<B = Buf> {
    /// The layer (weights, shape: [`Config::conv`]).
    pub layer: LayerId,
    /// Input buffer.
    pub src: B,
    /// Output buffer.
    pub dst: B,
    /// Input activation.
    pub act_in: ActId,
    /// Output activation.
    pub act_out: ActId,
}

impl Conv {
    /// The conv with its buffers resolved ([`Buf::id`]).
    pub const fn at(&self, prev_is_b: bool) -> Conv<BufId> {
        Conv {
            layer: self.layer,
            src: self.src.id(prev_is_b),
            dst: self.dst.id(prev_is_b),
            act_in: self.act_in,
            act_out: self.act_out,
        }
    }
}

/// `acc += up2(src)` in place at grid `level` (the result has `out`'s quantization).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UpAdd {
    /// Which add ([`LayerOrStage::Add2`] or [`LayerOrStage::Add1`]).
    pub stage: LayerOrStage,
    /// Grid level of `acc`.
    pub level: u8,
    /// The accumulator (fine grid) and its activation before the add.
    pub acc: (BufId, ActId),
    /// The coarse operand and its activation.
    pub src: (BufId, ActId),
    /// Activation of the result.
    pub out: ActId,
}

/// One op of a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// The caller's image into the network's planes.
    Prep {
        /// Output planes.
        dst: BufId,
        /// Output activation.
        act: ActId,
    },
    /// Depth completion of the caller's sparse depth.
    DepthPrior {
        /// The dense prior.
        dst: BufId,
        /// The completion's scratch.
        scratch: BufId,
    },
    /// A 2D conv (encoder or lateral). A lateral's output ([`ActId::Lat`]) is reported at
    /// [`Op::Gdp`], which reads the three.
    Conv2d {
        /// The layer and its buffers.
        conv: Conv,
        /// Where the input dimensions come from.
        input: Map,
    },
    /// Gaussian depth projection of the laterals into the L1 volume (through the engine's
    /// voxel tables `VoxPix`, `VoxDepth`).
    Gdp {
        /// lat1, lat2, lat3.
        lat: [BufId; 3],
        /// The dense depth prior.
        depth: BufId,
        /// Output volume.
        dst: BufId,
        /// Activation of the laterals.
        act_lat: ActId,
        /// Output activation.
        act: ActId,
    },
    /// A 3D conv on an input at grid `level`.
    Conv3d {
        /// The layer and its buffers.
        conv: Conv,
        /// Grid level of the input (0 = L1).
        level: u8,
    },
    /// An upsample-add in place.
    Add(UpAdd),
    /// The fusion 1x1x1 on `cat(src, warp(prev))`: the new hidden state of `level`, with the
    /// warp map of this frame's motion (into `wmap`), or the learned initial state.
    Fusion {
        /// The layer, fused input (`src`), new state (`dst`), both of the state's activation.
        conv: Conv,
        /// Hidden-state level (0: h1, 1: h2).
        level: u8,
        /// The previous state.
        prev: Buf,
        /// The warp map.
        wmap: BufId,
    },
    /// The class conv with the fused argmax into the labels (logits never stored).
    ClassArgmax {
        /// The layer, head input (`src`) and labels (`dst`).
        conv: Conv,
    },
}

impl Op {
    /// The stage reported to [`Probe::stage_done`](super::Probe::stage_done) when the op ends.
    pub const fn stage(&self) -> Stage {
        match self {
            Op::Prep { .. } => Stage::Prep,
            Op::DepthPrior { .. } => Stage::DepthPrior,
            Op::Gdp { .. } => Stage::Gdp,
            Op::Add(UpAdd {
                stage: LayerOrStage::Add1,
                ..
            }) => Stage::Add1,
            Op::Add(_) => Stage::Add2,
            Op::Conv2d { conv, .. }
            | Op::Conv3d { conv, .. }
            | Op::Fusion { conv, .. }
            | Op::ClassArgmax { conv } => Stage::Layer(conv.layer),
        }
    }

    /// The conv layer of the op, if it has one.
    pub const fn layer(&self) -> Option<LayerId> {
        match self {
            Op::Conv2d { conv, .. }
            | Op::Conv3d { conv, .. }
            | Op::Fusion { conv, .. }
            | Op::ClassArgmax { conv } => Some(conv.layer),
            _ => None,
        }
    }

    /// The last step of the plan's schedule the op covers (a fusion also covers the warp map's
    /// step before it).
    pub const fn step(&self) -> Step {
        match self.stage() {
            Stage::Prep => Step::Prep,
            Stage::DepthPrior => Step::Depth,
            Stage::Gdp => Step::Gdp,
            Stage::Add2 => Step::Add2,
            Stage::Add1 => Step::Add1,
            Stage::WarpMap(0) => Step::Warp1,
            Stage::WarpMap(_) => Step::Warp2,
            Stage::Layer(l) => layer_step(l),
        }
    }
}

/// The schedule step of a conv layer.
pub const fn layer_step(l: LayerId) -> Step {
    match l {
        LayerId::C0 => Step::C0,
        LayerId::C1 => Step::C1,
        LayerId::C2 => Step::C2,
        LayerId::C3 => Step::C3,
        LayerId::Lat1 => Step::Lat1,
        LayerId::Lat2 => Step::Lat2,
        LayerId::Lat3 => Step::Lat3,
        LayerId::E1 => Step::E1,
        LayerId::D1 => Step::D1,
        LayerId::E2 => Step::E2,
        LayerId::D2 => Step::D2,
        LayerId::E3 => Step::E3,
        LayerId::U3 => Step::U3,
        LayerId::F2 => Step::F2,
        LayerId::U2 => Step::U2,
        LayerId::F1 => Step::F1,
        LayerId::Hd => Step::Hd,
        LayerId::Cls => Step::Cls,
    }
}

const fn conv(layer: LayerId, src: Buf, dst: Buf, act_in: ActId, act_out: ActId) -> Conv {
    Conv {
        layer,
        src,
        dst,
        act_in,
        act_out,
    }
}

const fn c2(layer: LayerId, src: BufId, dst: BufId, input: Map, a: ActId, b: ActId) -> Op {
    Op::Conv2d {
        conv: conv(layer, Buf::At(src), Buf::At(dst), a, b),
        input,
    }
}

const fn c3(layer: LayerId, src: Buf, dst: BufId, level: u8, a: ActId, b: ActId) -> Op {
    Op::Conv3d {
        conv: conv(layer, src, Buf::At(dst), a, b),
        level,
    }
}

const fn fusion(layer: LayerId, level: u8, src: BufId, wmap: BufId, act: ActId) -> Op {
    Op::Fusion {
        conv: conv(layer, Buf::At(src), Buf::New(level), act, act),
        level,
        prev: Buf::Prev(level),
        wmap,
    }
}

const fn add(
    stage: LayerOrStage,
    level: u8,
    acc: (BufId, ActId),
    src: (BufId, ActId),
    out: ActId,
) -> Op {
    Op::Add(UpAdd {
        stage,
        level,
        acc,
        src,
        out,
    })
}

/// Number of ops of a frame.
pub const FRAME_LEN: usize = 23;

/// The ops of one frame, in execution order (the schedule of [`Step`]).
pub const FRAME: [Op; FRAME_LEN] = {
    use ActId as A;
    use BufId as B;
    use LayerId as L;
    [
        Op::Prep {
            dst: B::Img,
            act: A::Img,
        },
        Op::DepthPrior {
            dst: B::Depth,
            scratch: B::DepthTmp,
        },
        c2(L::C0, B::Img, B::C0, Map::Image, A::Img, A::C0),
        c2(L::C1, B::C0, B::C1, Map::Enc(0), A::C0, A::C1),
        c2(L::C2, B::C1, B::C2, Map::Enc(1), A::C1, A::C2),
        c2(L::C3, B::C2, B::C3, Map::Enc(2), A::C2, A::C3),
        c2(L::Lat1, B::C1, B::Lat1, Map::Enc(1), A::C1, A::Lat),
        c2(L::Lat2, B::C2, B::Lat2, Map::Enc(2), A::C2, A::Lat),
        c2(L::Lat3, B::C3, B::Lat3, Map::Enc(3), A::C3, A::Lat),
        Op::Gdp {
            lat: [B::Lat1, B::Lat2, B::Lat3],
            depth: B::Depth,
            dst: B::G,
            act_lat: A::Lat,
            act: A::Gdp,
        },
        c3(L::E1, Buf::At(B::G), B::E1, 0, A::Gdp, A::E1),
        c3(L::D1, Buf::At(B::E1), B::D1, 0, A::E1, A::D1),
        c3(L::E2, Buf::At(B::D1), B::E2, 1, A::D1, A::E2),
        c3(L::D2, Buf::At(B::E2), B::D2, 1, A::E2, A::D2),
        c3(L::E3, Buf::At(B::D2), B::E3, 2, A::D2, A::E3),
        c3(L::U3, Buf::At(B::E3), B::U3, 2, A::E3, A::U3),
        add(LayerOrStage::Add2, 1, (B::E2, A::E2), (B::U3, A::U3), A::H2),
        fusion(L::F2, 1, B::E2, B::W2, A::H2),
        c3(L::U2, Buf::New(1), B::U2, 1, A::H2, A::U2),
        add(LayerOrStage::Add1, 0, (B::E1, A::E1), (B::U2, A::U2), A::H1),
        fusion(L::F1, 0, B::E1, B::W1, A::H1),
        c3(L::Hd, Buf::New(0), B::Hd, 0, A::H1, A::Hd),
        Op::ClassArgmax {
            conv: conv(L::Cls, Buf::At(B::Hd), Buf::At(B::Labels), A::Hd, A::Logits),
        },
    ]
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{LAYERS, SLCF_S};
    use crate::graph::ENCODER;

    /// The convs of the list are the layers of the configuration, in its order.
    #[test]
    fn convs_are_the_layers_in_order() {
        let convs: Vec<LayerId> = FRAME.iter().filter_map(Op::layer).collect();
        assert_eq!(convs, LAYERS);
    }

    /// The ops follow the plan's schedule, and every buffer an op touches is live at its step.
    #[test]
    fn ops_follow_the_schedule_and_the_lifetimes() {
        let live = |b: BufId, s: Step| {
            let (first, last) = b.lifetime();
            first <= s && s <= last
        };
        let mut prev: Option<Step> = None;
        for op in &FRAME {
            let s = op.step();
            assert!(prev.is_none_or(|p| p < s), "{op:?} out of order");
            prev = Some(s);
            let bufs: Vec<BufId> = match *op {
                Op::Prep { dst, .. } => vec![dst],
                Op::DepthPrior { dst, scratch } => vec![dst, scratch],
                Op::Conv2d { conv, .. } | Op::Conv3d { conv, .. } | Op::ClassArgmax { conv } => {
                    let c = conv.at(false);
                    vec![c.src, c.dst]
                }
                Op::Gdp {
                    lat, depth, dst, ..
                } => vec![lat[0], lat[1], lat[2], depth, dst],
                Op::Add(a) => vec![a.acc.0, a.src.0],
                Op::Fusion {
                    conv, prev, wmap, ..
                } => {
                    let c = conv.at(true);
                    vec![c.src, c.dst, prev.id(true), wmap]
                }
            };
            for b in bufs {
                assert!(live(b, s), "{b:?} not live at {s:?}");
            }
        }
        assert_eq!(prev, Some(Step::LAST));
    }

    /// The FoV row saving's chain: the [`ENCODER`] convs are
    /// consecutive 3D convs of the list, the first reading the GDP's output, each next one
    /// reading the previous one's output.
    #[test]
    fn encoder_convs_chain() {
        let convs: Vec<Conv<BufId>> = FRAME
            .iter()
            .filter_map(|op| match *op {
                Op::Conv3d { conv, .. } => Some(conv.at(false)),
                _ => None,
            })
            .collect();
        let enc = &convs[..ENCODER.len()];
        let layers: Vec<LayerId> = enc.iter().map(|c| c.layer).collect();
        assert_eq!(layers, ENCODER);
        let gdp = FRAME.iter().find_map(|op| match *op {
            Op::Gdp { dst, .. } => Some(dst),
            _ => None,
        });
        assert_eq!(Some(enc[0].src), gdp);
        for w in enc.windows(2) {
            assert_eq!(w[1].src, w[0].dst, "{:?}", w[1].layer);
        }
    }

    /// The conv shapes chain: each conv's input channels are its source's channels.
    #[test]
    fn conv_channels_chain_through_the_buffers() {
        let cfg = SLCF_S;
        let mut channels: Vec<(BufId, usize)> = vec![(BufId::Img, 3)];
        let of = |ch: &Vec<(BufId, usize)>, b: BufId| {
            ch.iter().rev().find(|(x, _)| *x == b).map(|&(_, c)| c)
        };
        for op in &FRAME {
            match *op {
                Op::Conv2d { conv, .. } | Op::Conv3d { conv, .. } | Op::ClassArgmax { conv } => {
                    let c = conv.at(false);
                    let spec = cfg.conv(c.layer);
                    assert_eq!(of(&channels, c.src), Some(spec.cin), "{:?}", c.layer);
                    channels.push((c.dst, spec.cout));
                }
                Op::Gdp { dst, .. } => channels.push((dst, cfg.lat as usize)),
                Op::Fusion { conv, level, .. } => {
                    let c = conv.at(false);
                    let spec = cfg.conv(c.layer);
                    let state = cfg.ch[level as usize] as usize;
                    assert_eq!(of(&channels, c.src), Some(spec.cin - state));
                    assert_eq!(spec.cout, state);
                    channels.push((c.dst, spec.cout));
                }
                Op::Add(a) => assert_eq!(of(&channels, a.acc.0), of(&channels, a.src.0)),
                Op::Prep { .. } | Op::DepthPrior { .. } => {}
            }
        }
    }
}
