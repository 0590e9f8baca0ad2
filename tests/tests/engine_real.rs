//! The SLCF-S engine on real KITTI frames: f32 and int8 run two consecutive frames with the
//! hidden state carried, and the warp moves the hidden state as the poses say.

use slcf_core::config::{Config, LayerId, Precision, SLCF_S, SLCF_T};
use slcf_core::graph::Engine;
use slcf_core::grid::Grid;
use slcf_core::model::{ModelFile, TensorId};
use slcf_core::plan::arena_len;
use slcf_core::pose::cur_to_prev;
use slcf_core::warp;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::{AlignedModelBytes, ModelWriter, TensorData};
use slcf_host::quantize::{calibrate, quantize_model, Estimator};
use slcf_host::synth::random_f32_model;

fn parse(bytes: &AlignedModelBytes) -> ModelFile<'_> {
    ModelFile::parse(bytes.as_bytes()).expect("valid model")
}

#[test]
fn f32_and_int8_run_two_real_frames_with_state_carried() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let f32_bytes = AlignedModelBytes::from_slice(&random_f32_model(&SLCF_S, 7).unwrap());
    let model = parse(&f32_bytes);
    let cfg = *model.config();
    let frames: Vec<_> = [0u32, 1]
        .iter()
        .map(|&f| seq.load(&cfg, f).unwrap())
        .collect();

    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut eng = Engine::new(&model, &mut arena, &seq.camera).unwrap();
    let l0 = eng.step(&frames[0].inputs(true)).unwrap().to_vec();
    let h1_first = eng.hidden_bytes(0).to_vec();
    let l1 = eng.step(&frames[1].inputs(false)).unwrap().to_vec();
    assert_eq!(l0.len(), cfg.grid(0).len());
    assert!(l0.iter().all(|&c| c < 20) && l1.iter().all(|&c| c < 20));
    // The second frame's state depends on the first: rerunning frame 1 from a reset differs.
    let h1_carried = eng.hidden_bytes(0).to_vec();
    eng.reset();
    eng.step(&frames[1].inputs(true)).unwrap();
    assert_ne!(
        eng.hidden_bytes(0),
        &h1_carried[..],
        "hidden state was not carried"
    );
    assert_ne!(h1_first, h1_carried);

    // int8: calibrate on the same sequence, quantize, run the two frames.
    let col = calibrate(&model, &data, &["09".to_string()], Some(3), |_, _| {}).unwrap();
    let q_bytes = AlignedModelBytes::from_slice(
        &quantize_model(&model, &col, Estimator::Percentile(99.99)).unwrap(),
    );
    let qm = parse(&q_bytes);
    assert_eq!(qm.precision(), Precision::Int8);
    let mut arena8 = vec![0u8; arena_len(qm.config())];
    assert!(
        arena8.len() < arena.len() / 3,
        "int8 arena should be ~4x smaller"
    );
    let mut e8 = Engine::new(&qm, &mut arena8, &seq.camera).unwrap();
    let q0 = e8.step(&frames[0].inputs(true)).unwrap().to_vec();
    let q1 = e8.step(&frames[1].inputs(false)).unwrap().to_vec();
    let agree = |a: &[u8], b: &[u8]| {
        a.iter().zip(b).filter(|(x, y)| x == y).count() as f64 / a.len() as f64
    };
    let (a0, a1) = (agree(&q0, &l0), agree(&q1, &l1));
    println!("random-weight SLCF-S, int8 vs f32 label agreement: frame 0 {a0:.4}, frame 1 {a1:.4}");
    // Random weights make logits nearly tied in places; still most labels must agree.
    assert!(a0 > 0.8 && a1 > 0.8, "{a0} {a1}");
}

/// A model whose `f1` passes the warped previous h1 through unchanged (identity on the hidden
/// half of the concat, zero on the fused half, zero bias): after frame 1, `h1 = warp(h1_prev)`.
fn passthrough_model(cfg: &Config) -> Vec<u8> {
    let base = AlignedModelBytes::from_slice(&random_f32_model(cfg, 3).unwrap());
    let m = ModelFile::parse(base.as_bytes()).unwrap();
    let cfg = *m.config();
    let c = cfg.ch[0] as usize;
    let mut f1w = vec![0f32; c * 2 * c];
    for o in 0..c {
        f1w[o * 2 * c + c + o] = 1.0;
    }
    let f1b = vec![0f32; c];
    let mut w = ModelWriter::new(cfg, None);
    for l in slcf_core::config::LAYERS {
        if l == LayerId::F1 {
            w.add(TensorId::Weight(l), TensorData::F32(&f1w));
            w.add(TensorId::Bias(l), TensorData::F32(&f1b));
        } else {
            w.add(TensorId::Weight(l), TensorData::F32(m.weights_f32(l)));
            w.add(TensorId::Bias(l), TensorData::F32(m.bias_f32(l)));
        }
    }
    w.add(TensorId::H1Init, TensorData::F32(m.init_f32(0)));
    w.add(TensorId::H2Init, TensorData::F32(m.init_f32(1)));
    w.finish().unwrap()
}

