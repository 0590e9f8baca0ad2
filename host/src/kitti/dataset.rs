//! Discovery of sequences and frames under a dataset root, and per-frame file access.
use std::path::{Path, PathBuf};

use super::calib::Calib;
use super::image::{read_png, RgbImage};
use super::poses::{read_poses, read_times};
use super::scan::{read_labels, read_scan, Scan};
use super::voxels::{read_packed, read_voxel_labels, VoxelKind};
use super::{KittiError, Result};

/// A SemanticKITTI dataset root: `ROOT/dataset/sequences/SS/`.
#[derive(Clone, Debug)]
pub struct Dataset {
    root: PathBuf,
    sequences: Vec<Sequence>,
}

/// One sequence folder and the frames it holds (those with a `velodyne/NNNNNN.bin`).
#[derive(Clone, Debug)]
pub struct Sequence {
    name: String,
    dir: PathBuf,
    frames: Vec<u32>,
}

impl Dataset {
    /// Opens a root: lists `dataset/sequences/*` folders that hold a `velodyne/` folder or a
    /// `calib.txt`, sorted by name, and the frames of each. A root without any such folder is
    /// [`KittiError::NoSequences`].
    pub fn open(root: &Path) -> Result<Dataset> {
        let seq_dir = root.join("dataset").join("sequences");
        let entries = std::fs::read_dir(&seq_dir).map_err(|_| KittiError::NoSequences {
            path: seq_dir.clone(),
        })?;
        let mut sequences = Vec::new();
        for e in entries {
            let e = e.map_err(|source| KittiError::Io {
                path: seq_dir.clone(),
                source,
            })?;
            let dir = e.path();
            if !dir.is_dir() || !(dir.join("velodyne").is_dir() || dir.join("calib.txt").is_file())
            {
                continue;
            }
            let name = e.file_name().to_string_lossy().into_owned();
            let frames = list_frames(&dir.join("velodyne"))?;
            sequences.push(Sequence { name, dir, frames });
        }
        if sequences.is_empty() {
            return Err(KittiError::NoSequences { path: seq_dir });
        }
        sequences.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(Dataset {
            root: root.to_path_buf(),
            sequences,
        })
    }

    /// The root folder given to [`Dataset::open`].
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// All sequences, sorted by name.
    pub fn sequences(&self) -> &[Sequence] {
        &self.sequences
    }

    /// The sequence named `name`; a number is also matched zero-padded to two digits ("5" = "05").
    pub fn sequence(&self, name: &str) -> Result<&Sequence> {
        let padded = name.parse::<u32>().ok().map(|n| format!("{n:02}"));
        self.sequences
            .iter()
            .find(|s| s.name == name || Some(&s.name) == padded.as_ref())
            .ok_or_else(|| KittiError::MissingSequence {
                path: self.root.join("dataset").join("sequences"),
                seq: name.to_string(),
            })
    }
}

/// Frame numbers of the `NNNNNN.bin` files of a velodyne folder, sorted; none when absent.
fn list_frames(velo: &Path) -> Result<Vec<u32>> {
    let Ok(entries) = std::fs::read_dir(velo) else {
        return Ok(Vec::new());
    };
    let mut frames = Vec::new();
    for e in entries {
        let e = e.map_err(|source| KittiError::Io {
            path: velo.into(),
            source,
        })?;
        let p = e.path();
        if p.extension().and_then(|x| x.to_str()) != Some("bin") {
            continue;
        }
        if let Some(n) = p
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse::<u32>().ok())
        {
            frames.push(n);
        }
    }
    frames.sort_unstable();
    Ok(frames)
}

/// The six-digit file stem of a frame (`000042`).
pub fn frame_stem(frame: u32) -> String {
    format!("{frame:06}")
}

impl Sequence {
    /// The sequence name (folder name, e.g. `05`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The sequence folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Frames with a velodyne scan, sorted.
    pub fn frames(&self) -> &[u32] {
        &self.frames
    }

    /// True when the frame has a velodyne scan.
    pub fn has_frame(&self, frame: u32) -> bool {
        self.frames.binary_search(&frame).is_ok()
    }

    /// `calib.txt` of the sequence.
    pub fn calib_path(&self) -> PathBuf {
        self.dir.join("calib.txt")
    }

    /// `poses.txt` of the sequence.
    pub fn poses_path(&self) -> PathBuf {
        self.dir.join("poses.txt")
    }

    /// `velodyne/NNNNNN.bin` of a frame.
    pub fn scan_path(&self, frame: u32) -> PathBuf {
        self.dir
            .join("velodyne")
            .join(format!("{}.bin", frame_stem(frame)))
    }

    /// `labels/NNNNNN.label` of a frame.
    pub fn labels_path(&self, frame: u32) -> PathBuf {
        self.dir
            .join("labels")
            .join(format!("{}.label", frame_stem(frame)))
    }

