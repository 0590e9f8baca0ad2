//! Real SemanticKITTI frames turned into engine inputs (image crop, sparse depth, LiDAR pose).
//!
//! One place that knows how a dataset frame becomes a [`slcf_core::graph::FrameInputs`], used
//! by quantization, evaluation, benchmarks and the firmware driver, so that all of them feed the
//! engine exactly the same bytes.

use slcf_core::camera::Camera;
use slcf_core::config::Config;
use slcf_core::graph::FrameInputs;
use slcf_core::pose::{velo_pose, Rigid};
use slcf_core::sparse_depth;

use crate::kitti::{Dataset, KittiError, Scan, Sequence};

/// Errors turning a dataset frame into engine inputs.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// Reading a SemanticKITTI file failed.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// The calibration or a pose is not a valid rigid transform / projection.
    #[error("sequence {seq}: {what}")]
    Geometry {
        /// The sequence.
        seq: String,
        /// What is wrong.
        what: String,
    },
    /// The frame is not in the sequence.
    #[error("sequence {seq}: frame {frame} is not present (frames: {available})")]
    MissingFrame {
        /// The sequence.
        seq: String,
        /// The frame asked for.
        frame: u32,
        /// The frames present.
        available: String,
    },
}

/// Everything constant over a sequence: camera, Tr and the camera-0 poses.
pub struct SequenceInputs {
    /// Sequence name ("09").
    pub name: String,
    /// `P2 * Tr` projection.
    pub camera: Camera,
    /// Velodyne-to-camera-0 transform.
    pub tr: Rigid,
    /// Camera-0 poses of every frame of the full sequence.
    pub poses: Vec<[f64; 12]>,
    /// Frames present on disk.
    pub frames: Vec<u32>,
    seq: Sequence,
}

/// One frame's engine inputs, owned.
pub struct FrameData {
    /// Frame number.
    pub frame: u32,
    /// RGB HWC at the configuration's image space.
    pub image: Vec<u8>,
    /// Sparse LiDAR depth in image space (1/256 m, 0 = none).
    pub sparse_depth: Vec<u16>,
    /// `T_velo(t)`.
    pub pose: Rigid,
    /// LiDAR points that were NaN/inf (skipped).
    pub nonfinite_points: usize,
}

impl FrameData {
    /// Borrowed engine inputs of this frame.
    pub fn inputs(&self, seq_start: bool) -> FrameInputs<'_> {
        FrameInputs {
            image: &self.image,
            sparse_depth: &self.sparse_depth,
            pose: self.pose,
            seq_start,
        }
    }
}

impl SequenceInputs {
    /// Opens sequence `name` of `data`: calibration, poses, frame list.
    pub fn open(data: &Dataset, name: &str) -> Result<Self, FrameError> {
        let seq = data.sequence(name)?.clone();
        let calib = seq.calib()?;
        let geo = |what: String| FrameError::Geometry {
            seq: name.to_string(),
            what,
        };
        let tr = Rigid::from_3x4(&calib.tr).map_err(|e| geo(format!("Tr: {e:?}")))?;
        let camera =
            Camera::from_rigid(&calib.p2(), &tr).map_err(|e| geo(format!("P2/Tr: {e:?}")))?;
        let poses = seq.poses()?;
        Ok(SequenceInputs {
            name: name.to_string(),
            camera,
            tr,
            poses,
            frames: seq.frames().to_vec(),
            seq,
        })
    }

    /// The underlying dataset sequence.
    pub fn sequence(&self) -> &Sequence {
        &self.seq
    }

    /// `T_velo(frame)`.
    pub fn velo_pose(&self, frame: u32) -> Result<Rigid, FrameError> {
        let p = self.seq.pose_of(&self.poses, frame)?;
        let pose = Rigid::from_3x4(&p).map_err(|e| FrameError::Geometry {
            seq: self.name.clone(),
            what: format!("pose of frame {frame}: {e:?}"),
        })?;
        Ok(velo_pose(&pose, &self.tr))
    }

    /// Loads frame `frame` as engine inputs for configuration `cfg`.
    pub fn load(&self, cfg: &Config, frame: u32) -> Result<FrameData, FrameError> {
        self.load_with_scan(cfg, frame).map(|(data, _)| data)
    }

    /// [`Self::load`], also handing back the LiDAR scan it read (for a caller that needs the
    /// points themselves, e.g. training's pixel labels, without reading the file again).
    pub fn load_with_scan(
        &self,
        cfg: &Config,
        frame: u32,
    ) -> Result<(FrameData, Scan), FrameError> {
        if !self.seq.has_frame(frame) {
            return Err(FrameError::MissingFrame {
                seq: self.name.clone(),
                frame,
                available: format!("{:?}", self.frames),
            });
        }
        let img = self.seq.image(frame)?.network_input(cfg.img_div)?;
        let scan = self.seq.scan(frame)?;
        let flat: Vec<f32> = scan.points.iter().flatten().copied().collect();
        let mut sparse = vec![0u16; cfg.image().len()];
        let stats =
            sparse_depth::project_scan(&self.camera, &flat, cfg.img_div as usize, &mut sparse)
                .map_err(|e| FrameError::Geometry {
                    seq: self.name.clone(),
                    what: format!("frame {frame}: sparse depth: {e:?}"),
                })?;
        let data = FrameData {
            frame,
            image: img.rgb,
            sparse_depth: sparse,
            pose: self.velo_pose(frame)?,
            nonfinite_points: stats.nonfinite,
        };
        Ok((data, scan))
    }
}
