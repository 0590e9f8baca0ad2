//! Writing `.slcf` files (host only, behind the `std` feature), and 16-aligned byte storage.
//!
//! ```ignore
//! use slcf_core::model::writer::{ModelWriter, TensorData};
//! use slcf_core::model::TensorId;
//! let mut w = ModelWriter::new(cfg, None); // f32 / f16 file: no quantization parameters
//! for layer in slcf_core::config::LAYERS {
//!     w.add(TensorId::Weight(layer), TensorData::F32(&weights[layer.index()]));
//!     w.add(TensorId::Bias(layer), TensorData::F32(&biases[layer.index()]));
//! }
//! w.add(TensorId::H1Init, TensorData::F32(&h1_init));
//! w.add(TensorId::H2Init, TensorData::F32(&h2_init));
//! let bytes: Vec<u8> = w.finish()?; // parsed back by ModelFile::parse before returning
//! ```
//!
//! Tensors are laid out in the order they are added, each at the next multiple of 16 bytes.

use std::fmt;
use std::vec::Vec;

use super::{
    align16, Dtype, Header, ModelError, ModelFile, QuantParams, TensorEntry, TensorId, TensorTable,
    CRC, CRC_LEN, FORMAT_VERSION, MAGIC, MAX_HEADER_LEN, PRELUDE_LEN,
};
use crate::config::Config;

