//! Tensor identities, element types and the fixed-capacity tensor table of a model file.
//!
//! Tensors are named by a typed [`TensorId`] (a layer and a role, or one of the three global
//! tensors) instead of strings, so that the parser never compares text and the engine cannot ask
//! for a tensor that does not exist. The textual names of `docs/contracts.md` (`c0.w`, `e1.m`,
//! `h1.init`, `gdp.lut`, ...) come from [`TensorId`]'s `Display` and [`TensorId::from_name`].

use core::fmt;

use serde::de::{SeqAccess, Visitor};
use serde::ser::SerializeSeq;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config::{Config, LayerId, Precision, LAYERS};

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Dtype {
    /// IEEE 754 binary32, little-endian.
    F32,
    /// IEEE 754 binary16 (`half::f16`), little-endian.
    F16,
    /// Signed 8-bit integer.
    I8,
    /// Signed 32-bit integer, little-endian.
    I32,
    /// Unsigned 16-bit integer, little-endian.
    U16,
}

impl Dtype {
    /// Size of one element in bytes.
    pub const fn size(self) -> usize {
        match self {
            Dtype::F32 | Dtype::I32 => 4,
            Dtype::F16 | Dtype::U16 => 2,
            Dtype::I8 => 1,
        }
    }

    /// Required address alignment of the element type in bytes (equal to its size).
    pub const fn align(self) -> usize {
        self.size()
    }

    /// Lowercase name for reports ("f32", "i8", ...).
    pub const fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "f32",
            Dtype::F16 => "f16",
            Dtype::I8 => "i8",
            Dtype::I32 => "i32",
            Dtype::U16 => "u16",
        }
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Identity of one tensor of a model file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TensorId {
    /// `L.w`: conv weights `[cout][cin][k...]` of a layer.
    Weight(LayerId),
    /// `L.b`: conv bias, one per output channel (f32 in float files, i32 in int8 files).
    Bias(LayerId),
    /// `L.m`: int8 files only, Q31 requantization multiplier per output channel (i32, >= 0).
    Mult(LayerId),
    /// `L.s`: int8 files only, requantization right shift per output channel (i32).
    Shift(LayerId),
    /// `h1.init`: learned initial state of h1 ([`Config::init_len`]`(0)` values).
    H1Init,
    /// `h2.init`: learned initial state of h2 ([`Config::init_len`]`(1)` values).
    H2Init,
    /// `gdp.lut`: int8 files only, the GDP Gaussian weight table in Q0.15 (u16, 32767 = 1.0, see `gdp::Q15_ONE`).
    GdpLut,
    /// `L.eq`: int8 files only, optional, host-side metadata: the cross-layer equalization
    /// factor of each output channel of a layer (f32): the int8 channel holds the source float
    /// model's channel times this factor (host `quantize::equalize`). The target never reads
    /// it; the host divides by it to compare dequantized activations with the float model's.
    Equalization(LayerId),
}

/// Number of distinct tensor identities (4 roles x 18 layers + 3 globals + 18 optional
/// equalization vectors).
pub const NUM_SLOTS: usize = 5 * LAYERS.len() + 3;

/// Largest number of entries a tensor table may hold.
pub const MAX_TENSORS: usize = NUM_SLOTS;

/// Largest number of entries of `gdp.lut`.
pub const MAX_LUT_LEN: usize = 65_536;

impl TensorId {
    /// Dense index in `0..NUM_SLOTS`, used for the parser's lookup table.
    pub const fn slot(self) -> usize {
        let n = LAYERS.len();
        match self {
            TensorId::Weight(l) => l.index(),
            TensorId::Bias(l) => n + l.index(),
            TensorId::Mult(l) => 2 * n + l.index(),
            TensorId::Shift(l) => 3 * n + l.index(),
            TensorId::H1Init => 4 * n,
            TensorId::H2Init => 4 * n + 1,
            TensorId::GdpLut => 4 * n + 2,
            TensorId::Equalization(l) => 4 * n + 3 + l.index(),
        }
    }

    /// Inverse of [`TensorId::slot`]; `None` outside `0..NUM_SLOTS`.
    pub const fn from_slot(slot: usize) -> Option<TensorId> {
        let n = LAYERS.len();
        if slot < 4 * n {
            let layer = LAYERS[slot % n];
            Some(match slot / n {
                0 => TensorId::Weight(layer),
                1 => TensorId::Bias(layer),
                2 => TensorId::Mult(layer),
                _ => TensorId::Shift(layer),
            })
        } else if slot == 4 * n {
            Some(TensorId::H1Init)
        } else if slot == 4 * n + 1 {
            Some(TensorId::H2Init)
        } else if slot == 4 * n + 2 {
            Some(TensorId::GdpLut)
        } else if slot < 5 * n + 3 {
            Some(TensorId::Equalization(LAYERS[slot - 4 * n - 3]))
        } else {
            None
        }
    }

