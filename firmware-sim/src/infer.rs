//! The inference behind the frame loop: a small trait, so the loop is testable with a fake and
//! runs the real `slcf-core` engine on the targets.

use crate::wire::{Calib, Mat34};

/// Everything one inference step reads; all buffers were validated by the frame loop.
#[derive(Clone, Copy, Debug)]
pub struct FrameInput<'a> {
    /// Frame number inside the sequence.
    pub frame: u32,
    /// First frame of a sequence: start from the learned initial state.
    pub seq_start: bool,
    /// RGB u8, interleaved HWC, at image-space resolution (`img_w * img_h * 3` bytes).
    pub image_rgb: &'a [u8],
    /// Sparse depth, u16 in 1/256 m per image-space pixel (0 = no depth).
    pub sparse_depth: &'a [u16],
    /// Camera-0 pose of this frame (camera 0 to world), 3x4 row-major.
    pub pose: &'a Mat34,
    /// Calibration of the sequence.
    pub calib: &'a Calib,
}

/// What a successful step returns.
#[derive(Clone, Copy, Debug)]
pub struct StepOut<'a> {
    /// Labels at L1 (`label_len` bytes, flat index order).
    pub labels: &'a [u8],
    /// Bytes of arena used so far (high-water mark).
    pub arena_high_water: usize,
    /// Where the frame's hidden state came from.
    pub state: crate::wire::StateStart,
}

/// A recurrent semantic-scene-completion network as the frame loop sees it.
pub trait Inference {
    /// Error of a step (a code is sent to the host with [`Inference::error_code`]).
    type Error: Copy + core::fmt::Debug;

    /// Image width and height (image-space pixels) the network takes.
    fn image_dims(&self) -> (u16, u16);
    /// Number of labels a step returns (L1 voxels).
    fn label_len(&self) -> usize;
    /// Bytes of arena the network reserves (`plan::arena_len` for the engine).
    fn arena_len(&self) -> usize;
    /// Bytes of the model it runs (0 for a fake).
    fn model_len(&self) -> usize;
    /// Runs one frame (resetting the recurrent state first when `input.seq_start`) and returns
    /// its labels at L1 and the arena high-water mark.
    fn step(&mut self, input: &FrameInput<'_>) -> Result<StepOut<'_>, Self::Error>;
    /// A stable numeric code for an error (sent in `ErrorMsg::detail`).
    fn error_code(err: &Self::Error) -> u32;
}

/// Errors of [`FakeInference`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FakeError {
    /// The input had the wrong length (never happens behind the frame loop's validation).
    BadInput,
}

/// A deterministic stand-in for the network: cheap, but with a recurrent state so that frame
/// order and `seq_start` change the output exactly as they would for the engine.
///
/// Label `i` of a step is a hash of the state byte `i`, an image byte, a depth value, a
/// checksum of the whole image and depth, the frame number and the pose translation, modulo
/// `classes`; the state becomes the label. The host runs the same code
/// to check the targets bit for bit.
pub struct FakeInference<'a> {
    state: &'a mut [u8],
    labels: &'a mut [u8],
    img_w: u16,
    img_h: u16,
    classes: u8,
    used: usize,
}

impl<'a> FakeInference<'a> {
    /// A fake over `state` and `labels` (equal lengths = the label count) for `img_w x img_h`
    /// images and `classes` classes (at least 1).
    pub fn new(
        state: &'a mut [u8],
        labels: &'a mut [u8],
        img_w: u16,
        img_h: u16,
        classes: u8,
    ) -> Self {
        Self {
            state,
            labels,
            img_w,
            img_h,
            classes: classes.max(1),
            used: 0,
        }
    }
}

impl Inference for FakeInference<'_> {
    type Error = FakeError;

    fn image_dims(&self) -> (u16, u16) {
        (self.img_w, self.img_h)
    }
    fn label_len(&self) -> usize {
        self.labels.len().min(self.state.len())
    }
    fn arena_len(&self) -> usize {
        self.state.len() + self.labels.len()
    }
    fn model_len(&self) -> usize {
        0
    }
    fn step(&mut self, input: &FrameInput<'_>) -> Result<StepOut<'_>, FakeError> {
        if input.seq_start {
            self.state.fill(0);
        }
        let img = input.image_rgb;
        let dep = input.sparse_depth;
        if img.is_empty() || dep.is_empty() {
            return Err(FakeError::BadInput);
        }
        let mut h0: u32 = input.frame.wrapping_mul(0x9E37_79B9);
        for t in [input.pose[3], input.pose[7], input.pose[11]] {
            // The bit pattern of the f64, so the fake is exact on every target.
            let b = t.to_bits();
            h0 = h0.rotate_left(5) ^ (b as u32) ^ ((b >> 32) as u32);
        }
        // Every input byte counts, so a wrong pixel anywhere changes the labels.
        let mut sum: u32 = 0x811C_9DC5;
        for &b in img {
            sum = (sum ^ u32::from(b)).wrapping_mul(0x0100_0193);
        }
        for &d in dep {
            sum = (sum ^ u32::from(d)).wrapping_mul(0x0100_0193);
        }
        h0 ^= sum;
        let n = self.label_len();
        for (i, (s, l)) in self
            .state
            .iter_mut()
            .zip(self.labels.iter_mut())
            .take(n)
            .enumerate()
        {
            let px = img.get(i.wrapping_mul(7) % img.len()).copied().unwrap_or(0);
            let d = dep
                .get(i.wrapping_mul(13) % dep.len())
                .copied()
                .unwrap_or(0);
            let mut h = h0 ^ (i as u32).wrapping_mul(0x85EB_CA6B);
            h ^= u32::from(*s) << 8 | u32::from(px) << 16 | u32::from(d);
            h = h.wrapping_mul(0xC2B2_AE35);
            h ^= h >> 15;
            let v = (h % u32::from(self.classes)) as u8;
            *l = v;
            *s = v;
        }
        self.used = self.arena_len();
        Ok(StepOut {
            labels: self.labels.get(..n).unwrap_or(&[]),
            arena_high_water: self.used,
            state: if input.seq_start {
                crate::wire::StateStart::Initial
            } else {
                crate::wire::StateStart::Carried
            },
        })
    }
    fn error_code(err: &FakeError) -> u32 {
        match err {
            FakeError::BadInput => 1,
        }
    }
}

mod engine;
pub use engine::{EngineFwError, EngineInference, StageClock};
