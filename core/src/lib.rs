//! slcf-core: a `no_std`, heap-free engine for SLCF-Net-style semantic scene completion.
//!
//! One camera image, one LiDAR scan and the vehicle pose per frame go in; a 3D voxel map of the
//! 20 SemanticKITTI classes comes out, frame after frame, with a recurrent hidden state warped
//! from one frame to the next. The network (SLCF-S, or the smaller SLCF-T for Cortex-M7 class
//! MCUs) and its weights come in a `.slcf` model file; the engine runs it in f32, f16 or int8
//! fixed point (the int8 path is bit-exact across x86-64, aarch64 and thumbv7em).
//!
//! Everything here writes into caller-provided slices and reports wrong sizes as typed errors;
//! nothing allocates and nothing reachable from input panics. The conventions (units, layouts,
//! the arena schedule, tensor names) are in the repository's `docs/contracts.md`.
//!
//! # Embedding the engine
//!
//! The caller owns every buffer. [`plan::arena_len`] is a `const fn` of the configuration, so
//! the arena can be a `static` sized at compile time (see `examples/embed.rs` for a `no_std`
//! build with a static arena). Per frame: project the LiDAR points into a sparse-depth image
//! ([`sparse_depth::project_scan`]), then [`graph::Engine::step`] with the RGB image and the
//! pose; it returns the labels of the L1 grid (one `u8` class per voxel, flat index
//! `(x * Y + y) * Z + z`). What each buffer costs, in bytes (SLCF-S int8 / SLCF-T int8,
//! measured by `cargo run --release -p slcf-core --example embed` and `slcf budget`): the arena
//! 11,272,256 / 1,348,352; the image `3 * h * w` 1,354,200 / 338,550; the sparse depth
//! `2 * h * w` 902,800 / 225,700; the scan 16 per point (a 64-beam scan: ~120,000 points); the
//! shipped SLCF-S int8 model file 100,804 (f32: 378,036); on the stack [`model::ModelFile`]
//! 2,512 and [`graph::Engine`] 1,080 (x86-64).
//!
//! ```
//! use slcf_core::camera::{Camera, KITTI_P2, KITTI_TR};
//! use slcf_core::graph::{Engine, EngineError, FrameInputs, StateStart};
//! use slcf_core::model::{Aligned16, ModelError, ModelFile};
//! use slcf_core::plan::arena_len;
//! use slcf_core::pose::{PoseError, Rigid};
//! use slcf_core::sparse_depth::project_scan;
//!
//! fn main() -> Result<(), String> {
//!     // The model: a `.slcf` file on a 16-byte boundary (in flash on a target). `parse`
//!     // checks everything once (CRC, configuration, every tensor's type and length).
//!     static MODEL: &Aligned16<[u8]> = &Aligned16(*include_bytes!("../../models/slcf-s.int8.slcf"));
//!     let model = ModelFile::parse(&MODEL.0).map_err(|e| format!("model: {e:?}"))?;
//!     let cfg = *model.config();
//!
//!     // The arena: `arena_len` bytes owned by the caller (a `static` on a target).
//!     let mut arena = vec![0u8; arena_len(&cfg)];
//!
//!     // The camera of the sequence: KITTI's P2 and Tr (LiDAR to camera 0), 3x4 row-major
//!     // (here the constants of KITTI's drives 04-10; yours come from your calibration).
//!     let (p2, tr) = (KITTI_P2, KITTI_TR);
//!     let camera = Camera::new(&p2, &tr).map_err(|e| format!("camera: {e:?}"))?;
//!     let mut engine = Engine::new(&model, &mut arena, &camera).map_err(|e| format!("engine: {e:?}"))?;
//!
//!     // Frame buffers: RGB u8 interleaved (HWC) at the network's image size (the top-left
//!     // 1220 x 370 crop of the camera image, divided by `img_div`), and the sparse depth.
//!     let img = cfg.image();
//!     let image = vec![128u8; 3 * img.h * img.w];
//!     let mut depth = vec![0u16; img.h * img.w];
//!     // A LiDAR scan: x y z remission per point, metres, LiDAR frame (here: flat ground).
//!     let mut scan = Vec::new();
//!     for i in 0..4000 {
//!         let (x, y) = (5.0 + (i / 80) as f32 * 0.7, -12.0 + (i % 80) as f32 * 0.3);
//!         scan.extend_from_slice(&[x, y, -1.73, 0.5]);
//!     }
//!
//!     // One step per frame. The pose is the LiDAR's in the world (`Tr^-1 * Pose * Tr` of KITTI's
//!     // camera pose); the engine warps its hidden state by the motion between frames.
//!     for frame in 0..2 {
//!         let stats = project_scan(&camera, &scan, usize::from(cfg.img_div), &mut depth)
//!             .map_err(|e| format!("scan: {e:?}"))?;
//!         assert!(stats.projected > 0);
//!         let pose = Rigid::translation([0.5 * frame as f64, 0.0, 0.0]);
//!         let inputs = FrameInputs { image: &image, sparse_depth: &depth, pose, seq_start: frame == 0 };
//!         let labels = engine.step(&inputs).map_err(|e| format!("frame {frame}: {e:?}"))?;
//!         // One class (0 = empty, 1..=19 semantic) per L1 voxel (SLCF-S: 128 x 128 x 16).
//!         assert_eq!(labels.len(), cfg.grid(0).len());
//!         assert!(labels.iter().all(|&c| usize::from(c) < usize::from(cfg.classes)));
//!     }
//!     assert_eq!(engine.last_state_start(), StateStart::Carried);
//!     // The labels at SemanticKITTI's 256 x 256 x 32 grid (nearest upsampling), for submission.
//!     let mut full = vec![0u8; 256 * 256 * 32];
//!     engine.labels_full(&mut full).map_err(|e| format!("labels: {e:?}"))?;
//!
//!     // Errors are typed values; a rejected frame changes nothing (resend it).
//!     let frames = engine.frames();
//!     let short = FrameInputs { image: &image[1..], sparse_depth: &depth, pose: Rigid::identity(), seq_start: false };
//!     assert!(matches!(engine.step(&short), Err(EngineError::ImageLen { .. })));
//!     assert_eq!(engine.frames(), frames);
//!     let mut small = [0u8; 1024];
//!     assert!(matches!(Engine::new(&model, &mut small, &camera), Err(EngineError::ArenaTooSmall { .. })));
//!     assert!(matches!(ModelFile::parse(&MODEL.0[..100]), Err(ModelError::Truncated { .. })));
//!     let sheared = [1.0, 0.5, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
//!     assert_eq!(Rigid::from_3x4(&sheared), Err(PoseError::NotRigid));
//!     Ok(())
//! }
//! ```
//!
//! # Modules
//!
//! Layering, bottom up:
//!
//! - [`config`]: the network configuration and its layer list (the contract for all crates);
//! - geometry: [`grid`], [`bits`], [`pose`], [`camera`], [`fov`], [`sparse_depth`], [`warp`];
//! - labels: [`classes`];
//! - numerics: [`kernels`] (reference + optimized), [`depth_prior`], [`gdp`];
//! - evaluation: [`metrics`] (confusion matrices, IoU/mIoU, consistency);
//! - the engine: [`model`] (file format), [`plan`] (arena), [`graph`] (the recurrent network).
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(missing_docs)]
// Only the optimized kernels (`kernels::x86`, `kernels::neon`, `kernels::m7`) may use
// `unsafe`; every other module forbids it, and `clippy::undocumented_unsafe_blocks` is denied
// (`Cargo.toml`).
#![deny(unsafe_code)]

