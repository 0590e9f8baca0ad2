//! The `.slcf` model file: format, zero-copy checked parser, and (with `std`) the writer.
//!
//! # Layout (format version 1, all integers little-endian)
//!
//! ```text
//! offset 0   magic  b"SLCF"                         4 bytes
//!        4   format version u16 (= FORMAT_VERSION)  2 bytes
//!        6   header_len u32                         4 bytes
//!       10   file_len u32 (total, CRC included)     4 bytes
//!       14   header: postcard(Header)               header_len bytes (<= MAX_HEADER_LEN)
//!            zero padding to a multiple of 16
//!            tensor data, each tensor at an offset that is a multiple of 16 (from the file start)
//! file_len-4 CRC32 (CRC_32_ISO_HDLC) of bytes 0..file_len-4
//! ```
//!
//! The [`Header`] holds the full [`Config`], the int8 [`QuantParams`] (`Some` exactly when the
//! precision is `Int8`) and the tensor table (typed [`TensorId`], [`Dtype`], element count, byte
//! offset). Tensor names, dtypes per precision and lengths follow `docs/contracts.md`; see
//! [`TensorId::dtype_in`] and [`TensorId::expected_len`].
//!
//! # Design decisions
//!
//! - **One checked constructor.** [`ModelFile::parse`] validates everything (magic, version,
//!   declared lengths, CRC before decoding the header, config, quantization ranges, every
//!   tensor's dtype, length, bounds, 16-byte offset alignment and address alignment, duplicates,
//!   overlaps, missing tensors, the per-channel multiplier and shift ranges). Afterwards the
//!   accessors cannot fail: they return slices validated at parse time and, defensively, an empty
//!   slice if asked for a tensor the file's precision does not carry (never a panic).
//! - **The declared file length is in the fixed prelude**, so any truncation after byte 14 is a
//!   [`ModelError::Truncated`] naming the full length, and any flipped header or data byte is a
//!   [`ModelError::CrcMismatch`] (the CRC is checked before the header is decoded).
//! - **Zero copy.** Tensors are cast in place with `bytemuck` (the file is little-endian, as every
//!   supported target). Callers must store the file on a 16-byte boundary ([`Aligned16`] for
//!   `include_bytes!` on targets, `writer::AlignedBytes` on hosts (feature `std`)); a misaligned buffer is the typed
//!   error [`ModelError::Misaligned`], never undefined behaviour.
//! - **No heap.** The tensor table deserializes into a fixed-capacity array ([`TensorTable`]),
//!   postcard runs without `alloc`, and the parsed [`ModelFile`] is a small `Copy`-free struct of
//!   spans into the caller's bytes.
//! - Typed tensor ids instead of strings: the parser never compares text; contract names
//!   (`e1.w`, `h1.init`, ...) are the `Display` of [`TensorId`].

use serde::{Deserialize, Serialize};

use crate::config::{Config, LayerId, Precision};

pub mod error;
pub mod quant;
pub mod tensor;
#[cfg(any(test, feature = "std"))]
pub mod writer;

pub use error::ModelError;
pub use quant::{
    mult_ok, shift_ok, ActId, ActQuant, AddParams, GdpParams, QuantField, QuantParams, ACTS,
    MAX_SHIFT, MIN_SHIFT, NUM_ACTS,
};
pub use tensor::{
    required_tensors, Dtype, TensorEntry, TensorId, TensorTable, MAX_LUT_LEN, MAX_TENSORS,
    NUM_SLOTS,
};

// The file is little-endian and parsed in place; every supported target is little-endian.
const _: () = assert!(
    cfg!(target_endian = "little"),
    "the model file is parsed in place (LE)"
);

/// The four bytes every model file starts with.
pub const MAGIC: [u8; 4] = *b"SLCF";
/// The format version this parser reads and the writer writes.
pub const FORMAT_VERSION: u16 = 1;
/// Length of the fixed prelude (magic, version, header length, file length) in bytes.
pub const PRELUDE_LEN: usize = 14;
/// Largest accepted postcard header in bytes.
pub const MAX_HEADER_LEN: usize = 4096;
/// Alignment of every tensor's offset in the file, and the alignment callers must give the
/// file's storage, in bytes.
pub const TENSOR_ALIGN: usize = 16;
/// Length of the trailing CRC in bytes.
pub const CRC_LEN: usize = 4;

