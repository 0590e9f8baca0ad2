//! Kernel benchmarks at the SLCF-S layer shapes: every int8 kernel through the scalar
//! reference, the AVX2 and the AVX-512 VNNI implementations side by side, and the f32
//! reference, reporting GMAC/s (criterion's `Throughput::Elements` = multiply-accumulates).
//!
//! `cargo bench -p slcf-core --bench kernels [-- FILTER]`, e.g. `-- i8/e1` or `-- frame`.
//!
//! Time is the benchmark thread's CPU time (`/proc/thread-self/schedstat`), not wall time:
//! the development machine is shared, and CPU time does not count the waits for a core
//! (it still sees the cache and memory contention of the other loads). Set
//! `SLCF_BENCH_WALL=1` for wall time. Sample size 10 and a short measurement time keep a
//! full run to a few minutes.

// Benchmark harness: a failing setup should stop the run loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::time::Duration;

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{BenchmarkGroup, Criterion, Throughput};
use slcf_core::config::{Config, LayerId, LAYERS, SLCF_S};
use slcf_core::kernels::conformance::{layer_input, layer_lens};
use slcf_core::kernels::requant::{quantize_multiplier, AddQuant};
use slcf_core::kernels::upsample::coarse_dims;
use slcf_core::kernels::{
    Conv2dShape, Conv3dShape, ConvF32, ConvI8, FusionInput, FusionShape, Kernels, PointwiseShape,
    OUTSIDE, REFERENCE,
};

/// The benchmark thread's CPU time.
struct ThreadCpu;

fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

struct NsFormatter;

impl ValueFormatter for NsFormatter {
    fn scale_values(&self, typical: f64, values: &mut [f64]) -> &'static str {
        let (div, unit) = if typical < 1e3 {
            (1.0, "ns")
        } else if typical < 1e6 {
            (1e3, "us")
        } else if typical < 1e9 {
            (1e6, "ms")
        } else {
            (1e9, "s")
        };
        values.iter_mut().for_each(|v| *v /= div);
        unit
    }

    fn scale_throughputs(
        &self,
        typical: f64,
        throughput: &Throughput,
        values: &mut [f64],
    ) -> &'static str {
        let per = match *throughput {
            Throughput::Elements(n) | Throughput::Bytes(n) | Throughput::BytesDecimal(n) => {
                n as f64
            }
        };
        // values are ns per iteration: elements per second = per / (ns * 1e-9).
        let _ = typical;
        values.iter_mut().for_each(|v| *v = per / (*v * 1e-9) / 1e9);
        match *throughput {
            Throughput::Elements(_) => "GMAC/s",
            _ => "GB/s",
        }
    }

    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

impl Measurement for ThreadCpu {
    type Intermediate = u64;
    type Value = u64;

    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, i: u64) -> u64 {
        thread_cpu_ns().saturating_sub(i)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &NsFormatter
    }
}

/// SplitMix64.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        slcf_core::kernels::conformance::splitmix64(&mut self.0)
    }
    fn i8s(&mut self, n: usize) -> Vec<i8> {
        (0..n).map(|_| self.next() as i8).collect()
    }
    fn f32s(&mut self, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| (self.next() >> 40) as f32 / (1u64 << 24) as f32 - 0.5)
            .collect()
    }
}

/// The implementations to compare: the reference and every x86 level this CPU has.
fn impls() -> Vec<(&'static str, &'static dyn Kernels)> {
    let mut v: Vec<(&'static str, &'static dyn Kernels)> = vec![("reference", &REFERENCE)];
    #[cfg(target_arch = "x86_64")]
    {
        use slcf_core::kernels::x86;
        if let Some(k) = x86::avx2() {
            v.push(("avx2", k));
        }
        if let Some(k) = x86::avx512_vnni() {
            v.push(("avx512vnni", k));
        }
    }
    v
}

/// Owned int8 parameters with realistic multipliers (about 2^-10).
struct I8Params {
    w: Vec<i8>,
    bias: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i32>,
}

