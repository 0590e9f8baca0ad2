//! SemanticKITTI I/O: every file of the layout `ROOT/dataset/sequences/SS/`.
//!
//! - [`calib`]: `calib.txt` (`P0`..`P3`, `Tr`, each 3x4 row-major, f64);
//! - [`poses`]: `poses.txt` (camera-0 to world, 12 numbers a line) and `times.txt`;
//! - [`image`]: `image_2/NNNNNN.png` (8-bit RGB only) and the network crop;
//! - [`scan`]: `velodyne/NNNNNN.bin` (f32 x y z remission) and `labels/NNNNNN.label` (u32);
//! - [`voxels`]: `voxels/NNNNNN.bin|invalid|occluded` (bit packed) and `.label` (u16), read and write;
//! - [`dataset`]: discovery of sequences and frames ([`Dataset::open`]).
//!
//! Every failure is a [`KittiError`] naming the file and the line or byte offset; nothing here
//! panics on bad input.

pub mod calib;
pub mod dataset;
pub mod error;
pub mod image;
pub mod poses;
pub mod scan;
pub mod voxels;

pub use calib::Calib;
pub use dataset::{Dataset, Sequence};
pub use error::KittiError;
pub use image::RgbImage;
pub use scan::Scan;
pub use voxels::VoxelKind;

/// Result of the SemanticKITTI readers and writers.
pub type Result<T> = std::result::Result<T, KittiError>;

/// Reads a whole file, mapping the I/O error to [`KittiError::Io`] with the path.
pub(crate) fn read_bytes(path: &std::path::Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| KittiError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes a whole file, mapping the I/O error to [`KittiError::Io`] with the path.
pub(crate) fn write_bytes(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|source| KittiError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a whole text file, mapping the I/O error to [`KittiError::Io`] with the path.
pub(crate) fn read_text(path: &std::path::Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| KittiError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Parses the whitespace-separated numbers of one text line as f64.
///
/// `line` is 1-based and only used in the error.
pub(crate) fn parse_numbers(path: &std::path::Path, line: usize, text: &str) -> Result<Vec<f64>> {
    text.split_whitespace()
        .map(|tok| {
            tok.parse::<f64>().map_err(|_| KittiError::BadNumber {
                path: path.to_path_buf(),
                line,
                token: tok.to_string(),
            })
        })
        .collect()
}