/// The CRC algorithm of the trailer (CRC-32/ISO-HDLC, the zlib / PNG CRC).
pub const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Rounds `n` up to a multiple of [`TENSOR_ALIGN`] (saturating).
pub const fn align16(n: usize) -> usize {
    match n.checked_add(TENSOR_ALIGN - 1) {
        Some(v) => v & !(TENSOR_ALIGN - 1),
        None => usize::MAX & !(TENSOR_ALIGN - 1),
    }
}

/// The postcard-serialized header of a model file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The network configuration (shapes, GDP constants, precision).
    pub config: Config,
    /// Quantization parameters; `Some` exactly in int8 files.
    pub quant: Option<QuantParams>,
    /// Where each tensor lies.
    pub tensors: TensorTable,
}

/// Storage wrapper that aligns its content to 16 bytes, for model files embedded in firmware
/// (`static MODEL: &Aligned16<[u8]> = &Aligned16(*include_bytes!("m.slcf"));`):
///
/// ```
/// use slcf_core::model::{Aligned16, ModelError, ModelFile};
/// static MODEL: &Aligned16<[u8]> = &Aligned16([0u8; 40]);
/// assert_eq!(MODEL.0.as_ptr() as usize % 16, 0);
/// assert_eq!(ModelFile::parse(&MODEL.0).err(), Some(ModelError::BadMagic));
/// ```
#[repr(C, align(16))]
pub struct Aligned16<B: ?Sized>(pub B);

#[cfg(any(test, feature = "std"))]
pub use writer::AlignedBytes;

/// Validated location of one tensor: bytes `start..end` of the file (u32: files are < 4 GiB;
/// 12 bytes per slot keeps a parsed file small on a microcontroller's stack).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Span {
    present: bool,
    dtype: Dtype,
    start: u32,
    end: u32,
}

impl Span {
    const NONE: Span = Span {
        present: false,
        dtype: Dtype::U16,
        start: 0,
        end: 0,
    };

    fn range(&self) -> core::ops::Range<usize> {
        self.start as usize..self.end as usize
    }
}

/// A parsed, validated model file borrowing the caller's bytes (flash on a target).
#[derive(Clone, Debug)]
pub struct ModelFile<'a> {
    bytes: &'a [u8],
    header: Header,
    spans: [Span; NUM_SLOTS],
}

fn le_u16(b: &[u8], at: usize) -> u16 {
    let mut a = [0u8; 2];
    if let Some(s) = b.get(at..at + 2) {
        a.copy_from_slice(s);
    }
    u16::from_le_bytes(a)
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        a.copy_from_slice(s);
    }
    u32::from_le_bytes(a)
}

fn need(bytes: &[u8], needed: usize) -> Result<(), ModelError> {
    if bytes.len() < needed {
        Err(ModelError::Truncated {
            needed,
            got: bytes.len(),
        })
    } else {
        Ok(())
    }
}

