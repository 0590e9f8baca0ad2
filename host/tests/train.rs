//! `slcf train` on real kitti-mini frames: the loss falls over 5 steps on 2 frames, a checkpoint
//! resumes exactly, and bad input is a clear, typed error (no panic).
//!
//! These live in `slcf-host` (not `slcf-tests`, which builds the host without the `train`
//! feature to keep burn out of its build).
#![cfg(feature = "train")]
#![cfg(feature = "train")]

use std::path::{Path, PathBuf};

use slcf_host::train::{train, TrainError, TrainOptions};

/// The kitti-mini root (`$SLCF_KITTI_ROOT`, else `../../shared/kitti-mini` beside the
/// workspace), or `None` after printing (and logging) why (the test then skips; `CI=true` makes
/// it fail).
mod common;
use common::Tmp;

fn kitti_root() -> Option<PathBuf> {
    common::kitti_root("train")
}

fn cache() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("slcf-cache")
}

fn opts(root: &Path, out: &Path, steps: u64) -> TrainOptions {
    let mut o = TrainOptions::new(root.to_path_buf(), out.to_path_buf(), steps);
    o.train = vec!["00".into()];
    o.val = vec![];
    o.max_frames = Some(2);
    o.cache = cache();
    o.quiet = true;
    o.val_every = 0;
    o
}

#[test]
fn five_steps_on_two_frames_lower_the_loss() {
    let Some(root) = kitti_root() else { return };
    let out = Tmp::new("train-test");
    let mut o = opts(&root, out.path(), 5);
    o.flip = false;
    o.jitter = 0.0;
    let s = train(&o).unwrap();
    let l: Vec<f64> = s.losses.iter().map(|p| p.1).collect();
    assert_eq!(l.len(), 5);
    assert!(l.iter().all(|v| v.is_finite()), "{l:?}");
    assert!(l[4] < l[0], "loss did not decrease: {l:?}");
    assert!(out.path().join("model.f32.slcf").is_file());
    assert!(out.path().join("model.f16.slcf").is_file());
    assert!(out.path().join("curve.png").is_file());
    let log = std::fs::read_to_string(out.path().join("log.jsonl")).unwrap();
    assert_eq!(log.lines().filter(|x| x.contains("\"loss\"")).count(), 5);
}

#[test]
fn resume_reproduces_the_uninterrupted_run() {
    let Some(root) = kitti_root() else { return };
    let a = Tmp::new("train-test");
    let straight = train(&opts(&root, a.path(), 3)).unwrap();
    let b = Tmp::new("train-test");
    train(&opts(&root, b.path(), 2)).unwrap();
    let mut o = opts(&root, b.path(), 3);
    o.resume = true;
    let resumed = train(&o).unwrap();
    assert_eq!(resumed.losses.len(), 3);
    assert_eq!(straight.losses[..2], resumed.losses[..2]);
    assert_eq!(
        straight.losses[2], resumed.losses[2],
        "step 3 after resume differs"
    );
}

