//! Building the shipped demo excerpt (`data/demo/`) from a kitti-mini root.
//!
//! Copies, for a few consecutive frames of one sequence, the SemanticKITTI files the demo
//! reads: `calib.txt`, `poses.txt` and `times.txt` cut to the frames shipped, `image_2/*.png`
//! (bytes unchanged), `velodyne/*.bin` with `labels/*.label`, and `voxels/NNNNNN.*` of the
//! frames that have them.
//!
//! To stay small, the scans keep only the points that can matter to the demo: a point of
//! frame j is kept when it lies, moved into the LiDAR frame of any shipped frame k
//! (`T_velo(k)^-1 * T_velo(j)`), inside the 51.2 x 51.2 x 6.4 m grid box grown by
//! [`BOX_MARGIN_M`] (so every accumulated ground-truth voxel of the shipped frames is unchanged),
//! or when it projects into the 1220x370 camera crop in its own frame (so the sparse depth the
//! engine sees is unchanged). Non-finite points are dropped. The point labels are filtered
//! alongside, so indices still match.

use std::path::{Path, PathBuf};

use slcf_core::camera::ImageSpace;
use slcf_core::grid::{FULL, ORIGIN_M, VOXEL_M};
use slcf_core::pose::Rigid;

use super::DemoError;
use crate::frames::SequenceInputs;
use crate::kitti::dataset::frame_stem;
use crate::kitti::scan::{is_finite_point, write_labels, write_scan};
use crate::kitti::{Dataset, Scan, VoxelKind};

/// Margin around the grid box, in metres, for the kept points (covers f32/f64 rounding).
pub const BOX_MARGIN_M: f64 = 0.5;

/// What [`make_excerpt`] wrote.
#[derive(Clone, Debug, Default)]
pub struct ExcerptStats {
    /// Frames shipped.
    pub frames: Vec<u32>,
    /// Points per frame in the source scans.
    pub points_in: Vec<usize>,
    /// Points per frame kept.
    pub points_kept: Vec<usize>,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// Total bytes written.
    pub bytes: u64,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DemoError + '_ {
    move |source| DemoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn in_box(p: [f64; 3]) -> bool {
    (0..3).all(|a| {
        let lo = f64::from(ORIGIN_M[a]) - BOX_MARGIN_M;
        let hi = f64::from(ORIGIN_M[a]) + f64::from(VOXEL_M) * FULL[a] as f64 + BOX_MARGIN_M;
        p[a] >= lo && p[a] < hi
    })
}

/// Writes the excerpt of `frames` of sequence `seq` of the dataset at `src` under
/// `dst/dataset/sequences/SEQ/`. The frames must be the first ones of the sequence' files
/// present, consecutive from the first given, so that the cut `poses.txt` lines stay aligned.
pub fn make_excerpt(
    src: &Path,
    seq: &str,
    frames: &[u32],
    dst: &Path,
) -> Result<ExcerptStats, DemoError> {
    let data = Dataset::open(src)?;
    let inputs = SequenceInputs::open(&data, seq)?;
    let s = inputs.sequence();
    let first = frames
        .first()
        .copied()
        .ok_or(DemoError::Excerpt("no frames asked for".into()))?;
    if first != 0 || frames.iter().enumerate().any(|(i, &f)| f as usize != i) {
        return Err(DemoError::Excerpt(format!(
            "frames {frames:?} must be 0, 1, 2, ... (poses.txt is cut to them)"
        )));
    }
    let dir = dst.join("dataset").join("sequences").join(s.name());
    for sub in ["image_2", "velodyne", "labels", "voxels"] {
        let d = dir.join(sub);
        std::fs::create_dir_all(&d).map_err(io(&d))?;
    }
    let mut st = ExcerptStats {
        frames: frames.to_vec(),
        ..Default::default()
    };
    let write = |path: PathBuf, bytes: &[u8], st: &mut ExcerptStats| -> Result<(), DemoError> {
        std::fs::write(&path, bytes).map_err(io(&path))?;
        st.bytes += bytes.len() as u64;
        st.files.push(path);
        Ok(())
    };
    let read = |p: PathBuf| {
        std::fs::read(&p).map_err(|source| DemoError::Io {
            path: p.clone(),
            source,
        })
    };
    write(dir.join("calib.txt"), &read(s.calib_path())?, &mut st)?;
    let n = frames.len();
    for name in ["poses.txt", "times.txt"] {
        let text = String::from_utf8_lossy(&read(s.dir().join(name))?).into_owned();
        let lines: Vec<&str> = text.lines().take(n).collect();
        if lines.len() < n {
            return Err(DemoError::Excerpt(format!(
                "{}: fewer than {n} lines",
                s.dir().join(name).display()
            )));
        }
        write(
            dir.join(name),
            format!("{}\n", lines.join("\n")).as_bytes(),
            &mut st,
        )?;
    }
    let poses: Vec<Rigid> = frames
        .iter()
        .map(|&f| inputs.velo_pose(f))
        .collect::<Result<_, _>>()?;
    let inverses: Vec<Rigid> = poses.iter().map(Rigid::inverse).collect();
    let space =
        ImageSpace::new(1).map_err(|e| DemoError::Excerpt(format!("image space: {e:?}")))?;
    for (j, &f) in frames.iter().enumerate() {
        let stem = frame_stem(f);
        write(
            dir.join("image_2").join(format!("{stem}.png")),
            &read(s.image_path(f))?,
            &mut st,
        )?;
        let scan = s.scan(f)?;
        let labels = s.labels(f, scan.len())?;
        let to_k: Vec<Rigid> = inverses.iter().map(|inv| inv.mul(&poses[j])).collect();
        let keep: Vec<bool> = scan
            .points
            .iter()
            .map(|p| {
                if !is_finite_point(p) {
                    return false;
                }
                let in_crop = inputs
                    .camera
                    .project([p[0], p[1], p[2]])
                    .and_then(|pr| space.pixel(&pr))
                    .is_some();
                let q = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
                in_crop || to_k.iter().any(|t| in_box(t.transform_point(q)))
            })
            .collect();
        let kept = Scan {
            points: scan
                .points
                .iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(p, _)| *p)
                .collect(),
        };
        st.points_in.push(scan.len());
        st.points_kept.push(kept.len());
        let vp = dir.join("velodyne").join(format!("{stem}.bin"));
        write_scan(&vp, &kept)?;
        st.bytes += (kept.len() * 16) as u64;
        st.files.push(vp);
        if let Some(l) = labels {
            let kl: Vec<u32> = l
                .iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(v, _)| *v)
                .collect();
            let lp = dir.join("labels").join(format!("{stem}.label"));
            write_labels(&lp, &kl)?;
            st.bytes += (kl.len() * 4) as u64;
            st.files.push(lp);
        }
        for kind in [
            VoxelKind::Bin,
            VoxelKind::Invalid,
            VoxelKind::Occluded,
            VoxelKind::Label,
        ] {
            let p = s.voxel_path(f, kind);
            if p.is_file() {
                write(
                    dir.join("voxels").join(format!("{stem}.{}", kind.ext())),
                    &read(p)?,
                    &mut st,
                )?;
            }
        }
    }
    Ok(st)
}
