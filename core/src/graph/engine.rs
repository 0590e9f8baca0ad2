//! The recurrent SLCF engine: one `step()` per frame over one caller-provided arena.
//!
//! Construction checks everything once (model file already validated by
//! [`ModelFile::parse`], arena size against [`arena_len`], calibration), builds the L1
//! voxel-to-pixel and voxel-depth tables from the camera (once per sequence / calibration),
//! and after that `step()` can only fail on bad *frame* input (wrong slice sizes, non-finite
//! pose), which it reports without touching the hidden state.
//!
//! Precision is the model file's: `F32` runs the float reference kernels, `F16` runs them on
//! weights stored as f16 (converted per layer into the `WScratch` buffer) with every stored
//! activation rounded to f16, `Int8` runs the integer-only kernels.

use core::ops::Range;

use crate::camera::Camera;
use crate::config::{Config, ConfigError, Dims3, LayerId, Precision};
use crate::depth_prior::{self, DepthError};
use crate::fov::{self, FovError};
use crate::gdp::{self, GdpError, GdpQuant};
use crate::grid::{Grid, GridError};
use crate::kernels::requant::AddQuant;
use crate::kernels::{
    self, Column, Conv2dShape, Conv3dShape, ConvF32, ConvI8, FusionInput, FusionShape, KernelError,
    Kernels, PointwiseShape, RowWindow,
};
use crate::model::ModelFile;
use crate::model::{ActId, QuantParams};
use crate::plan::{arena_len, BufId, Plan};
use crate::pose::{cur_to_prev, Rigid};
use crate::warp::{self, WarpError, WarpXform};

use super::arena::{self, as_f32, as_i8, as_u16, as_u32, carve, ArenaError};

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
pub const ENCODER: [LayerId; 6] = [
    LayerId::E1,
    LayerId::D1,
    LayerId::E2,
    LayerId::D2,
    LayerId::E3,
    LayerId::U3,
];

/// The byte [`Engine::arena_high_water`] looks for: paint the arena with it before
/// [`Engine::new`] to measure how much of it the engine really writes.
pub const ARENA_PAINT: u8 = 0xA5;

