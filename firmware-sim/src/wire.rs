//! The wire protocol between the host and the firmware: message types and frame layout.
//!
//! Every message, in both directions, is one COBS frame ([`crate::cobs`]) terminated by a zero
//! byte. The decoded bytes of a frame are laid out as
//!
//! ```text
//! header_len: u16 LE | header: postcard (header_len bytes) | payload: raw bytes | crc32: u32 LE
//! ```
//!
//! where the CRC-32 (ISO-HDLC, the zlib/PNG CRC) covers every decoded byte before it. The
//! header is small (at most [`MAX_HEADER_LEN`] bytes) and says how long the payload is, so the
//! receiver can stream the big arrays straight into static buffers without a heap and without
//! buffering the whole message.
//!
//! Host to firmware: [`Request`]. A [`Request::Frame`] payload is the image (RGB u8, HWC, at
//! image-space resolution, `img_w * img_h * 3` bytes) followed by the depth: either the sparse
//! depth image (`img_w * img_h` u16 LE in 1/256 m, 0 = no depth) or LiDAR points
//! (`n * 4` f32 LE: x, y, z in metres in the velodyne frame, remission; the KITTI `.bin` layout).
//!
//! Firmware to host: [`Answer`]. A [`Answer::Result`] payload is the L1 labels, run-length
//! encoded ([`crate::rle`]); the other answers have no payload.

use serde::{Deserialize, Serialize};

/// Protocol version carried in every frame header and in [`ReadyMsg`].
pub const VERSION: u8 = 2;

/// Largest accepted postcard header, in bytes (a frame header is about 300 bytes).
pub const MAX_HEADER_LEN: usize = 512;

/// Bytes of the header-length prefix.
pub const LEN_PREFIX: usize = 2;

/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;

/// The CRC used for frames and for the raw labels: CRC-32/ISO-HDLC (zlib, PNG).
pub static CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// A 3x4 row-major matrix (rigid transform or projection), f64 as in the KITTI text files.
pub type Mat34 = [f64; 12];

/// Camera calibration of a sequence (`calib.txt`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calib {
    /// `P2`: rectified projection of the left colour camera, 3x4 row-major, pixels of the
    /// full-resolution image.
    pub p2: Mat34,
    /// `Tr`: velodyne to camera-0 rigid transform, 3x4 row-major, metres.
    pub tr: Mat34,
}

/// How the depth part of a frame payload is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DepthKind {
    /// Sparse depth image: `img_w * img_h` u16 LE in 1/256 m (0 = no depth).
    Sparse,
    /// LiDAR points: `n` points of four f32 LE (x, y, z metres in the velodyne frame,
    /// remission), projected to a sparse depth image on the target.
    Points {
        /// Number of points.
        n: u32,
    },
}

/// Header of a frame message (host to firmware).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameHeader {
    /// Protocol version, must equal [`VERSION`].
    pub version: u8,
    /// Frame number inside the sequence; must be the previous accepted frame + 1 unless
    /// `seq_start` is set.
    pub frame: u32,
    /// A new sequence starts here: the recurrent state is reset to the learned initial state.
    pub seq_start: bool,
    /// Image width in image-space pixels (must equal the model's).
    pub img_w: u16,
    /// Image height in image-space pixels (must equal the model's).
    pub img_h: u16,
    /// What the depth part of the payload holds.
    pub depth: DepthKind,
    /// Camera-0 pose of this frame (a `poses.txt` line: camera 0 to world), 3x4 row-major.
    pub pose: Mat34,
    /// Calibration of the sequence; may change only with `seq_start`.
    pub calib: Calib,
}

impl FrameHeader {
    /// Image payload bytes: `img_w * img_h * 3`.
    pub fn image_bytes(&self) -> usize {
        usize::from(self.img_w) * usize::from(self.img_h) * 3
    }

    /// Number of u16 (sparse depth) or f32 (points) values of the depth payload, or `None` if
    /// it overflows `usize`.
    pub fn depth_values(&self) -> Option<usize> {
        match self.depth {
            DepthKind::Sparse => Some(usize::from(self.img_w) * usize::from(self.img_h)),
            DepthKind::Points { n } => usize::try_from(n).ok()?.checked_mul(4),
        }
    }
}

/// A message from the host to the firmware.
// Headers are moved by value on purpose (no heap); 312 bytes once per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Request {
    /// One frame; the payload follows the header.
    Frame(FrameHeader),
    /// End of the session: the firmware answers [`Answer::Bye`] and exits with status 0.
    Stop,
}

