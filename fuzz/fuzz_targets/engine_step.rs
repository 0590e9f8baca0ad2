//! The engine (SLCF-T or a 2-channel tiny configuration, f32 or int8, random weights; built
//! once per process) stepping through 1..=3 frames derived from the input: image and
//! sparse-depth patterns, poses that are exact rigid motions, raw 3x4 matrices (through
//! `Rigid::from_3x4`) or unchecked translations (`Rigid::translation`, which admits NaN,
//! infinities and huge values), `seq_start` or not, and optionally a fuzzed camera (`P2` scaled
//! or raw), the motion limit on or off. `Engine::new`/`set_camera`/`step` must return `Ok` or a
//! typed `EngineError`; on `Ok` the labels must be in range, and with the motion limit on a
//! non-finite motion never carries the hidden state (`StateStart::Carried`).
//!
//! Built without AddressSanitizer (`-s none`, see `smoke.sh`): under ASan one SLCF-T step
//! takes seconds.
#![no_main]

use std::sync::Mutex;

use libfuzzer_sys::arbitrary::{Result, Unstructured};
use libfuzzer_sys::fuzz_target;
use slcf_core::camera::Camera;
use slcf_core::config::{Config, Precision};
use slcf_core::graph::{Engine, FrameInputs, StateStart};
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_core::pose::Rigid;
use slcf_fuzz::{kitti_camera, models, KITTI_P2, KITTI_TR};

static ARENA: Mutex<Vec<u8>> = Mutex::new(Vec::new());

fn f64_raw(u: &mut Unstructured<'_>) -> Result<f64> {
    Ok(f64::from_bits(u.arbitrary::<u64>()?))
}

/// Finite values, NaN, infinities and huge magnitudes, with some weight on each.
fn f64_any(u: &mut Unstructured<'_>) -> Result<f64> {
    Ok(match u.arbitrary::<u8>()? % 8 {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => 1e300 * f64::from(u.arbitrary::<i8>()?),
        4 => f64_raw(u)?,
        _ => f64::from(u.arbitrary::<i16>()?) / 64.0,
    })
}

fn rot_z(a: f64, t: [f64; 3]) -> [f64; 12] {
    let (s, c) = a.sin_cos();
    [c, -s, 0.0, t[0], s, c, 0.0, t[1], 0.0, 0.0, 1.0, t[2]]
}

fn camera(u: &mut Unstructured<'_>) -> Result<Option<Camera>> {
    Ok(match u.arbitrary::<u8>()? % 4 {
        0 | 1 => Some(kitti_camera()),
        2 => {
            let mut p2 = KITTI_P2;
            for i in [0, 2, 5, 6, 3, 7] {
                p2[i] *= f64::from(u.arbitrary::<u16>()?) / 4096.0 - 4.0;
            }
            Camera::new(&p2, &KITTI_TR).ok()
        }
        _ => {
            let mut p2 = [0.0; 12];
            for v in &mut p2 {
                *v = f64_any(u)?;
            }
            Camera::new(&p2, &KITTI_TR).ok()
        }
    })
}

fn pose(u: &mut Unstructured<'_>, prev: &Rigid) -> Result<Rigid> {
    Ok(match u.arbitrary::<u8>()? % 5 {
        0 => Rigid::identity(),
        1 | 2 => {
            // An exact rigid motion from the previous pose: yaw up to ~33 degrees, steps up to
            // ~5 m (more when the high bit asks), composed.
            let a = f64::from(u.arbitrary::<i8>()?) / 220.0;
            let k = if u.arbitrary::<bool>()? { 1.0 } else { 100.0 };
            let t = [
                f64::from(u.arbitrary::<i8>()?) / 25.0 * k,
                f64::from(u.arbitrary::<i8>()?) / 25.0 * k,
                f64::from(u.arbitrary::<i8>()?) / 100.0 * k,
            ];
            match Rigid::from_3x4(&rot_z(a, t)) {
                Ok(d) => prev.mul(&d),
                Err(_) => *prev,
            }
        }
        3 => {
            let mut m = [0.0; 12];
            for v in &mut m {
                *v = f64_any(u)?;
            }
            match Rigid::from_3x4(&m) {
                Ok(r) => r,
                Err(_) => Rigid::translation([m[3], m[7], m[11]]),
            }
        }
        _ => Rigid::translation([f64_any(u)?, f64_any(u)?, f64_any(u)?]),
    })
}

fn fill_image(u: &mut Unstructured<'_>, image: &mut [u8]) -> Result<()> {
    match u.arbitrary::<u8>()? % 3 {
        0 => image.fill(u.arbitrary()?),
        1 => {
            let n = u.int_in_range(1..=64usize)?;
            let tile: Vec<u8> = (0..n).map(|_| u.arbitrary()).collect::<Result<_>>()?;
            for (d, s) in image.iter_mut().zip(tile.iter().cycle()) {
                *d = *s;
            }
        }
        _ => {
            let k = u.arbitrary::<u8>()? as usize;
            for (i, d) in image.iter_mut().enumerate() {
                *d = ((i * (k + 1)) >> 4) as u8;
            }
        }
    }
    Ok(())
}

