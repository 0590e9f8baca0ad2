//! The firmware in QEMU: Cortex-A53 (SLCF-S int8) and Cortex-M7 (SLCF-T int8) on three real
//! kitti-mini frames, bit-identical to the host engine, with broken frames between good ones
//! on the A53.
//!
//! Needs the emulators (`qemu-system-aarch64`, `qemu-system-arm`) and the data; each test skips
//! with a printed (and, under `cargo xtask test`, summarised) reason when one is missing, unless
//! `CI=true`, where that is a failure (`cargo xtask test` installs the emulators). The firmware ELF is built on demand when absent.
//! The int8 models are the shipped trained ones (`models/slcf-s.int8.slcf`,
//! `models/slcf-t.int8.slcf`); where one is absent, a random-weight float model (fixed seed)
//! quantized on two frames of sequence 00, cached under the cargo target folder: the check is
//! bit-exactness of the firmware, not accuracy.

use std::path::{Path, PathBuf};
use std::time::Duration;

use slcf_core::config::Config;
use slcf_firmware::wire::ErrorKind;
use slcf_host::fw::qemu::{self, Target};
use slcf_host::fw::session::{self, Options, Report};
use slcf_host::kitti::Dataset;
use slcf_host::quantize::{quantize_file, Estimator};

fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target"))
}

/// An int8 model of `cfg` (random float weights, seed 7, quantized on frames 0-1 of seq 00).
fn int8_model(cfg: &Config, name: &str, root: &Path) -> PathBuf {
    let dir = target_dir().join("slcf-fw-models");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join(format!("{name}.int8.slcf"));
    if out.is_file() {
        return out;
    }
    let f32_path = dir.join(format!("{name}.f32.slcf"));
    let bytes = slcf_host::synth::random_f32_model(cfg, 7).unwrap();
    std::fs::write(&f32_path, bytes).unwrap();
    let data = Dataset::open(root).unwrap();
    let tmp = dir.join(format!("{name}.int8.slcf.tmp"));
    quantize_file(
        &f32_path,
        &data,
        &["00".to_string()],
        Some(2),
        Estimator::MinMax,
        slcf_host::quantize::Rounding::Nearest,
        None,
        &tmp,
        |_, _| {},
    )
    .unwrap();
    std::fs::rename(&tmp, &out).unwrap();
    out
}

/// Everything a QEMU test needs, or `None` (after printing why) to skip.
fn setup(t: Target) -> Option<(PathBuf, PathBuf)> {
    let root = slcf_tests::kitti_root()?;
    if !qemu::available(t) {
        slcf_tests::skip(&format!("{} not installed", t.qemu()));
        return None;
    }
    let elf = match qemu::find_elf(t) {
        Ok(e) => e,
        Err(_) => {
            qemu::build(t).unwrap();
            qemu::find_elf(t).unwrap()
        }
    };
    Some((root, elf))
}

fn run(t: Target, root: PathBuf, elf: PathBuf, model: Option<PathBuf>, inject_bad: bool) -> Report {
    let o = Options {
        target: t,
        data: root,
        seq: "00".into(),
        start: 0,
        frames: 3,
        model,
        elf: Some(elf),
        points: false,
        inject_bad,
        timeout: Duration::from_secs(3000),
        keep: None,
    };
    let r = session::run(&o).unwrap();
    for f in &r.frames {
        eprintln!(
            "{} frame {}: {} instructions, {:.3} instr/MAC, stack {} B, identical {}",
            t.name(),
            f.frame,
            f.instructions,
            f.instr_per_mac,
            f.stack_high_water,
            f.identical
        );
    }
    r
}

/// The stack budget of a target (firmware-sim/budgets.toml).
fn stack_budget(t: Target) -> u32 {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../firmware-sim/budgets.toml");
    let b: toml::Table = std::fs::read_to_string(&path).unwrap().parse().unwrap();
    let v = b[t.name()]["stack"].as_integer().unwrap();
    u32::try_from(v).unwrap()
}

fn check(r: &Report) {
    assert_eq!(r.frames.len(), 3);
    let stack = stack_budget(r.target);
    assert!(
        r.bye.stack_high_water > 0 && r.bye.stack_high_water <= stack,
        "stack {} B, budget {stack} B",
        r.bye.stack_high_water
    );
    for f in &r.frames {
        assert!(
            f.identical,
            "frame {}: {} voxels differ (crc fw {:08x} host {:08x})",
            f.frame, f.differing, f.crc, f.host_crc
        );
        assert_eq!(f.crc, f.host_crc);
        assert!(f.instructions > 0);
        assert!(f.stack_high_water > 0);
    }
    assert_eq!(r.identical(), 3);
    assert_eq!(r.bye.frames_ok, 3);
}

#[test]
fn a53_slcf_s_int8_is_bit_identical_and_rejects_bad_frames() {
    let t = Target::A53;
    let Some((root, elf)) = setup(t) else { return };
    // The shipped trained int8 model (per-channel initial state: it must run on firmware built
    // for SLCF-S, `Config::runs_on`); random weights only where it is absent.
    let shipped = slcf_tests::shipped_model("slcf-s.int8.slcf");
    let model = if shipped.is_file() {
        shipped
    } else {
        int8_model(&t.config(), "slcf-s", &root)
    };
    let r = run(t, root, elf, Some(model), true);
    check(&r);
    assert_eq!(
        r.ready.arena_len as usize,
        slcf_core::plan::arena_len(&t.config())
    );
    let kinds: Vec<ErrorKind> = r.rejected.iter().map(|(k, _)| *k).collect();
    assert_eq!(
        kinds,
        [
            ErrorKind::Truncated,
            ErrorKind::Crc,
            ErrorKind::ImageSize,
            ErrorKind::NonFinite,
            ErrorKind::OutOfOrder
        ]
    );
    assert_eq!(r.bye.frames_rejected, 5);
    // Deterministic: the same input gives the same count on every run (-icount shift=0).
    assert!(r
        .frames
        .iter()
        .all(|f| f.unit == slcf_firmware::wire::TickUnit::Cycles && f.resolution == 1));
}

#[test]
fn m7_slcf_t_int8_is_bit_identical() {
    let t = Target::M7;
    let Some((root, elf)) = setup(t) else { return };
    // The shipped trained SLCF-T int8 model (sigma 1.0 m, per-channel initial state: it must
    // run on firmware built for SLCF-T, `Config::runs_on`); random weights only where it is
    // absent.
    let shipped = slcf_tests::shipped_model("slcf-t.int8.slcf");
    let model = if shipped.is_file() {
        shipped
    } else {
        int8_model(&t.config(), "slcf-t", &root)
    };
    let r = run(t, root, elf, Some(model), false);
    check(&r);
    assert_eq!(
        r.ready.arena_len as usize,
        slcf_core::plan::arena_len(&t.config())
    );
}

#[test]
fn a53_fake_inference_round_trip_is_bit_identical() {
    // The loop, the wire and the board code without the engine: fast, and the same answers.
    let t = Target::A53;
    let Some((root, elf)) = setup(t) else { return };
    let r = run(t, root, elf, None, false);
    check(&r);
}