/// What the tick counts of a [`ResultMsg`] count.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TickUnit {
    /// Retired instructions (exact on QEMU with `-icount shift=0`).
    Instructions,
    /// CPU cycles.
    Cycles,
    /// Nanoseconds of wall-clock time (the host simulator).
    Nanoseconds,
}

/// Sent once at boot, before the first frame is read: what this firmware expects.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReadyMsg {
    /// Protocol version.
    pub version: u8,
    /// Expected image width (image-space pixels).
    pub img_w: u16,
    /// Expected image height.
    pub img_h: u16,
    /// Number of labels per result (voxels of L1).
    pub n_labels: u32,
    /// Largest accepted number of LiDAR points per frame (0: points not accepted).
    pub max_points: u32,
    /// Bytes of the inference arena the firmware reserves (must equal `plan::arena_len`).
    pub arena_len: u32,
    /// Bytes of the model the firmware runs.
    pub model_len: u32,
}

/// The answer to an accepted frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ResultMsg {
    /// Frame number of the request.
    pub frame: u32,
    /// Number of labels (L1 voxels, flat index order).
    pub n_labels: u32,
    /// Bytes of the run-length-encoded labels that follow the header.
    pub rle_len: u32,
    /// CRC-32 of the raw labels (u8 each).
    pub labels_crc: u32,
    /// Duration of the inference step in `tick_unit`.
    pub ticks: u64,
    /// What `ticks` counts.
    pub tick_unit: TickUnit,
    /// Resolution of `ticks` (1 = exact; a timer-based count is a multiple of this).
    pub tick_resolution: u32,
    /// Bytes of the arena the inference has used (high-water mark).
    pub arena_high_water: u32,
    /// Bytes of stack used since boot (painted-stack high-water mark; 0 = not measured).
    pub stack_high_water: u32,
    /// Where this frame's hidden state came from (added in protocol version 2).
    pub state: StateStart,
}

/// Where the hidden state of an answered frame came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum StateStart {
    /// Warped from the previous frame of the sequence.
    Carried,
    /// The learned initial state: the frame had `seq_start`.
    Initial,
    /// The learned initial state because the pose moved more than the engine's motion limit
    /// from the previous frame (a localization jump): the sequence goes on from here.
    PoseJump,
}

/// Why a frame was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ErrorKind {
    /// Invalid COBS (the delimiter inside a block).
    Cobs,
    /// The frame ended before the length its header declares (or before a header).
    Truncated,
    /// Bytes after the CRC.
    Overlong,
    /// Header length 0 or above [`MAX_HEADER_LEN`].
    HeaderLen,
    /// The header is not a valid postcard [`Request`].
    Header,
    /// The CRC-32 does not match.
    Crc,
    /// Unsupported protocol version (`detail` = the version received).
    Version,
    /// Image dimensions differ from the model's (`detail` = expected `w << 16 | h`).
    ImageSize,
    /// Depth payload larger than the firmware's buffer (`detail` = capacity in values).
    DepthSize,
    /// A pose or calibration value is NaN or infinite.
    NonFinite,
    /// The pose or `Tr` rotation is not orthonormal, or `P2` has non-positive focal lengths.
    NotRigid,
    /// Frame number is not the previous accepted frame + 1 (`detail` = the expected number).
    OutOfOrder,
    /// No sequence is running: the frame needs `seq_start` (first frame, or after an
    /// inference error).
    NoSequence,
    /// The calibration changed without `seq_start`.
    CalibChanged,
    /// The firmware cannot take this depth kind (points without a rasterizer).
    Unsupported,
    /// The inference failed (`detail` = its error code); the next frame needs `seq_start`.
    Inference,
}

/// The answer to a rejected frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorMsg {
    /// Frame number the header claimed, when the header could be decoded.
    pub frame: Option<u32>,
    /// Why it was rejected.
    pub kind: ErrorKind,
    /// Kind-specific detail (see [`ErrorKind`]), else 0.
    pub detail: u32,
}

/// Sent when the session ends ([`Request::Stop`] or end of input).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ByeMsg {
    /// Frames answered with a result.
    pub frames_ok: u32,
    /// Frames answered with an error.
    pub frames_rejected: u32,
    /// Stack high-water mark since boot, bytes (0 = not measured).
    pub stack_high_water: u32,
}

/// A message from the firmware to the host.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Answer {
    /// Boot message.
    Ready(ReadyMsg),
    /// Result of an accepted frame; the RLE labels follow the header.
    Result(ResultMsg),
    /// A rejected frame.
    Error(ErrorMsg),
    /// End of the session.
    Bye(ByeMsg),
}
