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
    // KITTI 04-10 P2 and Tr (rounded); any valid projection will do here.
    let p2 = [
        707.0912,
        0.0,
        601.8873,
        46.88783,
        0.0,
        707.0912,
        183.1104,
        0.1178601,
        0.0,
        0.0,
        1.0,
        0.006203894,
    ];
    let tr = [
        -0.001857739,
        -0.9999659,
        -0.008039975,
        -0.004784029,
        -0.006481465,
        0.008051860,
        -0.9999466,
        -0.07337429,
        0.9999773,
        -0.001805528,
        -0.006496203,
        -0.3339968,
    ];
    Camera::new(&p2, &tr).unwrap()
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