#[forbid(unsafe_code)]
pub mod bits;
#[forbid(unsafe_code)]
pub mod camera;
#[forbid(unsafe_code)]
pub mod classes;
#[forbid(unsafe_code)]
pub mod config;
#[forbid(unsafe_code)]
pub mod depth_prior;
#[forbid(unsafe_code)]
pub mod fov;
#[forbid(unsafe_code)]
pub mod gdp;
#[forbid(unsafe_code)]
pub mod graph;
#[forbid(unsafe_code)]
pub mod grid;
pub mod kernels;
#[forbid(unsafe_code)]
pub mod metrics;
#[forbid(unsafe_code)]
pub mod model;
#[forbid(unsafe_code)]
pub mod plan;
#[forbid(unsafe_code)]
pub mod pose;
#[forbid(unsafe_code)]
pub mod sparse_depth;
#[forbid(unsafe_code)]
pub mod warp;

/// Test-only: skips the calling test for `why`, printing `skipping: WHY` and appending
/// `slcf_core<TAB>WHY` to `$SLCF_SKIP_LOG` when set (the skip log that `cargo xtask test`
/// summarises; the same format as `slcf_tests::log_skip`). The caller returns after it.
#[cfg(test)]
pub(crate) fn test_skip(why: &str) {
    use std::io::Write;
    std::eprintln!("skipping: {why}");
    if let Some(log) = std::env::var_os("SLCF_SKIP_LOG") {
        let line = std::format!("slcf_core\t{why}\n");
        let _ = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .and_then(|mut f| f.write_all(line.as_bytes()));
    }
}
