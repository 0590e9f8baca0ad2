//! The single-scan voxelizer of docs/conventions.md ("Grid"): one LiDAR scan to the packed occupancy of
//! `voxels/NNNNNN.bin`, bit for bit as the official SemanticKITTI tooling writes it.
//!
//! Conventions (checked against every `voxels/*.bin` of kitti-mini, see `tests/voxelize_gt.rs`):
//!
//! - a point is used when its x, y, z are finite (others are skipped and counted);
//! - range is the 3D Euclidean norm `sqrt(x*x + y*y + z*z)` in f32, kept when
//!   `2.5 <= range <= 70` (both bounds inclusive, as the official `range < min || range > max`
//!   rejection);
//! - the ego-car box is rejected with strict inequalities: `-2 < x < 3 && |y| < 2`;
//! - the remission is not looked at;
//! - the voxel is [`Grid::index_of`] (`floor((p - min) / 0.2)` in f32), points outside the box
//!   are dropped;
//! - with point labels (lower 16 bits), a voxel is set when the majority raw label of its points
//!   is non-zero, ties going to the smallest id; without labels every kept point sets its voxel.
//!
//! The vote counting ([`Votes`]) is shared with the accumulated ground truth ([`crate::gt`]).
use slcf_core::bits;
use slcf_core::grid::{Grid, FULL_LEN};

use crate::kitti::scan::{is_finite_point, semantic};
use crate::kitti::{KittiError, Scan, Sequence};

/// Minimum kept range in metres (3D norm, inclusive).
pub const MIN_RANGE_M: f32 = 2.5;
/// Maximum kept range in metres (3D norm, inclusive).
pub const MAX_RANGE_M: f32 = 70.0;

/// Errors of the voxelizer.
#[derive(Debug, thiserror::Error)]
pub enum VoxelizeError {
    /// Reading the scan, its labels or a voxel file failed.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// Labels given for a scan with a different number of points.
    #[error("{labels} point labels for a scan of {points} points")]
    LabelCount {
        /// Labels given.
        labels: usize,
        /// Points in the scan.
        points: usize,
    },
    /// A core helper rejected a buffer size (a bug: sizes are fixed here).
    #[error("voxel buffer: {0}")]
    Buffer(String),
}

/// Why points were or were not voxelized (counts over one or more scans).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PointStats {
    /// Points read.
    pub points: usize,
    /// Points with a NaN or infinite coordinate (skipped).
    pub nonfinite: usize,
    /// Points closer than [`MIN_RANGE_M`] or farther than [`MAX_RANGE_M`].
    pub out_of_range: usize,
    /// Points inside the ego-car box.
    pub ego: usize,
    /// Kept points that fall outside the 256 x 256 x 32 box.
    pub outside_grid: usize,
    /// Points that voted for a voxel.
    pub voxelized: usize,
}

impl PointStats {
    /// Adds another set of counts.
    pub fn add(&mut self, o: &PointStats) {
        self.points += o.points;
        self.nonfinite += o.nonfinite;
        self.out_of_range += o.out_of_range;
        self.ego += o.ego;
        self.outside_grid += o.outside_grid;
        self.voxelized += o.voxelized;
    }
}

/// Why a point is rejected before voxelization.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// A coordinate is NaN or infinite.
    NonFinite,
    /// 3D range outside `[2.5, 70]` m.
    Range,
    /// Inside the ego-car box `-2 < x < 3, |y| < 2`.
    Ego,
}

/// The official point filter, in the scan's own LiDAR frame (see the module docs).
pub fn filter_point(p: &[f32; 4]) -> Result<(), Reject> {
    if !is_finite_point(p) {
        return Err(Reject::NonFinite);
    }
    let (x, y, z) = (p[0], p[1], p[2]);
    let range = (x * x + y * y + z * z).sqrt();
    if !(MIN_RANGE_M..=MAX_RANGE_M).contains(&range) {
        return Err(Reject::Range);
    }
    if x < 3.0 && x > -2.0 && y.abs() < 2.0 {
        return Err(Reject::Ego);
    }
    Ok(())
}

/// Label votes of points in voxels: collects `(flat voxel, raw semantic id)` pairs and resolves
/// them to the majority id per voxel (ties to the smallest id) and the occupancy.
#[derive(Clone, Debug, Default)]
pub struct Votes {
    keys: Vec<u64>,
    stats: PointStats,
}