    /// Parses a contract name (`"c0.w"`, `"lat2.b"`, `"e1.m"`, `"f2.s"`, `"h1.init"`, ...).
    pub fn from_name(name: &str) -> Option<TensorId> {
        match name {
            "h1.init" => return Some(TensorId::H1Init),
            "h2.init" => return Some(TensorId::H2Init),
            "gdp.lut" => return Some(TensorId::GdpLut),
            _ => {}
        }
        let (layer, role) = name.split_once('.')?;
        let layer = LAYERS.iter().copied().find(|l| l.name() == layer)?;
        match role {
            "w" => Some(TensorId::Weight(layer)),
            "b" => Some(TensorId::Bias(layer)),
            "m" => Some(TensorId::Mult(layer)),
            "s" => Some(TensorId::Shift(layer)),
            "eq" => Some(TensorId::Equalization(layer)),
            _ => None,
        }
    }

    /// The element type this tensor has in a file of `precision`, or `None` when such a file
    /// does not carry it (the int8 extras in a float file).
    ///
    /// | tensor | f32 file | f16 file | int8 file |
    /// |---|---|---|---|
    /// | `L.w` | f32 | f16 | i8 |
    /// | `L.b` | f32 | f32 | i32 |
    /// | `L.m`, `L.s` | - | - | i32 |
    /// | `h1.init`, `h2.init` | f32 | f32 | i8 (the h1 / h2 activation quantization) |
    /// | `gdp.lut` | - | - | u16 |
    /// | `L.eq` (optional) | - | - | f32 |
    pub const fn dtype_in(self, precision: Precision) -> Option<Dtype> {
        match (self, precision) {
            (TensorId::Weight(_), Precision::F32) => Some(Dtype::F32),
            (TensorId::Weight(_), Precision::F16) => Some(Dtype::F16),
            (TensorId::Weight(_), Precision::Int8) => Some(Dtype::I8),
            (TensorId::Bias(_), Precision::F32 | Precision::F16) => Some(Dtype::F32),
            (TensorId::Bias(_), Precision::Int8) => Some(Dtype::I32),
            (TensorId::Mult(_) | TensorId::Shift(_), Precision::Int8) => Some(Dtype::I32),
            (TensorId::Mult(_) | TensorId::Shift(_), _) => None,
            (TensorId::H1Init | TensorId::H2Init, Precision::Int8) => Some(Dtype::I8),
            (TensorId::H1Init | TensorId::H2Init, _) => Some(Dtype::F32),
            (TensorId::GdpLut, Precision::Int8) => Some(Dtype::U16),
            (TensorId::GdpLut, _) => None,
            (TensorId::Equalization(_), Precision::Int8) => Some(Dtype::F32),
            (TensorId::Equalization(_), _) => None,
        }
    }

    /// True for tensors a file may leave out ([`TensorId::Equalization`]).
    pub const fn is_optional(self) -> bool {
        matches!(self, TensorId::Equalization(_))
    }

    /// Number of elements this tensor must have under `cfg`; `None` for `gdp.lut`, whose length
    /// is free (`1..=MAX_LUT_LEN`).
    pub const fn expected_len(self, cfg: &Config) -> Option<usize> {
        match self {
            TensorId::Weight(l) => Some(cfg.conv(l).weight_len()),
            TensorId::Bias(l)
            | TensorId::Mult(l)
            | TensorId::Shift(l)
            | TensorId::Equalization(l) => Some(cfg.conv(l).cout),
            TensorId::H1Init => Some(cfg.init_len(0)),
            TensorId::H2Init => Some(cfg.init_len(1)),
            TensorId::GdpLut => None,
        }
    }
}

impl fmt::Display for TensorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TensorId::Weight(l) => write!(f, "{}.w", l.name()),
            TensorId::Bias(l) => write!(f, "{}.b", l.name()),
            TensorId::Mult(l) => write!(f, "{}.m", l.name()),
            TensorId::Shift(l) => write!(f, "{}.s", l.name()),
            TensorId::H1Init => f.write_str("h1.init"),
            TensorId::H2Init => f.write_str("h2.init"),
            TensorId::GdpLut => f.write_str("gdp.lut"),
            TensorId::Equalization(l) => write!(f, "{}.eq", l.name()),
        }
    }
}