#[test]
fn warp_moves_hidden_state_with_the_poses() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let data = Dataset::open(&root).unwrap();
    // Sequence 02 moves 1.5 m between frames 0 and 1 (REFERENCE.md): several L1 voxels.
    let seq = SequenceInputs::open(&data, "02").unwrap();
    let cfg = Config {
        precision: Precision::F32,
        ..SLCF_T
    };
    let bytes = AlignedModelBytes::from_slice(&passthrough_model(&cfg));
    let model = parse(&bytes);
    let f0 = seq.load(&cfg, 0).unwrap();
    let f1 = seq.load(&cfg, 1).unwrap();
    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut eng = Engine::new(&model, &mut arena, &seq.camera).unwrap();
    eng.step(&f0.inputs(true)).unwrap();
    let h_prev: Vec<f32> = bytemuck::cast_slice(eng.hidden_bytes(0)).to_vec();
    eng.step(&f1.inputs(false)).unwrap();
    let h_new: Vec<f32> = bytemuck::cast_slice(eng.hidden_bytes(0)).to_vec();

    // Independent warp map from the poses.
    let grid = Grid::new(cfg.grid_scale(0)).unwrap();
    let n = grid.len();
    let mut map = vec![0u32; n];
    let inside = warp::warp_map(&grid, &cur_to_prev(&f0.pose, &f1.pose), &mut map).unwrap();
    assert!(inside > n / 2);
    let c = cfg.ch[0] as usize;
    let mut moved = 0usize;
    for v in 0..n {
        for ch in 0..c {
            let expect = match map[v] {
                warp::OUTSIDE => 0.0,
                src => h_prev[ch * n + src as usize].max(0.0),
            };
            assert_eq!(h_new[ch * n + v], expect, "voxel {v} channel {ch}");
        }
        if map[v] != warp::OUTSIDE && map[v] as usize != v {
            moved += 1;
        }
    }
    // The motion is real: most voxels take their state from another voxel.
    assert!(moved > n / 2, "only {moved} of {n} voxels moved");

    // A static world point keeps its features: LiDAR points of frame 0 (static scene), seen
    // from frame 1, land on a voxel whose state came from within one voxel of the point's
    // frame-0 voxel (nearest-voxel rounding).
    let scan = seq.sequence().scan(0).unwrap();
    let to_cur = slcf_core::pose::prev_to_cur(&f0.pose, &f1.pose);
    let (mut checked, mut near) = (0usize, 0usize);
    for p in scan.points.iter().step_by(37) {
        let p0 = [p[0], p[1], p[2]];
        let (Some(i0), Some(i1)) = (
            grid.index_of(p0),
            grid.index_of(to_cur.transform_point_f32(p0)),
        ) else {
            continue;
        };
        let v1 = grid.flat(i1[0], i1[1], i1[2]).unwrap();
        let Some(src) = grid.coords(map[v1] as usize) else {
            continue;
        };
        checked += 1;
        if (0..3).all(|k| src[k].abs_diff(i0[k]) <= 1) {
            near += 1;
        }
    }
    let frac = near as f64 / checked as f64;
    println!("static points: {near}/{checked} keep their state within one voxel ({frac:.4})");
    assert!(checked > 1000 && frac > 0.99, "{near}/{checked}");
}

/// Issue 7: the optimized int8 kernels (`kernels::select()`, AVX-512 VNNI / AVX2 / NEON) and the
/// scalar reference give the same bits for whole real frames: labels and both hidden states,
/// two consecutive frames with the state carried (random weights quantized on the sequence).
#[test]
fn optimized_kernels_equal_reference_on_real_frames() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let f32_bytes = AlignedModelBytes::from_slice(&random_f32_model(&SLCF_S, 11).unwrap());
    let model = parse(&f32_bytes);
    let col = calibrate(&model, &data, &["09".to_string()], Some(2), |_, _| {}).unwrap();
    let q_bytes = AlignedModelBytes::from_slice(
        &quantize_model(&model, &col, Estimator::Percentile(99.99)).unwrap(),
    );
    let qm = parse(&q_bytes);
    let cfg = *qm.config();
    let frames: Vec<_> = [0u32, 1]
        .iter()
        .map(|&f| seq.load(&cfg, f).unwrap())
        .collect();
    let run = |k: &'static dyn slcf_core::kernels::Kernels| {
        let mut arena = vec![0u8; arena_len(&cfg)];
        let mut e = Engine::new(&qm, &mut arena, &seq.camera).unwrap();
        e.set_kernels(k);
        let mut out = Vec::new();
        for (i, fd) in frames.iter().enumerate() {
            let labels = e.step(&fd.inputs(i == 0)).unwrap().to_vec();
            out.push((
                labels,
                e.hidden_bytes(0).to_vec(),
                e.hidden_bytes(1).to_vec(),
            ));
        }
        out
    };
    let fast_k = slcf_core::kernels::select();
    let fast = run(fast_k);
    let slow = run(&slcf_core::kernels::REFERENCE);
    // The host's two-thread split must give the same bits as well.
    let two = run(&slcf_host::threads::TWO_THREADS);
    for (f, ((a, b), t)) in fast.iter().zip(&slow).zip(&two).enumerate() {
        assert!(t == b, "frame {f}: two-threads differs from the reference");
        assert!(
            a.0 == b.0,
            "frame {f}: labels differ ({} vs reference)",
            fast_k.name()
        );
        assert!(a.1 == b.1, "frame {f}: h1 differs");
        assert!(a.2 == b.2, "frame {f}: h2 differs");
    }
    println!(
        "{} == two-threads == reference on 2 real frames: {} labels, {} + {} hidden bytes each",
        fast_k.name(),
        fast[0].0.len(),
        fast[0].1.len(),
        fast[0].2.len()
    );
}