/// The resolved votes of the 1:1 grid.
#[derive(Clone, Debug)]
pub struct Resolved {
    /// Majority raw semantic id per voxel, flat order; 0 where no point fell or the majority is 0.
    pub majority: Vec<u16>,
    /// 1 where at least one point fell (whatever its label), else 0; flat order.
    pub occupied: Vec<u8>,
    /// Counts of the points voted or rejected.
    pub stats: PointStats,
}

impl Votes {
    /// An empty set of votes.
    pub fn new() -> Votes {
        Votes::default()
    }

    /// Adds the points of a scan. Each point is filtered in the scan's own frame
    /// ([`filter_point`]), then moved by `xform` (e.g. into another frame; identity: `None`)
    /// and voxelized by [`Grid::index_of`]. `labels` (raw u32, lower 16 bits used) must have
    /// one entry per point; without labels every point votes 1 (occupancy only).
    pub fn add_scan(
        &mut self,
        scan: &Scan,
        labels: Option<&[u32]>,
        xform: Option<&slcf_core::pose::Rigid>,
    ) -> Result<PointStats, VoxelizeError> {
        if let Some(l) = labels {
            if l.len() != scan.len() {
                return Err(VoxelizeError::LabelCount {
                    labels: l.len(),
                    points: scan.len(),
                });
            }
        }
        let grid = Grid::full();
        let mut st = PointStats {
            points: scan.len(),
            ..PointStats::default()
        };
        self.keys.reserve(scan.len());
        for (i, p) in scan.points.iter().enumerate() {
            match filter_point(p) {
                Err(Reject::NonFinite) => st.nonfinite += 1,
                Err(Reject::Range) => st.out_of_range += 1,
                Err(Reject::Ego) => st.ego += 1,
                Ok(()) => {
                    let q = [p[0], p[1], p[2]];
                    let q = match xform {
                        Some(t) => t.transform_point_f32(q),
                        None => q,
                    };
                    match grid.flat_of(q) {
                        None => st.outside_grid += 1,
                        Some(flat) => {
                            let label = match labels {
                                Some(l) => l.get(i).map_or(0, |&v| semantic(v)),
                                None => 1,
                            };
                            self.keys.push(((flat as u64) << 16) | u64::from(label));
                            st.voxelized += 1;
                        }
                    }
                }
            }
        }
        self.stats.add(&st);
        Ok(st)
    }

    /// Counts so far.
    pub fn stats(&self) -> PointStats {
        self.stats
    }

    /// Resolves the votes: majority id per voxel (ties to the smallest id) and occupancy.
    pub fn resolve(mut self) -> Resolved {
        self.keys.sort_unstable();
        let mut majority = vec![0u16; FULL_LEN];
        let mut occupied = vec![0u8; FULL_LEN];
        let mut i = 0;
        let keys = &self.keys;
        while let Some(&k0) = keys.get(i) {
            let flat = (k0 >> 16) as usize;
            // Runs of equal keys are (voxel, label) counts; labels ascend within a voxel, so a
            // strictly greater count is needed to replace the best: ties keep the smallest id.
            let (mut best, mut best_n) = (0u16, 0usize);
            while let Some(&k) = keys.get(i) {
                if (k >> 16) as usize != flat {
                    break;
                }
                let mut n = 0;
                while keys.get(i) == Some(&k) {
                    n += 1;
                    i += 1;
                }
                if n > best_n {
                    best_n = n;
                    best = (k & 0xFFFF) as u16;
                }
            }
            if let (Some(m), Some(o)) = (majority.get_mut(flat), occupied.get_mut(flat)) {
                *m = best;
                *o = 1;
            }
        }
        Resolved {
            majority,
            occupied,
            stats: self.stats,
        }
    }
}

/// The single-scan occupancy: packed bits (MSB first) of the voxels whose majority label is
/// non-zero, or with `labels = None` of every voxel a kept point falls in.
pub fn voxelize_scan(
    scan: &Scan,
    labels: Option<&[u32]>,
) -> Result<(Vec<u8>, PointStats), VoxelizeError> {
    let mut v = Votes::new();
    v.add_scan(scan, labels, None)?;
    let r = v.resolve();
    let set: Vec<u8> = r.majority.iter().map(|&m| u8::from(m != 0)).collect();
    Ok((pack(&set)?, r.stats))
}

/// Packs one byte per voxel (non-zero = set) of the 1:1 grid into the `.bin` layout.
pub fn pack(set: &[u8]) -> Result<Vec<u8>, VoxelizeError> {
    let mut out = vec![0u8; bits::packed_len(set.len())];
    bits::pack(set, &mut out).map_err(|e| VoxelizeError::Buffer(format!("{e:?}")))?;
    Ok(out)
}

