//! Building [`PreparedFrame`]s from a SemanticKITTI root, with an on-disk cache, and the warp
//! maps of consecutive frames.
//!
//! Per frame: the network image (top-left 1220x370 crop / `img_div`), the sparse LiDAR depth of
//! the scan projected with `P2 * Tr` (nearest return per pixel), the dense depth prior
//! (`slcf_core::depth_prior::complete`), the L1 voxel-to-pixel and voxel-depth tables, the
//! accumulated ground truth at 1:1 (the GT builder of `crate::gt`) and at L1, the single-scan
//! occupancy (the baseline) and the FoV mask at 1:1.
//!
//! Ground truth at L1 from the 1:1 labels (MonoScene's `_downsample_label` for a 2x2x2 block):
//! when all 8 voxels are empty (0) or unknown (255) the block is 0 if it has more empty than
//! unknown voxels and 255 otherwise (ties 255); else it takes the most frequent class among its
//! non-empty known voxels, ties to the smallest class id.

use std::path::{Path, PathBuf};

use slcf_core::camera::{Camera, ImageSpace};
use slcf_core::classes::learning_map;
use slcf_core::config::Config;
use slcf_core::fov::voxel_pixel_table;
use slcf_core::grid::Grid;
use slcf_core::pose::{cur_to_prev, Rigid};
use slcf_core::warp::warp_map;

use super::error::TrainError;
use super::frame::{PreparedFrame, NO_LABEL, NO_PIXEL, OUTSIDE};
use super::options::TrainOptions;
use crate::frames::SequenceInputs;
use crate::kitti::Dataset;

/// Prepared frames of the training and validation sequences, each sequence in frame order.
pub struct Prepared {
    /// One vector per training sequence.
    pub train: Vec<Vec<PreparedFrame>>,
    /// One vector per validation sequence.
    pub val: Vec<Vec<PreparedFrame>>,
}

/// Version of the cache content; bump when any preparation step changes.
const CACHE_VERSION: u32 = 2;

/// Voxel-to-pixel (image space) and voxel-depth tables of the grid at scale 1:`scale`
/// (`slcf_core::fov::voxel_pixel_table`, the same bits the engine computes).
fn vox_tables(cfg: &Config, cam: &Camera, scale: usize) -> Result<(Vec<u32>, Vec<u16>), String> {
    let grid = Grid::new(scale).map_err(|e| format!("grid: {e:?}"))?;
    let mut pix = vec![0u32; grid.len()];
    let mut dep = vec![0u16; grid.len()];
    voxel_pixel_table(cam, &grid, cfg.img_div as usize, &mut pix, &mut dep)
        .map_err(|e| format!("fov: {e:?}"))?;
    Ok((pix, dep))
}

/// Pixel labels at image space (the auxiliary 2D loss's target, [`PreparedFrame::pix_labels`]):
/// the `learning_map` class of the nearest LiDAR return per pixel, projected as
/// [`project_scan`](slcf_core::sparse_depth::project_scan) projects depth (same camera, same
/// crop, same nearest-wins rule); [`NO_LABEL`] where no return landed or the nearest one is
/// unlabelled (class 0). `labels` holds one raw SemanticKITTI label per point (lower 16 bits:
/// semantic id).
pub fn pixel_labels(
    cfg: &Config,
    cam: &Camera,
    scan: &crate::kitti::Scan,
    labels: &[u32],
) -> Result<Vec<u8>, String> {
    if labels.len() != scan.points.len() {
        return Err(format!(
            "{} point labels for {} points",
            labels.len(),
            scan.points.len()
        ));
    }
    let space = ImageSpace::new(cfg.img_div as usize).map_err(|e| format!("camera: {e:?}"))?;
    let mut depth = vec![f32::INFINITY; space.len()];
    let mut out = vec![NO_LABEL; space.len()];
    for (pt, &raw) in scan.points.iter().zip(labels) {
        let p = [pt[0], pt[1], pt[2]];
        if !p.iter().all(|v| v.is_finite()) {
            continue;
        }
        let Some((i, d)) = cam
            .project(p)
            .and_then(|pr| Some((space.pixel_index(&pr)?, pr.depth_m)))
        else {
            continue;
        };
        if let (Some(o), Some(best)) = (out.get_mut(i), depth.get_mut(i)) {
            if d < *best {
                *best = d;
                let c = learning_map((raw & 0xffff) as u16);
                *o = if c == 0 { NO_LABEL } else { c };
            }
        }
    }
    Ok(out)
}

