//! The frame loop: receive, validate, infer (busy pin high), answer; forever, whatever arrives.
//!
//! Validation, in order, after the receiver has checked framing, sizes and the CRC
//! ([`crate::rx`]): finite pose and calibration, rigid pose / `Tr` (the core's `RIGID_TOL`)
//! and positive focal lengths,
//! sequence order (`frame == last + 1` unless `seq_start`; the first frame needs `seq_start`),
//! calibration unchanged inside a sequence. A rejected frame changes nothing: the recurrent
//! state and the expected frame number stay as they were, so the host can resend the frame.
//! An inference error invalidates the state: the next frame must start a sequence.

use crate::clock::{Monotonic, StackProbe};
use crate::infer::{FrameInput, Inference};
use crate::rx::{FrameBuffers, Received, Receiver};
use crate::tx::Sender;
use crate::wire::{
    Answer, ByeMsg, Calib, DepthKind, ErrorKind, ErrorMsg, FrameHeader, ReadyMsg, ResultMsg,
    VERSION,
};
use embedded_hal::delay::DelayNs;
use embedded_hal::digital::OutputPin;
use embedded_io::{Read, Write};
use slcf_core::camera::{Camera, CameraError};
use slcf_core::config::CROP_W;
use slcf_core::pose::{PoseError, Rigid};
use slcf_core::sparse_depth::project_scan;

/// Bytes of link read buffering of the frame loop.
pub const RX_BUF: usize = 4096;

/// The board the loop runs on: link, busy pin, delay, clock and stack probe.
pub struct Board<R, W, P, D, C, S> {
    /// Receiving side of the byte link.
    pub rx: R,
    /// Sending side of the byte link.
    pub tx: W,
    /// Busy pin: high while a frame is being inferred.
    pub busy: P,
    /// Delay used for the minimum idle time between frames.
    pub delay: D,
    /// Monotonic counter timing each inference step.
    pub clock: C,
    /// Stack high-water probe.
    pub stack: S,
}

/// Settings of the loop.
#[derive(Clone, Copy, Debug, Default)]
pub struct LoopConfig {
    /// Minimum time the busy pin stays low after an answer, in ns (0 = none).
    pub min_idle_ns: u32,
}

/// Why the loop stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fatal {
    /// Receiving failed.
    RxLink,
    /// Sending failed.
    TxLink,
    /// The busy pin could not be driven.
    Pin,
}

/// How a session ended without a fatal error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Summary {
    /// Frames answered with a result.
    pub frames_ok: u32,
    /// Frames answered with an error.
    pub frames_rejected: u32,
    /// The host sent `Stop` (else the input ended).
    pub stopped: bool,
    /// Stack high-water at the end, bytes (0 = not measured).
    pub stack_high_water: u32,
}

/// The firmware application: the inference, the input buffers and the sequence state.
pub struct App<'a, I> {
    inf: I,
    bufs: FrameBuffers<'a>,
    cfg: LoopConfig,
    /// Last accepted frame of the running sequence (`None`: no sequence).
    last: Option<u32>,
    calib: Option<Calib>,
    /// Image-space division of the crop (1, 2 or 4), for projecting LiDAR points.
    img_div: usize,
    summary: Summary,
}

/// Maps a core pose/camera rejection to the wire error.
fn geometry_error(non_finite: bool) -> (ErrorKind, u32) {
    if non_finite {
        (ErrorKind::NonFinite, 0)
    } else {
        (ErrorKind::NotRigid, 0)
    }
}

impl<'a, I: Inference> App<'a, I> {
    /// An application over an inference and its receive buffers (`bufs.image` and
    /// `bufs.depth` must be sized for the inference's image).
    pub fn new(inf: I, bufs: FrameBuffers<'a>, cfg: LoopConfig) -> Self {
        let w = usize::from(inf.image_dims().0).max(1);
        let img_div = CROP_W / w;
        Self {
            img_div,
            inf,
            bufs,
            cfg,
            last: None,
            calib: None,
            summary: Summary {
                frames_ok: 0,
                frames_rejected: 0,
                stopped: false,
                stack_high_water: 0,
            },
        }
    }