impl<'a> ModelFile<'a> {
    /// Parses and validates a model file; the only way to obtain a [`ModelFile`].
    ///
    /// `bytes` must be exactly the file and start on a 16-byte boundary (see [`Aligned16`],
    /// `AlignedBytes` of the `std` feature). Checks, in order: magic, version, prelude, declared length
    /// (truncated or trailing bytes), CRC, header decoding, configuration, quantization
    /// parameters, then every tensor (precision, dtype, element count, offset alignment, bounds,
    /// address alignment, duplicates), overlaps, missing tensors and per-channel int8 values.
    pub fn parse(bytes: &'a [u8]) -> Result<ModelFile<'a>, ModelError> {
        need(bytes, 4)?;
        if bytes.get(..4) != Some(&MAGIC[..]) {
            return Err(ModelError::BadMagic);
        }
        need(bytes, 6)?;
        let version = le_u16(bytes, 4);
        if version != FORMAT_VERSION {
            return Err(ModelError::UnsupportedVersion { found: version });
        }
        need(bytes, PRELUDE_LEN)?;
        let header_len32 = le_u32(bytes, 6);
        let file_len32 = le_u32(bytes, 10);
        let header_len = header_len32 as usize;
        let file_len = file_len32 as usize;
        let data_start = align16(PRELUDE_LEN + header_len.min(MAX_HEADER_LEN));
        if header_len > MAX_HEADER_LEN || file_len < data_start + CRC_LEN {
            return Err(ModelError::BadLayout {
                header_len: header_len32,
                file_len: file_len32,
            });
        }
        need(bytes, file_len)?;
        if bytes.len() > file_len {
            return Err(ModelError::TrailingBytes {
                expected: file_len,
                got: bytes.len(),
            });
        }
        let crc_at = file_len - CRC_LEN;
        let stored = le_u32(bytes, crc_at);
        let computed = CRC.checksum(bytes.get(..crc_at).unwrap_or(&[]));
        if stored != computed {
            return Err(ModelError::CrcMismatch { stored, computed });
        }
        let hbytes = bytes
            .get(PRELUDE_LEN..PRELUDE_LEN + header_len)
            .unwrap_or(&[]);
        let header = match postcard::take_from_bytes::<Header>(hbytes) {
            Ok((h, [])) => h,
            _ => return Err(ModelError::HeaderDecode),
        };
        let cfg = header.config;
        cfg.validate().map_err(ModelError::BadConfig)?;
        match (cfg.precision, &header.quant) {
            (Precision::Int8, None) => return Err(ModelError::MissingQuant),
            (Precision::Int8, Some(q)) => q.validate().map_err(ModelError::BadQuant)?,
            (_, Some(_)) => return Err(ModelError::UnexpectedQuant),
            (_, None) => {}
        }
        let spans = check_tensors(bytes, &header, data_start, crc_at)?;
        let file = ModelFile {
            bytes,
            header,
            spans,
        };
        if cfg.precision == Precision::Int8 {
            file.check_channel_quant()?;
        }
        Ok(file)
    }

    fn check_channel_quant(&self) -> Result<(), ModelError> {
        for layer in crate::config::LAYERS {
            let m = TensorId::Mult(layer);
            if let Some(channel) = self.mult(layer).iter().position(|&v| !mult_ok(v)) {
                return Err(ModelError::BadChannelQuant { tensor: m, channel });
            }
            let s = TensorId::Shift(layer);
            if let Some(channel) = self.shift(layer).iter().position(|&v| !shift_ok(v)) {
                return Err(ModelError::BadChannelQuant { tensor: s, channel });
            }
        }
        Ok(())
    }

    /// The network configuration stored in the file (validated).
    pub fn config(&self) -> &Config {
        &self.header.config
    }

    /// The file's precision (shortcut for `config().precision`).
    pub fn precision(&self) -> Precision {
        self.header.config.precision
    }

    /// The int8 quantization parameters; `None` in float files.
    pub fn quant(&self) -> Option<&QuantParams> {
        self.header.quant.as_ref()
    }

    /// The decoded header (configuration, quantization, tensor table in file order).
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The whole file.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The tensor table in file order (for reports).
    pub fn tensors(&self) -> &[TensorEntry] {
        self.header.tensors.as_slice()
    }

    /// The raw little-endian bytes of a tensor; empty when the file does not carry it.
    pub fn tensor_bytes(&self, id: TensorId) -> &'a [u8] {
        match self.spans.get(id.slot()) {
            Some(s) if s.present => self.bytes.get(s.range()).unwrap_or(&[]),
            _ => &[],
        }
    }

