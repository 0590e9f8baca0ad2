//! Errors of the model-file parser.

use core::fmt;

use super::quant::QuantField;
use super::tensor::{Dtype, TensorId};
use crate::config::ConfigError;

/// Why a byte buffer is not a valid `.slcf` model file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelError {
    /// The buffer is shorter than the structure it must hold (`needed` bytes, `got` present).
    Truncated {
        /// Bytes needed up to the end of the structure being read.
        needed: usize,
        /// Bytes present.
        got: usize,
    },
    /// The first four bytes are not `SLCF`.
    BadMagic,
    /// The format version is not [`super::FORMAT_VERSION`].
    UnsupportedVersion {
        /// The version stored in the file.
        found: u16,
    },
    /// The header length is above [`super::MAX_HEADER_LEN`] or leaves no room for the CRC
    /// inside the declared file length.
    BadLayout {
        /// Declared header length in bytes.
        header_len: u32,
        /// Declared total file length in bytes.
        file_len: u32,
    },
    /// The buffer is longer than the declared file length.
    TrailingBytes {
        /// Declared total file length.
        expected: usize,
        /// Bytes present.
        got: usize,
    },
    /// The CRC32 at the end does not match the bytes before it.
    CrcMismatch {
        /// CRC stored in the file.
        stored: u32,
        /// CRC computed over the file.
        computed: u32,
    },
    /// The postcard header does not decode, or does not fill its declared length exactly.
    HeaderDecode,
    /// The configuration in the header is invalid.
    BadConfig(ConfigError),
    /// An int8 file without quantization parameters.
    MissingQuant,
    /// A float file with quantization parameters.
    UnexpectedQuant,
    /// A quantization parameter is out of range.
    BadQuant(QuantField),
    /// A tensor that this precision does not use (e.g. `c0.m` in an f32 file).
    UnexpectedTensor {
        /// The tensor.
        tensor: TensorId,
    },
    /// The same tensor appears twice in the table.
    DuplicateTensor {
        /// The tensor.
        tensor: TensorId,
    },
    /// A tensor with the wrong element type for this precision.
    WrongDtype {
        /// The tensor.
        tensor: TensorId,
        /// Type required.
        expected: Dtype,
        /// Type stored.
        found: Dtype,
    },
    /// A tensor whose element count disagrees with the configuration.
    ShapeMismatch {
        /// The tensor.
        tensor: TensorId,
        /// Elements required by the configuration.
        expected: usize,
        /// Elements stored.
        found: usize,
    },
    /// A tensor extends outside the data section (between the header and the CRC).
    TensorOutOfBounds {
        /// The tensor.
        tensor: TensorId,
    },
    /// A tensor's offset is not a multiple of 16, or its address in memory is not aligned for
    /// its element type (the caller's buffer must start on a 16-byte boundary).
    Misaligned {
        /// The tensor.
        tensor: TensorId,
    },
    /// Two tensors share bytes.
    Overlap {
        /// The first tensor in table order.
        a: TensorId,
        /// The second.
        b: TensorId,
    },
    /// A tensor the configuration requires is absent.
    MissingTensor {
        /// The tensor.
        tensor: TensorId,
    },
    /// A per-channel multiplier (`L.m`) or shift (`L.s`) value is out of range.
    BadChannelQuant {
        /// The tensor.
        tensor: TensorId,
        /// Output channel.
        channel: usize,
    },
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModelError::Truncated { needed, got } => {
                write!(f, "truncated model file: needs {needed} bytes, has {got}")
            }
            ModelError::BadMagic => f.write_str("not a model file (magic is not SLCF)"),
            ModelError::UnsupportedVersion { found } => {
                write!(f, "unsupported model format version {found} (expected {})", super::FORMAT_VERSION)
            }
            ModelError::BadLayout { header_len, file_len } => {
                write!(f, "bad layout: header length {header_len} with file length {file_len}")
            }
            ModelError::TrailingBytes { expected, got } => {
                write!(f, "{} bytes after the declared end of the file at {expected}", got.saturating_sub(*expected))
            }
            ModelError::CrcMismatch { stored, computed } => {
                write!(f, "CRC mismatch: stored {stored:#010x}, computed {computed:#010x}")
            }
            ModelError::HeaderDecode => f.write_str("header does not decode"),
            ModelError::BadConfig(e) => write!(f, "invalid configuration: {e:?}"),
            ModelError::MissingQuant => f.write_str("int8 file without quantization parameters"),
            ModelError::UnexpectedQuant => f.write_str("float file with quantization parameters"),
            ModelError::BadQuant(q) => write!(f, "quantization parameter out of range: {q}"),
            ModelError::UnexpectedTensor { tensor } => {
                write!(f, "tensor {tensor} is not used at this precision")
            }
            ModelError::DuplicateTensor { tensor } => write!(f, "tensor {tensor} appears twice"),
            ModelError::WrongDtype { tensor, expected, found } => {
                write!(f, "tensor {tensor}: dtype {found}, expected {expected}")
            }
            ModelError::ShapeMismatch { tensor, expected, found } => {
                write!(f, "tensor {tensor}: {found} elements, configuration needs {expected}")
            }
            ModelError::TensorOutOfBounds { tensor } => {
                write!(f, "tensor {tensor} lies outside the data section")
            }
            ModelError::Misaligned { tensor } => write!(
                f,
                "tensor {tensor} is misaligned (offset not a multiple of 16, or the buffer does not start on a 16-byte boundary)"
            ),
            ModelError::Overlap { a, b } => write!(f, "tensors {a} and {b} overlap"),
            ModelError::MissingTensor { tensor } => write!(f, "tensor {tensor} is missing"),
            ModelError::BadChannelQuant { tensor, channel } => {
                write!(f, "tensor {tensor}: value of channel {channel} out of range")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ModelError {}
