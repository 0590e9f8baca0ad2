//! The clear errors of `slcf eval` / `slcf demo`: too few frames, an int8 file as `--model`, an
//! int8 file from a different configuration, an f32 file as `--int8`, no calibration
//! sequence, an unknown precision, a missing model. All on the shipped excerpt (data/demo) with
//! small random models, and all raised before any frame is evaluated.

use std::path::{Path, PathBuf};

use slcf_core::config::{Config, Precision, SLCF_T};
use slcf_core::model::ModelFile;
use slcf_host::demo::{run_demo, shipped_path, DemoError, DemoOptions, DEMO_DATA};
use slcf_host::eval::{evaluate, EvalError, EvalOptions, EvalPrecision};
use slcf_host::kitti::Dataset;
use slcf_host::model_io::AlignedModelBytes;
use slcf_host::quantize::{calibrate, quantize_model, Estimator};
use slcf_host::synth::random_f32_model;

fn t_f32(sigma_m: f32) -> Config {
    Config {
        precision: Precision::F32,
        sigma_m,
        ..SLCF_T
    }
}

/// Writes a random f32 SLCF-T model of `cfg` and returns its path.
fn write_f32(dir: &Path, name: &str, cfg: &Config) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, random_f32_model(cfg, 5).unwrap()).unwrap();
    p
}

/// Quantizes the f32 model at `f32_path` on one frame of the demo excerpt; returns the int8 path.
fn write_int8(dir: &Path, name: &str, f32_path: &Path) -> PathBuf {
    let bytes = AlignedModelBytes::from_slice(&std::fs::read(f32_path).unwrap());
    let m = ModelFile::parse(bytes.as_bytes()).unwrap();
    let data = Dataset::open(&shipped_path(DEMO_DATA)).unwrap();
    let col = calibrate(&m, &data, &["09".to_string()], Some(1), |_, _| {}).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, quantize_model(&m, &col, Estimator::MinMax).unwrap()).unwrap();
    p
}

fn opts(model: &Path, out: &Path) -> EvalOptions {
    EvalOptions::new(&shipped_path(DEMO_DATA), "09", model, out)
}

fn no_progress(_: slcf_host::eval::Progress<'_>) {}

#[test]
fn fewer_than_two_frames_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let m = write_f32(tmp.path(), "m.slcf", &t_f32(3.2));
    // --frames 1 on a two-frame sequence.
    let mut o = opts(&m, &tmp.path().join("out"));
    o.frames = Some(1);
    let e = evaluate(&o, &mut no_progress).unwrap_err();
    assert!(
        matches!(e, EvalError::TooFewFrames { frames: 1, .. }),
        "{e}"
    );
    let s = e.to_string();
    assert!(
        s.contains("sequence 09") && s.contains("--frames 1") && s.contains("at least two"),
        "{s}"
    );
    // A sequence that holds a single frame.
    let root = tmp.path().join("one");
    let src = shipped_path(DEMO_DATA).join("dataset/sequences/09");
    let dst = root.join("dataset/sequences/09");
    for sub in ["image_2", "velodyne", "labels"] {
        std::fs::create_dir_all(dst.join(sub)).unwrap();
    }
    for f in [
        "calib.txt",
        "poses.txt",
        "times.txt",
        "image_2/000000.png",
        "velodyne/000000.bin",
        "labels/000000.label",
    ] {
        std::fs::copy(src.join(f), dst.join(f)).unwrap();
    }
    let mut o = EvalOptions::new(&root, "9", &m, &tmp.path().join("out"));
    o.precisions = vec![EvalPrecision::F32];
    let e = evaluate(&o, &mut no_progress).unwrap_err();
    assert!(
        matches!(e, EvalError::TooFewFrames { frames: 1, .. }),
        "{e}"
    );
    assert!(!e.to_string().contains("--frames"), "{e}");
    assert!(
        !tmp.path().join("out").exists(),
        "nothing is written on error"
    );
}

