//! The host simulator (feature `std`): in-process link, busy pin, delay and clock, and a
//! one-call runner of the firmware's frame loop over a byte stream.

use crate::app::{App, Board, Fatal, LoopConfig, Summary};
use crate::clock::{Monotonic, NoStackProbe};
use crate::codec::{decode_answers, CodecError, Decoded};
use crate::infer::Inference;
use crate::rx::FrameBuffers;
use crate::wire::TickUnit;
use core::convert::Infallible;
use std::time::Instant;

/// Receiving end of the in-process link: replays a byte stream, `chunk` bytes per read at most
/// (a small chunk exercises the decoder's partial reads).
pub struct SimRx {
    data: Vec<u8>,
    pos: usize,
    chunk: usize,
}

impl SimRx {
    /// A link that delivers `data`, then end of input.
    pub fn new(data: Vec<u8>, chunk: usize) -> Self {
        Self {
            data,
            pos: 0,
            chunk: chunk.max(1),
        }
    }
}

impl embedded_io::ErrorType for SimRx {
    type Error = Infallible;
}

impl embedded_io::Read for SimRx {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Infallible> {
        let n = buf.len().min(self.chunk).min(self.data.len() - self.pos);
        buf[..n].copy_from_slice(&self.data[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

/// Sending end of the in-process link: collects the bytes.
#[derive(Default)]
pub struct SimTx {
    /// Everything written so far.
    pub data: Vec<u8>,
}

impl embedded_io::ErrorType for SimTx {
    type Error = Infallible;
}

impl embedded_io::Write for SimTx {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        self.data.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}

/// The busy pin: its level and how often it rose and fell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SimPin {
    /// Current level.
    pub high: bool,
    /// Low-to-high transitions.
    pub rises: u32,
    /// High-to-low transitions.
    pub falls: u32,
}

impl embedded_hal::digital::ErrorType for SimPin {
    type Error = Infallible;
}

impl embedded_hal::digital::OutputPin for SimPin {
    fn set_low(&mut self) -> Result<(), Infallible> {
        if self.high {
            self.falls += 1;
        }
        self.high = false;
        Ok(())
    }
    fn set_high(&mut self) -> Result<(), Infallible> {
        if !self.high {
            self.rises += 1;
        }
        self.high = true;
        Ok(())
    }
}

/// A delay that only adds up what was asked (the simulator never sleeps).
#[derive(Clone, Copy, Debug, Default)]
pub struct SimDelay {
    /// Nanoseconds of delay requested so far.
    pub total_ns: u64,
}

impl embedded_hal::delay::DelayNs for SimDelay {
    fn delay_ns(&mut self, ns: u32) {
        self.total_ns += u64::from(ns);
    }
}

/// Wall-clock nanoseconds since creation.
pub struct SimClock {
    start: Instant,
}

impl Default for SimClock {
    fn default() -> Self {
        Self {
            start: Instant::now(),
        }
    }
}

impl Monotonic for SimClock {
    fn now(&mut self) -> u64 {
        self.start.elapsed().as_nanos() as u64
    }
    fn unit(&self) -> TickUnit {
        TickUnit::Nanoseconds
    }
}

/// Receive buffers sized for an image and a number of LiDAR points.
pub struct SimBuffers {
    /// RGB HWC.
    pub image: Vec<u8>,
    /// Sparse depth.
    pub depth: Vec<u16>,
    /// Points, 4 f32 each.
    pub points: Vec<f32>,
}

impl SimBuffers {
    /// Buffers for `w x h` images and up to `max_points` points.
    pub fn new(w: u16, h: u16, max_points: usize) -> Self {
        let px = usize::from(w) * usize::from(h);
        Self {
            image: vec![0; px * 3],
            depth: vec![0; px],
            points: vec![0.0; max_points * 4],
        }
    }

    /// The buffers as the frame loop takes them.
    pub fn as_frame_buffers(&mut self) -> FrameBuffers<'_> {
        FrameBuffers {
            image: &mut self.image,
            depth: &mut self.depth,
            points: &mut self.points,
        }
    }
}

/// Outcome of [`run`].
#[derive(Debug)]
pub struct SimRun {
    /// The loop's summary, or its fatal error.
    pub summary: Result<Summary, Fatal>,
    /// The raw answer stream.
    pub raw: Vec<u8>,
    /// The decoded answers.
    pub answers: Result<Vec<Decoded>, CodecError>,
    /// The busy pin at the end.
    pub pin: SimPin,
    /// Idle delay requested in total.
    pub delay_ns: u64,
}

/// Runs the firmware loop over `input` (a stream of COBS frames) with `inf`, delivering at
/// most `chunk` bytes per link read.
pub fn run<I: Inference>(
    inf: I,
    input: Vec<u8>,
    chunk: usize,
    max_points: usize,
    cfg: LoopConfig,
) -> SimRun {
    let (w, h) = inf.image_dims();
    let mut bufs = SimBuffers::new(w, h, max_points);
    let mut app = App::new(inf, bufs.as_frame_buffers(), cfg);
    let mut board = Board {
        rx: SimRx::new(input, chunk),
        tx: SimTx::default(),
        busy: SimPin::default(),
        delay: SimDelay::default(),
        clock: SimClock::default(),
        stack: NoStackProbe,
    };
    let summary = app.run(&mut board);
    let raw = std::mem::take(&mut board.tx.data);
    let answers = decode_answers(&raw);
    SimRun {
        summary,
        raw,
        answers,
        pin: board.busy,
        delay_ns: board.delay.total_ns,
    }
}