    /// The inference (for inspection after a run).
    pub fn inference(&self) -> &I {
        &self.inf
    }

    /// Checks a received frame header against the sequence state.
    /// The pose and `Tr` go through the core's own constructors ([`Rigid::from_3x4`],
    /// [`Camera::new`]), so the firmware accepts exactly what the engine can use.
    fn validate(&self, h: &FrameHeader) -> Result<Camera, (ErrorKind, u32)> {
        Rigid::from_3x4(&h.pose)
            .map_err(|e| geometry_error(matches!(e, PoseError::NonFinite { .. })))?;
        let cam = Camera::new(&h.calib.p2, &h.calib.tr).map_err(|e| {
            geometry_error(matches!(
                e,
                CameraError::NonFinite { .. } | CameraError::BadTr(PoseError::NonFinite { .. })
            ))
        })?;
        if !(h.calib.p2[0] > 0.0 && h.calib.p2[5] > 0.0) {
            return Err((ErrorKind::NotRigid, 0));
        }
        if h.seq_start {
            return Ok(cam);
        }
        let Some(last) = self.last else {
            return Err((ErrorKind::NoSequence, 0));
        };
        let expected = last.wrapping_add(1);
        if h.frame != expected {
            return Err((ErrorKind::OutOfOrder, expected));
        }
        if self.calib.as_ref() != Some(&h.calib) {
            return Err((ErrorKind::CalibChanged, 0));
        }
        Ok(cam)
    }

    fn reject<W: Write>(
        &mut self,
        tx: &mut Sender<W>,
        frame: Option<u32>,
        kind: ErrorKind,
        detail: u32,
    ) -> Result<(), Fatal> {
        self.summary.frames_rejected = self.summary.frames_rejected.saturating_add(1);
        fw_warn!("frame {}: rejected {} detail {=u32}", frame, kind, detail);
        tx.send(&Answer::Error(ErrorMsg {
            frame,
            kind,
            detail,
        }))
        .map_err(|_| Fatal::TxLink)
    }

    /// Sends the boot message.
    pub fn ready<W: Write>(&self, tx: &mut Sender<W>) -> Result<(), Fatal> {
        let (img_w, img_h) = self.inf.image_dims();
        let sat = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
        let msg = ReadyMsg {
            version: VERSION,
            img_w,
            img_h,
            n_labels: sat(self.inf.label_len()),
            max_points: sat(self.bufs.points.len() / 4),
            arena_len: sat(self.inf.arena_len()),
            model_len: sat(self.inf.model_len()),
        };
        fw_println!(
            "ready: image {=u16}x{=u16}, {=u32} labels, arena {=u32} B, model {=u32} B",
            img_w,
            img_h,
            msg.n_labels,
            msg.arena_len,
            msg.model_len
        );
        tx.send(&Answer::Ready(msg)).map_err(|_| Fatal::TxLink)
    }

