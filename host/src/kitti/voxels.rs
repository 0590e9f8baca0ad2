//! `voxels/NNNNNN.{bin,invalid,occluded}` (1 bit per voxel, MSB first) and `.label` (u16 raw ids).
//!
//! The files cover the full 256 x 256 x 32 grid in flat index order `(x*256 + y)*32 + z`.
//! Readers and writers here move bytes and check sizes; the bit order is `slcf_core::bits`.
use std::path::Path;

use super::{read_bytes, write_bytes, KittiError, Result};

/// Voxels of the full-resolution SemanticKITTI grid (256 x 256 x 32).
pub const VOXELS: usize = 256 * 256 * 32;
/// Bytes of a packed voxel file (`.bin`, `.invalid`, `.occluded`): one bit per voxel.
pub const PACKED_BYTES: usize = VOXELS / 8;
/// Bytes of a `.label` voxel file: one little-endian u16 per voxel.
pub const LABEL_BYTES: usize = VOXELS * 2;

/// The kinds of per-frame voxel file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VoxelKind {
    /// `.bin`: occupancy of the single scan (packed bits).
    Bin,
    /// `.invalid`: voxels hidden from every sensor position (packed bits).
    Invalid,
    /// `.occluded`: voxels occluded from the frame's own sensor (packed bits).
    Occluded,
    /// `.label`: u16 raw semantic id per voxel (0 = empty).
    Label,
}

impl VoxelKind {
    /// File extension without the dot.
    pub const fn ext(self) -> &'static str {
        match self {
            VoxelKind::Bin => "bin",
            VoxelKind::Invalid => "invalid",
            VoxelKind::Occluded => "occluded",
            VoxelKind::Label => "label",
        }
    }
}

fn size_error(path: &Path, len: usize, expected: usize, kind: &'static str) -> KittiError {
    KittiError::VoxelSize {
        path: path.into(),
        len: len as u64,
        expected: expected as u64,
        kind,
    }
}

fn ext_of(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()) {
        Some("invalid") => "invalid",
        Some("occluded") => "occluded",
        Some("label") => "label",
        _ => "bin",
    }
}

/// Reads a packed voxel file; it must be exactly [`PACKED_BYTES`] long.
pub fn read_packed(path: &Path) -> Result<Vec<u8>> {
    let bytes = read_bytes(path)?;
    parse_packed(&bytes, path)?;
    Ok(bytes)
}

/// Checks the bytes of a packed voxel file (see [`read_packed`], same error) and returns them;
/// `path` is only used in the error (its extension names the kind). The byte-slice twin exists
/// for the fuzz targets (`fuzz/`).
pub fn parse_packed<'b>(bytes: &'b [u8], path: &Path) -> Result<&'b [u8]> {
    if bytes.len() != PACKED_BYTES {
        return Err(size_error(path, bytes.len(), PACKED_BYTES, ext_of(path)));
    }
    Ok(bytes)
}

/// Writes a packed voxel file; `packed` must be exactly [`PACKED_BYTES`] long.
pub fn write_packed(path: &Path, packed: &[u8]) -> Result<()> {
    if packed.len() != PACKED_BYTES {
        return Err(size_error(path, packed.len(), PACKED_BYTES, ext_of(path)));
    }
    write_bytes(path, packed)
}

/// Reads a `.label` voxel file (u16 little endian); it must be exactly [`LABEL_BYTES`] long.
pub fn read_voxel_labels(path: &Path) -> Result<Vec<u16>> {
    let bytes = read_bytes(path)?;
    parse_voxel_labels(&bytes, path)
}

/// Decodes the bytes of a `.label` voxel file (see [`read_voxel_labels`], same error); `path`
/// is only used in the error. The byte-slice twin exists for the fuzz targets (`fuzz/`).
pub fn parse_voxel_labels(bytes: &[u8], path: &Path) -> Result<Vec<u16>> {
    if bytes.len() != LABEL_BYTES {
        return Err(size_error(path, bytes.len(), LABEL_BYTES, "label"));
    }
    Ok(bytes
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect())
}

/// Writes a `.label` voxel file; `labels` must have exactly [`VOXELS`] entries.
pub fn write_voxel_labels(path: &Path, labels: &[u16]) -> Result<()> {
    if labels.len() != VOXELS {
        return Err(size_error(path, labels.len() * 2, LABEL_BYTES, "label"));
    }
    let bytes: Vec<u8> = labels.iter().flat_map(|l| l.to_le_bytes()).collect();
    write_bytes(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_round_trip_and_size_check() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000000.invalid");
        let mut v = vec![0u8; PACKED_BYTES];
        v[7] = 0x81;
        write_packed(&p, &v).unwrap();
        assert_eq!(read_packed(&p).unwrap(), v);
        std::fs::write(&p, [0u8; 10]).unwrap();
        let e = read_packed(&p).unwrap_err();
        assert!(
            matches!(
                e,
                KittiError::VoxelSize {
                    len: 10,
                    kind: "invalid",
                    ..
                }
            ),
            "{e}"
        );
        assert!(write_packed(&p, &[0u8; 3]).is_err());
    }

    #[test]
    fn label_round_trip_and_size_check() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000000.label");
        let mut v = vec![0u16; VOXELS];
        v[3] = 40;
        v[VOXELS - 1] = 0xFFFF;
        write_voxel_labels(&p, &v).unwrap();
        assert_eq!(read_voxel_labels(&p).unwrap(), v);
        std::fs::write(&p, [0u8; 4]).unwrap();
        assert!(matches!(
            read_voxel_labels(&p),
            Err(KittiError::VoxelSize { len: 4, .. })
        ));
        assert!(write_voxel_labels(&p, &v[..5]).is_err());
    }
}