impl I8Params {
    fn new(r: &mut Rng, cout: usize, per_out: usize) -> Self {
        let w = r.i8s(cout * per_out);
        let bias = (0..cout)
            .map(|_| (r.next() % 20001) as i32 - 10000)
            .collect();
        let (mut mult, mut shift) = (vec![], vec![]);
        for c in 0..cout {
            let (m, s) = quantize_multiplier(2f64.powf(-10.0 - (c % 5) as f64 * 0.3)).unwrap();
            mult.push(m);
            shift.push(s);
        }
        I8Params {
            w,
            bias,
            mult,
            shift,
        }
    }
    fn conv(&self, relu: bool) -> ConvI8<'_> {
        ConvI8 {
            weights: &self.w,
            bias: &self.bias,
            mult: &self.mult,
            shift: &self.shift,
            zp_in: -7,
            zp_out: 3,
            relu,
        }
    }
}

/// The data of one layer, int8 and f32.
struct Layer {
    id: LayerId,
    xi: Vec<i8>,
    xf: Vec<f32>,
    /// Second input (the hidden state) and the warp map of the fusion convs.
    hi: Vec<i8>,
    hf: Vec<f32>,
    map: Vec<u32>,
    qi: I8Params,
    wf: Vec<f32>,
    bf: Vec<f32>,
    out_i: Vec<i8>,
    out_f: Vec<f32>,
    labels: Vec<u8>,
}

impl Layer {
    fn new(cfg: &Config, id: LayerId, r: &mut Rng) -> Self {
        let spec = cfg.conv(id);
        let (in_len, out_len) = layer_lens(cfg, id).unwrap();
        let fusion = matches!(id, LayerId::F1 | LayerId::F2);
        let in_len = if fusion { in_len / 2 } else { in_len };
        let vox = layer_input(cfg, id).err().map_or(0, |d| d.len());
        // A warp-like map: contiguous runs with a shift, 3% outside.
        let map = (0..if fusion { vox } else { 0 })
            .map(|v| {
                if v % 33 == 0 {
                    OUTSIDE
                } else {
                    ((v + 517) % vox) as u32
                }
            })
            .collect();
        Layer {
            id,
            xi: r.i8s(in_len),
            xf: r.f32s(in_len),
            hi: r.i8s(if fusion { in_len } else { 0 }),
            hf: r.f32s(if fusion { in_len } else { 0 }),
            map,
            qi: I8Params::new(r, spec.cout, spec.weights_per_out()),
            wf: r.f32s(spec.weight_len()),
            bf: r.f32s(spec.cout),
            out_i: vec![0; out_len],
            out_f: vec![0.0; out_len],
            labels: vec![0; vox],
        }
    }

    /// Runs the layer once through `k`, int8 or f32.
    fn run(&mut self, cfg: &Config, k: &dyn Kernels, int8: bool) {
        let spec = cfg.conv(self.id);
        let pi = self.qi.conv(spec.relu);
        let pf = ConvF32 {
            weights: &self.wf,
            bias: &self.bf,
            relu: spec.relu,
        };
        let r = match (layer_input(cfg, self.id), self.id) {
            (Err(d), LayerId::Cls) => {
                let s = PointwiseShape::new(spec.cin, spec.cout, d.len()).unwrap();
                if int8 {
                    k.class_argmax_i8(&s, &self.xi, &pi, &mut self.labels)
                } else {
                    k.class_argmax_f32(&s, &self.xf, &pf, &mut self.labels)
                }
            }
            (Err(d), LayerId::F1 | LayerId::F2) => {
                let c = spec.cin / 2;
                let s = FusionShape::new(c, c, spec.cout, d.len()).unwrap();
                if int8 {
                    let b = FusionInput::Gather {
                        src: &self.hi,
                        map: &self.map,
                    };
                    k.fusion1x1_i8(&s, &self.xi, b, &pi, &mut self.out_i)
                } else {
                    let b = FusionInput::Gather {
                        src: &self.hf,
                        map: &self.map,
                    };
                    k.fusion1x1_f32(&s, &self.xf, b, &pf, &mut self.out_f)
                }
            }
            (Ok(d), _) => {
                let s = Conv2dShape::from_spec(&spec, d).unwrap();
                if int8 {
                    k.conv2d_i8(&s, &self.xi, &pi, &mut self.out_i)
                } else {
                    k.conv2d_f32(&s, &self.xf, &pf, &mut self.out_f)
                }
            }
            (Err(d), _) => {
                let s = Conv3dShape::from_spec(&spec, d).unwrap();
                if int8 {
                    k.conv3d_i8(&s, &self.xi, &pi, &mut self.out_i)
                } else {
                    k.conv3d_f32(&s, &self.xf, &pf, &mut self.out_f)
                }
            }
        };
        r.unwrap();
        black_box(&self.out_i);
        black_box(&self.labels);
    }
}

