//! The recurrent SLCF engine: one `step()` per frame over one caller-provided arena.
//!
//! Construction checks everything once (model file already validated by
//! [`ModelFile::parse`], arena size against [`arena_len`], calibration), builds the L1
//! voxel-to-pixel and voxel-depth tables from the camera (once per sequence / calibration),
//! and after that `step()` can only fail on bad *frame* input (wrong slice sizes, non-finite
//! pose), which it reports without touching the hidden state.
//!
//! A frame is the one stage list of `stages.rs` ([`FRAME`](super::stages::FRAME)), run by
//! `runner.rs` over the model file's precision: `F32` runs the float reference kernels, `F16`
//! runs them on weights stored as f16 (converted per layer into the `WScratch` buffer) with
//! every stored activation rounded to f16 (`run_float.rs`), `Int8` runs the integer-only
//! kernels (`run_i8.rs`).

use crate::camera::Camera;
use crate::config::{Config, ConfigError, Dims3, LayerId, Precision};
use crate::depth_prior::DepthError;
use crate::fov::{self, FovError};
use crate::gdp::GdpError;
use crate::grid::{Grid, GridError};
use crate::kernels::{self, ConvF32, KernelError, Kernels, PointwiseShape};
use crate::model::ActId;
use crate::model::ModelFile;
use crate::plan::{arena_len, BufId, Plan};
use crate::pose::{cur_to_prev, Rigid};
use crate::warp::WarpError;

use super::arena::{self, as_f32, as_u16, as_u32, carve, ArenaError};
use super::run_float::{float_params, FloatExec};
use super::run_i8::Int8Exec;
use super::runner::{run_frame, Ctx};

/// What went wrong in the engine. Every variant names the input or stage at fault.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EngineError {
    /// The caller's arena is shorter than [`arena_len`] of the model's configuration.
    ArenaTooSmall {
        /// Bytes the plan needs (including alignment slack).
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The model's configuration is invalid.
    Config(ConfigError),
    /// An int8 model without quantization parameters.
    MissingQuant,
    /// The image slice is not `3 * h * w` bytes of the configuration's image space.
    ImageLen {
        /// Expected bytes.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// The sparse-depth slice is not `h * w` values.
    DepthLen {
        /// Expected values.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A caller output slice has the wrong length.
    OutputLen {
        /// Expected values.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// The arena plan produced an impossible view (a bug in the plan, reported not panicked).
    Arena(ArenaError),
    /// A kernel rejected its shapes or parameters.
    Kernel(LayerOrStage, KernelError),
    /// The depth completion failed.
    Depth(DepthError),
    /// GDP failed.
    Gdp(GdpError),
    /// Building the FoV tables failed.
    Fov(FovError),
    /// Building the warp map failed.
    Warp(WarpError),
    /// The grid scale of the configuration is not supported.
    Grid(GridError),
}

/// Which layer or stage a kernel error comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerOrStage {
    /// A conv layer.
    Layer(LayerId),
    /// The upsample-add feeding `f2`.
    Add2,
    /// The upsample-add feeding `f1`.
    Add1,
}

impl From<ArenaError> for EngineError {
    fn from(e: ArenaError) -> Self {
        EngineError::Arena(e)
    }
}

/// One frame's inputs, all borrowed from the caller.
#[derive(Clone, Copy, Debug)]
pub struct FrameInputs<'i> {
    /// RGB, 8 bits, interleaved HWC, at image-space resolution (`Config::image()`).
    pub image: &'i [u8],
    /// Sparse LiDAR depth in image space, u16 in 1/256 m, 0 = none (`sparse_depth`).
    pub sparse_depth: &'i [u16],
    /// LiDAR-frame pose of this frame in the world, `T_velo(t) = Tr^-1 * Pose(t) * Tr`.
    pub pose: Rigid,
    /// First frame of a sequence: start from the learned initial state, ignore the previous one.
    pub seq_start: bool,
}

/// The largest frame-to-frame motion across which the engine carries (warps) its hidden state.
///
/// A larger motion between consecutive frames is not a vehicle moving, it is a broken pose
/// (a localization jump, a frame from another drive): the warped state would put the previous
/// scene in the wrong place, so the engine starts that frame from the learned initial state
/// instead, exactly as with `seq_start`, and reports [`StateStart::PoseJump`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionLimit {
    /// Largest translation between consecutive frames, metres.
    pub max_translation_m: f64,
    /// Largest rotation between consecutive frames, degrees.
    pub max_rotation_deg: f64,
}

