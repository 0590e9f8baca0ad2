//! The one runner of a frame: [`run_frame`] walks [`FRAME`] over an [`Exec`], the arithmetic of
//! one precision (`run_float.rs`: f32 and f16, `run_i8.rs`: int8).
//!
//! The runner owns the order: which op runs next, which activations are reported to the
//! [`Probe`] and when, which [`Stage`] completes. An `Exec` only computes one op over the arena
//! and views a buffer for the probe.

use crate::config::{Config, Dims2, Dims3, LayerId};
use crate::depth_prior;
use crate::grid::Grid;
use crate::kernels::{FusionInput, FusionShape, KernelError, Kernels};
use crate::model::{ActId, ModelFile};
use crate::plan::{BufId, Plan};
use crate::pose::Rigid;
use crate::warp::WarpXform;

use super::arena::{as_u16, carve};
use super::engine::{EngineError, FrameInputs, LayerOrStage, Probe, Stage};
use super::stages::{Conv, Op, UpAdd, FRAME};

/// What an op runs over: the model, the configuration, the arena and its plan, the kernels.
pub(super) struct Ctx<'c, 'm> {
    /// The model file.
    pub model: &'m ModelFile<'m>,
    /// Its configuration.
    pub cfg: Config,
    /// The arena's plan.
    pub plan: &'c Plan,
    /// The (aligned) arena.
    pub arena: &'c mut [u8],
    /// The kernel implementation.
    pub kernels: &'static dyn Kernels,
}

impl Ctx<'_, '_> {
    /// Disjoint mutable views of buffers, in the order asked.
    pub fn bufs<const N: usize>(&mut self, ids: [BufId; N]) -> Result<[&mut [u8]; N], EngineError> {
        let plan = self.plan;
        Ok(carve(self.arena, ids.map(|id| plan.range(id)))?)
    }

    /// The bytes of a buffer (`None` if the plan puts it out of the arena).
    pub fn bytes(&self, id: BufId) -> Option<&[u8]> {
        self.arena.get(self.plan.range(id))
    }
}

/// The arithmetic of one precision: one method per kind of op of [`FRAME`], each computing it
/// over the arena, buffers resolved. Called by [`run_frame`] only, in the list's order.
pub(super) trait Exec {
    /// Whether an add's result is reported (as the hidden state's activation, whose
    /// quantization it shares) after the add's stage completes.
    const REPORTS_ADD: bool;
    /// Whether the new hidden state is reported after the fusion's stage completes (else
    /// before).
    const STATE_AFTER_FUSION: bool;

    /// The caller's image into `dst`.
    fn prep(&mut self, cx: &mut Ctx<'_, '_>, image: &[u8], dst: BufId) -> Result<(), EngineError>;
    /// A 2D conv on an input of `dims`.
    fn conv2d(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        dims: Dims2,
    ) -> Result<(), EngineError>;
    /// The GDP of the three laterals into `dst`.
    fn gdp(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        lat: [BufId; 3],
        depth: BufId,
        dst: BufId,
    ) -> Result<(), EngineError>;
    /// A 3D conv on an input of `dims`.
    fn conv3d(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        dims: Dims3,
    ) -> Result<(), EngineError>;
    /// The upsample-add `a`.
    fn add(&mut self, cx: &mut Ctx<'_, '_>, a: &UpAdd) -> Result<(), EngineError>;
    /// The fusion of `c.src` with the previous state (`bufs = (prev, wmap)`: warped through
    /// the map by `warp`, see [`fusion_input`]) into the new state `c.dst` at `level`.
    fn fusion(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        level: usize,
        bufs: (BufId, BufId),
        warp: Option<&Rigid>,
        probe: &mut dyn Probe,
    ) -> Result<(), EngineError>;
    /// The class conv with the fused argmax from `c.src` into the labels `c.dst`.
    fn class_argmax(&mut self, cx: &mut Ctx<'_, '_>, c: &Conv<BufId>) -> Result<(), EngineError>;
    /// Reports buffer `buf` as activation `act` to the probe.
    fn report(&self, cx: &Ctx<'_, '_>, buf: BufId, act: ActId, probe: &mut dyn Probe);
}

