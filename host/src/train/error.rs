//! Errors of training, the float reference and export: typed, naming the file or the input.

use std::path::PathBuf;

/// Everything that can go wrong in `slcf train` / `slcf reference`.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Reading the dataset failed (the reader's error names the file and offset).
    #[error(transparent)]
    Kitti(#[from] crate::kitti::KittiError),
    /// Scoring a frame failed: its prepared labels or FoV are not of the prediction's length,
    /// or hold a label outside `0..20` (255 excepted).
    #[error("scoring sequence {seq} frame {frame:06}: {source}")]
    Metrics {
        /// The sequence.
        seq: String,
        /// The frame number.
        frame: u32,
        /// What was wrong.
        source: slcf_core::metrics::MetricsError,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The dataset root holds no sequence at all.
    #[error("{root}: no SemanticKITTI sequences found (expected dataset/sequences/SS/)")]
    NoSequences {
        /// The root given.
        root: PathBuf,
    },
    /// A sequence named on the command line is not in the dataset.
    #[error("{root}: sequence {seq} not found")]
    MissingSequence {
        /// The root given.
        root: PathBuf,
        /// The sequence name.
        seq: String,
    },
    /// A frame has no `labels/NNNNNN.label`, so no ground truth can be built.
    #[error("sequence {seq} frame {frame:06}: no labels file ({path}); ground truth needs labelled scans")]
    MissingLabels {
        /// Sequence.
        seq: String,
        /// Frame.
        frame: u32,
        /// The expected labels file.
        path: PathBuf,
    },
    /// A sequence has fewer than two consecutive frames, so no training pair exists.
    #[error("no pair of consecutive frames in the training sequences {seqs}")]
    NoPairs {
        /// The sequences given.
        seqs: String,
    },
    /// A geometry, depth or ground-truth step failed on a frame.
    #[error("sequence {seq} frame {frame:06}: {what}")]
    Prepare {
        /// Sequence.
        seq: String,
        /// Frame.
        frame: u32,
        /// What failed.
        what: String,
    },
    /// The configuration is invalid.
    #[error("invalid network configuration: {0:?}")]
    Config(slcf_core::config::ConfigError),
    /// A command-line value is out of range.
    #[error("bad argument {arg}: {why}")]
    BadArg {
        /// The flag.
        arg: &'static str,
        /// Why it is rejected.
        why: String,
    },
    /// `--gpu` was requested but no GPU backend is available.
    #[error("--gpu: {0}")]
    NoGpu(String),
    /// A checkpoint is missing, corrupt or of another configuration.
    #[error("checkpoint {path}: {why}")]
    Checkpoint {
        /// The checkpoint directory or file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// A frame could not be turned into engine inputs (names the sequence and frame); a
    /// SemanticKITTI file that cannot be read is [`TrainError::Kitti`] instead.
    #[error(transparent)]
    Frame(crate::frames::FrameError),
    /// A model file could not be read or parsed (the error names the file).
    #[error(transparent)]
    ModelFile(#[from] crate::model_io::ModelIoError),
    /// A model file does not match what is asked of it.
    #[error("model {path}: {why}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// Writing the PNG curve failed.
    #[error("{path}: PNG encoding failed: {why}")]
    Png {
        /// The PNG file.
        path: PathBuf,
        /// The encoder's message.
        why: String,
    },
}

impl From<crate::frames::FrameError> for TrainError {
    fn from(e: crate::frames::FrameError) -> Self {
        match e {
            crate::frames::FrameError::Kitti(k) => TrainError::Kitti(k),
            other => TrainError::Frame(other),
        }
    }
}