/// Rounds an f32 to the nearest f16 and back (the f16 storage precision).
#[inline]
fn round_f16(x: f32) -> f32 {
    half::f16::from_f32(x).to_f32()
}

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
        match self.cfg.precision {
            Precision::F32 | Precision::F16 => self.run_float(inp, warp.as_ref(), probe)?,
            Precision::Int8 => self.run_int8(inp, warp.as_ref(), probe)?,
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

    fn h_ids(&self) -> (BufId, BufId, BufId, BufId) {
        // (h1 prev, h1 new, h2 prev, h2 new)
        if self.prev_is_b {
            (BufId::H1b, BufId::H1a, BufId::H2b, BufId::H2a)
        } else {
            (BufId::H1a, BufId::H1b, BufId::H2a, BufId::H2b)
        }
    }

    fn r(&self, id: BufId) -> Range<usize> {
        self.plan.range(id)
    }

    // ----------------------------------------------------------------------------------- f32

    fn run_float(
        &mut self,
        inp: &FrameInputs<'_>,
        warp: Option<&Rigid>,
        probe: &mut dyn Probe,
    ) -> Result<(), EngineError> {
        let cfg = self.cfg;
        let f16 = cfg.precision == Precision::F16;
        let k = self.kernels;
        let model = self.model;
        let img = cfg.image();
        let round = |v: &mut [f32]| {
            if f16 {
                v.iter_mut().for_each(|x| *x = round_f16(*x));
            }
        };
        // prep: image to channel-major (rgb - 128) / 128.
        {
            let [dst] = carve(self.arena, [self.r(BufId::Img)])?;
            let dst = as_f32(dst)?;
            let n = img.len();
            for (p, px) in inp.image.chunks_exact(3).enumerate() {
                for (c, &v) in px.iter().enumerate() {
                    if let Some(d) = dst.get_mut(c * n + p) {
                        *d = (f32::from(v) - 128.0) / 128.0;
                    }
                }
            }
            probe.act(ActId::Img, ActView::F32(dst));
        }
        probe.stage_done(Stage::Prep);
        self.depth_prior(inp)?;
        probe.stage_done(Stage::DepthPrior);
        // 2D encoder and laterals.
        let convs2d = [
            (LayerId::C0, BufId::Img, BufId::C0, img, Some(ActId::C0)),
            (
                LayerId::C1,
                BufId::C0,
                BufId::C1,
                cfg.enc_dims(0),
                Some(ActId::C1),
            ),
            (
                LayerId::C2,
                BufId::C1,
                BufId::C2,
                cfg.enc_dims(1),
                Some(ActId::C2),
            ),
            (
                LayerId::C3,
                BufId::C2,
                BufId::C3,
                cfg.enc_dims(2),
                Some(ActId::C3),
            ),
            (LayerId::Lat1, BufId::C1, BufId::Lat1, cfg.enc_dims(1), None),
            (LayerId::Lat2, BufId::C2, BufId::Lat2, cfg.enc_dims(2), None),
            (LayerId::Lat3, BufId::C3, BufId::Lat3, cfg.enc_dims(3), None),
        ];
        for (layer, src, dst, in_dims, act) in convs2d {
            let spec = cfg.conv(layer);
            let e = move |x| EngineError::Kernel(LayerOrStage::Layer(layer), x);
            let shape = Conv2dShape::from_spec(&spec, in_dims).map_err(e)?;
            let [a, b, ws] = carve(
                self.arena,
                [self.r(src), self.r(dst), self.r(BufId::WScratch)],
            )?;
            let (w, bias) = float_params(model, cfg.precision, layer, as_f32(ws)?);
            let out = as_f32(b)?;
            k.conv2d_f32(
                &shape,
                as_f32(a)?,
                &ConvF32 {
                    weights: w,
                    bias,
                    relu: spec.relu,
                },
                out,
            )
            .map_err(e)?;
            round(out);
            if let Some(id) = act {
                probe.act(id, ActView::F32(out));
            }
            probe.stage_done(Stage::Layer(layer));
        }
        // GDP.
        {
            let [l1, l2, l3, d, vp, vd, g] = carve(
                self.arena,
                [
                    self.r(BufId::Lat1),
                    self.r(BufId::Lat2),
                    self.r(BufId::Lat3),
                    self.r(BufId::Depth),
                    self.r(BufId::VoxPix),
                    self.r(BufId::VoxDepth),
                    self.r(BufId::G),
                ],
            )?;
            let (l1, l2, l3) = (as_f32(l1)?, as_f32(l2)?, as_f32(l3)?);
            let lat = [&*l1, &*l2, &*l3];
            for v in lat {
                probe.act(ActId::Lat, ActView::F32(v));
            }
            let g = as_f32(g)?;
            gdp::gdp_f32(&cfg, lat, as_u16(d)?, as_u32(vp)?, as_u16(vd)?, g)
                .map_err(EngineError::Gdp)?;
            round(g);
            probe.act(ActId::Gdp, ActView::F32(g));
            probe.stage_done(Stage::Gdp);
        }
        // 3D encoder.
        let l = [cfg.grid(0), cfg.grid(1), cfg.grid(2)];
        let convs3d = [
            (LayerId::E1, BufId::G, BufId::E1, l[0], ActId::E1),
            (LayerId::D1, BufId::E1, BufId::D1, l[0], ActId::D1),
            (LayerId::E2, BufId::D1, BufId::E2, l[1], ActId::E2),
            (LayerId::D2, BufId::E2, BufId::D2, l[1], ActId::D2),
            (LayerId::E3, BufId::D2, BufId::E3, l[2], ActId::E3),
            (LayerId::U3, BufId::E3, BufId::U3, l[2], ActId::U3),
        ];
        for (layer, src, dst, dims, act) in convs3d {
            self.conv3d_f32(layer, src, dst, dims, act, probe)?;
        }
        let (h1p, h1n, h2p, h2n) = self.h_ids();
        // add2: E2 += up(U3); fusion f2 -> new h2.
        self.add_f32(
            LayerOrStage::Add2,
            cfg.ch[1] as usize,
            l[1],
            BufId::E2,
            BufId::U3,
        )?;
        probe.stage_done(Stage::Add2);
        self.report_f32(BufId::E2, ActId::H2, probe);
        self.fusion_f32(
            LayerId::F2,
            1,
            BufId::E2,
            h2p,
            h2n,
            BufId::W2,
            warp,
            ActId::H2,
            probe,
        )?;
        // u2 on new h2, add1: E1 += up(U2); fusion f1 -> new h1.
        self.conv3d_f32(LayerId::U2, h2n, BufId::U2, l[1], ActId::U2, probe)?;
        self.add_f32(
            LayerOrStage::Add1,
            cfg.ch[0] as usize,
            l[0],
            BufId::E1,
            BufId::U2,
        )?;
        probe.stage_done(Stage::Add1);
        self.report_f32(BufId::E1, ActId::H1, probe);
        self.fusion_f32(
            LayerId::F1,
            0,
            BufId::E1,
            h1p,
            h1n,
            BufId::W1,
            warp,
            ActId::H1,
            probe,
        )?;
        // head and classes.
        self.conv3d_f32(LayerId::Hd, h1n, BufId::Hd, l[0], ActId::Hd, probe)?;
        let spec = cfg.conv(LayerId::Cls);
        let e = |x| EngineError::Kernel(LayerOrStage::Layer(LayerId::Cls), x);
        let shape = PointwiseShape::new(spec.cin, spec.cout, l[0].len()).map_err(e)?;
        let [hd, lab, ws] = carve(
            self.arena,
            [
                self.r(BufId::Hd),
                self.r(BufId::Labels),
                self.r(BufId::WScratch),
            ],
        )?;
        let (w, b) = float_params(model, cfg.precision, LayerId::Cls, as_f32(ws)?);
        k.class_argmax_f32(
            &shape,
            as_f32(hd)?,
            &ConvF32 {
                weights: w,
                bias: b,
                relu: false,
            },
            lab,
        )
        .map_err(e)?;
        probe.stage_done(Stage::Layer(LayerId::Cls));
        Ok(())
    }

    /// Reports a float buffer to the probe (the add outputs share the h1/h2 quantization).
    fn report_f32(&self, id: BufId, act: ActId, probe: &mut dyn Probe) {
        if let Some(b) = self.arena.get(self.plan.range(id)) {
            if let Ok(v) = bytemuck::try_cast_slice::<u8, f32>(b) {
                probe.act(act, ActView::F32(v));
            }
        }
    }

    fn depth_prior(&mut self, inp: &FrameInputs<'_>) -> Result<(), EngineError> {
        let img = self.cfg.image();
        let [d, t] = carve(self.arena, [self.r(BufId::Depth), self.r(BufId::DepthTmp)])?;
        depth_prior::complete(inp.sparse_depth, img.w, img.h, as_u16(d)?, as_u16(t)?)
            .map_err(EngineError::Depth)?;
        Ok(())
    }

    fn conv3d_f32(
        &mut self,
        layer: LayerId,
        src: BufId,
        dst: BufId,
        in_dims: Dims3,
        act: ActId,
        probe: &mut dyn Probe,
    ) -> Result<(), EngineError> {
        let spec = self.cfg.conv(layer);
        let e = move |x| EngineError::Kernel(LayerOrStage::Layer(layer), x);
        let shape = Conv3dShape::from_spec(&spec, in_dims).map_err(e)?;
        let [a, b, ws] = carve(
            self.arena,
            [self.r(src), self.r(dst), self.r(BufId::WScratch)],
        )?;
        let (w, bias) = float_params(self.model, self.cfg.precision, layer, as_f32(ws)?);
        let out = as_f32(b)?;
        self.kernels
            .conv3d_f32(
                &shape,
                as_f32(a)?,
                &ConvF32 {
                    weights: w,
                    bias,
                    relu: spec.relu,
                },
                out,
            )
            .map_err(e)?;
        if self.cfg.precision == Precision::F16 {
            out.iter_mut().for_each(|x| *x = round_f16(*x));
        }
        probe.act(act, ActView::F32(out));
        probe.stage_done(Stage::Layer(layer));
        Ok(())
    }

    fn add_f32(
        &mut self,
        stage: LayerOrStage,
        channels: usize,
        fine: Dims3,
        acc: BufId,
        src: BufId,
    ) -> Result<(), EngineError> {
        let [a, s] = carve(self.arena, [self.r(acc), self.r(src)])?;
        let a = as_f32(a)?;
        self.kernels
            .add_upsampled_f32(channels, fine, a, as_f32(s)?)
            .map_err(|x| EngineError::Kernel(stage, x))?;
        if self.cfg.precision == Precision::F16 {
            a.iter_mut().for_each(|x| *x = round_f16(*x));
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn fusion_f32(
        &mut self,
        layer: LayerId,
        level: usize,
        fused: BufId,
        h_prev: BufId,
        h_new: BufId,
        wmap: BufId,
        warp: Option<&Rigid>,
        act: ActId,
        probe: &mut dyn Probe,
    ) -> Result<(), EngineError> {
        let cfg = self.cfg;
        let c = cfg.ch[level] as usize;
        let n = cfg.grid(level).len();
        let e = move |x| EngineError::Kernel(LayerOrStage::Layer(layer), x);
        let shape = FusionShape::new(c, c, c, n).map_err(e)?;
        let [a, hp, hn, wm, ws] = carve(
            self.arena,
            [
                self.r(fused),
                self.r(h_prev),
                self.r(h_new),
                self.r(wmap),
                self.r(BufId::WScratch),
            ],
        )?;
        let wm = as_u32(wm)?;
        let hp = as_f32(hp)?;
        let init = self.model.init_f32(level);
        let b = match warp {
            Some(t) => {
                let grid = Grid::new(cfg.grid_scale(level)).map_err(EngineError::Grid)?;
                warp::warp_map_xform(&WarpXform::new(&grid, t), wm).map_err(EngineError::Warp)?;
                probe.stage_done(Stage::WarpMap(level as u8));
                FusionInput::Gather {
                    src: &*hp,
                    map: &*wm,
                }
            }
            None if init.len() == c => FusionInput::Broadcast(init),
            None => FusionInput::Dense(init),
        };
        let (w, bias) = float_params(self.model, cfg.precision, layer, as_f32(ws)?);
        let out = as_f32(hn)?;
        self.kernels
            .fusion1x1_f32(
                &shape,
                as_f32(a)?,
                b,
                &ConvF32 {
                    weights: w,
                    bias,
                    relu: true,
                },
                out,
            )
            .map_err(e)?;
        if cfg.precision == Precision::F16 {
            out.iter_mut().for_each(|x| *x = round_f16(*x));
        }
        probe.act(act, ActView::F32(out));
        probe.stage_done(Stage::Layer(layer));
        Ok(())
    }

    // ---------------------------------------------------------------------------------- int8

    fn run_int8(
        &mut self,
        inp: &FrameInputs<'_>,
        warp: Option<&Rigid>,
        probe: &mut dyn Probe,
    ) -> Result<(), EngineError> {
        let cfg = self.cfg;
        let q = *self.model.quant().ok_or(EngineError::MissingQuant)?;
        let k = self.kernels;
        let img = cfg.image();
        let act_view = |id: ActId, v: &[i8], probe: &mut dyn Probe| {
            let a = q.act[id.index()];
            probe.act(
                id,
                ActView::I8 {
                    q: v,
                    scale: a.scale,
                    zero_point: a.zero_point,
                },
            );
        };
        {
            let [dst] = carve(self.arena, [self.r(BufId::Img)])?;
            let dst = as_i8(dst);
            crate::kernels::image_to_planes_i8(inp.image, img.len(), dst);
            act_view(ActId::Img, dst, probe);
        }
        probe.stage_done(Stage::Prep);
        self.depth_prior(inp)?;
        probe.stage_done(Stage::DepthPrior);
        let convs2d = [
            (
                LayerId::C0,
                BufId::Img,
                BufId::C0,
                img,
                ActId::Img,
                ActId::C0,
            ),
            (
                LayerId::C1,
                BufId::C0,
                BufId::C1,
                cfg.enc_dims(0),
                ActId::C0,
                ActId::C1,
            ),
            (
                LayerId::C2,
                BufId::C1,
                BufId::C2,
                cfg.enc_dims(1),
                ActId::C1,
                ActId::C2,
            ),
            (
                LayerId::C3,
                BufId::C2,
                BufId::C3,
                cfg.enc_dims(2),
                ActId::C2,
                ActId::C3,
            ),
            (
                LayerId::Lat1,
                BufId::C1,
                BufId::Lat1,
                cfg.enc_dims(1),
                ActId::C1,
                ActId::Lat,
            ),
            (
                LayerId::Lat2,
                BufId::C2,
                BufId::Lat2,
                cfg.enc_dims(2),
                ActId::C2,
                ActId::Lat,
            ),
            (
                LayerId::Lat3,
                BufId::C3,
                BufId::Lat3,
                cfg.enc_dims(3),
                ActId::C3,
                ActId::Lat,
            ),
        ];
        for (layer, src, dst, in_dims, a_in, a_out) in convs2d {
            let spec = cfg.conv(layer);
            let e = move |x| EngineError::Kernel(LayerOrStage::Layer(layer), x);
            let shape = Conv2dShape::from_spec(&spec, in_dims).map_err(e)?;
            let p = self.conv_i8(layer, &q, a_in, a_out, spec.relu);
            let [a, b] = carve(self.arena, [self.r(src), self.r(dst)])?;
            let out = as_i8(b);
            k.conv2d_i8(&shape, as_i8(a), &p, out).map_err(e)?;
            if a_out != ActId::Lat {
                act_view(a_out, out, probe);
            }
            probe.stage_done(Stage::Layer(layer));
        }
        {
            let [l1, l2, l3, d, vp, vd, g] = carve(
                self.arena,
                [
                    self.r(BufId::Lat1),
                    self.r(BufId::Lat2),
                    self.r(BufId::Lat3),
                    self.r(BufId::Depth),
                    self.r(BufId::VoxPix),
                    self.r(BufId::VoxDepth),
                    self.r(BufId::G),
                ],
            )?;
            let lat = [&*as_i8(l1), &*as_i8(l2), &*as_i8(l3)];
            for v in lat {
                act_view(ActId::Lat, v, probe);
            }
            let gq = GdpQuant {
                lut: self.model.lut(),
                lat_zp: q.act[ActId::Lat.index()].zero_point,
                out_zp: q.act[ActId::Gdp.index()].zero_point,
                multiplier: q.gdp.mult,
                shift: q.gdp.shift,
            };
            let g = as_i8(g);
            gdp::gdp_int8(&cfg, &gq, lat, as_u16(d)?, as_u32(vp)?, as_u16(vd)?, g)
                .map_err(EngineError::Gdp)?;
            act_view(ActId::Gdp, g, probe);
            probe.stage_done(Stage::Gdp);
        }
        let l = [cfg.grid(0), cfg.grid(1), cfg.grid(2)];
        let convs3d = [
            (
                LayerId::E1,
                BufId::G,
                BufId::E1,
                l[0],
                ActId::Gdp,
                ActId::E1,
            ),
            (
                LayerId::D1,
                BufId::E1,
                BufId::D1,
                l[0],
                ActId::E1,
                ActId::D1,
            ),
            (
                LayerId::E2,
                BufId::D1,
                BufId::E2,
                l[1],
                ActId::D1,
                ActId::E2,
            ),
            (
                LayerId::D2,
                BufId::E2,
                BufId::D2,
                l[1],
                ActId::E2,
                ActId::D2,
            ),
            (
                LayerId::E3,
                BufId::D2,
                BufId::E3,
                l[2],
                ActId::D2,
                ActId::E3,
            ),
            (
                LayerId::U3,
                BufId::E3,
                BufId::U3,
                l[2],
                ActId::E3,
                ActId::U3,
            ),
        ];
        // The FoV saving: e1's inactive input columns are GDP's zero point; each encoder
        // conv's skipped rows are the next one's inactive columns.
        let gdp_zp = q.act[ActId::Gdp.index()].zero_point as i8;
        let mut col = if self.row_skip {
            Column::uniform(cfg.conv(LayerId::E1).cin, l[0].z, gdp_zp)
        } else {
            None
        };
        for (i, (layer, src, dst, dims, a_in, a_out)) in convs3d.into_iter().enumerate() {
            let io = (src, dst, dims, a_in, a_out);
            col = self.conv3d_i8(col.as_ref(), Some(i), layer, io, &q)?;
            let v = self.arena.get(self.r(dst)).unwrap_or(&[]);
            act_view(a_out, bytemuck::cast_slice(v), probe);
            probe.stage_done(Stage::Layer(layer));
        }
        let (h1p, h1n, h2p, h2n) = self.h_ids();
        self.add_i8(
            LayerOrStage::Add2,
            &q,
            1,
            BufId::E2,
            ActId::E2,
            BufId::U3,
            ActId::U3,
            ActId::H2,
        )?;
        probe.stage_done(Stage::Add2);
        self.fusion_i8(
            LayerId::F2,
            1,
            &q,
            BufId::E2,
            h2p,
            h2n,
            BufId::W2,
            warp,
            ActId::H2,
            probe,
        )?;
        act_view(
            ActId::H2,
            bytemuck::cast_slice(self.arena.get(self.r(h2n)).unwrap_or(&[])),
            probe,
        );
        self.conv3d_i8(
            None,
            None,
            LayerId::U2,
            (h2n, BufId::U2, l[1], ActId::H2, ActId::U2),
            &q,
        )?;
        act_view(
            ActId::U2,
            bytemuck::cast_slice(self.arena.get(self.r(BufId::U2)).unwrap_or(&[])),
            probe,
        );
        probe.stage_done(Stage::Layer(LayerId::U2));
        self.add_i8(
            LayerOrStage::Add1,
            &q,
            0,
            BufId::E1,
            ActId::E1,
            BufId::U2,
            ActId::U2,
            ActId::H1,
        )?;
        probe.stage_done(Stage::Add1);
        self.fusion_i8(
            LayerId::F1,
            0,
            &q,
            BufId::E1,
            h1p,
            h1n,
            BufId::W1,
            warp,
            ActId::H1,
            probe,
        )?;
        act_view(
            ActId::H1,
            bytemuck::cast_slice(self.arena.get(self.r(h1n)).unwrap_or(&[])),
            probe,
        );
        self.conv3d_i8(
            None,
            None,
            LayerId::Hd,
            (h1n, BufId::Hd, l[0], ActId::H1, ActId::Hd),
            &q,
        )?;
        act_view(
            ActId::Hd,
            bytemuck::cast_slice(self.arena.get(self.r(BufId::Hd)).unwrap_or(&[])),
            probe,
        );
        probe.stage_done(Stage::Layer(LayerId::Hd));
        let spec = cfg.conv(LayerId::Cls);
        let e = |x| EngineError::Kernel(LayerOrStage::Layer(LayerId::Cls), x);
        let shape = PointwiseShape::new(spec.cin, spec.cout, l[0].len()).map_err(e)?;
        let p = self.conv_i8(LayerId::Cls, &q, ActId::Hd, ActId::Logits, false);
        let [hd, lab] = carve(self.arena, [self.r(BufId::Hd), self.r(BufId::Labels)])?;
        k.class_argmax_i8(&shape, as_i8(hd), &p, lab).map_err(e)?;
        probe.stage_done(Stage::Layer(LayerId::Cls));
        Ok(())
    }

    fn conv_i8(
        &self,
        layer: LayerId,
        q: &QuantParams,
        a_in: ActId,
        a_out: ActId,
        relu: bool,
    ) -> ConvI8<'m> {
        ConvI8 {
            weights: self.model.weights_i8(layer),
            bias: self.model.bias_i32(layer),
            mult: self.model.mult(layer),
            shift: self.model.shift(layer),
            zp_in: q.act[a_in.index()].zero_point,
            zp_out: q.act[a_out.index()].zero_point,
            relu,
        }
    }

    /// One int8 3D conv `io = (src, dst, input dims, input act, output act)`. With `col` (the
    /// inactive column of the input, see [`Self::set_row_skip`]) the rows that read only such
    /// columns are written as their constant instead of computed, and the output's inactive
    /// column is returned for the next conv; `stat` is the slot of
    /// [`Self::encoder_rows`] to record.
    fn conv3d_i8(
        &mut self,
        col: Option<&Column>,
        stat: Option<usize>,
        layer: LayerId,
        (src, dst, in_dims, a_in, a_out): (BufId, BufId, Dims3, ActId, ActId),
        q: &QuantParams,
    ) -> Result<Option<Column>, EngineError> {
        let spec = self.cfg.conv(layer);
        let e = move |x| EngineError::Kernel(LayerOrStage::Layer(layer), x);
        let shape = Conv3dShape::from_spec(&spec, in_dims).map_err(e)?;
        let p = self.conv_i8(layer, q, a_in, a_out, spec.relu);
        let [a, b] = carve(self.arena, [self.r(src), self.r(dst)])?;
        let input = as_i8(a);
        let rows = match col {
            Some(c) => RowWindow::active(&shape, input, &p, c).map_err(e)?,
            None => RowWindow::all(),
        };
        let d = shape.output();
        if let Some(slot) = stat.and_then(|i| self.encoder_rows.get_mut(i)) {
            *slot = (rows.computed(d.x, d.y), d.x * d.y);
        }
        self.kernels
            .conv3d_i8_rows(&shape, input, &p, &rows, as_i8(b))
            .map_err(e)?;
        Ok(rows.output_column().cloned())
    }

    #[allow(clippy::too_many_arguments)]
    fn add_i8(
        &mut self,
        stage: LayerOrStage,
        q: &QuantParams,
        level: usize,
        acc: BufId,
        acc_act: ActId,
        src: BufId,
        src_act: ActId,
        out_act: ActId,
    ) -> Result<(), EngineError> {
        let p = match stage {
            LayerOrStage::Add2 => q.add2,
            _ => q.add1,
        };
        let aq = AddQuant {
            zp_a: q.act[acc_act.index()].zero_point,
            mult_a: p.a_mult,
            shift_a: p.a_shift,
            zp_b: q.act[src_act.index()].zero_point,
            mult_b: p.b_mult,
            shift_b: p.b_shift,
            mult_out: p.out_mult,
            shift_out: p.out_shift,
            zp_out: q.act[out_act.index()].zero_point,
        };
        let c = self.cfg.ch[level] as usize;
        let fine = self.cfg.grid(level);
        let [a, s] = carve(self.arena, [self.r(acc), self.r(src)])?;
        self.kernels
            .add_upsampled_i8(c, fine, as_i8(a), as_i8(s), &aq)
            .map_err(|x| EngineError::Kernel(stage, x))
    }

    #[allow(clippy::too_many_arguments)]
    fn fusion_i8(
        &mut self,
        layer: LayerId,
        level: usize,
        q: &QuantParams,
        fused: BufId,
        h_prev: BufId,
        h_new: BufId,
        wmap: BufId,
        warp: Option<&Rigid>,
        act: ActId,
        probe: &mut dyn Probe,
    ) -> Result<(), EngineError> {
        let cfg = self.cfg;
        let c = cfg.ch[level] as usize;
        let n = cfg.grid(level).len();
        let e = move |x| EngineError::Kernel(LayerOrStage::Layer(layer), x);
        let shape = FusionShape::new(c, c, c, n).map_err(e)?;
        let p = self.conv_i8(layer, q, act, act, true);
        let [a, hp, hn, wm] = carve(
            self.arena,
            [self.r(fused), self.r(h_prev), self.r(h_new), self.r(wmap)],
        )?;
        let wm = as_u32(wm)?;
        let hp = as_i8(hp);
        let init = self.model.init_i8(level);
        let b = match warp {
            Some(t) => {
                let grid = Grid::new(cfg.grid_scale(level)).map_err(EngineError::Grid)?;
                warp::warp_map_xform(&WarpXform::new(&grid, t), wm).map_err(EngineError::Warp)?;
                probe.stage_done(Stage::WarpMap(level as u8));
                FusionInput::Gather {
                    src: &*hp,
                    map: &*wm,
                }
            }
            None if init.len() == c => FusionInput::Broadcast(init),
            None => FusionInput::Dense(init),
        };
        self.kernels
            .fusion1x1_i8(&shape, as_i8(a), b, &p, as_i8(hn))
            .map_err(e)?;
        probe.stage_done(Stage::Layer(layer));
        Ok(())
    }
}

/// The f32 weights and bias of a layer; for f16 files the weights are widened into `scratch`.
fn float_params<'s>(
    model: &'s ModelFile<'s>,
    precision: Precision,
    layer: LayerId,
    scratch: &'s mut [f32],
) -> (&'s [f32], &'s [f32]) {
    match precision {
        Precision::F16 => {
            let src = model.weights_f16(layer);
            let n = src.len().min(scratch.len());
            let (dst, _) = scratch.split_at_mut(n);
            for (d, s) in dst.iter_mut().zip(src) {
                *d = s.to_f32();
            }
            (&*dst, model.bias_f32(layer))
        }
        _ => (model.weights_f32(layer), model.bias_f32(layer)),
    }
}
