//! One firmware session on an emulated board, shared by `fw-a53` and `fw-m7`: files over
//! semihosting, the model, the inference, the frame loop, the exit status.
//!
//! Files, relative to QEMU's working directory:
//!
//! | file | direction | content |
//! |---|---|---|
//! | `model.slcf` | read | the model (optional: without it the firmware runs [`FakeInference`]) |
//! | `frames.bin` | read | COBS request frames ([`crate::wire`]) |
//! | `answers.bin` | write | COBS answer frames |
//! | `defmt.bin` | write | the defmt log (decode with `defmt-print -e ELF`) |
//!
//! Exit status: [`EXIT_OK`] after `Stop` or the end of `frames.bin`; the others name what
//! stopped the session (a bad frame never does).

use super::semihosting::{self, File, Mode};
use crate::app::{App, Board, LoopConfig};
use crate::clock::{Monotonic, StackProbe};
use crate::infer::{EngineInference, FakeInference, Inference, StageClock};
use crate::rx::FrameBuffers;
use embedded_hal::delay::DelayNs;
use embedded_hal::digital::OutputPin;
use slcf_core::config::Config;
use slcf_core::model::ModelFile;

/// The session ended normally.
pub const EXIT_OK: u32 = 0;
/// A link, pin or file failed.
pub const EXIT_IO: u32 = 2;
/// `model.slcf` is present but invalid, too large, or of another configuration.
pub const EXIT_MODEL: u32 = 3;
/// A CPU exception (set by the binaries' exception handlers).
pub const EXIT_EXCEPTION: u32 = 4;

/// What the binary hands the session: its static regions and board drivers.
pub struct Parts<'a, P, D, C, S> {
    /// The configuration this firmware is built for (image size, labels, arena).
    pub cfg: Config,
    /// The model region (`model.slcf` is read into it).
    pub model: &'a mut [u8],
    /// The arena region (`plan::arena_len(cfg)` bytes).
    pub arena: &'a mut [u8],
    /// Receive buffers.
    pub bufs: FrameBuffers<'a>,
    /// Busy pin.
    pub busy: P,
    /// Delay.
    pub delay: D,
    /// Monotonic counter.
    pub clock: C,
    /// Stack probe.
    pub stack: S,
    /// When set, the engine logs the ticks of this counter spent in every stage of every
    /// frame (`stage NAME: N ticks`): the per-stage profile `slcf fw-run` prints.
    pub stage_clock: Option<StageClock>,
}

fn serve<I: Inference, P: OutputPin, D: DelayNs, C: Monotonic, S: StackProbe>(
    inf: I,
    bufs: FrameBuffers<'_>,
    busy: P,
    delay: D,
    clock: C,
    stack: S,
) -> u32 {
    let (Ok(rx), Ok(tx)) = (
        File::open(c"frames.bin", Mode::ReadBinary),
        File::open(c"answers.bin", Mode::WriteBinary),
    ) else {
        fw_warn!("cannot open frames.bin / answers.bin");
        return EXIT_IO;
    };
    let mut board = Board {
        rx,
        tx,
        busy,
        delay,
        clock,
        stack,
    };
    let mut app = App::new(inf, bufs, LoopConfig::default());
    match app.run(&mut board) {
        Ok(_) => EXIT_OK,
        Err(e) => {
            fw_warn!("session failed: {=u8}", e as u8);
            EXIT_IO
        }
    }
}

/// Runs a session and returns the exit status.
pub fn run<P: OutputPin, D: DelayNs, C: Monotonic, S: StackProbe>(
    parts: Parts<'_, P, D, C, S>,
) -> u32 {
    let Parts {
        cfg,
        model,
        arena,
        bufs,
        busy,
        delay,
        clock,
        stack,
        stage_clock,
    } = parts;
    // The defmt log goes to a file for the whole run (the handle is never closed).
    #[cfg(feature = "defmt")]
    if let Ok(f) = File::open(c"defmt.bin", Mode::WriteBinary) {
        super::logger::init(f.handle());
        core::mem::forget(f);
    }
    let model_len = match File::open(c"model.slcf", Mode::ReadBinary) {
        Err(_) => None,
        Ok(mut f) => match f.read_all(model) {
            Ok(n) => Some(n),
            Err(_) => {
                fw_warn!(
                    "model.slcf does not fit the {=usize} B model region",
                    model.len()
                );
                return EXIT_MODEL;
            }
        },
    };
    match model_len {
        Some(n) => {
            let Some(bytes) = model.get(..n) else {
                return EXIT_MODEL;
            };
            let parsed = match ModelFile::parse(bytes) {
                Ok(m) => m,
                Err(_) => {
                    fw_warn!("model.slcf is not a valid model");
                    return EXIT_MODEL;
                }
            };
            if !parsed.config().runs_on(&cfg) {
                fw_warn!("model.slcf has another configuration than this firmware");
                return EXIT_MODEL;
            }
            let inf = EngineInference::new(&parsed, arena);
            let inf = match stage_clock {
                Some(c) => inf.with_stage_clock(c),
                None => inf,
            };
            serve(inf, bufs, busy, delay, clock, stack)
        }
        None => {
            semihosting::write0(c"fw: no model.slcf, running the fake inference\n");
            let n = cfg.grid(0).len();
            let (state, rest) = arena.split_at_mut(n.min(arena.len()));
            let labels = rest.get_mut(..n).unwrap_or(&mut []);
            let d = cfg.image();
            let (w, h) = (
                u16::try_from(d.w).unwrap_or(0),
                u16::try_from(d.h).unwrap_or(0),
            );
            let classes = u8::try_from(cfg.classes).unwrap_or(u8::MAX);
            serve(
                FakeInference::new(state, labels, w, h, classes),
                bufs,
                busy,
                delay,
                clock,
                stack,
            )
        }
    }
}