impl MotionLimit {
    /// 10 m and 45 degrees per frame: 360 km/h and 450 deg/s at KITTI's 10 Hz, far beyond a car,
    /// and 10 m is under a fifth of the 51.2 m volume, so a legitimate warp is never cut.
    pub const DEFAULT: MotionLimit = MotionLimit {
        max_translation_m: 10.0,
        max_rotation_deg: 45.0,
    };

    /// Whether the relative motion `rel` (previous-to-current) exceeds the limit.
    pub fn exceeded_by(&self, rel: &Rigid) -> bool {
        !(rel.translation_norm() <= self.max_translation_m
            && rel.rotation_deg() <= self.max_rotation_deg)
    }
}

/// Where the hidden state of the last frame came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StateStart {
    /// No frame has run yet.
    None,
    /// Warped from the previous frame (the normal case).
    Carried,
    /// The learned initial state: the frame had `seq_start`, or no previous frame existed
    /// (first frame, or after [`Engine::reset`] / [`Engine::set_camera`]).
    Initial,
    /// The learned initial state because the motion from the previous frame exceeded the
    /// [`MotionLimit`].
    PoseJump,
}

/// A stage of a frame, reported to [`Probe::stage_done`] as it completes, in execution order
/// (per-stage timing: `slcf bench`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Image to the network's layout.
    Prep,
    /// Depth completion of the sparse LiDAR depth (the depth prior).
    DepthPrior,
    /// A conv layer. `F2`/`F1`: the fusion 1x1x1 with the gather of the warped state; `Cls`: the
    /// class conv with the fused argmax.
    Layer(LayerId),
    /// Gaussian depth projection of the 2D features into the L1 volume.
    Gdp,
    /// The upsample-add feeding `f2`.
    Add2,
    /// The upsample-add feeding `f1`.
    Add1,
    /// The warp map of the hidden state at level 0 (L1) or 1 (L2), when there is a previous frame.
    WarpMap(u8),
}

impl Stage {
    /// The name of the stage in tables and logs ("e1", "depth prior", "warp map L1").
    pub const fn name(self) -> &'static str {
        match self {
            Stage::Prep => "prep",
            Stage::DepthPrior => "depth prior",
            Stage::Layer(l) => l.name(),
            Stage::Gdp => "gdp",
            Stage::Add2 => "add2",
            Stage::Add1 => "add1",
            Stage::WarpMap(0) => "warp map L1",
            Stage::WarpMap(1) => "warp map L2",
            Stage::WarpMap(_) => "warp map",
        }
    }
}

/// A view of one activation tensor after a layer ran, for probes (calibration, SQNR).
#[derive(Clone, Copy, Debug)]
pub enum ActView<'v> {
    /// f32 (or f16-rounded) values.
    F32(&'v [f32]),
    /// int8 values with their real scale and zero point.
    I8 {
        /// Quantized values.
        q: &'v [i8],
        /// Real value of one step.
        scale: f32,
        /// Quantized value of real zero.
        zero_point: i32,
    },
}