/// Every tensor a file of `precision` must carry, in file order, as an iterator.
pub fn required_tensors(precision: Precision) -> impl Iterator<Item = TensorId> {
    (0..NUM_SLOTS)
        .filter_map(TensorId::from_slot)
        .filter(move |id| id.dtype_in(precision).is_some() && !id.is_optional())
}

/// One row of the tensor table: where a tensor lies in the file and what it holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorEntry {
    /// Which tensor.
    pub id: TensorId,
    /// Element type.
    pub dtype: Dtype,
    /// Number of elements (the byte length is `len * dtype.size()`).
    pub len: u32,
    /// Byte offset of the first element from the start of the file (a multiple of 16).
    pub offset: u32,
}

impl TensorEntry {
    /// Placeholder for unused table capacity.
    const EMPTY: TensorEntry = TensorEntry {
        id: TensorId::GdpLut,
        dtype: Dtype::U16,
        len: 0,
        offset: 0,
    };
}

/// The tensor table: up to [`MAX_TENSORS`] entries in a fixed array (no heap), serialized as a
/// postcard sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorTable {
    entries: [TensorEntry; MAX_TENSORS],
    len: usize,
}

impl Default for TensorTable {
    fn default() -> Self {
        Self::new()
    }
}

impl TensorTable {
    /// An empty table.
    pub const fn new() -> Self {
        TensorTable {
            entries: [TensorEntry::EMPTY; MAX_TENSORS],
            len: 0,
        }
    }

    /// Appends an entry; `Err(entry)` when the table is full.
    pub fn push(&mut self, e: TensorEntry) -> Result<(), TensorEntry> {
        match self.entries.get_mut(self.len) {
            Some(slot) => {
                *slot = e;
                self.len += 1;
                Ok(())
            }
            None => Err(e),
        }
    }

    /// The entries in table order.
    pub fn as_slice(&self) -> &[TensorEntry] {
        self.entries.get(..self.len).unwrap_or(&[])
    }

    /// The entries in table order, mutable (for tools and tests that rewrite a table).
    pub fn as_mut_slice(&mut self) -> &mut [TensorEntry] {
        self.entries.get_mut(..self.len).unwrap_or(&mut [])
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when the table has no entry.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Serialize for TensorTable {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let entries = self.as_slice();
        let mut seq = s.serialize_seq(Some(entries.len()))?;
        for e in entries {
            seq.serialize_element(e)?;
        }
        seq.end()
    }
}

struct TableVisitor;

impl<'de> Visitor<'de> for TableVisitor {
    type Value = TensorTable;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "a sequence of at most {MAX_TENSORS} tensor entries")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<TensorTable, A::Error> {
        let mut t = TensorTable::new();
        while let Some(e) = seq.next_element::<TensorEntry>()? {
            if t.push(e).is_err() {
                return Err(serde::de::Error::invalid_length(MAX_TENSORS + 1, &self));
            }
        }
        Ok(t)
    }
}

impl<'de> Deserialize<'de> for TensorTable {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<TensorTable, D::Error> {
        d.deserialize_seq(TableVisitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_round_trip_and_names_parse() {
        for s in 0..NUM_SLOTS {
            let id = TensorId::from_slot(s).unwrap();
            assert_eq!(id.slot(), s);
            let name = std::format!("{id}");
            assert_eq!(TensorId::from_name(&name), Some(id), "{name}");
        }
        assert_eq!(TensorId::from_slot(NUM_SLOTS), None);
        assert_eq!(TensorId::from_name("c0.x"), None);
        assert_eq!(TensorId::from_name("zz.w"), None);
        assert_eq!(std::format!("{}", TensorId::Mult(LayerId::Lat2)), "lat2.m");
    }

    #[test]
    fn required_counts_per_precision() {
        assert_eq!(required_tensors(Precision::F32).count(), 2 * 18 + 2);
        assert_eq!(required_tensors(Precision::F16).count(), 2 * 18 + 2);
        assert_eq!(required_tensors(Precision::Int8).count(), 4 * 18 + 3);
    }

    #[test]
    fn table_is_bounded() {
        let mut t = TensorTable::new();
        for _ in 0..MAX_TENSORS {
            t.push(TensorEntry::EMPTY).unwrap();
        }
        assert!(t.push(TensorEntry::EMPTY).is_err());
        assert_eq!(t.len(), MAX_TENSORS);
    }
}