/// Records every activation the engine reports (int8 bytes), in order.
#[derive(Default)]
struct AllActs(Vec<(slcf_core::model::ActId, Vec<i8>)>);

impl slcf_core::graph::Probe for AllActs {
    fn act(&mut self, id: slcf_core::model::ActId, view: slcf_core::graph::ActView<'_>) {
        if let slcf_core::graph::ActView::I8 { q, .. } = view {
            self.0.push((id, q.to_vec()));
        }
    }
}

/// The FoV saving is exact: with the shipped int8 model on four consecutive
/// real frames (state carried), every activation, both hidden states and the labels are
/// identical with and without the encoder row skip, for the optimized kernels, the scalar
/// reference and the host's two threads; and the skip does skip rows.
#[test]
fn fov_row_skip_changes_no_bit_on_real_frames() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let path = slcf_tests::shipped_model("slcf-s.int8.slcf");
    let bytes = slcf_host::model_io::load_aligned(&path).unwrap();
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let frames: Vec<_> = (0u32..4).map(|f| seq.load(&cfg, f).unwrap()).collect();
    let run = |k: &'static dyn slcf_core::kernels::Kernels, skip: bool| {
        let mut arena = vec![0u8; arena_len(&cfg)];
        let mut e = Engine::new(&model, &mut arena, &seq.camera).unwrap();
        e.set_kernels(k);
        e.set_row_skip(skip);
        let mut out = Vec::new();
        let mut rows = Vec::new();
        for (i, fd) in frames.iter().enumerate() {
            let mut acts = AllActs::default();
            let labels = e
                .step_probed(&fd.inputs(i == 0), &mut acts)
                .unwrap()
                .to_vec();
            out.push((
                labels,
                e.hidden_bytes(0).to_vec(),
                e.hidden_bytes(1).to_vec(),
                acts.0,
            ));
            rows.push(e.encoder_rows());
        }
        (out, rows)
    };
    let kinds: [&'static dyn slcf_core::kernels::Kernels; 3] = [
        slcf_core::kernels::select(),
        &slcf_core::kernels::REFERENCE,
        &slcf_host::threads::TWO_THREADS,
    ];
    for k in kinds {
        let (full, full_rows) = run(k, false);
        let (skip, skip_rows) = run(k, true);
        for (f, (a, b)) in skip.iter().zip(&full).enumerate() {
            assert_eq!(a.3.len(), b.3.len());
            for ((ia, va), (ib, vb)) in a.3.iter().zip(&b.3) {
                assert!(
                    ia == ib && va == vb,
                    "{} frame {f}: {ia:?} differs with the skip",
                    k.name()
                );
            }
            assert!(
                a.0 == b.0 && a.1 == b.1 && a.2 == b.2,
                "{} frame {f}",
                k.name()
            );
        }
        for (f, (s, n)) in skip_rows.iter().zip(&full_rows).enumerate() {
            let mut line = Vec::new();
            for (&(l, done, total), &(_, fd, ft)) in s.iter().zip(n) {
                assert_eq!(
                    (fd, ft),
                    (total, total),
                    "without the skip every row is computed"
                );
                line.push(format!("{} {done}/{total}", l.name()));
            }
            // e1 reads GDP's zero point outside the frustum: a good part is skipped.
            let (_, e1_done, e1_total) = s[0];
            assert!(
                e1_done < e1_total * 9 / 10,
                "{} frame {f}: e1 hardly skipped",
                k.name()
            );
            println!(
                "{} frame {f}: rows computed {}; all bits equal",
                k.name(),
                line.join(", ")
            );
        }
    }
}