#[test]
fn int8_files_in_the_wrong_place_or_of_another_configuration() {
    let tmp = tempfile::tempdir().unwrap();
    let m = write_f32(tmp.path(), "m.f32.slcf", &t_f32(3.2));
    let other = write_f32(tmp.path(), "other.f32.slcf", &t_f32(2.0));
    let q_other = write_int8(tmp.path(), "other.int8.slcf", &other);
    let out = tmp.path().join("out");

    // An int8 file given as --model.
    let e = evaluate(&opts(&q_other, &out), &mut no_progress).unwrap_err();
    assert!(
        matches!(
            e,
            EvalError::NotFloatModel {
                found: Precision::Int8,
                ..
            }
        ),
        "{e}"
    );
    let s = e.to_string();
    assert!(
        s.contains("other.int8.slcf") && s.contains("Int8") && s.contains("--int8"),
        "{s}"
    );

    // An int8 file calibrated / quantized from a different configuration.
    let mut o = opts(&m, &out);
    o.int8 = Some(q_other.clone());
    let e = evaluate(&o, &mut no_progress).unwrap_err();
    match &e {
        EvalError::ConfigMismatch { fields, .. } => {
            assert_eq!(fields, &["sigma_m: 3.2 vs 2.0".to_string()])
        }
        other => panic!("expected ConfigMismatch, got {other}"),
    }
    let s = e.to_string();
    assert!(
        s.contains("other.int8.slcf") && s.contains("m.f32.slcf") && s.contains("sigma_m"),
        "{s}"
    );

    // An f32 file given as --int8.
    let mut o = opts(&m, &out);
    o.int8 = Some(other.clone());
    let e = evaluate(&o, &mut no_progress).unwrap_err();
    assert!(
        matches!(
            e,
            EvalError::NotInt8Model {
                found: Precision::F32,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("other.f32.slcf"), "{e}");
    assert!(!out.exists(), "nothing is written on error");
}

#[test]
fn no_calibration_sequence_and_bad_names() {
    let tmp = tempfile::tempdir().unwrap();
    let m = write_f32(tmp.path(), "m.slcf", &t_f32(3.2));
    // data/demo holds only 09: none of the default calibration sequences is present.
    let e = evaluate(&opts(&m, &tmp.path().join("out")), &mut no_progress).unwrap_err();
    assert!(matches!(e, EvalError::NoCalibration { .. }), "{e}");
    let s = e.to_string();
    assert!(
        s.contains("\"00\"") && s.contains("--calib") && s.contains("--int8"),
        "{s}"
    );
    // A calibration sequence that is not there names it.
    let mut o = opts(&m, &tmp.path().join("out"));
    o.calib = vec!["05".into()];
    let e = evaluate(&o, &mut no_progress).unwrap_err();
    assert!(e.to_string().contains("05"), "{e}");

    let e = EvalPrecision::parse("int4").unwrap_err();
    assert!(
        e.to_string().contains("`int4`") && e.to_string().contains("f16"),
        "{e}"
    );
    assert_eq!(EvalPrecision::parse(" int8").unwrap(), EvalPrecision::Int8);

    // A missing model names the file (eval) and the shipped path (demo).
    let e = evaluate(
        &opts(&tmp.path().join("nope.slcf"), &tmp.path().join("out")),
        &mut no_progress,
    )
    .unwrap_err();
    assert!(e.to_string().contains("nope.slcf"), "{e}");
    let mut d = DemoOptions::shipped();
    d.model = tmp.path().join("slcf-s.f32.slcf");
    d.out = tmp.path().join("demo");
    let e = run_demo(&d, &mut no_progress).unwrap_err();
    assert!(matches!(e, DemoError::MissingModel { .. }), "{e}");
    assert!(
        e.to_string().contains("slcf-s.f32.slcf") && e.to_string().contains("--model"),
        "{e}"
    );
}
