//! `slcf demo` end to end on the shipped excerpt (data/demo), and the excerpt's fidelity to
//! kitti-mini.
//!
//! The demo runs through the library entry point (`slcf_host::demo::run_demo`, what the binary
//! calls) with the shipped model when `models/slcf-s.f32.slcf` exists, else with a random-weight
//! SLCF-S model written to a temp dir (the `--model` override).

use std::path::{Path, PathBuf};

use slcf_core::classes::NAMES;
use slcf_core::config::{Config, InitState, Precision, SLCF_S};
use slcf_host::demo::{
    make_excerpt, run_demo, shipped_path, DemoOptions, DEMO_DATA, DEMO_MODEL, DEMO_SEQ,
};
use slcf_host::eval::{EvalPrecision, Int8Source};
use slcf_host::frames::SequenceInputs;
use slcf_host::gt::{self, GtOptions};
use slcf_host::kitti::Dataset;
use slcf_host::report::{GtKind, Report};
use slcf_host::synth::random_f32_model;

/// The shipped model, or a random SLCF-S (per-channel initial state, as the shipped one) in `dir`.
fn demo_model(dir: &Path) -> PathBuf {
    let shipped = shipped_path(DEMO_MODEL);
    if shipped.is_file() {
        return shipped;
    }
    eprintln!("{DEMO_MODEL} is absent: running the demo with random weights");
    let cfg = Config {
        init: InitState::PerChannel,
        precision: Precision::F32,
        ..SLCF_S
    };
    let p = dir.join("random.f32.slcf");
    std::fs::write(&p, random_f32_model(&cfg, 11).unwrap()).unwrap();
    p
}

