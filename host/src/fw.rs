//! The firmware driver: real KITTI frames to the firmware running in QEMU, answers back,
//! compared bit for bit with the host engine (`slcf fw-run`).
//!
//! - [`qemu`]: the two emulated boards (Cortex-A53 on `virt` running SLCF-S, Cortex-M7 on
//!   `mps2-an500` running SLCF-T), finding or building their ELF files, running QEMU with
//!   `-icount shift=0` (deterministic instruction counts), decoding the defmt log.
//! - [`profile`]: the per-stage instruction profile from the firmware's log.
//! - [`session`]: the frame stream ([`slcf_firmware::wire`] messages, optionally with bad
//!   frames between the good ones), the host reference run, the comparison and its report.

pub mod profile;
pub mod qemu;
pub mod session;

use std::path::PathBuf;

/// Errors of the firmware driver; each names the file, frame or step at fault.
#[derive(Debug, thiserror::Error)]
pub enum FwError {
    /// Loading a dataset frame failed.
    #[error(transparent)]
    Frames(#[from] crate::frames::FrameError),
    /// Reading the dataset failed.
    #[error(transparent)]
    Kitti(#[from] crate::kitti::KittiError),
    /// The model file could not be read or parsed.
    #[error(transparent)]
    Model(#[from] crate::model_io::ModelIoError),
    /// The model's configuration is not the one this target runs.
    #[error("{path}: model configuration {got} does not match the {target} firmware ({want})")]
    ModelConfig {
        /// The model file.
        path: PathBuf,
        /// The target.
        target: &'static str,
        /// Short description of the model's configuration.
        got: String,
        /// What the firmware runs.
        want: String,
    },
    /// A file or process operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or program.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// No firmware ELF was found.
    #[error(
        "firmware ELF for {target} not found (looked at: {searched}); build it with `{build}`"
    )]
    ElfNotFound {
        /// The target.
        target: &'static str,
        /// Paths looked at.
        searched: String,
        /// The build command.
        build: String,
    },
    /// Building the firmware failed.
    #[error("`{command}` failed with {status}")]
    Build {
        /// The command.
        command: String,
        /// Its exit status.
        status: String,
    },
    /// QEMU did not finish in time.
    #[error("{program} ran longer than {secs} s (killed); last output: {tail}")]
    Timeout {
        /// The emulator.
        program: String,
        /// The limit.
        secs: u64,
        /// The end of its output.
        tail: String,
    },
    /// The firmware exited with a non-zero status.
    #[error("firmware exited with status {status} (see {workdir}); last output: {tail}")]
    FirmwareFailed {
        /// Exit status (2 I/O, 3 model, 4 CPU exception, 101 panic).
        status: String,
        /// Working directory of the run (kept).
        workdir: PathBuf,
        /// The end of QEMU's output.
        tail: String,
    },
    /// The answer stream did not decode.
    #[error("{path}: {source}")]
    Decode {
        /// The answers file.
        path: PathBuf,
        /// What is wrong.
        source: slcf_firmware::codec::CodecError,
    },
    /// The answers do not follow the requests (missing, extra or of the wrong kind).
    #[error("answer {index}: {what}")]
    Protocol {
        /// Index of the answer (0 = the boot message).
        index: usize,
        /// What was expected and what came.
        what: String,
    },
    /// The host engine failed on a frame.
    #[error("host engine, frame {frame}: {what}")]
    Engine {
        /// The frame.
        frame: u32,
        /// The engine error.
        what: String,
    },
}
