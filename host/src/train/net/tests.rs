//! Unit tests of `net` (a file of their own so the module reads without them).
use super::*;
use slcf_core::config::Precision;
use slcf_core::graph::stages::{Op, FRAME};

/// The smallest configuration (per-channel initial state, smallest grid and image) in f32, with
/// different channel counts at every encoder stage and grid level, so that a layer out of place
/// differs in shape.
const TINY: Config = Config {
    enc: [2, 3, 4, 5],
    ch: [2, 3, 4],
    precision: Precision::F32,
    ..slcf_core::config::TINY
};

/// What the engine's stage list says each conv of a frame is, in order: the layer's weight
/// in the net, its weight shape, geometry and input dims.
fn expected(cfg: &Config, net: &SlcfNet) -> Vec<trace::Applied> {
    FRAME
        .iter()
        .filter_map(|op| {
            let (layer, spatial) = match *op {
                Op::Conv2d { conv, input } => {
                    let d = input.dims(cfg);
                    (conv.layer, vec![d.h, d.w])
                }
                Op::Conv3d { conv, level } | Op::Fusion { conv, level, .. } => {
                    let g = cfg.grid(level as usize);
                    (conv.layer, vec![g.x, g.y, g.z])
                }
                Op::ClassArgmax { conv } => {
                    let g = cfg.grid(0);
                    (conv.layer, vec![g.x, g.y, g.z])
                }
                _ => return None,
            };
            let spec = cfg.conv(layer);
            let weight = match net.layer(layer) {
                LayerRef::Two(c) => c.weight.id,
                LayerRef::Three(c) => c.weight.id,
            };
            let k = vec![spec.k; spatial.len()];
            Some(trace::Applied {
                weight,
                weight_dims: [vec![spec.cout, spec.cin], k].concat(),
                geom: [spec.stride, spec.pad, spec.dil],
                input: [vec![1, spec.cin], spatial].concat(),
            })
        })
        .collect()
}

fn zero_frame(cfg: &Config, device: &Device) -> FrameTensors {
    let img = cfg.image();
    let n = cfg.grid(0).len();
    let idx = || Tensor::<1, Int>::zeros([n], device);
    FrameTensors {
        image: Tensor::zeros([1, 3, img.h, img.w], device),
        lat_index: [idx(), idx(), idx()],
        gdp_weight: Tensor::zeros([1, n], device),
        warp1: None,
        warp2: None,
        gdp_maps: std::sync::Arc::new(GatherMaps {
            idx: vec![vec![0; n]; 3],
            weight: vec![0.0; n],
        }),
        warp_maps: None,
    }
}

/// The net's forward applies the layers of the engine's stage list, in its order, with its
/// shapes (cin, cout, kernel, stride, padding, dilation) and input dims, with either op set.
#[test]
fn forward_applies_the_engine_stage_list() {
    TINY.validate().unwrap();
    let d = Device::flex();
    let f = zero_frame(&TINY, &d);
    for ops in [OpSet::Burn, OpSet::Fast] {
        let net = SlcfNet::new(&TINY, &d).with_ops(ops);
        let want = expected(&TINY, &net);
        assert_eq!(want.len(), LAYERS.len());
        trace::start();
        let out = net.forward(&TINY, &f, None);
        let got = trace::take();
        assert_eq!(got, want, "{ops:?}");
        let g = TINY.grid(0);
        assert_eq!(out.logits.dims(), [1, 3, g.x, g.y, g.z]);
    }
}

/// The check fails when the net and the list disagree: here `e1` applied with `e3`'s
/// dilation and padding (same output size, so the forward still runs).
#[test]
fn a_layer_with_another_geometry_is_caught() {
    let d = Device::flex();
    let f = zero_frame(&TINY, &d);
    let mut net = SlcfNet::new(&TINY, &d).with_ops(OpSet::Burn);
    let want = expected(&TINY, &net);
    let e3 = TINY.conv(LayerId::E3);
    net.e1.geom = [1, e3.pad, e3.dil];
    trace::start();
    let _ = net.forward(&TINY, &f, None);
    let got = trace::take();
    assert_eq!(got.len(), want.len());
    assert_ne!(got, want);
}
