//! Reading and writing `.slcf` model files on the host.
//!
//! The format, the parser and the in-memory writer live in `slcf_core::model` (the writer behind
//! core's `std` feature); this module adds file I/O with errors that name the file. Typical use:
//!
//! ```ignore
//! use slcf_host::model_io::{load_aligned, save, ModelWriter, TensorData};
//! let mut w = ModelWriter::new(cfg, None);
//! w.add(TensorId::Weight(LayerId::C0), TensorData::F32(&c0_w)); // ... every tensor
//! save(path, &w)?;                               // validates, then writes
//! let model = LoadedModel::load(path)?;          // read into 16-aligned storage, parsed once
//! let cfg = model.file().config();
//! ```
//!
//! [`LoadedModel`] keeps the bytes and their parsed [`ModelFile`] view together, so a caller
//! never parses a file twice or repeats the mapping of a parse error to the file's name.
use std::path::{Path, PathBuf};

pub use slcf_core::model::writer::{ModelWriter, TensorData, WriteError};
pub use slcf_core::model::{AlignedBytes, ModelError, ModelFile};

/// The bytes of a model file in 16-byte aligned storage, as [`ModelFile::parse`] requires.
pub type AlignedModelBytes = AlignedBytes;

/// A model-file I/O error naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ModelIoError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a valid model file.
    #[error("{path}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        source: ModelError,
    },
    /// The writer could not produce a valid file.
    #[error("{path}: {source}")]
    Write {
        /// The file that was to be written.
        path: PathBuf,
        /// Why.
        source: WriteError,
    },
}

impl ModelIoError {
    /// Wraps a parse error of the file at `path`.
    pub fn parse(path: &Path, source: ModelError) -> Self {
        ModelIoError::Parse {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Reads a file into 16-aligned storage (without parsing it).
pub fn load_aligned(path: &Path) -> Result<AlignedModelBytes, ModelIoError> {
    let raw = std::fs::read(path).map_err(|source| ModelIoError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(AlignedBytes::from_slice(&raw))
}

self_cell::self_cell!(
    /// The aligned bytes of a model file and the [`ModelFile`] view that borrows them.
    struct ModelCell {
        owner: AlignedModelBytes,
        #[covariant]
        dependent: ModelFile,
    }
);

/// A model file read into 16-aligned storage and parsed once (every check of
/// [`ModelFile::parse`]: CRC, configuration, tensor sizes).
///
/// It owns its bytes, so it can be kept, moved and handed around; [`LoadedModel::file`] is the
/// parsed view, [`LoadedModel::path`] the name errors should carry.
pub struct LoadedModel {
    path: PathBuf,
    cell: ModelCell,
}

impl LoadedModel {
    /// Reads and parses the file at `path`. Errors name the file: [`ModelIoError::Io`] when it
    /// cannot be read, [`ModelIoError::Parse`] when it is not a valid model file.
    pub fn load(path: &Path) -> Result<Self, ModelIoError> {
        Self::from_bytes(path, load_aligned(path)?)
    }

    /// Parses model bytes made or read elsewhere; `path` is what errors and [`Self::path`]
    /// report (the file they came from or will be written to).
    pub fn from_bytes(path: &Path, bytes: AlignedModelBytes) -> Result<Self, ModelIoError> {
        let cell = ModelCell::try_new(bytes, |b| ModelFile::parse(b))
            .map_err(|e| ModelIoError::parse(path, e))?;
        Ok(LoadedModel {
            path: path.to_path_buf(),
            cell,
        })
    }

    /// The parsed file.
    pub fn file(&self) -> &ModelFile<'_> {
        self.cell.borrow_dependent()
    }

    /// The file's bytes (16-aligned).
    pub fn bytes(&self) -> &[u8] {
        self.cell.borrow_owner()
    }

    /// Where the model came from.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl std::fmt::Debug for LoadedModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedModel")
            .field("path", &self.path)
            .field("bytes", &self.bytes().len())
            .field("precision", &self.file().precision())
            .finish()
    }
}

/// Finishes `writer` (validated) and writes the file.
pub fn save(path: &Path, writer: &ModelWriter) -> Result<(), ModelIoError> {
    let bytes = writer.finish().map_err(|source| ModelIoError::Write {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, bytes).map_err(|source| ModelIoError::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use slcf_core::config::{Config, Precision, SLCF_T};

    #[test]
    fn missing_file_names_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("nope.slcf");
        let e = load_aligned(&p).unwrap_err();
        assert!(e.to_string().contains("nope.slcf"), "{e}");
    }

    #[test]
    fn invalid_writer_names_the_path_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("empty.slcf");
        let w = ModelWriter::new(
            Config {
                precision: Precision::F32,
                ..SLCF_T
            },
            None,
        );
        let e = save(&p, &w).unwrap_err();
        assert!(matches!(e, ModelIoError::Write { .. }));
        assert!(
            e.to_string().contains("empty.slcf") && e.to_string().contains("missing"),
            "{e}"
        );
        assert!(!p.exists());
    }

    #[test]
    fn garbage_file_is_a_parse_error_naming_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.slcf");
        std::fs::write(&p, b"SLCX....").unwrap();
        let e = LoadedModel::load(&p).unwrap_err();
        assert!(
            matches!(
                e,
                ModelIoError::Parse {
                    source: ModelError::BadMagic,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("bad.slcf"));
    }
}