/// Receives every activation tensor of a frame as soon as it is computed.
pub trait Probe {
    /// Called once per activation (in execution order). `E2`/`E1` are reported before the
    /// in-place add; in float engines the add results are reported as `ActId::H2`/`ActId::H1`
    /// (they share h2's/h1's quantization) before the new h2/h1 itself. The three laterals are
    /// each reported as `ActId::Lat`.
    fn act(&mut self, id: ActId, view: ActView<'_>);

    /// Called when a [`Stage`] of the frame completes (default: nothing).
    fn stage_done(&mut self, _stage: Stage) {}
}

/// A probe that ignores everything.
pub struct NoProbe;

impl Probe for NoProbe {
    fn act(&mut self, _id: ActId, _view: ActView<'_>) {}
}

/// The engine: a model, an arena, the recurrent state.
pub struct Engine<'m, 'a> {
    model: &'m ModelFile<'m>,
    cfg: Config,
    plan: Plan,
    arena: &'a mut [u8],
    kernels: &'static dyn Kernels,
    /// true when `H1b`/`H2b` hold the previous state (false: `H1a`/`H2a`).
    prev_is_b: bool,
    prev_pose: Option<Rigid>,
    frames: u64,
    fov_voxels: usize,
    motion_limit: Option<MotionLimit>,
    last_start: StateStart,
    row_skip: bool,
    /// `(computed, total)` output rows of each [`ENCODER`] conv in the last int8 frame.
    encoder_rows: [(usize, usize); ENCODER.len()],
}

/// The frame-local int8 3D convs, in order, whose skipped rows the FoV saving chains
/// (`kernels::rows`): each one's inactive input column is the previous one's output column.
pub const ENCODER: [LayerId; 6] = LayerId::E1.run();

/// The byte [`Engine::arena_high_water`] looks for: paint the arena with it before
/// [`Engine::new`] to measure how much of it the engine really writes.
pub const ARENA_PAINT: u8 = 0xA5;

impl<'m, 'a> Engine<'m, 'a> {
    /// Builds an engine for `model` over `arena` for a camera (calibration of the sequence).
    ///
    /// Errors: [`EngineError::ArenaTooSmall`] when `arena.len() < arena_len(config)`.
    pub fn new(
        model: &'m ModelFile<'m>,
        arena: &'a mut [u8],
        camera: &Camera,
    ) -> Result<Self, EngineError> {
        let cfg = *model.config();
        cfg.validate().map_err(EngineError::Config)?;
        if cfg.precision == Precision::Int8 && model.quant().is_none() {
            return Err(EngineError::MissingQuant);
        }
        let needed = arena_len(&cfg);
        if arena.len() < needed {
            return Err(EngineError::ArenaTooSmall {
                needed,
                got: arena.len(),
            });
        }
        let arena = arena::align64(arena);
        let mut e = Engine {
            model,
            cfg,
            plan: Plan::new(&cfg),
            arena,
            kernels: kernels::select(),
            prev_is_b: false,
            prev_pose: None,
            frames: 0,
            fov_voxels: 0,
            motion_limit: Some(MotionLimit::DEFAULT),
            last_start: StateStart::None,
            row_skip: true,
            encoder_rows: [(0, 0); ENCODER.len()],
        };
        e.set_camera(camera)?;
        Ok(e)
    }

    /// Sets the motion beyond which the hidden state is reset instead of warped (`None`: always
    /// warp). The default is [`MotionLimit::DEFAULT`].
    pub fn set_motion_limit(&mut self, limit: Option<MotionLimit>) {
        self.motion_limit = limit;
    }

    /// Where the hidden state of the last successful frame came from (a failed step changes
    /// neither the state nor this).
    pub fn last_state_start(&self) -> StateStart {
        self.last_start
    }

    /// Measured arena high-water in bytes from the start of the 64-byte-aligned arena: one past
    /// the last byte that differs from [`ARENA_PAINT`]. Meaningful when the caller painted the
    /// whole arena with `ARENA_PAINT` before [`Engine::new`] (a byte written with the paint value
    /// itself is not seen, so this can only under-read by the tail of such a run). An O(arena)
    /// scan, for budgets and soak tests, not for the frame loop.
    pub fn arena_high_water(&self) -> usize {
        self.arena
            .iter()
            .rposition(|&b| b != ARENA_PAINT)
            .map_or(0, |i| i + 1)
    }