fn fill_depth(u: &mut Unstructured<'_>, depth: &mut [u16]) -> Result<()> {
    depth.fill(0);
    match u.arbitrary::<u8>()? % 4 {
        0 => {}
        1 => {
            let n = u.int_in_range(1..=96usize)?;
            for _ in 0..n {
                let i = u.arbitrary::<u32>()? as usize % depth.len();
                depth[i] = u.arbitrary()?;
            }
        }
        2 => {
            let n = u.int_in_range(1..=32usize)?;
            let tile: Vec<u16> = (0..n).map(|_| u.arbitrary()).collect::<Result<_>>()?;
            let stride = u.int_in_range(1..=64usize)?;
            for (d, s) in depth.iter_mut().step_by(stride).zip(tile.iter().cycle()) {
                *d = *s;
            }
        }
        _ => depth.fill(u.arbitrary()?),
    }
    Ok(())
}

/// `SLCF_FUZZ_VERBOSE=1`: print every step's outcome (to check what the corpus reaches).
fn verbose() -> bool {
    static V: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *V.get_or_init(|| std::env::var_os("SLCF_FUZZ_VERBOSE").is_some())
}

fn run(u: &mut Unstructured<'_>, arena: &mut Vec<u8>) -> Result<()> {
    let m = models();
    // Mostly the tiny model (fast); SLCF-T, the real shapes, one execution in four.
    let bytes = match u.arbitrary::<u8>()? % 8 {
        0 => &m.f32,
        1 => &m.int8,
        2..=4 => &m.tiny_f32,
        _ => &m.tiny_int8,
    };
    let model = match ModelFile::parse(bytes.as_bytes()) {
        Ok(model) => model,
        Err(e) => panic!("harness model does not parse: {e:?}"),
    };
    let cfg: Config = *model.config();
    let need = arena_len(&cfg);
    if arena.len() < need {
        arena.resize(need, 0);
    }
    // Same starting bytes every execution: reproducible, whatever ran before.
    arena.fill(0x5A);
    let Some(cam) = camera(u)? else {
        if verbose() {
            eprintln!("{:?} {:?}: camera rejected", cfg.precision, cfg.enc);
        }
        return Ok(());
    };
    let mut eng = match Engine::new(&model, &mut arena[..need], &cam) {
        Ok(e) => e,
        Err(e) => {
            if verbose() {
                eprintln!("{:?} {:?}: Engine::new: {e:?}", cfg.precision, cfg.enc);
            }
            return Ok(());
        }
    };
    let img = cfg.image().len();
    let mut image = vec![0u8; 3 * img];
    let mut depth = vec![0u16; img];
    // Without the motion limit, non-finite and huge motions reach the warp itself.
    let limited = !u.ratio(1, 4)?;
    if !limited {
        eng.set_motion_limit(None);
    }
    let frames = u.int_in_range(1..=3u8)?;
    let mut prev = Rigid::identity();
    // The pose of the last accepted frame (the warp's reference), if any.
    let mut last_ok: Option<Rigid> = None;
    for f in 0..frames {
        if f > 0 && u.ratio(1, 8)? {
            if let Some(c) = camera(u)? {
                if eng.set_camera(&c).is_ok() {
                    last_ok = None;
                }
            }
        }
        let p = pose(u, &prev)?;
        prev = p;
        fill_image(u, &mut image)?;
        fill_depth(u, &mut depth)?;
        let inp = FrameInputs {
            image: &image,
            sparse_depth: &depth,
            pose: p,
            seq_start: f == 0 || u.ratio(1, 4)?,
        };
        let finite = |r: &Rigid| r.to_3x4().iter().all(|v| v.is_finite());
        // A non-finite pose (this frame's or the reference's) must never carry the state
        // through the warp while the motion limit is on.
        let must_not_carry = limited
            && !inp.seq_start
            && last_ok.is_some_and(|q| !finite(&q) || !finite(&p) || !finite(&q.inverse().mul(&p)));
        let r = eng.step(&inp);
        if verbose() {
            let res = r.as_ref().map(|l| l.len()).map_err(|e| *e);
            let fin = finite(&p);
            eprintln!(
                "{:?} {:?} frame {f}: {res:?} finite pose {fin} must-not-carry {must_not_carry}",
                cfg.precision, cfg.enc
            );
        }
        let ok = match r {
            Ok(labels) => {
                assert_eq!(labels.len(), cfg.grid(0).len());
                if let Some(bad) = labels.iter().find(|&&c| u16::from(c) >= cfg.classes) {
                    panic!("label {bad} out of range (precision {:?})", cfg.precision);
                }
                true
            }
            Err(e) => {
                let _ = format!("{e:?}");
                false
            }
        };
        if ok {
            last_ok = Some(p);
            let st = eng.last_state_start();
            if verbose() {
                eprintln!("  state {st:?}");
            }
            if must_not_carry {
                assert_ne!(
                    st,
                    StateStart::Carried,
                    "a non-finite motion carried the state"
                );
            }
        }
    }
    if cfg.precision == Precision::F32 && u.ratio(1, 16)? {
        let mut logits = vec![0f32; usize::from(cfg.classes) * cfg.grid(0).len()];
        let _ = eng.logits_f32(&mut logits);
    }
    Ok(())
}

fuzz_target!(init: { models(); }, |data: &[u8]| {
    let mut arena = match ARENA.lock() {
        Ok(a) => a,
        Err(p) => p.into_inner(),
    };
    let mut u = Unstructured::new(data);
    let _ = run(&mut u, &mut arena);
});