    fn typed<T: bytemuck::Pod>(&self, id: TensorId, dtype: Dtype) -> &'a [T] {
        match self.spans.get(id.slot()) {
            Some(s) if s.present && s.dtype == dtype => {
                bytemuck::try_cast_slice(self.tensor_bytes(id)).unwrap_or(&[])
            }
            _ => &[],
        }
    }

    /// f32 weights `[cout][cin][k...]` of a layer (f32 files; empty otherwise).
    pub fn weights_f32(&self, l: LayerId) -> &'a [f32] {
        self.typed(TensorId::Weight(l), Dtype::F32)
    }

    /// f16 weights of a layer (f16 files; empty otherwise).
    pub fn weights_f16(&self, l: LayerId) -> &'a [half::f16] {
        self.typed(TensorId::Weight(l), Dtype::F16)
    }

    /// int8 weights of a layer, symmetric per output channel (int8 files; empty otherwise).
    pub fn weights_i8(&self, l: LayerId) -> &'a [i8] {
        self.typed(TensorId::Weight(l), Dtype::I8)
    }

    /// f32 bias per output channel (f32 and f16 files; empty otherwise).
    pub fn bias_f32(&self, l: LayerId) -> &'a [f32] {
        self.typed(TensorId::Bias(l), Dtype::F32)
    }

    /// i32 bias per output channel, in accumulator units (int8 files; empty otherwise).
    pub fn bias_i32(&self, l: LayerId) -> &'a [i32] {
        self.typed(TensorId::Bias(l), Dtype::I32)
    }

    /// Q31 requantization multipliers per output channel, each `>= 0` (int8; empty otherwise).
    pub fn mult(&self, l: LayerId) -> &'a [i32] {
        self.typed(TensorId::Mult(l), Dtype::I32)
    }

    /// Signed right shifts per output channel, each in `MIN_SHIFT..=MAX_SHIFT` (int8; empty
    /// otherwise).
    pub fn shift(&self, l: LayerId) -> &'a [i32] {
        self.typed(TensorId::Shift(l), Dtype::I32)
    }

    fn init_id(level: usize) -> Option<TensorId> {
        match level {
            0 => Some(TensorId::H1Init),
            1 => Some(TensorId::H2Init),
            _ => None,
        }
    }

    /// Learned initial state of h1 (`level` 0) or h2 (`level` 1) in float files; empty for other
    /// levels or int8 files. Layout `[c][x][y][z]` ([`crate::config::InitState::Full`]) or `[c]`.
    pub fn init_f32(&self, level: usize) -> &'a [f32] {
        match Self::init_id(level) {
            Some(id) => self.typed(id, Dtype::F32),
            None => &[],
        }
    }

    /// Learned initial state in int8 files, quantized as [`ActId::H1`] / [`ActId::H2`].
    pub fn init_i8(&self, level: usize) -> &'a [i8] {
        match Self::init_id(level) {
            Some(id) => self.typed(id, Dtype::I8),
            None => &[],
        }
    }

    /// The cross-layer equalization factors of a layer's output channels (optional, int8 files;
    /// `None` when the file has none): the int8 channel is the float model's times the factor.
    pub fn equalization(&self, l: LayerId) -> Option<&'a [f32]> {
        let v: &'a [f32] = self.typed(TensorId::Equalization(l), Dtype::F32);
        (!v.is_empty()).then_some(v)
    }

    /// The GDP Gaussian table in Q0.15 (int8 files; empty otherwise). See [`GdpParams`].
    pub fn lut(&self) -> &'a [u16] {
        self.typed(TensorId::GdpLut, Dtype::U16)
    }
}

/// Validates the tensor table against the configuration and the data section
/// `data_start..data_end`; returns the spans indexed by slot.
fn check_tensors(
    bytes: &[u8],
    header: &Header,
    data_start: usize,
    data_end: usize,
) -> Result<[Span; NUM_SLOTS], ModelError> {
    let cfg = &header.config;
    let mut spans = [Span::NONE; NUM_SLOTS];
    let entries = header.tensors.as_slice();
    for e in entries {
        let tensor = e.id;
        let Some(expected_dtype) = tensor.dtype_in(cfg.precision) else {
            return Err(ModelError::UnexpectedTensor { tensor });
        };
        let slot = spans
            .get_mut(tensor.slot())
            .ok_or(ModelError::UnexpectedTensor { tensor })?;
        if slot.present {
            return Err(ModelError::DuplicateTensor { tensor });
        }
        if e.dtype != expected_dtype {
            return Err(ModelError::WrongDtype {
                tensor,
                expected: expected_dtype,
                found: e.dtype,
            });
        }
        let len = e.len as usize;
        match tensor.expected_len(cfg) {
            Some(expected) if expected != len => {
                return Err(ModelError::ShapeMismatch {
                    tensor,
                    expected,
                    found: len,
                });
            }
            None if len == 0 => {
                return Err(ModelError::ShapeMismatch {
                    tensor,
                    expected: 1,
                    found: 0,
                });
            }
            None if len > MAX_LUT_LEN => {
                return Err(ModelError::ShapeMismatch {
                    tensor,
                    expected: MAX_LUT_LEN,
                    found: len,
                });
            }
            _ => {}
        }
        let offset = e.offset as usize;
        if offset & (TENSOR_ALIGN - 1) != 0 {
            return Err(ModelError::Misaligned { tensor });
        }
        let end = len
            .checked_mul(e.dtype.size())
            .and_then(|n| offset.checked_add(n))
            .ok_or(ModelError::TensorOutOfBounds { tensor })?;
        if offset < data_start || end > data_end {
            return Err(ModelError::TensorOutOfBounds { tensor });
        }
        let data = bytes
            .get(offset..end)
            .ok_or(ModelError::TensorOutOfBounds { tensor })?;
        // Alignments are powers of two.
        if (data.as_ptr() as usize) & (e.dtype.align() - 1) != 0 {
            return Err(ModelError::Misaligned { tensor });
        }
        // Both fit in u32: `end <= data_end < file_len`, which is a u32.
        *slot = Span {
            present: true,
            dtype: e.dtype,
            start: e.offset,
            end: u32::try_from(end).map_err(|_| ModelError::TensorOutOfBounds { tensor })?,
        };
    }
    for (i, a) in entries.iter().enumerate() {
        for b in entries.iter().skip(i + 1) {
            let (sa, sb) = (span_of(&spans, a.id), span_of(&spans, b.id));
            if sa.start < sb.end && sb.start < sa.end {
                return Err(ModelError::Overlap { a: a.id, b: b.id });
            }
        }
    }
    for tensor in required_tensors(cfg.precision) {
        if !span_of(&spans, tensor).present {
            return Err(ModelError::MissingTensor { tensor });
        }
    }
    Ok(spans)
}

