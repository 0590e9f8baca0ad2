//! The accuracy-versus-quantization report of `slcf eval` / `slcf demo`: its data model and
//! its writers.
//!
//! - [`model`]: [`Report`] (serde) with one [`PrecisionReport`] per precision (f32, f16, int8,
//!   the float reference): aggregate and per-frame scores in the camera FoV and on the full
//!   grid, temporal consistency, agreement with f32, per-layer SQNR, time per frame; and
//!   [`PrecisionAccumulator`], which builds a `PrecisionReport` frame by frame;
//! - writers: `report.json` ([`Report::write_json`]), `report.md` ([`markdown`], the paper's
//!   Table I layout) and the terminal table ([`terminal`]); [`Report::write_all`] does all three;
//! - [`submission`]: predictions in the SemanticKITTI submission layout
//!   (`DIR/PRECISION/sequences/SS/predictions/NNNNNN.label`, uint16 raw ids, 1:1 grid), which
//!   the official `semantic-kitti-api` evaluator scores.
//!
//! Every output names its ground-truth kind ([`GtKind`]): "official" (`voxels/*.label`) or
//! "accumulated-GT" (built from labelled scans, sparser; never to be read as official).
//! Scores are stored as fractions 0..=1 (as the official `scores.txt`) and shown in percent.
//!
//! Wiring, per precision (`fov` is the voxel-to-pixel table of the scored grid, or any mask):
//!
//! ```
//! use slcf_core::metrics::Mask;
//! use slcf_host::report::{markdown, GtKind, PrecisionAccumulator, Report};
//!
//! let (pred, gt) = (vec![9u8, 0, 1], vec![9u8, 0, 255]);
//! let fov = vec![true, true, false];
//! let mut int8 = PrecisionAccumulator::new("int8");
//! int8.add_frame("000000", &pred, &gt, Mask::Include(&fov), &[], Some(41.0))?;
//! let mut report = Report::new("09", "slcf-s.int8.slcf", GtKind::Accumulated, 1);
//! report.precisions.push(int8.finish(Vec::new()));
//! assert!(markdown::to_markdown(&report).contains("accumulated-GT"));
//! // report.write_all(out_dir)? writes report.json + report.md and returns the terminal table.
//! # Ok::<(), slcf_host::report::ReportError>(())
//! ```

pub mod markdown;
pub mod model;
pub mod submission;
pub mod terminal;

pub use model::{
    AgreementReport, ConsistencyReport, FrameReport, GtKind, LayerSqnr, PrecisionAccumulator,
    PrecisionReport, Report, Scores,
};
pub use submission::{submission_path, write_submission};

use std::path::{Path, PathBuf};

impl Report {
    /// Writes `report.json` and `report.md` into `dir` (created if needed) and returns the
    /// terminal table, for the caller to print. (Here, not in `model`, so that the report
    /// model does not depend on its renderers.)
    pub fn write_all(&self, dir: &Path) -> Result<(PathBuf, PathBuf, String), ReportError> {
        std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let json = dir.join("report.json");
        let md = dir.join("report.md");
        self.write_json(&json)?;
        write_file(&md, markdown::to_markdown(self).as_bytes())?;
        Ok((json, md, terminal::to_table(self)))
    }
}

/// Writes `bytes` to `path`, the error naming the file.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    std::fs::write(path, bytes).map_err(|source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Errors of the report writers and the submission writer, naming the file or the field.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Creating a folder, or creating, writing or reading a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// `report.json` could not be encoded or parsed.
    #[error("{path}: JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The serde_json error (with line and column when parsing).
        source: serde_json::Error,
    },
    /// A name that becomes part of a path is not allowed (e.g. a precision name with '/').
    #[error("{what} {value:?}: {why}")]
    BadName {
        /// Which name.
        what: &'static str,
        /// The value given.
        value: String,
        /// What is allowed.
        why: &'static str,
    },
    /// A predicted label is not a class 0..20 (cannot be written as a raw id).
    #[error("prediction label {label} at voxel {index} is not a class 0..20")]
    BadLabel {
        /// Flat voxel index.
        index: usize,
        /// The label found.
        label: u8,
    },
    /// A label volume does not match its grid, or the scale is not a SemanticKITTI scale.
    #[error("{what}: {why}")]
    BadVolume {
        /// Which volume.
        what: &'static str,
        /// Why.
        why: String,
    },
    /// Scoring a frame failed (sizes or labels; see the metrics error).
    #[error("frame {frame}: {source}")]
    Metrics {
        /// The frame id.
        frame: String,
        /// The metrics error.
        source: slcf_core::metrics::MetricsError,
    },
}