#[test]
fn demo_writes_report_predictions_and_pictures() {
    let tmp = tempfile::tempdir().unwrap();
    let mut opts = DemoOptions::shipped();
    opts.model = demo_model(tmp.path());
    opts.int8 = None; // quantize on the excerpt: exercises the whole chain
    opts.reference = false; // the float reference has its own test (feature `train`)
    opts.out = tmp.path().join("out");
    let mut frames_seen = 0;
    let o = run_demo(&opts, &mut |p| {
        if let slcf_host::eval::Progress::Frame { .. } = p {
            frames_seen += 1;
        }
    })
    .unwrap();
    assert_eq!(frames_seen, 2);
    assert!(
        o.int8_note.contains("quantized on the demo excerpt itself"),
        "{}",
        o.int8_note
    );
    assert_eq!(
        o.eval.int8,
        Some(Int8Source::Quantized {
            sequences: vec![DEMO_SEQ.into()],
            frames: 2
        })
    );

    // report.md, report.json and the terminal table, each with every class name.
    let md = std::fs::read_to_string(opts.out.join("report.md")).unwrap();
    for name in NAMES.iter().skip(1) {
        assert!(md.contains(name), "report.md lacks class {name}");
        assert!(
            o.eval.table.contains(name),
            "terminal table lacks class {name}"
        );
    }
    assert!(md.contains("accumulated-GT"));
    let r = Report::read_json(&opts.out.join("report.json")).unwrap();
    // JSON keeps the figures (to float parsing precision) and the exact counts.
    assert_eq!(r.precisions.len(), o.eval.report.precisions.len());
    for (a, b) in r.precisions.iter().zip(&o.eval.report.precisions) {
        assert_eq!(a.fov.confusion, b.fov.confusion);
        assert_eq!(a.full.voxels, b.full.voxels);
        assert!((a.fov.miou - b.fov.miou).abs() <= 1e-12 * b.fov.miou.abs().max(1.0));
        assert!((a.full.iou - b.full.iou).abs() <= 1e-12);
    }
    assert_eq!(r.notes, o.eval.report.notes);
    assert_eq!(r.gt, GtKind::Accumulated);
    assert_eq!(r.sequence, "09");
    assert_eq!(r.class_names.len(), 19);
    let names: Vec<&str> = r.precisions.iter().map(|p| p.precision.as_str()).collect();
    assert_eq!(names, ["f32", "f16", "int8"]);
    for p in &r.precisions {
        assert_eq!(p.frames.len(), 2, "{}", p.precision);
        assert_eq!(p.fov.class_iou.len(), 19);
        assert!(
            p.fov.voxels > 0 && p.full.voxels > p.fov.voxels,
            "{}",
            p.precision
        );
        let c = p.consistency.as_ref().unwrap();
        assert_eq!(c.pairs, 1);
        assert!(c.scores.voxels > 0);
        assert!(p.time_ms_median.is_some_and(|t| t > 0.0));
        let (t, fps) = (p.time_ms_median.unwrap(), p.frames_per_second.unwrap());
        assert!((fps * t - 1e3).abs() < 1e-6, "{fps} frames/s at {t} ms");
        assert!((p.seq08_estimate_s.unwrap() - 4.071 * t).abs() < 1e-6);
        if p.precision == "f32" {
            assert!(p.agreement.is_none() && p.sqnr.is_empty());
        } else {
            let a = p.agreement.as_ref().unwrap();
            assert_eq!(a.counts_all.voxels, 2 * 256 * 256 * 32);
            // The margin bins split exactly the voxels of the occupied-FoV agreement.
            let bins = &p.agreement_by_margin;
            assert_eq!(bins.len(), slcf_host::eval::margin::BINS, "{}", p.precision);
            let n: u64 = bins.iter().map(|b| b.voxels).sum();
            let k: u64 = bins.iter().map(|b| b.agree).sum();
            assert_eq!(n, a.counts_fov.occupied, "{}", p.precision);
            assert_eq!(k, a.counts_fov.occupied_agree, "{}", p.precision);
            let share: f64 = bins.iter().map(|b| b.share_pct).sum();
            assert!((share - 100.0).abs() < 1e-9, "{share}");
            // Confident voxels keep their label at least as often as near-ties.
            let (low, high) = (&bins[0], &bins[bins.len() - 1]);
            assert!(
                high.agreement_pct >= low.agreement_pct,
                "{}: {bins:?}",
                p.precision
            );
            assert!(a.fov.is_some() && a.all.is_some());
            // Every activation the engines report: img c0..c3 lat gdp e1 d1 e2 d2 e3 u3 h2 u2 h1 hd.
            assert_eq!(p.sqnr.len(), 17, "{:?}", p.sqnr);
            // The input image is exact in both (f16 does not round it, int8 is rgb - 128).
            assert_eq!(p.sqnr[0].layer, "img");
            assert_eq!(p.sqnr[0].db, f64::INFINITY);
            assert!(
                p.sqnr
                    .iter()
                    .skip(1)
                    .all(|l| l.db.is_finite() && l.db > 0.0),
                "{:?}",
                p.sqnr
            );
        }
    }
    // f16 is far closer to f32 than int8 on every layer after the input.
    let (f16, int8) = (r.precision("f16").unwrap(), r.precision("int8").unwrap());
    for (a, b) in f16.sqnr.iter().zip(&int8.sqnr).skip(1) {
        assert!(
            a.db > b.db,
            "{}: f16 {} dB, int8 {} dB",
            a.layer,
            a.db,
            b.db
        );
    }

    // Predictions in the submission layout: 1:1 grid, u16 per voxel.
    assert_eq!(o.eval.predictions, 6);
    for prec in EvalPrecision::ALL {
        for f in ["000000", "000001"] {
            let p = opts
                .out
                .join(prec.name())
                .join("sequences/09/predictions")
                .join(format!("{f}.label"));
            assert_eq!(
                std::fs::metadata(&p).unwrap().len(),
                2 * 256 * 256 * 32,
                "{}",
                p.display()
            );
        }
    }
    // Pictures: per frame f32 / f16 / int8 panels and the input overlay; two SQNR charts and
    // two agreement-by-margin charts.
    let pics = opts.out.join("pictures");
    let mut want: Vec<String> = ["sqnr_f16", "sqnr_int8", "margin_f16", "margin_int8"]
        .iter()
        .map(|n| format!("{n}.png"))
        .collect();
    for f in ["000000", "000001"] {
        for k in ["f32", "f16", "int8", "input"] {
            want.push(format!("{f}_{k}.png"));
        }
    }
    for w in &want {
        let p = pics.join(w);
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(&bytes[1..4], b"PNG", "{}", p.display());
    }
    assert_eq!(o.eval.pictures.len(), want.len());
}

