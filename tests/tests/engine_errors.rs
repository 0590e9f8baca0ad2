//! Engine construction and frame-input errors: typed, never a panic, state untouched.

use slcf_core::camera::Camera;
use slcf_core::config::{Precision, SLCF_T};
use slcf_core::graph::{Engine, EngineError, FrameInputs};
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_core::pose::Rigid;
use slcf_host::model_io::AlignedModelBytes;
use slcf_host::synth::random_f32_model;

fn camera() -> Camera {
    // Any valid projection will do here.
    slcf_host::synth::kitti_camera()
}

#[test]
fn short_arena_is_arena_too_small_with_both_sizes() {
    let bytes = AlignedModelBytes::from_slice(&random_f32_model(&SLCF_T, 1).unwrap());
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    assert_eq!(model.precision(), Precision::F32);
    let needed = arena_len(model.config());
    let mut arena = vec![0u8; needed - 1];
    match Engine::new(&model, &mut arena, &camera()) {
        Err(EngineError::ArenaTooSmall { needed: n, got }) => {
            assert_eq!(n, needed);
            assert_eq!(got, needed - 1);
        }
        other => panic!("expected ArenaTooSmall, got {:?}", other.err()),
    }
    // Exactly arena_len works, even from a misaligned start.
    let mut big = vec![0u8; needed + 3];
    assert!(Engine::new(&model, &mut big[3..], &camera()).is_ok());
}

#[test]
fn wrong_input_sizes_are_errors_and_keep_the_state() {
    let bytes = AlignedModelBytes::from_slice(&random_f32_model(&SLCF_T, 2).unwrap());
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut eng = Engine::new(&model, &mut arena, &camera()).unwrap();
    let img = vec![100u8; 3 * cfg.image().len()];
    let depth = vec![0u16; cfg.image().len()];
    let good = FrameInputs {
        image: &img,
        sparse_depth: &depth,
        pose: Rigid::identity(),
        seq_start: true,
    };
    eng.step(&good).unwrap();
    let h = eng.hidden_bytes(0).to_vec();
    let bad_img = FrameInputs {
        image: &img[1..],
        ..good
    };
    assert_eq!(
        eng.step(&bad_img).err(),
        Some(EngineError::ImageLen {
            expected: img.len(),
            got: img.len() - 1
        })
    );
    let bad_depth = FrameInputs {
        sparse_depth: &depth[..10],
        ..good
    };
    assert_eq!(
        eng.step(&bad_depth).err(),
        Some(EngineError::DepthLen {
            expected: depth.len(),
            got: 10
        })
    );
    assert_eq!(
        eng.hidden_bytes(0),
        &h[..],
        "a rejected frame changed the hidden state"
    );
    assert_eq!(eng.frames(), 1);
    let mut wrong = vec![0u8; 5];
    assert!(matches!(
        eng.labels_full(&mut wrong),
        Err(EngineError::OutputLen { .. })
    ));
}

/// A frame whose pose moved more than [`MotionLimit::DEFAULT`] from the previous one starts
/// from the learned initial state (bit for bit what `seq_start` gives) and says so; a normal
/// motion carries the state; with the limit off, the same jump is warped.
#[test]
fn pose_jump_resets_the_hidden_state() {
    use slcf_core::graph::{MotionLimit, StateStart};
    let bytes = AlignedModelBytes::from_slice(&random_f32_model(&SLCF_T, 3).unwrap());
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let img: Vec<u8> = (0..3 * cfg.image().len()).map(|i| (i * 7) as u8).collect();
    let depth: Vec<u16> = (0..cfg.image().len())
        .map(|i| if i % 9 == 0 { 2000 + i as u16 } else { 0 })
        .collect();
    let at = |x: f64, yaw_deg: f64| {
        let (s, c) = yaw_deg.to_radians().sin_cos();
        Rigid::from_3x4(&[c, -s, 0.0, x, s, c, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]).unwrap()
    };
    let frame = |pose, seq_start| FrameInputs {
        image: &img,
        sparse_depth: &depth,
        pose,
        seq_start,
    };
    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut eng = Engine::new(&model, &mut arena, &camera()).unwrap();
    assert_eq!(eng.last_state_start(), StateStart::None);
    eng.step(&frame(at(0.0, 0.0), true)).unwrap();
    assert_eq!(eng.last_state_start(), StateStart::Initial);
    let fresh = eng.labels().to_vec();
    let fresh_h = eng.hidden_bytes(0).to_vec();
    // 2 m and 5 degrees: carried (the state is warped and fused, so h1 changes).
    eng.step(&frame(at(2.0, 5.0), false)).unwrap();
    assert_eq!(eng.last_state_start(), StateStart::Carried);
    assert_ne!(eng.hidden_bytes(0), &fresh_h[..]);
    // 50 m: a jump; the result equals a fresh start on the same inputs.
    eng.step(&frame(at(52.0, 5.0), false)).unwrap();
    assert_eq!(eng.last_state_start(), StateStart::PoseJump);
    assert_eq!(eng.labels(), &fresh[..]);
    assert_eq!(eng.hidden_bytes(0), &fresh_h[..]);
    // 60 degrees of yaw in place: a jump too.
    eng.step(&frame(at(52.0, 65.0), false)).unwrap();
    assert_eq!(eng.last_state_start(), StateStart::PoseJump);
    // Just inside the limit (9.9 m, 44 degrees): carried.
    eng.step(&frame(at(61.9, 21.0), false)).unwrap();
    assert_eq!(eng.last_state_start(), StateStart::Carried);
    // Limit off: the 50 m jump is warped (the state is carried).
    eng.set_motion_limit(None);
    eng.step(&frame(at(111.9, 21.0), false)).unwrap();
    assert_eq!(eng.last_state_start(), StateStart::Carried);
    eng.set_motion_limit(Some(MotionLimit::DEFAULT));
    // A failed step changes neither the state nor its report.
    let bad = FrameInputs {
        image: &img[1..],
        ..frame(at(0.0, 0.0), false)
    };
    assert!(eng.step(&bad).is_err());
    assert_eq!(eng.last_state_start(), StateStart::Carried);
}

/// The painted-arena high-water never exceeds the plan and does not grow after the first frame.
#[test]
fn painted_arena_high_water_is_within_the_plan_and_stable() {
    use slcf_core::graph::ARENA_PAINT;
    let bytes = AlignedModelBytes::from_slice(&random_f32_model(&SLCF_T, 4).unwrap());
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let mut arena = vec![ARENA_PAINT; arena_len(&cfg) + 64];
    let mut eng = Engine::new(&model, &mut arena, &camera()).unwrap();
    let img = vec![90u8; 3 * cfg.image().len()];
    let depth = vec![1500u16; cfg.image().len()];
    let mut hw = Vec::new();
    for i in 0..3 {
        eng.step(&FrameInputs {
            image: &img,
            sparse_depth: &depth,
            pose: Rigid::identity(),
            seq_start: i == 0,
        })
        .unwrap();
        hw.push(eng.arena_high_water());
    }
    let used = eng.plan().used_len();
    assert!(hw[0] > used / 2, "high-water {hw:?} vs plan {used}");
    assert!(
        hw.iter().all(|&h| h <= used),
        "high-water {hw:?} > plan {used}"
    );
    // Both hidden-state buffers have been written after two frames: no growth after that.
    assert_eq!(hw[1], hw[2], "{hw:?}");
}
