//! Ground truth for training: 1:1 labels (20 classes, 255 unknown) and the single-scan
//! occupancy of a frame.
//!
//! TEMPORARY adaptor: until `crate::gt` (the project's GT builder) lands, this accumulates the
//! labelled scans of frame t and the following frames of the sequence (up to 9 more) into frame
//! t's LiDAR grid (points at 2.5-70 m from their own sensor, outside the ego box), takes the
//! majority raw label per voxel (ties to the smallest id), maps it with
//! `slcf_core::classes::voxel_class` (raw 0 -> 0, other ids mapping to 0 -> 255), and marks `voxels/*.invalid`
//! voxels 255 where that file exists.

use crate::kitti::{Dataset, Sequence, VoxelKind};

use super::prepare::{inv_rigid, mul44, to44};

/// Ground truth of one frame.
pub struct FrameGt {
    /// 1:1 labels (0..20, 255).
    pub labels: Vec<u8>,
    /// Single-scan occupancy (0/1) at 1:1: every kept point's voxel.
    pub scan_occupancy: Vec<u8>,
}

fn kept(p: &[f32; 4]) -> bool {
    let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    (2.5..=70.0).contains(&r) && !(p[0] > -2.0 && p[0] < 3.0 && p[1].abs() < 2.0)
}

fn voxel_of(p: [f32; 3]) -> Option<usize> {
    let ix = ((p[0] - 0.0) / 0.2).floor();
    let iy = ((p[1] - -25.6) / 0.2).floor();
    let iz = ((p[2] - -2.0) / 0.2).floor();
    if ix >= 0.0 && iy >= 0.0 && iz >= 0.0 && ix < 256.0 && iy < 256.0 && iz < 32.0 {
        Some((ix as usize * 256 + iy as usize) * 32 + iz as usize)
    } else {
        None
    }
}

/// Builds the ground truth of `frame`.
pub fn build(_ds: &Dataset, seq: &Sequence, frame: u32) -> Result<FrameGt, String> {
    let calib = seq.calib().map_err(|e| e.to_string())?;
    let poses = seq.poses().map_err(|e| e.to_string())?;
    let tr = to44(&calib.tr);
    let tv = |f: u32| -> Result<[f64; 16], String> {
        let p = seq.pose_of(&poses, f).map_err(|e| e.to_string())?;
        Ok(mul44(&mul44(&inv_rigid(&tr), &to44(&p)), &tr))
    };
    let t0inv = inv_rigid(&tv(frame)?);
    let n = 256 * 256 * 32;
    let mut counts: std::collections::HashMap<usize, Vec<(u16, u32)>> = std::collections::HashMap::new();
    let mut occ = vec![0u8; n];
    for f in seq.frames().iter().copied().filter(|&f| f >= frame && f < frame + 10) {
        let scan = seq.scan(f).map_err(|e| e.to_string())?;
        let Some(labels) = seq.labels(f, scan.len()).map_err(|e| e.to_string())? else {
            continue;
        };
        let m = mul44(&t0inv, &tv(f)?);
        for (p, &l) in scan.points.iter().zip(&labels) {
            if !crate::kitti::scan::is_finite_point(p) || !kept(p) {
                continue;
            }
            let q = if f == frame {
                [p[0], p[1], p[2]]
            } else {
                let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
                let r = |i: usize| (m[i * 4] * x + m[i * 4 + 1] * y + m[i * 4 + 2] * z + m[i * 4 + 3]) as f32;
                [r(0), r(1), r(2)]
            };
            if let Some(v) = voxel_of(q) {
                if f == frame {
                    occ[v] = 1;
                }
                let raw = crate::kitti::scan::semantic(l);
                let e = counts.entry(v).or_default();
                match e.iter_mut().find(|(id, _)| *id == raw) {
                    Some(c) => c.1 += 1,
                    None => e.push((raw, 1)),
                }
            }
        }
    }
    let mut labels = vec![0u8; n];
    for (v, hist) in counts {
        let mut best = (u16::MAX, 0u32);
        for &(id, c) in &hist {
            if c > best.1 || (c == best.1 && id < best.0) {
                best = (id, c);
            }
        }
        labels[v] = slcf_core::classes::voxel_class(best.0);
    }
    if let Some(inv) = seq.voxel_packed(frame, VoxelKind::Invalid).map_err(|e| e.to_string())? {
        for (v, l) in labels.iter_mut().enumerate() {
            if inv.get(v / 8).is_some_and(|b| b & (0x80 >> (v % 8)) != 0) {
                *l = 255;
            }
        }
    }
    Ok(FrameGt { labels, scan_occupancy: occ })
}