/// Runs one frame: every op of [`FRAME`] in order over `x`, reporting the activations and the
/// stages to `probe`; `warp` is the motion from the previous frame (`None`: initial state),
/// `prev_is_b` which slots of the hidden-state double buffers hold the previous states.
pub(super) fn run_frame<X: Exec>(
    cx: &mut Ctx<'_, '_>,
    x: &mut X,
    inp: &FrameInputs<'_>,
    warp: Option<&Rigid>,
    prev_is_b: bool,
    probe: &mut dyn Probe,
) -> Result<(), EngineError> {
    for op in &FRAME {
        match *op {
            Op::Prep { dst, act } => {
                x.prep(cx, inp.image, dst)?;
                x.report(cx, dst, act, probe);
            }
            Op::DepthPrior { dst, scratch } => depth_prior(cx, inp, dst, scratch)?,
            Op::Conv2d { conv, input } => {
                let c = conv.at(prev_is_b);
                x.conv2d(cx, &c, input.dims(&cx.cfg))?;
                // The laterals are reported together at the GDP.
                if c.act_out != ActId::Lat {
                    x.report(cx, c.dst, c.act_out, probe);
                }
            }
            Op::Gdp {
                lat,
                depth,
                dst,
                act_lat,
                act,
            } => {
                for l in lat {
                    x.report(cx, l, act_lat, probe);
                }
                x.gdp(cx, lat, depth, dst)?;
                x.report(cx, dst, act, probe);
            }
            Op::Conv3d { conv, level } => {
                let c = conv.at(prev_is_b);
                x.conv3d(cx, &c, cx.cfg.grid(level as usize))?;
                x.report(cx, c.dst, c.act_out, probe);
            }
            Op::Add(a) => {
                x.add(cx, &a)?;
                probe.stage_done(op.stage());
                if X::REPORTS_ADD {
                    x.report(cx, a.acc.0, a.out, probe);
                }
                continue;
            }
            Op::Fusion {
                conv,
                level,
                prev,
                wmap,
            } => {
                let c = conv.at(prev_is_b);
                let io = (prev.id(prev_is_b), wmap);
                x.fusion(cx, &c, level as usize, io, warp, probe)?;
                if !X::STATE_AFTER_FUSION {
                    x.report(cx, c.dst, c.act_out, probe);
                }
                probe.stage_done(op.stage());
                if X::STATE_AFTER_FUSION {
                    x.report(cx, c.dst, c.act_out, probe);
                }
                continue;
            }
            Op::ClassArgmax { conv } => x.class_argmax(cx, &conv.at(prev_is_b))?,
        }
        probe.stage_done(op.stage());
    }
    Ok(())
}

/// The depth completion of the caller's sparse depth into `dst` (every precision alike).
fn depth_prior(
    cx: &mut Ctx<'_, '_>,
    inp: &FrameInputs<'_>,
    dst: BufId,
    scratch: BufId,
) -> Result<(), EngineError> {
    let img = cx.cfg.image();
    let [d, t] = cx.bufs([dst, scratch])?;
    depth_prior::complete(inp.sparse_depth, img.w, img.h, as_u16(d)?, as_u16(t)?)
        .map_err(EngineError::Depth)?;
    Ok(())
}

/// The error of a kernel of `layer`.
pub(super) fn layer_err(layer: LayerId) -> impl Fn(KernelError) -> EngineError {
    move |x| EngineError::Kernel(LayerOrStage::Layer(layer), x)
}

/// The channels of the hidden state of `level` (0 for a level the configuration lacks, which
/// the kernels' shape checks reject).
pub(super) fn state_channels(cfg: &Config, level: usize) -> usize {
    cfg.ch.get(level).map_or(0, |&c| c as usize)
}

/// The shape of fusion `layer` at `level`: `c + c -> c` channels over the level's grid.
pub(super) fn fusion_shape(
    cfg: &Config,
    layer: LayerId,
    level: usize,
) -> Result<FusionShape, EngineError> {
    let c = state_channels(cfg, level);
    FusionShape::new(c, c, c, cfg.grid(level).len()).map_err(layer_err(layer))
}

/// The second operand of a fusion at `level`: with a motion `warp`, the previous state `prev`
/// gathered through the warp map, built here into `wm` and reported as [`Stage::WarpMap`];
/// without one, the learned initial state `init` (per channel or per voxel).
pub(super) fn fusion_input<'b, T>(
    k: &dyn Kernels,
    cfg: &Config,
    level: usize,
    warp: Option<&Rigid>,
    (prev, wm, init): (&'b [T], &'b mut [u32], &'b [T]),
    probe: &mut dyn Probe,
) -> Result<FusionInput<'b, T>, EngineError> {
    Ok(match warp {
        Some(t) => {
            let grid = Grid::new(cfg.grid_scale(level)).map_err(EngineError::Grid)?;
            k.warp_map(&WarpXform::new(&grid, t), wm)
                .map_err(EngineError::Warp)?;
            probe.stage_done(Stage::WarpMap(level as u8));
            FusionInput::Gather {
                src: prev,
                map: &*wm,
            }
        }
        None if init.len() == state_channels(cfg, level) => FusionInput::Broadcast(init),
        None => FusionInput::Dense(init),
    })
}
