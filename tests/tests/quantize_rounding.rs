//! The optimized weight rounding of `slcf quantize` (host/src/quantize/rounding.rs) on real
//! frames: the calibration collects patch moments for every single-input conv, the optimized
//! weights stay within one grid step of nearest rounding (same scales), differ from it, and
//! the int8 model they make runs.

use slcf_core::config::LayerId;
use slcf_core::graph::Engine;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::{load_aligned, AlignedModelBytes};
use slcf_host::quantize::{calibrate_with, quantize_model, Ranges, Rounding};

#[test]
fn optimized_rounding_moves_weights_by_at_most_one_step_and_runs() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let path = slcf_tests::shipped_model("slcf-s.f32.slcf");
    let bytes = load_aligned(&path).unwrap();
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let data = Dataset::open(&root).unwrap();
    let seqs = ["00".to_string()];
    let opt = calibrate_with(
        &model,
        &data,
        &seqs,
        Some(2),
        Rounding::Optimized,
        |_, _| {},
    )
    .unwrap();
    let m = opt.moments.as_ref().expect("moments collected");
    for l in [
        LayerId::C0,
        LayerId::Lat3,
        LayerId::E1,
        LayerId::E3,
        LayerId::U2,
        LayerId::Hd,
        LayerId::Cls,
    ] {
        let lm = m
            .of(l)
            .unwrap_or_else(|| panic!("no moments for {}", l.name()));
        assert!(lm.samples > 100, "{}: {} patches", l.name(), lm.samples);
    }
    assert!(m.of(LayerId::F1).is_none() && m.of(LayerId::F2).is_none());
    let near = calibrate_with(&model, &data, &seqs, Some(2), Rounding::Nearest, |_, _| {}).unwrap();
    assert!(near.moments.is_none());
    let qo = AlignedModelBytes::from_slice(
        &quantize_model(&model, &opt, Ranges::recommended()).unwrap(),
    );
    let qn = AlignedModelBytes::from_slice(
        &quantize_model(&model, &near, Ranges::recommended()).unwrap(),
    );
    let (mo, mn) = (
        ModelFile::parse(qo.as_bytes()).unwrap(),
        ModelFile::parse(qn.as_bytes()).unwrap(),
    );
    let mut moved = 0usize;
    for l in slcf_core::config::LAYERS {
        let (a, b) = (mo.weights_i8(l), mn.weights_i8(l));
        assert_eq!(a.len(), b.len());
        for (&x, &y) in a.iter().zip(b) {
            assert!(
                (i16::from(x) - i16::from(y)).abs() <= 1,
                "{}: {x} vs {y}",
                l.name()
            );
        }
        let n = a.iter().zip(b).filter(|(x, y)| x != y).count();
        if matches!(l, LayerId::F1 | LayerId::F2) {
            assert_eq!(n, 0, "{} keeps nearest rounding", l.name());
        }
        moved += n;
        assert_eq!(mo.mult(l), mn.mult(l), "{}: same scales", l.name());
    }
    assert!(moved > 100, "only {moved} weights moved");
    println!("optimized rounding moved {moved} weights by one grid step");
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let cfg = *mo.config();
    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut e = Engine::new(&mo, &mut arena, &seq.camera).unwrap();
    for (i, f) in [0u32, 1].into_iter().enumerate() {
        let fd = seq.load(&cfg, f).unwrap();
        assert_eq!(e.step(&fd.inputs(i == 0)).unwrap().len(), cfg.grid(0).len());
    }
}