/// Unpacks a `.bin`/`.invalid`/`.occluded` file's bytes to one 0/1 byte per voxel of the 1:1 grid.
pub fn unpack(packed: &[u8]) -> Result<Vec<u8>, VoxelizeError> {
    let mut out = vec![0u8; FULL_LEN];
    bits::unpack(packed, &mut out).map_err(|e| VoxelizeError::Buffer(format!("{e:?}")))?;
    Ok(out)
}

/// Voxelizes frame `frame` of a sequence: its scan with its point labels when present (and
/// `use_labels`), as `slcf voxelize` does. Returns the packed occupancy and the point counts.
pub fn voxelize_frame(
    seq: &Sequence,
    frame: u32,
    use_labels: bool,
) -> Result<(Vec<u8>, PointStats), VoxelizeError> {
    let scan = seq.scan(frame)?;
    let labels = if use_labels {
        seq.labels(frame, scan.len())?
    } else {
        None
    };
    voxelize_scan(&scan, labels.as_deref())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x: f32, y: f32, z: f32) -> [f32; 4] {
        [x, y, z, 0.0]
    }

    #[test]
    fn filter_bounds() {
        assert_eq!(filter_point(&pt(2.5, 0.0, 0.0)), Err(Reject::Ego));
        assert_eq!(filter_point(&pt(3.0, 0.0, 0.0)), Ok(()));
        assert_eq!(
            filter_point(&pt(0.0, 2.0, 1.5)),
            Ok(()),
            "|y| = 2 is outside the box"
        );
        assert_eq!(
            filter_point(&pt(-2.0, 1.5, 0.0)),
            Ok(()),
            "x = -2 is outside the box"
        );
        assert_eq!(
            filter_point(&pt(0.0, 0.0, 2.5)),
            Err(Reject::Ego),
            "range 2.5 is kept"
        );
        assert_eq!(filter_point(&pt(0.0, 0.0, 2.49)), Err(Reject::Range));
        assert_eq!(filter_point(&pt(70.0, 0.0, 0.0)), Ok(()));
        assert_eq!(filter_point(&pt(70.01, 0.0, 0.0)), Err(Reject::Range));
        assert_eq!(
            filter_point(&pt(f32::NAN, 0.0, 0.0)),
            Err(Reject::NonFinite)
        );
        assert_eq!(
            filter_point(&pt(1.0, f32::INFINITY, 0.0)),
            Err(Reject::NonFinite)
        );
    }

    #[test]
    fn majority_ties_to_smallest_and_zero_majority_is_unset() {
        // Voxel A (10.05, 0.05, 0.05): labels 40, 48, 48, 40 -> tie -> 40.
        // Voxel B (20.05, ...): labels 0, 0, 50 -> 0 -> not set, but occupied.
        let a = pt(10.05, 0.05, 0.05);
        let b = pt(20.05, 0.05, 0.05);
        let scan = Scan {
            points: vec![a, a, a, a, b, b, b, pt(f32::NAN, 0.0, 0.0)],
        };
        let labels = [40u32, 48 | (7 << 16), 48, 40, 0, 0, 50, 40];
        let mut v = Votes::new();
        v.add_scan(&scan, Some(&labels), None).unwrap();
        let r = v.resolve();
        let g = Grid::full();
        let fa = g.flat_of([10.05, 0.05, 0.05]).unwrap();
        let fb = g.flat_of([20.05, 0.05, 0.05]).unwrap();
        assert_eq!(r.majority[fa], 40);
        assert_eq!(r.majority[fb], 0);
        assert_eq!((r.occupied[fa], r.occupied[fb]), (1, 1));
        assert_eq!(r.stats.nonfinite, 1);
        assert_eq!(r.stats.voxelized, 7);
        let (packed, st) = voxelize_scan(&scan, Some(&labels)).unwrap();
        assert_eq!(bits::count_ones(&packed, FULL_LEN), Ok(1));
        assert_eq!(bits::get(&packed, fa), Some(true));
        assert_eq!(st.nonfinite, 1);
        let (packed, _) = voxelize_scan(&scan, None).unwrap();
        assert_eq!(bits::count_ones(&packed, FULL_LEN), Ok(2));
        assert!(matches!(
            voxelize_scan(&scan, Some(&labels[..3])),
            Err(VoxelizeError::LabelCount {
                labels: 3,
                points: 8
            })
        ));
    }
}