/// The shipped excerpt is what `make_excerpt` makes from kitti-mini, byte for byte, and its
/// filtered scans change neither the engine inputs nor the accumulated ground truth.
#[test]
fn excerpt_is_reproducible_and_faithful() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let shipped = shipped_path(DEMO_DATA);
    let tmp = tempfile::tempdir().unwrap();
    let st = make_excerpt(&root, DEMO_SEQ, &[0, 1], tmp.path()).unwrap();
    assert_eq!(st.frames, [0, 1]);
    for f in &st.files {
        let rel = f.strip_prefix(tmp.path()).unwrap();
        let a = std::fs::read(f).unwrap();
        let b =
            std::fs::read(shipped.join(rel)).unwrap_or_else(|e| panic!("{}: {e}", rel.display()));
        assert!(a == b, "{} differs from the shipped file", rel.display());
    }

    let full = Dataset::open(&root).unwrap();
    let small = Dataset::open(&shipped).unwrap();
    let (fs, ss) = (
        SequenceInputs::open(&full, "09").unwrap(),
        SequenceInputs::open(&small, "09").unwrap(),
    );
    assert_eq!(ss.frames, [0, 1]);
    let cfg = Config {
        precision: Precision::F32,
        ..SLCF_S
    };
    for f in [0u32, 1] {
        let (a, b) = (fs.load(&cfg, f).unwrap(), ss.load(&cfg, f).unwrap());
        assert!(a.image == b.image, "frame {f}: image differs");
        assert!(
            a.sparse_depth == b.sparse_depth,
            "frame {f}: sparse depth differs"
        );
        assert_eq!(a.pose.to_3x4(), b.pose.to_3x4());
        // Ground truth from the scans shipped (frames f..=1) is the same from the full scans.
        let opts = GtOptions {
            horizon: 1 - f,
            ..GtOptions::default()
        };
        let ga = gt::build(fs.sequence(), f, &opts, &mut |_| {}).unwrap();
        let gb = gt::build(ss.sequence(), f, &GtOptions::default(), &mut |_| {}).unwrap();
        assert_eq!(ga.frames_used, gb.frames_used);
        assert!(ga.raw == gb.raw, "frame {f}: accumulated labels differ");
        assert!(ga.occupied == gb.occupied, "frame {f}: occupancy differs");
        assert!(ga.classes() == gb.classes(), "frame {f}: classes differ");
    }
    let bytes: u64 = walk(&shipped)
        .iter()
        .map(|p| std::fs::metadata(p).unwrap().len())
        .sum();
    assert!(bytes < 5_000_000, "data/demo holds {bytes} bytes");
}

fn walk(d: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(d).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// The float reference of the training framework (burn's forward pass) as an extra column: on
/// the same inputs it must label (almost) every voxel as the core f32 engine does.
#[cfg(feature = "train")]
#[test]
fn float_reference_column_agrees_with_core_f32() {
    use slcf_host::eval::{evaluate, EvalOptions, FLOAT_REFERENCE};
    let tmp = tempfile::tempdir().unwrap();
    let model = demo_model(tmp.path());
    let mut o = EvalOptions::new(
        &shipped_path(DEMO_DATA),
        DEMO_SEQ,
        &model,
        &tmp.path().join("out"),
    );
    o.precisions = vec![EvalPrecision::F32];
    o.reference = true;
    o.pictures = false;
    let out = evaluate(&o, &mut |_| {}).unwrap();
    let names: Vec<&str> = out
        .report
        .precisions
        .iter()
        .map(|p| p.precision.as_str())
        .collect();
    assert_eq!(names, ["f32", FLOAT_REFERENCE]);
    let r = out.report.precision(FLOAT_REFERENCE).unwrap();
    assert_eq!(r.frames.len(), 2);
    assert!(r.consistency.is_some());
    let a = r.agreement.as_ref().unwrap();
    assert_eq!(a.reference, "f32");
    let (all, occ) = (a.all.unwrap(), a.occupied_fov.unwrap());
    eprintln!(
        "reference vs core f32: {:.4} % of all voxels, {:.4} % of occupied FoV voxels",
        100.0 * all,
        100.0 * occ
    );
    assert!(
        all >= 0.999 && occ >= 0.995,
        "all {all}, occupied in the FoV {occ}"
    );
    let p = tmp
        .path()
        .join("out/reference/sequences/09/predictions/000001.label");
    assert_eq!(std::fs::metadata(p).unwrap().len(), 2 * 256 * 256 * 32);
}
