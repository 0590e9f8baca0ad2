//! The error type of the SemanticKITTI readers and writers.
use std::path::PathBuf;

/// Everything that can go wrong reading or writing a SemanticKITTI file.
///
/// Each variant names the file and, where it applies, the 1-based line or the byte offset.
#[derive(Debug, thiserror::Error)]
pub enum KittiError {
    /// The file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// A token of a text file is not a number.
    #[error("{}:{line}: `{token}` is not a number", path.display())]
    BadNumber {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The offending token.
        token: String,
    },
    /// A `calib.txt` line has the wrong count of numbers (a 3x4 matrix has 12).
    #[error("{}:{line}: `{key}` needs 12 numbers (3x4), found {found}", path.display())]
    CalibCount {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The matrix name (`P0`..`P3`, `Tr`).
        key: String,
        /// Numbers found on the line.
        found: usize,
    },
    /// A `calib.txt` line is not of the form `KEY: numbers`.
    #[error("{}:{line}: expected `KEY: numbers`", path.display())]
    CalibSyntax {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
    },
    /// A required matrix is absent from `calib.txt`.
    #[error("{}: no `{key}:` line (needed: P0, P1, P2, P3, Tr)", path.display())]
    MissingCalibKey {
        /// The file.
        path: PathBuf,
        /// The missing matrix name.
        key: &'static str,
    },
    /// A `poses.txt` line does not have 12 numbers.
    #[error("{}:{line}: a pose needs 12 numbers (3x4), found {found}", path.display())]
    PoseCount {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// Numbers found on the line.
        found: usize,
    },
    /// A `times.txt` line does not have exactly one number.
    #[error("{}:{line}: a timestamp line needs 1 number, found {found}", path.display())]
    TimeCount {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// Numbers found on the line.
        found: usize,
    },
    /// A velodyne scan whose length is not a multiple of 16 bytes (4 x f32 per point).
    #[error(
        "{}: {len} bytes is not a multiple of 16 (f32 x y z remission); the incomplete point starts at byte {offset}",
        path.display()
    )]
    ScanLength {
        /// The file.
        path: PathBuf,
        /// File length in bytes.
        len: u64,
        /// Byte offset of the incomplete trailing point.
        offset: u64,
    },
    /// A point-label file whose length is not a multiple of 4 bytes (u32 per point).
    #[error(
        "{}: {len} bytes is not a multiple of 4 (u32 labels); the incomplete label starts at byte {offset}",
        path.display()
    )]
    LabelLength {
        /// The file.
        path: PathBuf,
        /// File length in bytes.
        len: u64,
        /// Byte offset of the incomplete trailing label.
        offset: u64,
    },
    /// A point-label file with a different number of labels than its scan has points.
    #[error("{}: {labels} labels for a scan of {points} points", path.display())]
    LabelCount {
        /// The label file.
        path: PathBuf,
        /// Labels in the file.
        labels: usize,
        /// Points in the scan.
        points: usize,
    },
    /// A voxel file of the wrong size (or a buffer of the wrong size given to a writer).
    #[error("{}: {len} bytes, a voxel `.{kind}` file is exactly {expected} bytes", path.display())]
    VoxelSize {
        /// The file.
        path: PathBuf,
        /// Its length (or the buffer's length in bytes).
        len: u64,
        /// The required length.
        expected: u64,
        /// The file kind (`bin`, `invalid`, `occluded`, `label`).
        kind: &'static str,
    },
    /// The PNG decoder failed.
    #[error("{}: PNG: {source}", path.display())]
    Png {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: png::DecodingError,
    },
    /// A PNG that is not 8-bit RGB (RGBA, grey, palette or 16-bit).
    #[error("{}: PNG is {color} with {bits}-bit samples, expected 8-bit RGB", path.display())]
    PngFormat {
        /// The file.
        path: PathBuf,
        /// The PNG colour type found (`Rgba`, `Grayscale`, `Indexed`, ...).
        color: String,
        /// Bits per sample found.
        bits: u8,
    },
    /// A PNG whose header declares an image larger than
    /// [`MAX_PNG_BYTES`](super::image::MAX_PNG_BYTES) of RGB (refused before allocating).
    #[error(
        "{}: PNG declares {width}x{height} pixels, more than the {} MiB accepted",
        path.display(),
        super::image::MAX_PNG_BYTES >> 20
    )]
    PngTooLarge {
        /// The file.
        path: PathBuf,
        /// Declared width in pixels.
        width: u32,
        /// Declared height in pixels.
        height: u32,
    },
    /// An image smaller than the crop asked for.
    #[error("{}: image is {width}x{height}, smaller than the {crop_w}x{crop_h} crop", path.display())]
    ImageTooSmall {
        /// The image file (empty for an in-memory image).
        path: PathBuf,
        /// Image width in pixels.
        width: usize,
        /// Image height in pixels.
        height: usize,
        /// Crop width asked for.
        crop_w: usize,
        /// Crop height asked for.
        crop_h: usize,
    },
    /// A downsampling factor other than 1 or 2, or a crop not divisible by it.
    #[error("{}: cannot box-downsample a {width}x{height} crop by {div}", path.display())]
    BadDownsample {
        /// The image file.
        path: PathBuf,
        /// Crop width.
        width: usize,
        /// Crop height.
        height: usize,
        /// The factor asked for.
        div: u8,
    },
    /// A dataset root without `dataset/sequences/SS/` folders.
    #[error("{}: no sequences (expected ROOT/dataset/sequences/SS/ folders)", path.display())]
    NoSequences {
        /// The folder that was searched.
        path: PathBuf,
    },
    /// A sequence name not present under the root.
    #[error("{}: no sequence `{seq}`", path.display())]
    MissingSequence {
        /// The `dataset/sequences` folder.
        path: PathBuf,
        /// The sequence asked for.
        seq: String,
    },
    /// A frame without a velodyne scan in its sequence.
    #[error("{}: frame {frame} of sequence {seq} is missing", path.display())]
    MissingFrame {
        /// The velodyne file that is absent.
        path: PathBuf,
        /// The sequence.
        seq: String,
        /// The frame number.
        frame: u32,
    },
    /// A frame beyond the poses (or times) listed for the sequence.
    #[error("{}: frame {frame} is beyond the {count} lines of the file", path.display())]
    MissingPose {
        /// The poses or times file.
        path: PathBuf,
        /// The frame number.
        frame: u32,
        /// Lines in the file.
        count: usize,
    },
}
