//! Whole-frame benchmark of the engine on a real KITTI frame: SLCF-S int8, one
//! thread, the optimized kernels (`kernels::select()`), the host's two-thread split
//! (`slcf_host::threads`) and the scalar reference side by side in one run, so their ratio is measured under the same machine load; plus the f32 engine.
//!
//! `cargo bench -p slcf-tests --bench frame`. Needs ../shared/kitti-mini (or
//! `SLCF_KITTI_ROOT`): the model is the shipped `models/slcf-s.int8.slcf` when present, else the
//! shipped f32 model quantized on sequence 09 frames 0-1. Frames 0 and 1 of sequence 09 are
//! stepped alternately with the state carried (a steady-state frame: warp included). Time is
//! wall time per frame; quote criterion's median.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::time::Duration;

use criterion::{Criterion, Throughput};
use slcf_core::graph::Engine;
use slcf_core::kernels::{self, Kernels, REFERENCE};
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_host::frames::{FrameData, SequenceInputs};
use slcf_host::kitti::Dataset;
use slcf_host::model_io::AlignedModelBytes;
use slcf_host::quantize::{calibrate, quantize_model, Estimator};

fn models_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models")
}

/// The int8 model: shipped, or quantized from the shipped f32 one.
fn int8_model(data: &Dataset) -> (AlignedModelBytes, &'static str) {
    let shipped = models_dir().join("slcf-s.int8.slcf");
    if let Ok(b) = std::fs::read(&shipped) {
        return (AlignedModelBytes::from_slice(&b), "models/slcf-s.int8.slcf");
    }
    let f = AlignedModelBytes::from_slice(
        &std::fs::read(models_dir().join("slcf-s.f32.slcf")).unwrap(),
    );
    let m = ModelFile::parse(f.as_bytes()).unwrap();
    let col = calibrate(&m, data, &["09".to_string()], Some(2), |_, _| {}).unwrap();
    let q = quantize_model(&m, &col, Estimator::Percentile(99.99)).unwrap();
    (
        AlignedModelBytes::from_slice(&q),
        "slcf-s.f32.slcf quantized on 09/0-1",
    )
}

fn bench_engine(
    c: &mut Criterion,
    group: &str,
    model: &ModelFile<'_>,
    seq: &SequenceInputs,
    frames: &[FrameData],
    impls: &[(&str, &'static dyn Kernels)],
) {
    let cfg = *model.config();
    let mut g = c.benchmark_group(group);
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(8));
    g.throughput(Throughput::Elements(cfg.frame_macs()));
    for &(name, k) in impls {
        let mut arena = vec![0u8; arena_len(&cfg)];
        let mut e = Engine::new(model, &mut arena, &seq.camera).unwrap();
        e.set_kernels(k);
        e.step(&frames[0].inputs(true)).unwrap();
        let mut i = 1usize;
        g.bench_function(name, |b| {
            b.iter(|| {
                let fd = &frames[i % frames.len()];
                i += 1;
                std::hint::black_box(e.step(&fd.inputs(false)).unwrap().len())
            })
        });
    }
    g.finish();
}

fn main() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let (q, what) = int8_model(&data);
    let qm = ModelFile::parse(q.as_bytes()).unwrap();
    let frames: Vec<FrameData> = [0u32, 1]
        .iter()
        .map(|&f| seq.load(qm.config(), f).unwrap())
        .collect();
    eprintln!(
        "int8 model: {what}; optimized kernels: {}",
        kernels::select().name()
    );
    let mut c = Criterion::default().configure_from_args();
    bench_engine(
        &mut c,
        "frame/slcf-s-int8",
        &qm,
        &seq,
        &frames,
        &[
            (kernels::select().name(), kernels::select()),
            ("two-threads", &slcf_host::threads::TWO_THREADS),
            ("reference", &REFERENCE),
        ],
    );
    let f = AlignedModelBytes::from_slice(
        &std::fs::read(models_dir().join("slcf-s.f32.slcf")).unwrap(),
    );
    let fm = ModelFile::parse(f.as_bytes()).unwrap();
    bench_engine(
        &mut c,
        "frame/slcf-s-f32",
        &fm,
        &seq,
        &frames,
        &[
            (kernels::select().name(), kernels::select()),
            ("two-threads", &slcf_host::threads::TWO_THREADS),
        ],
    );
    c.final_summary();
}