    /// Turns the FoV saving of the int8 encoder convs ([`ENCODER`]) on (the default) or off:
    /// with it on, the output rows whose receptive field reads only inactive input (GDP's zero
    /// point outside the camera frustum or far from the depth prior, and the constant it
    /// becomes through each conv) are not computed but written as their constant
    /// (`kernels::rows`); the output bits are the same either way.
    pub fn set_row_skip(&mut self, on: bool) {
        self.row_skip = on;
    }

    /// `(computed, total)` output rows (z columns) of each [`ENCODER`] conv in the last int8
    /// frame: what the FoV saving skipped (`(0, 0)` before the first int8 frame).
    pub fn encoder_rows(&self) -> [(LayerId, usize, usize); ENCODER.len()] {
        let mut r = [(LayerId::E1, 0, 0); ENCODER.len()];
        for ((o, &l), &(d, t)) in r.iter_mut().zip(&ENCODER).zip(&self.encoder_rows) {
            *o = (l, d, t);
        }
        r
    }

    /// Replaces the kernel implementation (e.g. the scalar reference, to compare bit for bit).
    pub fn set_kernels(&mut self, k: &'static dyn Kernels) {
        self.kernels = k;
    }

    /// Rebuilds the FoV tables for a new calibration and resets the recurrent state.
    pub fn set_camera(&mut self, camera: &Camera) -> Result<(), EngineError> {
        let grid = Grid::new(self.cfg.grid_scale(0)).map_err(EngineError::Grid)?;
        let [pix, dep] = carve(
            self.arena,
            [
                self.plan.range(BufId::VoxPix),
                self.plan.range(BufId::VoxDepth),
            ],
        )?;
        self.fov_voxels = fov::voxel_pixel_table(
            camera,
            &grid,
            self.cfg.img_div as usize,
            as_u32(pix)?,
            as_u16(dep)?,
        )
        .map_err(EngineError::Fov)?;
        self.reset();
        Ok(())
    }

    /// Forgets the hidden state: the next frame starts from the learned initial state.
    pub fn reset(&mut self) {
        self.prev_pose = None;
    }

    /// The configuration of the loaded model.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The memory plan in use.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Frames run since construction.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// L1 voxels inside the camera FoV.
    pub fn fov_voxels(&self) -> usize {
        self.fov_voxels
    }

    /// The L1 voxel-to-pixel table (image-space pixel index or `NO_PIXEL` per voxel).
    pub fn voxel_pixels(&self) -> &[u32] {
        let r = self.plan.range(BufId::VoxPix);
        self.arena.get(r).map(bytemuck::cast_slice).unwrap_or(&[])
    }

    /// Runs one frame and returns the labels at L1 (u8 class per voxel, flat index order).
    pub fn step(&mut self, inp: &FrameInputs<'_>) -> Result<&[u8], EngineError> {
        self.step_probed(inp, &mut NoProbe)
    }

    /// [`Engine::step`] reporting every activation to `probe`.
    pub fn step_probed(
        &mut self,
        inp: &FrameInputs<'_>,
        probe: &mut dyn Probe,
    ) -> Result<&[u8], EngineError> {
        let img = self.cfg.image();
        if inp.image.len() != 3 * img.len() {
            return Err(EngineError::ImageLen {
                expected: 3 * img.len(),
                got: inp.image.len(),
            });
        }
        if inp.sparse_depth.len() != img.len() {
            return Err(EngineError::DepthLen {
                expected: img.len(),
                got: inp.sparse_depth.len(),
            });
        }
        if inp.seq_start {
            self.reset();
        }
        // The warp from the previous frame, if there is one and the motion is plausible.
        let mut start = StateStart::Initial;
        let warp = match self.prev_pose.map(|prev| cur_to_prev(&prev, &inp.pose)) {
            Some(rel) if self.motion_limit.is_some_and(|l| l.exceeded_by(&rel)) => {
                start = StateStart::PoseJump;
                None
            }
            Some(rel) => {
                start = StateStart::Carried;
                Some(rel)
            }
            None => None,
        };
        let mut cx = Ctx {
            model: self.model,
            cfg: self.cfg,
            plan: &self.plan,
            arena: &mut *self.arena,
            kernels: self.kernels,
        };
        let (warp, prev_is_b) = (warp.as_ref(), self.prev_is_b);
        match self.cfg.precision {
            Precision::F32 | Precision::F16 => {
                let mut x = FloatExec::new(self.cfg.precision);
                run_frame(&mut cx, &mut x, inp, warp, prev_is_b, probe)?;
            }
            Precision::Int8 => {
                let q = *self.model.quant().ok_or(EngineError::MissingQuant)?;
                let rows = &mut self.encoder_rows;
                let mut x = Int8Exec::new(&self.cfg, q, self.row_skip, rows);
                run_frame(&mut cx, &mut x, inp, warp, prev_is_b, probe)?;
            }
        }
        self.prev_is_b = !self.prev_is_b;
        self.prev_pose = Some(inp.pose);
        self.frames += 1;
        self.last_start = start;
        Ok(self.labels())
    }