    /// Runs one accepted frame: reset if asked, busy pin, timed step, answer.
    fn infer<W: Write, P: OutputPin, C: Monotonic, S: StackProbe>(
        &mut self,
        h: &FrameHeader,
        cam: &Camera,
        tx: &mut Sender<W>,
        busy: &mut P,
        clock: &mut C,
        stack: &mut S,
    ) -> Result<(), Fatal> {
        if let DepthKind::Points { n } = h.depth {
            let pts = self
                .bufs
                .points
                .get(..(n as usize).saturating_mul(4))
                .unwrap_or(&[]);
            if project_scan(cam, pts, self.img_div, self.bufs.depth).is_err() {
                return self.reject(tx, Some(h.frame), ErrorKind::Unsupported, 0);
            }
        }
        let input = FrameInput {
            frame: h.frame,
            seq_start: h.seq_start,
            image_rgb: &*self.bufs.image,
            sparse_depth: &*self.bufs.depth,
            pose: &h.pose,
            calib: &h.calib,
        };
        busy.set_high().map_err(|_| Fatal::Pin)?;
        let t0 = clock.now();
        let out = self.inf.step(&input);
        let t1 = clock.now();
        busy.set_low().map_err(|_| Fatal::Pin)?;
        let ticks = t1.wrapping_sub(t0);
        let (labels, arena_hw, state) = match out {
            Ok(o) => (
                o.labels,
                u32::try_from(o.arena_high_water).unwrap_or(u32::MAX),
                o.state,
            ),
            Err(e) => {
                let code = I::error_code(&e);
                self.last = None;
                self.calib = None;
                self.summary.frames_rejected = self.summary.frames_rejected.saturating_add(1);
                fw_warn!("frame {=u32}: inference error {=u32}", h.frame, code);
                let msg = ErrorMsg {
                    frame: Some(h.frame),
                    kind: ErrorKind::Inference,
                    detail: code,
                };
                return tx.send(&Answer::Error(msg)).map_err(|_| Fatal::TxLink);
            }
        };
        let stack_hw = stack.stack_high_water();
        let msg = ResultMsg {
            frame: h.frame,
            n_labels: 0,
            rle_len: 0,
            labels_crc: 0,
            ticks,
            tick_unit: clock.unit(),
            tick_resolution: clock.resolution(),
            arena_high_water: arena_hw,
            stack_high_water: stack_hw,
            state,
        };
        fw_println!(
            "frame {=u32}: {=u64} ticks, arena {=u32} B, stack {=u32} B",
            h.frame,
            ticks,
            arena_hw,
            stack_hw
        );
        tx.send_result(msg, labels).map_err(|_| Fatal::TxLink)?;
        self.last = Some(h.frame);
        self.calib = Some(h.calib);
        self.summary.frames_ok = self.summary.frames_ok.saturating_add(1);
        Ok(())
    }

    /// Serves requests until `Stop` or the end of input, then sends [`Answer::Bye`]. Only a
    /// failing link or pin ends it early.
    pub fn run<R, W, P, D, C, S>(
        &mut self,
        board: &mut Board<R, W, P, D, C, S>,
    ) -> Result<Summary, Fatal>
    where
        R: Read,
        W: Write,
        P: OutputPin,
        D: DelayNs,
        C: Monotonic,
        S: StackProbe,
    {
        let mut rx: Receiver<&mut R, RX_BUF> = Receiver::new(&mut board.rx);
        let mut tx = Sender::new(&mut board.tx);
        board.busy.set_low().map_err(|_| Fatal::Pin)?;
        self.ready(&mut tx)?;
        let (img_w, img_h) = self.inf.image_dims();
        loop {
            let got = rx
                .next(&mut self.bufs, img_w, img_h)
                .map_err(|_| Fatal::RxLink)?;
            match got {
                Received::Closed => break,
                Received::Stop => {
                    self.summary.stopped = true;
                    break;
                }
                Received::Rejected(r) => self.reject(&mut tx, r.frame, r.kind, r.detail)?,
                Received::Frame(h) => match self.validate(&h) {
                    Err((kind, detail)) => self.reject(&mut tx, Some(h.frame), kind, detail)?,
                    Ok(cam) => self.infer(
                        &h,
                        &cam,
                        &mut tx,
                        &mut board.busy,
                        &mut board.clock,
                        &mut board.stack,
                    )?,
                },
            }
            if self.cfg.min_idle_ns > 0 {
                board.delay.delay_ns(self.cfg.min_idle_ns);
            }
        }
        self.summary.stack_high_water = board.stack.stack_high_water();
        let bye = ByeMsg {
            frames_ok: self.summary.frames_ok,
            frames_rejected: self.summary.frames_rejected,
            stack_high_water: self.summary.stack_high_water,
        };
        fw_println!(
            "bye: {=u32} frames ok, {=u32} rejected, stack {=u32} B",
            bye.frames_ok,
            bye.frames_rejected,
            bye.stack_high_water
        );
        tx.send(&Answer::Bye(bye)).map_err(|_| Fatal::TxLink)?;
        Ok(self.summary)
    }
}