fn span_of(spans: &[Span; NUM_SLOTS], id: TensorId) -> Span {
    spans.get(id.slot()).copied().unwrap_or(Span::NONE)
}

#[cfg(test)]
mod tests {
    use super::writer::{ModelWriter, TensorData};
    use super::*;
    use crate::config::{LAYERS, MIRI_TINY, SLCF_T};

    fn float_file(cfg: Config) -> std::vec::Vec<u8> {
        let mut w = ModelWriter::new(cfg, None);
        for l in LAYERS {
            let s = cfg.conv(l);
            let wv: std::vec::Vec<f32> = (0..s.weight_len()).map(|i| i as f32 * 0.5).collect();
            let bv: std::vec::Vec<f32> = (0..s.cout).map(|i| -(i as f32)).collect();
            w.add(TensorId::Weight(l), TensorData::F32(&wv));
            w.add(TensorId::Bias(l), TensorData::F32(&bv));
        }
        let h1 = std::vec![0.25f32; cfg.init_len(0)];
        let h2 = std::vec![0.75f32; cfg.init_len(1)];
        w.add(TensorId::H1Init, TensorData::F32(&h1));
        w.add(TensorId::H2Init, TensorData::F32(&h2));
        w.finish().unwrap()
    }

    #[test]
    fn f32_round_trip() {
        // Under Miri, SLCF-T's 0.4 MB file takes minutes to write, CRC and parse.
        let base = if cfg!(miri) { MIRI_TINY } else { SLCF_T };
        let cfg = Config {
            precision: Precision::F32,
            ..base
        };
        let bytes = AlignedBytes::from_slice(&float_file(cfg));
        let m = ModelFile::parse(&bytes).unwrap();
        assert_eq!(m.config(), &cfg);
        assert!(m.quant().is_none());
        let e1 = m.weights_f32(LayerId::E1);
        assert_eq!(e1.len(), cfg.conv(LayerId::E1).weight_len());
        assert_eq!(e1[3], 1.5);
        assert_eq!(m.bias_f32(LayerId::Cls)[2], -2.0);
        assert_eq!(m.init_f32(1)[0], 0.75);
        // Tensors of other precisions read as empty, never panic.
        assert!(m.weights_i8(LayerId::E1).is_empty());
        assert!(m.lut().is_empty());
        assert!(m.init_f32(2).is_empty());
    }

    #[test]
    fn parsed_file_is_small() {
        // Lives on a microcontroller's stack: keep the parsed form near 2 KiB.
        let n = core::mem::size_of::<ModelFile<'static>>();
        assert!(n <= 2560, "{n}");
    }

    #[test]
    fn crc_is_iso_hdlc() {
        assert_eq!(CRC.checksum(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn odd_offset_is_misaligned() {
        // Under Miri, SLCF-T's 0.4 MB file takes minutes to write, CRC and parse.
        let base = if cfg!(miri) { MIRI_TINY } else { SLCF_T };
        let cfg = Config {
            precision: Precision::F32,
            ..base
        };
        let f = float_file(cfg);
        let mut v = std::vec![0u8; 1];
        v.extend_from_slice(&f);
        let a = AlignedBytes::from_slice(&v);
        assert!(matches!(
            ModelFile::parse(&a[1..]),
            Err(ModelError::Misaligned { .. })
        ));
    }
}
