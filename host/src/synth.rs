//! Random-weight models (He-initialised), for tests and benchmarks that need a structurally
//! valid `.slcf` file before or besides the trained one. Never shipped as a trained model.
//! Also a fixed KITTI camera ([`kitti_camera`]) for the same uses without a dataset.
use rand::{Rng, SeedableRng};
use slcf_core::camera::Camera;
use slcf_core::config::{Config, Precision, LAYERS};
use slcf_core::model::TensorId;

use crate::model_io::{ModelWriter, TensorData, WriteError};

/// A float (f32) model of `cfg` with He-normal-ish uniform weights, small biases and initial
/// states, from a fixed seed.
pub fn random_f32_model(cfg: &Config, seed: u64) -> Result<Vec<u8>, WriteError> {
    let cfg = Config {
        precision: Precision::F32,
        ..*cfg
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut tensors: Vec<(TensorId, Vec<f32>)> = Vec::new();
    for l in LAYERS {
        let s = cfg.conv(l);
        let fan_in = s.weights_per_out() as f32;
        let a = (6.0 / fan_in).sqrt();
        let w: Vec<f32> = (0..s.weight_len()).map(|_| rng.gen_range(-a..a)).collect();
        let b: Vec<f32> = (0..s.cout).map(|_| rng.gen_range(-0.05..0.05)).collect();
        tensors.push((TensorId::Weight(l), w));
        tensors.push((TensorId::Bias(l), b));
    }
    for (level, id) in [(0, TensorId::H1Init), (1, TensorId::H2Init)] {
        let v: Vec<f32> = (0..cfg.init_len(level))
            .map(|_| rng.gen_range(0.0..0.5))
            .collect();
        tensors.push((id, v));
    }
    let mut w = ModelWriter::new(cfg, None);
    for (id, v) in &tensors {
        w.add(*id, TensorData::F32(v));
    }
    w.finish()
}

/// KITTI odometry 04-10 `P2` and `Tr` (rounded; they live in the core, for its examples).
pub use slcf_core::camera::{KITTI_P2, KITTI_TR};

/// The KITTI camera of [`KITTI_P2`] and [`KITTI_TR`]: a valid projection for tests, fuzzing
/// and benchmarks that need a camera but no dataset.
pub fn kitti_camera() -> Camera {
    match Camera::new(&KITTI_P2, &KITTI_TR) {
        Ok(c) => c,
        Err(e) => panic!("the built-in KITTI camera is invalid: {e:?}"),
    }
}
