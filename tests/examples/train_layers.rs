//! Per-layer speed of the fast training convs against burn's own, on SLCF-S's layer shapes
//! (random values): milliseconds and GFLOP/s of the forward, the input gradient and the
//! weight gradient of every layer, and burn's forward + backward of the same conv, median of
//! `--reps` runs (default 5). The sums are one frame's convs; a training step runs two.
//!
//! `cargo run --release -p slcf-tests --features train --example train_layers [-- --reps N]`

use std::time::Instant;

use slcf_core::config::{LAYERS, SLCF_S};
use slcf_host::train::fast::conv::{self, layer_geom};
use slcf_host::train::fast::conv_op::{forward_kernel, input_grad_kernel, weight_grad_kernel};
use slcf_host::train::net::{Conv3, SlcfNet};
use slcf_host::train::Device;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

fn main() {
    let reps = std::env::args()
        .skip_while(|a| a != "--reps")
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let cfg = SLCF_S;
    let ad = Device::flex().autodiff();
    let burn_net = SlcfNet::new(&cfg, &ad).with_ops(slcf_host::train::fast::OpSet::Burn);
    println!(
        "{:<5} {:>8} | {:>8} {:>8} {:>8} {:>8} {:>7} | {:>9} {:>7} | {:>6}",
        "layer",
        "MMAC",
        "fwd ms",
        "dx ms",
        "dw ms",
        "sum ms",
        "GFLOP/s",
        "burn ms",
        "GFLOP/s",
        "ratio"
    );
    let (mut tf, mut tb, mut flop) = (0.0, 0.0, 0.0);
    for id in LAYERS {
        let Ok(g) = layer_geom(&cfg, id) else {
            println!("{}: no geometry", id.name());
            continue;
        };
        let x: Vec<f32> = (0..g.cin * g.in_len())
            .map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5)
            .collect();
        let w: Vec<f32> = (0..g.weight_len())
            .map(|i| ((i * 104729) % 89) as f32 / 890.0 - 0.05)
            .collect();
        let b = vec![0.01f32; g.cout];
        let dy: Vec<f32> = (0..g.cout * g.out_len())
            .map(|i| ((i * 31) % 53) as f32 / 53.0 - 0.5)
            .collect();
        let mut y = vec![0f32; g.cout * g.out_len()];
        let mut dx = vec![0f32; x.len()];
        let mut dw = vec![0f32; w.len()];
        let mut db = vec![0f32; g.cout];
        let f = time(reps, || forward_kernel(&g, &x, &w, &b, true, &mut y));
        let d = time(reps, || input_grad_kernel(&g, &dy, &w, &mut dx));
        let wg = time(reps, || weight_grad_kernel(&g, &x, &dy, &mut dw, &mut db));
        let sum = f + d + wg;
        let gf = 3.0 * 2.0 * g.macs() as f64 / 1e9;
        let burn = burn_ms(&burn_net, id, &g, &x, reps);
        tf += sum;
        tb += burn;
        flop += gf;
        println!(
            "{:<5} {:>8.1} | {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>7.1} | {:>9.2} {:>7.1} | {:>6.2}",
            id.name(),
            g.macs() as f64 / 1e6,
            f,
            d,
            wg,
            sum,
            gf / (sum / 1e3),
            burn,
            gf / (burn / 1e3),
            burn / sum
        );
    }
    println!(
        "frame: fast {tf:.1} ms ({:.1} GFLOP/s), burn {tb:.1} ms ({:.1} GFLOP/s), burn/fast {:.2}x",
        flop / (tf / 1e3),
        flop / (tb / 1e3),
        tb / tf
    );
}

/// Burn's conv of layer `id` forward + backward (input and weight gradients) on `x`.
fn burn_ms(
    net: &SlcfNet,
    id: slcf_core::config::LayerId,
    g: &conv::ConvGeom,
    x: &[f32],
    reps: usize,
) -> f64 {
    use burn::tensor::{Tensor, TensorData};
    let dev = Device::flex().autodiff();
    let run = || {
        if SLCF_S.conv(id).dims == 2 {
            let conv = layer2(net, id);
            let xt = Tensor::<4>::from_data(
                TensorData::new(x.to_vec(), [1, g.cin, g.inp[1], g.inp[2]]),
                &dev,
            )
            .require_grad();
            let y = conv.forward(xt);
            let _ = y.sum().backward();
        } else {
            let conv: &Conv3 = layer3(net, id);
            let xt = Tensor::<5>::from_data(
                TensorData::new(x.to_vec(), [1, g.cin, g.inp[0], g.inp[1], g.inp[2]]),
                &dev,
            )
            .require_grad();
            let y = conv.forward(xt);
            let _ = y.sum().backward();
        }
    };
    time(reps.min(3), run)
}

fn layer2(net: &SlcfNet, id: slcf_core::config::LayerId) -> &slcf_host::train::net::Conv2 {
    use slcf_core::config::LayerId as L;
    match id {
        L::C0 => &net.c0,
        L::C1 => &net.c1,
        L::C2 => &net.c2,
        L::C3 => &net.c3,
        L::Lat1 => &net.lat1,
        L::Lat2 => &net.lat2,
        _ => &net.lat3,
    }
}

fn layer3(net: &SlcfNet, id: slcf_core::config::LayerId) -> &Conv3 {
    use slcf_core::config::LayerId as L;
    match id {
        L::E1 => &net.e1,
        L::D1 => &net.d1,
        L::E2 => &net.e2,
        L::D2 => &net.d2,
        L::E3 => &net.e3,
        L::U3 => &net.u3,
        L::F2 => &net.f2,
        L::U2 => &net.u2,
        L::F1 => &net.f1,
        L::Hd => &net.hd,
        _ => &net.cls,
    }
}
