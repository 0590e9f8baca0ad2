//! Ground truth for training and validation, from the project's GT builder ([`crate::gt`]):
//! the accumulated 1:1 class volume (20 classes, 255 unknown, the real or computed `.invalid`
//! applied) and the single-scan occupancy of the frame (every kept point's voxel,
//! [`crate::voxelize::voxelize_scan`] without labels), the geometry-only baseline.

use crate::gt::{self, GtOptions};
use crate::kitti::Sequence;
use crate::voxelize::{unpack, voxelize_scan};

/// Ground truth of one frame.
pub struct FrameGt {
    /// 1:1 labels (0..20, 255).
    pub labels: Vec<u8>,
    /// Single-scan occupancy (0/1) at 1:1: every kept point's voxel.
    pub scan_occupancy: Vec<u8>,
}

/// Builds the ground truth of `frame` (all labelled scans from `frame` on, up to the official
/// horizon of 70, that the sequence holds).
pub fn build(seq: &Sequence, frame: u32) -> Result<FrameGt, String> {
    let g = gt::build(seq, frame, &GtOptions::default(), &mut |_| {}).map_err(|e| e.to_string())?;
    let labels = g.classes();
    let scan = seq.scan(frame).map_err(|e| e.to_string())?;
    let (packed, _) = voxelize_scan(&scan, None).map_err(|e| e.to_string())?;
    let scan_occupancy = unpack(&packed).map_err(|e| e.to_string())?;
    Ok(FrameGt {
        labels,
        scan_occupancy,
    })
}
