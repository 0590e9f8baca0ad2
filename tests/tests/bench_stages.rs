//! `slcf bench`'s per-stage split: every stage of a steady-state frame is reported once, in
//! execution order, on a real frame with the shipped int8 model.

use slcf_core::config::LAYERS;
use slcf_core::graph::Stage;
use slcf_core::kernels;
use slcf_core::model::ModelFile;
use slcf_host::bench::run;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::load_aligned;

#[test]
fn every_stage_is_timed_once_in_order() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let path = slcf_tests::shipped_model("slcf-s.int8.slcf");
    let bytes = load_aligned(&path).unwrap();
    let model = ModelFile::parse(&bytes).unwrap();
    let cfg = *model.config();
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let frames = vec![seq.load(&cfg, 0).unwrap(), seq.load(&cfg, 1).unwrap()];
    let r = run(&model, &seq.camera, &frames, kernels::select(), 2, true).unwrap();
    assert_eq!(r.frames, 2);
    let stages: Vec<Stage> = r.rows.iter().map(|x| x.stage).collect();
    let names: Vec<&str> = stages.iter().map(|s| s.name()).collect();
    assert_eq!(stages.first(), Some(&Stage::Prep), "{names:?}");
    assert_eq!(stages.get(1), Some(&Stage::DepthPrior), "{names:?}");
    assert_eq!(
        stages.last(),
        Some(&Stage::Layer(slcf_core::config::LayerId::Cls)),
        "{names:?}"
    );
    for l in LAYERS {
        let n = stages.iter().filter(|&&s| s == Stage::Layer(l)).count();
        assert_eq!(n, 1, "{} timed {n} times: {names:?}", l.name());
    }
    for s in [
        Stage::Gdp,
        Stage::Add2,
        Stage::Add1,
        Stage::WarpMap(0),
        Stage::WarpMap(1),
    ] {
        assert_eq!(stages.iter().filter(|&&x| x == s).count(), 1, "{names:?}");
    }
    // 7 2D convs + 11 3D/1x1 layers, prep, depth prior, gdp, two adds, two warp maps.
    assert_eq!(stages.len(), LAYERS.len() + 7, "{names:?}");
    let macs: u64 = r.rows.iter().map(|x| x.macs).sum();
    assert_eq!(macs, cfg.frame_macs());
    assert!(r.rows.iter().all(|x| x.ms >= 0.0) && r.frame_ms > 0.0);
    // The FoV saving skips part of e1 on a real frame, and not all of it.
    let (l, done, total) = r.encoder_rows[0];
    assert_eq!((l, total), (slcf_core::config::LayerId::E1, 128 * 128));
    assert!(done > 0 && done < total, "e1 rows {done} of {total}");
}