/// MonoScene's 2x2x2 label downsampling (see the module docs) from 1:1 to L1 (`l1_scale` 2).
pub fn downsample_labels(cfg: &Config, full: &[u8]) -> Vec<u8> {
    let s = cfg.grid_scale(0);
    let g = cfg.grid(0);
    let mut out = vec![255u8; g.len()];
    let classes = cfg.classes as usize;
    for x in 0..g.x {
        for y in 0..g.y {
            for z in 0..g.z {
                let mut hist = [0u32; 256];
                for dx in 0..s {
                    for dy in 0..s {
                        for dz in 0..s {
                            let i = ((x * s + dx) * 256 + y * s + dy) * 32 + z * s + dz;
                            hist[full.get(i).copied().unwrap_or(255) as usize] += 1;
                        }
                    }
                }
                let n = (s * s * s) as u32;
                let o = &mut out[(x * g.y + y) * g.z + z];
                if hist[0] + hist[255] == n {
                    *o = if hist[0] > hist[255] { 0 } else { 255 };
                } else {
                    let mut best = (1usize, 0u32);
                    for (c, &n) in hist.iter().enumerate().take(classes).skip(1) {
                        if n > best.1 {
                            best = (c, n);
                        }
                    }
                    *o = best.0 as u8;
                }
            }
        }
    }
    out
}