    /// The labels of the last frame (L1, flat order); zeros before the first frame.
    pub fn labels(&self) -> &[u8] {
        self.arena
            .get(self.plan.range(BufId::Labels))
            .unwrap_or(&[])
    }

    /// Upsamples the last labels to the 1:1 grid (nearest), into `out` (`256*256*32`).
    pub fn labels_full(&self, out: &mut [u8]) -> Result<(), EngineError> {
        let g = self.cfg.grid(0);
        let k = self.cfg.grid_scale(0);
        let full = Dims3 {
            x: g.x * k,
            y: g.y * k,
            z: g.z * k,
        };
        if out.len() != full.len() {
            return Err(EngineError::OutputLen {
                expected: full.len(),
                got: out.len(),
            });
        }
        let src = self.labels();
        for (i, o) in out.iter_mut().enumerate() {
            let z = i % full.z;
            let y = (i / full.z) % full.y;
            let x = i / (full.z * full.y);
            let j = ((x / k) * g.y + y / k) * g.z + z / k;
            *o = src.get(j).copied().unwrap_or(0);
        }
        Ok(())
    }

    /// The current hidden state h1 (level 0) or h2 (level 1) after the last step, as raw
    /// arena bytes (f32 or i8 per the precision). For tests and diagnostics.
    pub fn hidden_bytes(&self, level: usize) -> &[u8] {
        // After a step, the newest state sits in the buffer that will be "prev" next frame.
        let id = match (level, self.prev_is_b) {
            (0, true) => BufId::H1b,
            (0, false) => BufId::H1a,
            (_, true) => BufId::H2b,
            (_, false) => BufId::H2a,
        };
        self.arena.get(self.plan.range(id)).unwrap_or(&[])
    }

    /// Float logits `[classes][L1]` of the last frame, recomputed from the head activation
    /// (still in the arena until the next step) into a caller buffer. Float models only.
    pub fn logits_f32(&mut self, out: &mut [f32]) -> Result<(), EngineError> {
        let n = self.cfg.grid(0).len();
        let spec = self.cfg.conv(LayerId::Cls);
        if out.len() != spec.cout * n {
            return Err(EngineError::OutputLen {
                expected: spec.cout * n,
                got: out.len(),
            });
        }
        let [hd, ws] = carve(
            self.arena,
            [self.plan.range(BufId::Hd), self.plan.range(BufId::WScratch)],
        )?;
        let hd = as_f32(hd)?;
        let ws = as_f32(ws)?;
        let (w, b) = float_params(self.model, self.cfg.precision, LayerId::Cls, ws);
        let e = |k| EngineError::Kernel(LayerOrStage::Layer(LayerId::Cls), k);
        let shape = PointwiseShape::new(spec.cin, spec.cout, n).map_err(e)?;
        kernels::reference_f32::class_logits(
            &shape,
            hd,
            &ConvF32 {
                weights: w,
                bias: b,
                relu: false,
            },
            0..n,
            out,
        )
        .map_err(e)
    }
}