    /// `image_2/NNNNNN.png` of a frame.
    pub fn image_path(&self, frame: u32) -> PathBuf {
        self.dir
            .join("image_2")
            .join(format!("{}.png", frame_stem(frame)))
    }

    /// `voxels/NNNNNN.<kind>` of a frame.
    pub fn voxel_path(&self, frame: u32, kind: VoxelKind) -> PathBuf {
        self.dir
            .join("voxels")
            .join(format!("{}.{}", frame_stem(frame), kind.ext()))
    }

    /// Reads `calib.txt`.
    pub fn calib(&self) -> Result<Calib> {
        Calib::read(&self.calib_path())
    }

    /// Reads `poses.txt` (camera-0 to world, one per frame of the full sequence).
    pub fn poses(&self) -> Result<Vec<[f64; 12]>> {
        read_poses(&self.poses_path())
    }

    /// The pose of one frame from a list read by [`Sequence::poses`], or
    /// [`KittiError::MissingPose`].
    pub fn pose_of(&self, poses: &[[f64; 12]], frame: u32) -> Result<[f64; 12]> {
        poses
            .get(frame as usize)
            .copied()
            .ok_or(KittiError::MissingPose {
                path: self.poses_path(),
                frame,
                count: poses.len(),
            })
    }

    /// Reads `times.txt` (seconds).
    pub fn times(&self) -> Result<Vec<f64>> {
        read_times(&self.dir.join("times.txt"))
    }

    fn check_frame(&self, frame: u32) -> Result<()> {
        if self.has_frame(frame) {
            Ok(())
        } else {
            Err(KittiError::MissingFrame {
                path: self.scan_path(frame),
                seq: self.name.clone(),
                frame,
            })
        }
    }

    /// Reads the velodyne scan of a frame ([`KittiError::MissingFrame`] when it has none).
    pub fn scan(&self, frame: u32) -> Result<Scan> {
        self.check_frame(frame)?;
        read_scan(&self.scan_path(frame))
    }

    /// True when the frame has a point-label file.
    pub fn has_labels(&self, frame: u32) -> bool {
        self.labels_path(frame).is_file()
    }

    /// Reads the point labels of a frame, checked against `points` (the scan's point count);
    /// `None` when the frame has no label file.
    pub fn labels(&self, frame: u32, points: usize) -> Result<Option<Vec<u32>>> {
        self.check_frame(frame)?;
        let p = self.labels_path(frame);
        if !p.is_file() {
            return Ok(None);
        }
        read_labels(&p, Some(points)).map(Some)
    }

    /// Reads the camera image of a frame (8-bit RGB).
    pub fn image(&self, frame: u32) -> Result<RgbImage> {
        self.check_frame(frame)?;
        read_png(&self.image_path(frame))
    }

    /// Reads a packed voxel file (`.bin`, `.invalid`, `.occluded`) of a frame; `None` when absent.
    pub fn voxel_packed(&self, frame: u32, kind: VoxelKind) -> Result<Option<Vec<u8>>> {
        let p = self.voxel_path(frame, kind);
        if !p.is_file() {
            return Ok(None);
        }
        read_packed(&p).map(Some)
    }

    /// Reads the `.label` voxel file of a frame; `None` when absent.
    pub fn voxel_labels(&self, frame: u32) -> Result<Option<Vec<u16>>> {
        let p = self.voxel_path(frame, VoxelKind::Label);
        if !p.is_file() {
            return Ok(None);
        }
        read_voxel_labels(&p).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn root_without_sequences_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            Dataset::open(dir.path()),
            Err(KittiError::NoSequences { .. })
        ));
        std::fs::create_dir_all(dir.path().join("dataset/sequences/junk")).unwrap();
        assert!(matches!(
            Dataset::open(dir.path()),
            Err(KittiError::NoSequences { .. })
        ));
    }

    #[test]
    fn frames_are_discovered_and_missing_frame_is_typed() {
        let dir = tempfile::tempdir().unwrap();
        let velo = dir.path().join("dataset/sequences/04/velodyne");
        std::fs::create_dir_all(&velo).unwrap();
        std::fs::write(velo.join("000003.bin"), [0u8; 16]).unwrap();
        std::fs::write(velo.join("000001.bin"), [0u8; 32]).unwrap();
        std::fs::write(velo.join("notes.txt"), b"x").unwrap();
        let ds = Dataset::open(dir.path()).unwrap();
        let s = ds.sequence("4").unwrap();
        assert_eq!(s.frames(), &[1, 3]);
        assert_eq!(s.scan(1).unwrap().len(), 2);
        let e = s.scan(2).unwrap_err();
        assert!(
            matches!(e, KittiError::MissingFrame { frame: 2, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("000002.bin"));
        assert!(matches!(
            ds.sequence("07"),
            Err(KittiError::MissingSequence { .. })
        ));
        assert_eq!(s.labels(1, 2).unwrap(), None);
    }
}