fn configure<M: Measurement>(g: &mut BenchmarkGroup<'_, M>) {
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2));
}

fn bench_layers<M: Measurement>(c: &mut Criterion<M>) {
    let cfg = SLCF_S;
    let mut r = Rng(7);
    for id in LAYERS {
        let mut layer = Layer::new(&cfg, id, &mut r);
        let macs = cfg.layer_macs(id);
        let mut g = c.benchmark_group(format!("i8/{}", id.name()));
        configure(&mut g);
        g.throughput(Throughput::Elements(macs));
        for (name, k) in impls() {
            g.bench_function(name, |b| b.iter(|| layer.run(&cfg, k, true)));
        }
        g.finish();
        let mut g = c.benchmark_group(format!("f32/{}", id.name()));
        configure(&mut g);
        g.throughput(Throughput::Elements(macs));
        g.bench_function("reference", |b| {
            b.iter(|| layer.run(&cfg, &REFERENCE, false))
        });
        g.finish();
    }
}

/// The two upsample-adds of a frame (`E2 += up(U3)`, `E1 += up(U2)`), int8.
fn bench_adds<M: Measurement>(c: &mut Criterion<M>) {
    let cfg = SLCF_S;
    let mut r = Rng(8);
    let q = AddQuant::from_scales(0.05, -3, 0.08, 10, 0.1, -20).unwrap();
    for level in [1usize, 0] {
        let fine = cfg.grid(level);
        let ch = cfg.ch[level] as usize;
        let mut acc = r.i8s(ch * fine.len());
        let src = r.i8s(ch * coarse_dims(fine).len());
        let mut g = c.benchmark_group(format!("i8/add{}", level + 1));
        configure(&mut g);
        g.throughput(Throughput::Elements((ch * fine.len()) as u64));
        for (name, k) in impls() {
            g.bench_function(name, |b| {
                b.iter(|| k.add_upsampled_i8(ch, fine, &mut acc, &src, &q).unwrap())
            });
        }
        g.finish();
    }
}

/// Every conv of one SLCF-S frame in sequence (the kernels' share of a frame).
fn bench_frame<M: Measurement>(c: &mut Criterion<M>) {
    let cfg = SLCF_S;
    let mut r = Rng(9);
    let mut layers: Vec<Layer> = LAYERS
        .iter()
        .map(|&id| Layer::new(&cfg, id, &mut r))
        .collect();
    let mut g = c.benchmark_group("i8/frame-convs");
    configure(&mut g);
    g.throughput(Throughput::Elements(cfg.frame_macs()));
    for (name, k) in impls() {
        g.bench_function(name, |b| {
            b.iter(|| layers.iter_mut().for_each(|l| l.run(&cfg, k, true)))
        });
    }
    g.finish();
}

fn benches() {
    if std::env::var_os("SLCF_BENCH_WALL").is_some() {
        let mut c = Criterion::<WallTime>::default().configure_from_args();
        bench_layers(&mut c);
        bench_adds(&mut c);
        bench_frame(&mut c);
        c.final_summary();
    } else {
        let mut c = Criterion::default()
            .with_measurement(ThreadCpu)
            .configure_from_args();
        bench_layers(&mut c);
        bench_adds(&mut c);
        bench_frame(&mut c);
        c.final_summary();
    }
}

fn main() {
    benches();
}