/// The elements of one tensor handed to [`ModelWriter::add`].
#[derive(Clone, Copy, Debug)]
pub enum TensorData<'a> {
    /// f32 values.
    F32(&'a [f32]),
    /// f16 values.
    F16(&'a [half::f16]),
    /// i8 values.
    I8(&'a [i8]),
    /// i32 values.
    I32(&'a [i32]),
    /// u16 values.
    U16(&'a [u16]),
}

impl TensorData<'_> {
    /// Element type.
    pub fn dtype(&self) -> Dtype {
        match self {
            TensorData::F32(_) => Dtype::F32,
            TensorData::F16(_) => Dtype::F16,
            TensorData::I8(_) => Dtype::I8,
            TensorData::I32(_) => Dtype::I32,
            TensorData::U16(_) => Dtype::U16,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            TensorData::F32(v) => v.len(),
            TensorData::F16(v) => v.len(),
            TensorData::I8(v) => v.len(),
            TensorData::I32(v) => v.len(),
            TensorData::U16(v) => v.len(),
        }
    }

    /// True when there is no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The elements as little-endian bytes.
    pub fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            TensorData::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::F16(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::I8(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::I32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::U16(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }
}

/// Why a model file could not be written.
#[derive(Clone, Debug, PartialEq)]
pub enum WriteError {
    /// More than [`super::MAX_TENSORS`] tensors were added.
    TooManyTensors,
    /// The serialized header exceeds [`MAX_HEADER_LEN`] bytes.
    HeaderTooLarge,
    /// The file would exceed 4 GiB (offsets are u32).
    FileTooLarge,
    /// The written file does not parse back (the content disagrees with the configuration).
    Invalid(ModelError),
}

impl fmt::Display for WriteError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WriteError::TooManyTensors => write!(f, "more than {} tensors", super::MAX_TENSORS),
            WriteError::HeaderTooLarge => write!(f, "header larger than {MAX_HEADER_LEN} bytes"),
            WriteError::FileTooLarge => f.write_str("model file larger than 4 GiB"),
            WriteError::Invalid(e) => write!(f, "written model does not validate: {e}"),
        }
    }
}

impl std::error::Error for WriteError {}

/// Builds a model file in memory: configuration, quantization parameters, tensors.
#[derive(Clone, Debug)]
pub struct ModelWriter {
    config: Config,
    quant: Option<QuantParams>,
    tensors: Vec<(TensorId, Dtype, usize, Vec<u8>)>,
}

impl ModelWriter {
    /// A writer for `config`; `quant` must be `Some` exactly when `config.precision` is int8.
    pub fn new(config: Config, quant: Option<QuantParams>) -> Self {
        ModelWriter {
            config,
            quant,
            tensors: Vec::new(),
        }
    }

    /// Appends a tensor (copied). Adding the same id twice writes it twice (the parser rejects
    /// the file with [`ModelError::DuplicateTensor`]).
    pub fn add(&mut self, id: TensorId, data: TensorData<'_>) -> &mut Self {
        self.tensors
            .push((id, data.dtype(), data.len(), data.to_le_bytes()));
        self
    }

    /// Serializes the file and checks it with [`ModelFile::parse`]; returns the bytes.
    pub fn finish(&self) -> Result<Vec<u8>, WriteError> {
        let bytes = self.finish_unvalidated()?;
        let aligned = AlignedBytes::from_slice(&bytes);
        ModelFile::parse(aligned.as_bytes()).map_err(WriteError::Invalid)?;
        Ok(bytes)
    }

    /// Serializes the file without validating its content against the configuration (the
    /// layout, lengths and CRC are still correct). For tests of the parser's error paths.
    pub fn finish_unvalidated(&self) -> Result<Vec<u8>, WriteError> {
        self.finish_tampered(|_| {})
    }

    /// Test hook: like [`ModelWriter::finish_unvalidated`], but `edit` may change the header
    /// (tensor offsets, lengths, dtypes, configuration) after the layout is fixed. The data is
    /// still written at the unedited offsets, so the file's tensor table can be made to lie
    /// (overlaps, out-of-bounds or misaligned offsets); lengths and the CRC stay consistent.
    pub fn finish_tampered(&self, edit: impl Fn(&mut Header)) -> Result<Vec<u8>, WriteError> {
        let mut hbuf = vec![0u8; MAX_HEADER_LEN];
        // Offsets depend on the header length, which depends on the offsets (varints): iterate
        // from a guess until the data start is stable (offsets only grow, so this converges).
        let mut data_start = align16(PRELUDE_LEN);
        for _ in 0..16 {
            let (layout, end) = self.header_at(data_start)?;
            let mut header = layout;
            edit(&mut header);
            let hlen = postcard::to_slice(&header, &mut hbuf)
                .map_err(|_| WriteError::HeaderTooLarge)?
                .len();
            let needed = align16(PRELUDE_LEN + hlen);
            if needed <= data_start {
                return self.assemble(&hbuf[..hlen], &layout, data_start, end);
            }
            data_start = needed;
        }
        Err(WriteError::HeaderTooLarge)
    }

    fn header_at(&self, data_start: usize) -> Result<(Header, usize), WriteError> {
        let mut table = TensorTable::new();
        let mut at = data_start;
        for (id, dtype, len, bytes) in &self.tensors {
            at = align16(at);
            let offset = u32::try_from(at).map_err(|_| WriteError::FileTooLarge)?;
            let len = u32::try_from(*len).map_err(|_| WriteError::FileTooLarge)?;
            table
                .push(TensorEntry {
                    id: *id,
                    dtype: *dtype,
                    len,
                    offset,
                })
                .map_err(|_| WriteError::TooManyTensors)?;
            at += bytes.len();
        }
        Ok((
            Header {
                config: self.config,
                quant: self.quant,
                tensors: table,
            },
            at,
        ))
    }

    fn assemble(
        &self,
        hbytes: &[u8],
        layout: &Header,
        data_start: usize,
        data_end: usize,
    ) -> Result<Vec<u8>, WriteError> {
        let file_len = data_end + CRC_LEN;
        let file_len32 = u32::try_from(file_len).map_err(|_| WriteError::FileTooLarge)?;
        let hlen32 = u32::try_from(hbytes.len()).map_err(|_| WriteError::HeaderTooLarge)?;
        let mut out = Vec::with_capacity(file_len);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&hlen32.to_le_bytes());
        out.extend_from_slice(&file_len32.to_le_bytes());
        out.extend_from_slice(hbytes);
        out.resize(data_start, 0);
        for (entry, (_, _, _, bytes)) in layout.tensors.as_slice().iter().zip(&self.tensors) {
            out.resize(entry.offset as usize, 0);
            out.extend_from_slice(bytes);
        }
        let crc = CRC.checksum(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        Ok(out)
    }
}

/// Heap bytes whose start is 16-byte aligned, for [`ModelFile::parse`] on hosts.
///
/// Over-allocates by 15 bytes and exposes the aligned window; the buffer is never reallocated,
/// so the alignment holds for its whole life.
#[derive(Clone, Debug)]
pub struct AlignedBytes {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

impl AlignedBytes {
    /// A 16-aligned copy of `bytes`.
    pub fn from_slice(bytes: &[u8]) -> Self {
        let mut buf = vec![0u8; bytes.len() + 15];
        let start = (16 - (buf.as_ptr() as usize) % 16) % 16;
        buf[start..start + bytes.len()].copy_from_slice(bytes);
        AlignedBytes {
            buf,
            start,
            len: bytes.len(),
        }
    }

    /// The aligned bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }

    /// The aligned bytes, mutable (for tests that corrupt a file in place).
    pub fn as_bytes_mut(&mut self) -> &mut [u8] {
        &mut self.buf[self.start..self.start + self.len]
    }

    /// Number of bytes.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl std::ops::Deref for AlignedBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.as_bytes()
    }
}