/// The `burn_in` of each logged step of a run directory.
fn logged_burn_ins(out: &Path) -> Vec<u64> {
    std::fs::read_to_string(out.join("log.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("loss").is_some())
        .map(|v| v["burn_in"].as_u64().unwrap())
        .collect()
}

#[test]
fn burn_in_starts_pairs_from_a_carried_state_and_resumes_exactly() {
    let Some(root) = kitti_root() else { return };
    let with = |out: &Path, steps: u64, burn_in: usize| {
        let mut o = opts(&root, out, steps);
        o.max_frames = Some(4);
        o.burn_in = burn_in;
        o
    };
    let plain_dir = Tmp::new("train-test");
    let plain = train(&with(plain_dir.path(), 4, 0)).unwrap();
    assert!(logged_burn_ins(plain_dir.path()).iter().all(|&k| k == 0));
    let a = Tmp::new("train-test");
    let straight = train(&with(a.path(), 4, 2)).unwrap();
    let ks = logged_burn_ins(a.path());
    assert_eq!(ks.len(), 4);
    assert!(ks.iter().all(|&k| k <= 2), "{ks:?}");
    // Same pairs and augmentation as the plain run: identical up to the first step that drew
    // a burn-in, which starts from a carried state instead of the initial one.
    assert!(ks.iter().any(|&k| k > 0), "seed 1 drew no burn-in: {ks:?}");
    let first = ks.iter().position(|&k| k > 0).unwrap();
    assert_eq!(straight.losses[..first], plain.losses[..first]);
    assert_ne!(straight.losses[first], plain.losses[first]);
    // Exact resume with a burn-in: the prefix length comes from the step's RNG.
    let b = Tmp::new("train-test");
    train(&with(b.path(), 2, 2)).unwrap();
    let mut o = with(b.path(), 4, 2);
    o.resume = true;
    let resumed = train(&o).unwrap();
    assert_eq!(straight.losses, resumed.losses);
}

/// The `qat_kl` of each logged step of a run directory (`None` where absent or null).
fn logged_qat_kl(out: &Path) -> Vec<Option<f64>> {
    std::fs::read_to_string(out.join("log.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("loss").is_some())
        .map(|v| v.get("qat_kl").and_then(|k| k.as_f64()))
        .collect()
}

/// The shipped models (repository files, read-only).
fn shipped(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(name)
}

/// [`opts`] for the configuration of the shipped models (their GDP sigma), which the QAT runs
/// against the shipped int8 file need.
fn shipped_opts(root: &Path, out: &Path, steps: u64) -> TrainOptions {
    let dev = slcf_host::train::Device::flex();
    let (_, cfg) = slcf_host::train::export::load_slcf(&shipped("slcf-s.f32.slcf"), &dev).unwrap();
    let mut o = opts(root, out, steps);
    o.sigma = Some(cfg.sigma_m);
    o
}

#[test]
fn qat_adds_the_fake_quant_agreement_loss_to_the_first_step() {
    let Some(root) = kitti_root() else { return };
    let plain_dir = Tmp::new("train-test");
    let plain = train(&shipped_opts(&root, plain_dir.path(), 2)).unwrap();
    assert!(logged_qat_kl(plain_dir.path()).iter().all(Option::is_none));
    let q = Tmp::new("train-test");
    let mut o = shipped_opts(&root, q.path(), 2);
    o.qat = Some(shipped("slcf-s.int8.slcf"));
    o.qat_weight = 2.0;
    let qat = train(&o).unwrap();
    let kl: Vec<f64> = logged_qat_kl(q.path())
        .into_iter()
        .map(Option::unwrap)
        .collect();
    assert_eq!(kl.len(), 2);
    assert!(kl.iter().all(|&k| k.is_finite() && k > 0.0), "{kl:?}");
    // Step 1 starts from the same weights and pair: its loss is the plain one plus 2 x KL.
    let want = plain.losses[0].1 + 2.0 * kl[0];
    assert!(
        (qat.losses[0].1 - want).abs() < 1e-4 * want.abs(),
        "{} vs {want}",
        qat.losses[0].1
    );
    // The extra gradient changes the update: step 2's task loss is not the plain run's.
    assert_ne!(qat.losses[1].1 - 2.0 * kl[1], plain.losses[1].1);
}

#[test]
fn qat_validation_recalibrates_the_ranges_and_logs_the_agreement() {
    let Some(root) = kitti_root() else { return };
    let out = Tmp::new("train-test");
    let mut o = shipped_opts(&root, out.path(), 1);
    o.val = vec!["09".into()];
    o.qat = Some(shipped("slcf-s.int8.slcf"));
    train(&o).unwrap();
    // The ranges were re-calibrated for the trained weights into the run directory.
    assert!(out.path().join("model.int8.slcf").is_file());
    let log = std::fs::read_to_string(out.path().join("log.jsonl")).unwrap();
    let agree: Vec<serde_json::Value> = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v.get("val_qat_agreement").cloned())
        .collect();
    assert_eq!(agree.len(), 1, "{log}");
    for key in ["all", "fov", "occupied_fov"] {
        let p = agree[0][key].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&p), "{key}: {p}");
    }
}

#[test]
fn qat_teacher_distils_with_the_agreement_loss_alone() {
    let Some(root) = kitti_root() else { return };
    let out = Tmp::new("train-test");
    let mut o = shipped_opts(&root, out.path(), 4);
    o.flip = false;
    o.jitter = 0.0;
    o.lr = 2e-5;
    o.weight_decay = 0.0;
    o.init_from = Some(shipped("slcf-s.f32.slcf"));
    o.qat = Some(shipped("slcf-s.int8.slcf"));
    o.qat_teacher = Some(shipped("slcf-s.f32.slcf"));
    o.qat_weight = 3.0;
    let r = train(&o).unwrap();
    let kl: Vec<f64> = logged_qat_kl(out.path())
        .into_iter()
        .map(Option::unwrap)
        .collect();
    assert_eq!(kl.len(), 4);
    // The student starts as the teacher, and only the int8 rounding separates them.
    assert!(kl[0].is_finite() && kl[0] > 0.0, "{kl:?}");
    // No task loss: every step's loss is 3 x the KL to the teacher.
    for ((_, loss), k) in r.losses.iter().zip(&kl) {
        assert!(
            (loss - 3.0 * k).abs() <= 1e-5 * loss.abs(),
            "{loss} vs 3 x {k}"
        );
    }
    // The same pair four times: the student's simulation moves towards the frozen teacher.
    assert!(kl[3] < kl[0], "the KL to the teacher did not fall: {kl:?}");
    let student = std::fs::read(out.path().join("model.f32.slcf")).unwrap();
    assert_ne!(student, std::fs::read(shipped("slcf-s.f32.slcf")).unwrap());
}

#[test]
fn qat_teacher_without_qat_is_a_clear_error() {
    let Some(root) = kitti_root() else { return };
    let out = Tmp::new("train-test");
    let mut o = opts(&root, out.path(), 1);
    o.qat_teacher = Some(shipped("slcf-s.f32.slcf"));
    match train(&o) {
        Err(TrainError::BadArg { arg, why }) => {
            assert_eq!(arg, "--qat-teacher");
            assert!(why.contains("--qat"), "{why}");
        }
        other => panic!("expected a bad-argument error, got {other:?}"),
    }
}

#[test]
fn qat_with_a_float_file_is_a_clear_error() {
    let Some(root) = kitti_root() else { return };
    let out = Tmp::new("train-test");
    let mut o = opts(&root, out.path(), 1);
    o.qat = Some(shipped("slcf-s.f32.slcf"));
    match train(&o) {
        Err(TrainError::Model { path, why }) => {
            assert!(path.ends_with("slcf-s.f32.slcf"), "{path:?}");
            assert!(why.contains("int8"), "{why}");
        }
        other => panic!("expected a model error, got {other:?}"),
    }
}

#[test]
fn fake_quant_forward_is_the_float_one_when_off_and_close_to_it_when_on() {
    use slcf_host::train::export::load_slcf;
    use slcf_host::train::fake_quant::{Agreement, FakeQuant};
    use slcf_host::train::prepare::{load_sequence, open_dataset};
    use slcf_host::train::validate::{argmax_labels, run_sequence, run_sequence_q, to_full};
    let Some(root) = kitti_root() else { return };
    let dev = slcf_host::train::Device::flex();
    let (net, cfg) = load_slcf(&shipped("slcf-s.f32.slcf"), &dev).unwrap();
    let ds = open_dataset(&root).unwrap();
    let frames = load_sequence(&cfg, &ds, "09", Some(1), &cache()).unwrap();
    let logits = |q: Option<&FakeQuant>| {
        let mut out = Vec::new();
        run_sequence_q(&net, &cfg, &frames, &dev, q, |_, l| {
            out.push(slcf_host::train::net::tensor_vec(l.clone().into_data()));
        });
        out.remove(0)
    };
    let mut float = Vec::new();
    run_sequence(&net, &cfg, &frames, &dev, |_, l| {
        float.push(slcf_host::train::net::tensor_vec(l.clone().into_data()));
    });
    let mut fq = FakeQuant::from_int8_file(&shipped("slcf-s.int8.slcf"), &cfg).unwrap();
    let mut off = fq.clone();
    off.weights = false;
    off.enabled.iter_mut().for_each(|e| *e = false);
    assert_eq!(
        logits(Some(&off)),
        float[0],
        "a switched-off fake quant changed the forward"
    );
    // Switched on: the labels move on some of the voxels, not on none or most (the band is
    // model-dependent: on this frame the session-6 files' fake quant kept 97.7 % of all and
    // 90.9 % of the occupied FoV voxels, the session-12 files' 97.7 % of the FoV and 73.8 % of
    // the occupied FoV voxels; its int8 engine keeps 90.1 % of them over sequence 09).
    let mut agree = Agreement::default();
    let labels = |q: Option<&FakeQuant>| {
        let mut out = Vec::new();
        run_sequence_q(&net, &cfg, &frames, &dev, q, |_, l| {
            out.push(to_full(&cfg, &argmax_labels(l)));
        });
        out.remove(0)
    };
    fq.weights = true;
    agree.add(&labels(None), &labels(Some(&fq)), &frames[0].fov_full);
    let [all, fov, occupied] = agree.percent();
    assert!((95.0..99.9).contains(&all), "all voxels: {all:.2} %");
    assert!((96.0..99.9).contains(&fov), "FoV: {fov:.2} %");
    assert!(
        (60.0..99.0).contains(&occupied),
        "occupied FoV: {occupied:.2} %"
    );
}

#[test]
fn root_without_sequences_is_a_clear_error() {
    let dir = Tmp::new("train-test");
    let e = train(&opts(dir.path(), &dir.path().join("out"), 1)).unwrap_err();
    assert!(matches!(e, TrainError::NoSequences { .. }), "{e}");
    assert!(e.to_string().contains("no SemanticKITTI sequences"), "{e}");
}

/// A copy of the first two frames of kitti-mini sequence 00 (calib, images, scans, labels,
/// poses) in a temporary root; `skip` names files to leave out.
fn mini_copy(root: &Path, skip: &[&str]) -> Tmp {
    let dir = Tmp::new("train-test");
    let src = root.join("dataset/sequences/00");
    let dst = dir.path().join("dataset/sequences/00");
    for sub in ["image_2", "velodyne", "labels"] {
        std::fs::create_dir_all(dst.join(sub)).unwrap();
    }
    let mut files = vec![
        "calib.txt".to_string(),
        "poses.txt".into(),
        "times.txt".into(),
    ];
    for f in ["000000", "000001"] {
        files.push(format!("image_2/{f}.png"));
        files.push(format!("velodyne/{f}.bin"));
        files.push(format!("labels/{f}.label"));
    }
    for f in files.iter().filter(|f| !skip.contains(&f.as_str())) {
        std::fs::copy(src.join(f), dst.join(f)).unwrap();
    }
    dir
}

#[test]
fn sequence_without_poses_is_a_clear_error() {
    let Some(root) = kitti_root() else { return };
    let d = mini_copy(&root, &["poses.txt"]);
    let e = train(&opts(d.path(), &d.path().join("out"), 1)).unwrap_err();
    assert!(matches!(e, TrainError::Kitti(_)), "{e}");
    assert!(e.to_string().contains("poses.txt"), "{e}");
}

#[test]
fn frame_without_labels_is_a_clear_error() {
    let Some(root) = kitti_root() else { return };
    let d = mini_copy(&root, &["labels/000001.label"]);
    let mut o = opts(d.path(), &d.path().join("out"), 1);
    o.cache = d.path().join("cache");
    let e = train(&o).unwrap_err();
    assert!(
        matches!(e, TrainError::MissingLabels { frame: 1, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("000001.label"), "{e}");
}

#[test]
fn gpu_without_gpu_is_a_clear_error() {
    let dir = Tmp::new("train-test");
    let mut o = opts(dir.path(), &dir.path().join("out"), 1);
    o.gpu = true;
    let e = train(&o).unwrap_err();
    assert!(matches!(e, TrainError::NoGpu(_)), "{e}");
    assert!(e.to_string().contains("--gpu"), "{e}");
    let e = slcf_host::train::device(true).unwrap_err();
    assert!(e.to_string().contains("GPU"), "{e}");
}

#[test]
fn default_train_is_every_sequence_but_the_validation_ones() {
    let Some(root) = kitti_root() else { return };
    let ds = slcf_host::kitti::Dataset::open(&root).expect("kitti-mini");
    let all: Vec<String> = ds
        .sequences()
        .iter()
        .map(|s| s.name().to_string())
        .collect();
    let got = slcf_host::cli::train::default_train(&root, &["09".to_string()]).expect("list");
    assert!(!got.is_empty());
    assert!(!got.contains(&"09".to_string()), "{got:?}");
    assert_eq!(
        got.len(),
        all.len() - usize::from(all.contains(&"09".to_string()))
    );
    assert!(got.windows(2).all(|w| w[0] < w[1]), "sorted: {got:?}");
    assert!(got.iter().all(|n| all.contains(n)));
}

/// The auxiliary loss's pixel labels on a real frame: the nearest return's class where a
/// labelled point landed, so every labelled pixel also has a sparse depth (same projection and
/// crop), a few percent of the pixels are labelled, and the road is among the classes.
#[test]
fn pixel_labels_follow_the_sparse_depth_projection() {
    let Some(root) = kitti_root() else { return };
    let ds = slcf_host::kitti::Dataset::open(&root).expect("kitti-mini");
    let seq = ds.sequence("00").expect("seq 00");
    let cfg = TrainOptions::new(root.clone(), root.clone(), 1).config();
    let frame = seq.frames()[0];
    let inputs = slcf_host::frames::SequenceInputs::open(&ds, "00").expect("seq 00 inputs");
    let pf = slcf_host::train::prepare::prepare_frame(&cfg, &inputs, frame).expect("prepare");
    let calib = seq.calib().expect("calib");
    let cam = slcf_core::camera::Camera::new(&calib.p2(), &calib.tr).expect("camera");
    let scan = seq.scan(frame).expect("scan");
    let pts: Vec<f32> = scan.points.iter().flatten().copied().collect();
    let mut depth = vec![0u16; cfg.image().len()];
    slcf_core::sparse_depth::project_scan(&cam, &pts, cfg.img_div as usize, &mut depth)
        .expect("project");
    assert_eq!(pf.pix_labels.len(), depth.len());
    let labelled: Vec<usize> = (0..depth.len())
        .filter(|&i| pf.pix_labels[i] != slcf_host::train::frame::NO_LABEL)
        .collect();
    let frac = labelled.len() as f64 / depth.len() as f64;
    assert!((0.01..0.15).contains(&frac), "labelled share {frac}");
    assert!(
        labelled.iter().all(|&i| depth[i] != 0),
        "label without depth"
    );
    assert!(labelled
        .iter()
        .all(|&i| (1..20).contains(&pf.pix_labels[i])));
    let road = labelled.iter().filter(|&&i| pf.pix_labels[i] == 9).count();
    assert!(
        road * 10 > labelled.len(),
        "road: {road} of {}",
        labelled.len()
    );
    // Reduced to lateral map 0 (stride 4): some cells labelled, none outside the classes.
    let l0 = slcf_host::train::frame::lateral_labels(
        &cfg,
        &pf,
        0,
        &slcf_host::train::frame::Augment::NONE,
    );
    let n0 = l0.iter().filter(|&&y| y != 255).count();
    assert!(n0 > 0 && l0.iter().all(|&y| y == 255 || (1..20).contains(&y)));
}

/// `--aux2d`: the step log carries the auxiliary loss, which falls on two frames, and the
/// exported model has no trace of the training-only head (same tensors as without it).
#[test]
fn aux2d_loss_falls_and_its_head_is_not_exported() {
    let Some(root) = kitti_root() else { return };
    let out = Tmp::new("train-test");
    let mut o = opts(&root, out.path(), 6);
    o.flip = false;
    o.jitter = 0.0;
    o.lr = 1e-3;
    o.aux2d = 1.0;
    train(&o).unwrap();
    let log = std::fs::read_to_string(out.path().join("log.jsonl")).unwrap();
    let aux: Vec<f64> = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v.get("aux2d").and_then(|a| a.as_f64()))
        .collect();
    assert_eq!(aux.len(), 6, "{log}");
    assert!(aux.iter().all(|v| v.is_finite() && *v > 0.0), "{aux:?}");
    assert!(aux[5] < aux[0], "aux loss did not fall: {aux:?}");
    let dev = slcf_host::train::Device::flex();
    let (net, _) =
        slcf_host::train::export::load_slcf(&out.path().join("model.f32.slcf"), &dev).unwrap();
    assert!(net.aux.is_none());
    let names: Vec<String> = net.named_tensors().into_iter().map(|t| t.0).collect();
    assert_eq!(
        names.len(),
        2 * slcf_core::config::LAYERS.len() + 2,
        "{names:?}"
    );
    let mut bad = o.clone();
    bad.aux2d = -1.0;
    let e = train(&bad).unwrap_err();
    assert!(e.to_string().contains("--aux2d"), "{e}");
}

/// `--empty-weight F` scales the empty class's cross-entropy weight (kept in the checkpoint's
/// state) and leaves the other classes' weights as MonoScene's; a non-positive factor is a
/// clear error.
#[test]
fn empty_weight_scales_only_the_empty_class() {
    let Some(root) = kitti_root() else { return };
    let weights = |f: f32| {
        let out = Tmp::new("train-test");
        let mut o = opts(&root, out.path(), 1);
        o.empty_weight = f;
        o.val_every = 1;
        train(&o).unwrap();
        let s = std::fs::read_to_string(out.path().join("ckpt/state.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&s).unwrap();
        let w: Vec<f64> = v["class_weight"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        w
    };
    let (a, b) = (weights(1.0), weights(2.5));
    assert_eq!(a.len(), 20);
    assert!(
        a[0] > 0.0 && (b[0] / a[0] - 2.5).abs() < 1e-6,
        "{} {}",
        a[0],
        b[0]
    );
    assert_eq!(a[1..], b[1..]);
    let dir = Tmp::new("train-test");
    let mut bad = opts(&root, dir.path(), 1);
    bad.empty_weight = 0.0;
    let e = train(&bad).unwrap_err();
    assert!(e.to_string().contains("--empty-weight"), "{e}");
}