fn cache_path(data: &Path, cache: &Path, cfg: &Config, seq: &str, frame: u32) -> PathBuf {
    let key = format!("v{CACHE_VERSION}-div{}-l1s{}", cfg.img_div, cfg.l1_scale);
    let root = std::fs::canonicalize(data).unwrap_or_else(|_| data.to_path_buf());
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in root.to_string_lossy().bytes() {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    cache
        .join(format!("{key}-{h:016x}"))
        .join(seq)
        .join(format!("{frame:06}.bin"))
}

/// Prepares one frame (no cache). The engine inputs (network image, sparse depth, LiDAR pose)
/// come from [`SequenceInputs::load_with_scan`], the same bytes every other consumer feeds the engine;
/// the rest (labels, depth prior, voxel tables, ground truth) is training's own.
pub fn prepare_frame(
    cfg: &Config,
    seq: &SequenceInputs,
    frame: u32,
) -> Result<PreparedFrame, TrainError> {
    let kseq = seq.sequence();
    let prep = |what: String| TrainError::Prepare {
        seq: seq.name.clone(),
        frame,
        what,
    };
    let missing_labels = || TrainError::MissingLabels {
        seq: seq.name.clone(),
        frame,
        path: kseq.labels_path(frame),
    };
    if !kseq.has_labels(frame) {
        return Err(missing_labels());
    }
    let (inputs, scan) = seq.load_with_scan(cfg, frame)?;
    let dims = cfg.image();
    if inputs.image.len() != 3 * dims.len() || inputs.sparse_depth.len() != dims.len() {
        return Err(prep(format!(
            "network image of {} bytes and sparse depth of {} pixels, expected {}x{}",
            inputs.image.len(),
            inputs.sparse_depth.len(),
            dims.w,
            dims.h
        )));
    }
    let cam = &seq.camera;
    let point_labels = kseq
        .labels(frame, scan.points.len())?
        .ok_or_else(missing_labels)?;
    let pix_labels = pixel_labels(cfg, cam, &scan, &point_labels).map_err(prep)?;
    let mut prior = vec![0u16; dims.len()];
    let mut scratch = vec![0u16; dims.len()];
    slcf_core::depth_prior::complete(
        &inputs.sparse_depth,
        dims.w,
        dims.h,
        &mut prior,
        &mut scratch,
    )
    .map_err(|e| prep(format!("depth prior: {e:?}")))?;
    let (vox_pix, vox_depth) = vox_tables(cfg, cam, cfg.grid_scale(0)).map_err(prep)?;
    let vox_prior = vox_pix
        .iter()
        .map(|&p| if p == NO_PIXEL { 0 } else { prior[p as usize] })
        .collect();
    let (fov_pix, _) = vox_tables(cfg, cam, 1).map_err(prep)?;
    let fov_full = fov_pix.iter().map(|&p| u8::from(p != NO_PIXEL)).collect();
    let gt =
        super::ground_truth::build(kseq, frame).map_err(|e| prep(format!("ground truth: {e}")))?;
    let labels_l1 = downsample_labels(cfg, &gt.labels);
    let m = inputs.pose.matrix();
    let mut t_velo = [0.0; 16];
    for (r, row) in m.iter().enumerate() {
        t_velo[r * 4..r * 4 + 4].copy_from_slice(row);
    }
    Ok(PreparedFrame {
        seq: seq.name.clone(),
        frame,
        image: inputs.image,
        img_w: dims.w as u32,
        img_h: dims.h as u32,
        vox_pix,
        vox_depth,
        vox_prior,
        labels_l1,
        labels_full: gt.labels,
        scan_occ: gt.scan_occupancy,
        fov_full,
        t_velo,
        pix_labels,
    })
}

/// Opens a dataset root, mapping "no sequences" to [`TrainError::NoSequences`].
pub fn open_dataset(root: &Path) -> Result<Dataset, TrainError> {
    Dataset::open(root).map_err(|e| match e {
        crate::kitti::KittiError::NoSequences { .. } => TrainError::NoSequences {
            root: root.to_path_buf(),
        },
        e => e.into(),
    })
}

/// Prepares (or loads from the cache under `cache`) the first `max_frames` frames of sequence
/// `name`, in frame order.
pub fn load_sequence(
    cfg: &Config,
    ds: &Dataset,
    name: &str,
    max_frames: Option<usize>,
    cache: &Path,
) -> Result<Vec<PreparedFrame>, TrainError> {
    ds.sequence(name).map_err(|_| TrainError::MissingSequence {
        root: ds.root().to_path_buf(),
        seq: name.to_string(),
    })?;
    // Calibration and poses once per sequence (a sequence without them fails here, clearly).
    let seq = SequenceInputs::open(ds, name)?;
    let mut frames = seq.frames.clone();
    if let Some(n) = max_frames {
        frames.truncate(n);
    }
    let mut v = Vec::new();
    for f in frames {
        let path = cache_path(ds.root(), cache, cfg, &seq.name, f);
        let pf = match PreparedFrame::load(&path).filter(|p| p.fits(cfg)) {
            Some(p) => p,
            None => {
                let p = prepare_frame(cfg, &seq, f)?;
                p.save(&path)?;
                p
            }
        };
        v.push(pf);
    }
    Ok(v)
}

/// Prepares (or loads from the cache) the frames of the training and validation sequences.
pub fn load_sequences(o: &TrainOptions, cfg: &Config) -> Result<Prepared, TrainError> {
    let ds = open_dataset(&o.data)?;
    let load = |names: &[String]| -> Result<Vec<Vec<PreparedFrame>>, TrainError> {
        names
            .iter()
            .map(|n| load_sequence(cfg, &ds, n, o.max_frames, &o.cache))
            .collect()
    };
    Ok(Prepared {
        train: load(&o.train)?,
        val: load(&o.val)?,
    })
}

/// Warp maps L1 and L2 from frame `prev` to frame `cur` (`slcf_core::warp::warp_map` with
/// `cur_to_prev = T_velo(prev)^-1 * T_velo(cur)`, the engine's arithmetic): for every current
/// voxel the flat index of the previous-frame voxel holding its moved centre, or [`OUTSIDE`].
/// Poses were validated as rigid when the frames were prepared; a pose that is not (a foreign
/// cache file) gives an all-[`OUTSIDE`] map, i.e. the warped state is zero.
pub fn warp_maps(cfg: &Config, prev: &PreparedFrame, cur: &PreparedFrame) -> (Vec<u32>, Vec<u32>) {
    let rigid = |m: &[f64; 16]| {
        let mut a = [0.0; 12];
        a.copy_from_slice(&m[..12]);
        Rigid::from_3x4(&a).ok()
    };
    let rel = match (rigid(&prev.t_velo), rigid(&cur.t_velo)) {
        (Some(p), Some(c)) => Some(cur_to_prev(&p, &c)),
        _ => None,
    };
    let one = |level: usize| {
        let n = cfg.grid(level).len();
        let mut out = vec![OUTSIDE; n];
        if let (Some(rel), Ok(g)) = (rel.as_ref(), Grid::new(cfg.grid_scale(level))) {
            if warp_map(&g, rel, &mut out).is_err() {
                out.fill(OUTSIDE);
            }
        }
        out
    };
    (one(0), one(1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use slcf_core::config::SLCF_S;

    fn block(full: &mut [u8], x: usize, y: usize, z: usize, vals: [u8; 8]) {
        let mut k = 0;
        for dx in 0..2 {
            for dy in 0..2 {
                for dz in 0..2 {
                    full[((2 * x + dx) * 256 + 2 * y + dy) * 32 + 2 * z + dz] = vals[k];
                    k += 1;
                }
            }
        }
    }

    #[test]
    fn downsampling_follows_monoscene() {
        let mut full = vec![0u8; 256 * 256 * 32];
        block(&mut full, 0, 0, 0, [0, 0, 0, 0, 0, 255, 255, 255]); // more empty: 0
        block(&mut full, 0, 0, 1, [0, 0, 0, 0, 255, 255, 255, 255]); // tie: 255
        block(&mut full, 0, 0, 2, [255, 255, 255, 255, 255, 255, 255, 9]); // one class wins
        block(&mut full, 0, 0, 3, [0, 0, 9, 9, 4, 4, 255, 255]); // tie 9/4 -> smallest
        let l1 = downsample_labels(&SLCF_S, &full);
        assert_eq!(&l1[..4], &[0, 255, 9, 4]);
        assert_eq!(l1[4], 0);
    }

    #[test]
    fn identity_warp_maps_every_voxel_to_itself() {
        let mut f = PreparedFrame {
            seq: "00".into(),
            frame: 0,
            image: vec![],
            img_w: 0,
            img_h: 0,
            vox_pix: vec![],
            vox_depth: vec![],
            vox_prior: vec![],
            labels_l1: vec![],
            labels_full: vec![],
            scan_occ: vec![],
            fov_full: vec![],
            t_velo: [0.0; 16],
            pix_labels: vec![],
        };
        for i in 0..4 {
            f.t_velo[i * 5] = 1.0;
        }
        let (w1, w2) = warp_maps(&SLCF_S, &f, &f);
        assert!(w1.iter().enumerate().all(|(i, &j)| j as usize == i));
        assert!(w2.iter().enumerate().all(|(i, &j)| j as usize == i));
        // 0.8 m forward motion: the current voxel at x sees the previous voxel 2 L1 voxels ahead.
        let mut g = f.clone();
        g.t_velo[3] = 0.8;
        let (w1, _) = warp_maps(&SLCF_S, &f, &g);
        let d = SLCF_S.grid(0);
        let i = (10 * d.y + 5) * d.z + 3;
        assert_eq!(w1[i] as usize, (12 * d.y + 5) * d.z + 3);
        let last = ((d.x - 1) * d.y + 5) * d.z + 3;
        assert_eq!(w1[last], OUTSIDE);
    }
}
