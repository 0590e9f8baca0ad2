//! The accumulated ground-truth builder of docs/conventions.md ("Ground truth without `voxels/*.label`") (`slcf gt`).
//!
//! For frame N: the labelled scans N..=N+K that exist (K = 70 by default, the official
//! generator's horizon) are each filtered in their own LiDAR frame with the voxelizer's point
//! filter ([`crate::voxelize::filter_point`]), moved into frame N's LiDAR frame by the f64
//! transform `T_velo(N)^-1 * T_velo(j)` (`T_velo = Tr^-1 * Pose * Tr`), rounded to f32 and
//! voxelized with [`slcf_core::grid::Grid::index_of`]. Each voxel takes the majority raw label
//! of its points (ties to the smallest id). The `.label` written holds these raw ids (0 =
//! empty), as SemanticKITTI does; the training / evaluation volume
//! ([`GroundTruth::classes`]) maps them with `learning_map` by the voxel rule (0 stays 0, other
//! ids mapping to 0 become 255) and sets the invalid voxels to 255.
//!
//! The invalid mask is the frame's real `voxels/NNNNNN.invalid` when present; otherwise it is
//! computed as the official generator does ([`trace`]): not occupied, and hidden from the sensor
//! position of every accumulated scan. The computed one is available for every frame
//! ([`GroundTruth::computed_invalid`]) so the two can be compared.
//!
//! Figures from this ground truth are "accumulated-GT" (at most the scans present, e.g. 10 in
//! kitti-mini instead of the official 70): never report them as official.
pub mod trace;

use std::path::{Path, PathBuf};

use slcf_core::classes::{voxel_class, IGNORE};
use slcf_core::grid::FULL_LEN;
use slcf_core::pose::{velo_pose, PoseError, Rigid};

use crate::kitti::voxels::{write_packed, write_voxel_labels};
use crate::kitti::{KittiError, Sequence, VoxelKind};
use crate::voxelize::{pack, unpack, PointStats, Votes, VoxelizeError};

/// The official generator's horizon: the scans following frame N that are accumulated.
pub const DEFAULT_HORIZON: u32 = 70;

/// Errors of the ground-truth builder.
#[derive(Debug, thiserror::Error)]
pub enum GtError {
    /// Reading or writing a file failed.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// The voxelizer rejected its input.
    #[error(transparent)]
    Voxelize(#[from] VoxelizeError),
    /// A pose line (or `Tr`) is not a finite rigid transform.
    #[error("{}: frame {frame}: not a rigid transform: {err:?}", path.display())]
    Pose {
        /// `poses.txt` or `calib.txt`.
        path: PathBuf,
        /// The frame whose pose (or `Tr`, frame of the request) is bad.
        frame: u32,
        /// What is wrong with it.
        err: PoseError,
    },
    /// None of the scans N..=N+K has a point-label file.
    #[error("sequence {seq}: no labelled scan in frames {frame}..={last}")]
    NoLabels {
        /// The sequence.
        seq: String,
        /// Frame N.
        frame: u32,
        /// Last frame looked at.
        last: u32,
    },
}

/// Options of [`build`].
#[derive(Clone, Debug)]
pub struct GtOptions {
    /// K: scans N..=N+K are accumulated where they exist (default [`DEFAULT_HORIZON`]).
    pub horizon: u32,
    /// Replaces the calibration's `Tr` (3x4 row-major); tests use it to show that a wrong `Tr`
    /// puts accumulated voxels into the real `.invalid`.
    pub tr_override: Option<[f64; 12]>,
}

impl Default for GtOptions {
    fn default() -> Self {
        GtOptions {
            horizon: DEFAULT_HORIZON,
            tr_override: None,
        }
    }
}

/// Where the invalid mask applied by [`GroundTruth::classes`] comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InvalidSource {
    /// The frame's real `voxels/NNNNNN.invalid`.
    Real,
    /// Computed from the accumulated occupancy and the sensor positions ([`trace`]).
    Computed,
}

/// The accumulated ground truth of one frame on the 1:1 grid (all volumes in flat order).
#[derive(Clone, Debug)]
pub struct GroundTruth {
    /// Frame N.
    pub frame: u32,
    /// The labelled scans accumulated, ascending (N first when it is labelled).
    pub frames_used: Vec<u32>,
    /// Majority raw semantic id per voxel (0 = empty or majority unlabelled).
    pub raw: Vec<u16>,
    /// 1 where at least one accumulated point fell, whatever its label.
    pub occupied: Vec<u8>,
    /// Sensor origin of every accumulated scan in frame N's LiDAR frame, metres.
    pub sensors: Vec<[f32; 3]>,
    /// The real `.invalid` of frame N unpacked (1 = invalid), when the file exists.
    pub real_invalid: Option<Vec<u8>>,
    /// Point counts over all accumulated scans.
    pub stats: PointStats,
}

