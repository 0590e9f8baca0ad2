//! The core f32 engine against the float reference (burn's forward pass of the same file), on
//! two consecutive real frames with the recurrent state carried: class logits
//! within 1e-3 relative L2, labels identical except where the reference's top two logits tie.
//!
//! Needs the training framework: built only with `--features slcf-tests/train`.
#![cfg(feature = "train")]

use std::path::PathBuf;

use slcf_core::graph::Engine;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_host::eval::reference::Reference;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::AlignedModelBytes;

/// Two logits closer than this (relative to the larger magnitude) count as a tie: both
/// implementations sum the same products in different orders, so their last bits differ.
const TIE: f32 = 1e-4;

fn shipped_model() -> PathBuf {
    slcf_tests::shipped_model("slcf-s.f32.slcf")
}

/// Relative L2 distance `|a - b| / |b|`.
fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let (mut num, mut den) = (0f64, 0f64);
    for (&x, &y) in a.iter().zip(b) {
        num += f64::from(x - y).powi(2);
        den += f64::from(y).powi(2);
    }
    (num / den.max(f64::MIN_POSITIVE)).sqrt()
}

#[test]
fn core_f32_matches_the_burn_forward_on_two_real_frames() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let bytes = AlignedModelBytes::from_slice(&std::fs::read(shipped_model()).unwrap());
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut eng = Engine::new(&model, &mut arena, &seq.camera).unwrap();
    let mut reference = Reference::new(&shipped_model(), &cfg, &seq.camera).unwrap();
    let n = cfg.grid(0).len();
    let classes = usize::from(cfg.classes);
    let mut logits = vec![0f32; classes * n];
    for (i, f) in [0u32, 1].into_iter().enumerate() {
        let fd = seq.load(&cfg, f).unwrap();
        let labels = eng.step(&fd.inputs(i == 0)).unwrap().to_vec();
        eng.logits_f32(&mut logits).unwrap();
        let (ref_labels, ref_logits) = reference.step_logits(&fd, i == 0).unwrap();
        assert_eq!(ref_logits.len(), logits.len());
        let d = rel_l2(&logits, &ref_logits);
        // Labels that differ must be exact ties of the reference (up to rounding).
        let mut differ = 0usize;
        for v in 0..n {
            let (a, b) = (usize::from(labels[v]), usize::from(ref_labels[v]));
            if a == b {
                continue;
            }
            differ += 1;
            let (la, lb) = (ref_logits[a * n + v], ref_logits[b * n + v]);
            let scale = la.abs().max(lb.abs()).max(1.0);
            assert!(
                (la - lb).abs() <= TIE * scale,
                "frame {f} voxel {v}: core says {a}, burn says {b}, burn's logits {la} vs {lb}"
            );
        }
        println!(
            "seq 09 frame {f}: core f32 vs burn logits relative L2 {d:.3e}, labels differ on {differ} of {n} voxels (all ties)"
        );
        assert!(d <= 1e-3, "frame {f}: relative L2 {d}");
    }
}