fn rigid(path: &Path, frame: u32, m: &[f64; 12]) -> Result<Rigid, GtError> {
    Rigid::from_3x4(m).map_err(|err| GtError::Pose {
        path: path.into(),
        frame,
        err,
    })
}

/// Accumulates the ground truth of `frame` (see the module docs). `on_scan` is called after
/// each scan with the frame number (progress reporting).
pub fn build(
    seq: &Sequence,
    frame: u32,
    opts: &GtOptions,
    on_scan: &mut dyn FnMut(u32),
) -> Result<GroundTruth, GtError> {
    if !seq.has_frame(frame) {
        // Reading the scan yields the typed MissingFrame error.
        seq.scan(frame)?;
    }
    let calib = seq.calib()?;
    let tr = rigid(
        &seq.calib_path(),
        frame,
        opts.tr_override.as_ref().unwrap_or(&calib.tr),
    )?;
    let poses = seq.poses()?;
    let pose_n = rigid(&seq.poses_path(), frame, &seq.pose_of(&poses, frame)?)?;
    let inv_n = velo_pose(&pose_n, &tr).inverse();
    let last = frame.saturating_add(opts.horizon);
    let mut votes = Votes::new();
    let mut frames_used = Vec::new();
    let mut sensors = Vec::new();
    for &j in seq.frames().iter().filter(|&&j| j >= frame && j <= last) {
        if !seq.has_labels(j) {
            continue;
        }
        let scan = seq.scan(j)?;
        let labels = seq.labels(j, scan.len())?;
        let pose_j = rigid(&seq.poses_path(), j, &seq.pose_of(&poses, j)?)?;
        let to_n = inv_n.mul(&velo_pose(&pose_j, &tr));
        votes.add_scan(&scan, labels.as_deref(), Some(&to_n))?;
        let t = to_n.t();
        sensors.push([t[0] as f32, t[1] as f32, t[2] as f32]);
        frames_used.push(j);
        on_scan(j);
    }
    if frames_used.is_empty() {
        return Err(GtError::NoLabels {
            seq: seq.name().into(),
            frame,
            last,
        });
    }
    let real_invalid = match seq.voxel_packed(frame, VoxelKind::Invalid)? {
        Some(p) => Some(unpack(&p)?),
        None => None,
    };
    let r = votes.resolve();
    Ok(GroundTruth {
        frame,
        frames_used,
        raw: r.majority,
        occupied: r.occupied,
        sensors,
        real_invalid,
        stats: r.stats,
    })
}

impl GroundTruth {
    /// The invalid mask computed from the accumulated occupancy and sensors ([`trace`]), 1 =
    /// invalid; available whether or not the frame has a real one.
    pub fn computed_invalid(&self) -> Vec<u8> {
        trace::compute_invalid(&self.occupied, &self.sensors)
    }

    /// The invalid mask applied: the real one when present, else the computed one.
    pub fn invalid(&self) -> (Vec<u8>, InvalidSource) {
        match &self.real_invalid {
            Some(r) => (r.clone(), InvalidSource::Real),
            None => (self.computed_invalid(), InvalidSource::Computed),
        }
    }

    /// The 20-class volume for training and evaluation: `voxel_class(raw)` (0 empty, 1..=19,
    /// 255 for ids mapping to 0), and 255 on every voxel of `invalid` (1 = invalid).
    pub fn classes_with(&self, invalid: &[u8]) -> Vec<u8> {
        self.raw
            .iter()
            .zip(invalid)
            .map(|(&r, &inv)| if inv != 0 { IGNORE } else { voxel_class(r) })
            .collect()
    }

    /// [`GroundTruth::classes_with`] the applied invalid mask ([`GroundTruth::invalid`]).
    pub fn classes(&self) -> Vec<u8> {
        self.classes_with(&self.invalid().0)
    }

    /// Number of voxels with a non-zero majority raw id.
    pub fn labelled_voxels(&self) -> usize {
        self.raw.iter().filter(|&&r| r != 0).count()
    }

    /// Writes the raw-id `.label` (u16, 0 = empty) to `label_path` and the packed invalid mask
    /// `invalid` (1 = invalid) next to it with the extension `.invalid`. Returns the `.invalid`
    /// path.
    pub fn write(&self, label_path: &Path, invalid: &[u8]) -> Result<PathBuf, GtError> {
        write_voxel_labels(label_path, &self.raw)?;
        let inv_path = label_path.with_extension("invalid");
        let packed = if invalid.len() == FULL_LEN {
            pack(invalid)?
        } else {
            Vec::new()
        };
        write_packed(&inv_path, &packed)?;
        Ok(inv_path)
    }
}

/// Histogram of a class volume: voxels per class 0..=19 (index 20 counts 255).
pub fn class_histogram(classes: &[u8]) -> [usize; 21] {
    let mut h = [0usize; 21];
    for &c in classes {
        let i = if c == IGNORE {
            20
        } else {
            usize::from(c).min(20)
        };
        if let Some(v) = h.get_mut(i) {
            *v += 1;
        }
    }
    h
}
