//! The float arithmetic of the runner: f32, and f16 (f16 weights widened per layer into the
//! `WScratch` buffer, every stored activation rounded to f16).

use crate::config::{ConvSpec, Dims2, Dims3, LayerId, Precision};
use crate::kernels::{Conv2dShape, Conv3dShape, ConvF32, KernelError, Kernels, PointwiseShape};
use crate::model::{ActId, ModelFile};
use crate::plan::BufId;
use crate::pose::Rigid;

use super::arena::{as_f32, as_u16, as_u32};
use super::engine::{ActView, EngineError, Probe};
use super::runner::{fusion_input, fusion_shape, layer_err, state_channels, Ctx, Exec};
use super::stages::{Conv, UpAdd};

/// The f32 and f16 engines' [`Exec`].
pub(super) struct FloatExec {
    /// f16: round every stored activation to f16.
    f16: bool,
}

impl FloatExec {
    /// The arithmetic of a model of `precision` (F16: with f16 rounding; else f32).
    pub fn new(precision: Precision) -> Self {
        FloatExec {
            f16: precision == Precision::F16,
        }
    }

    /// A conv of `c`: its `shape` from the layer's spec, the kernel `run` on it, the output
    /// rounded to f16 in the f16 engine.
    fn conv<S>(
        &self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        shape: impl FnOnce(&ConvSpec) -> Result<S, KernelError>,
        run: impl FnOnce(&dyn Kernels, &S, &[f32], &ConvF32<'_>, &mut [f32]) -> Ran,
    ) -> Result<(), EngineError> {
        let (model, k, cfg) = (cx.model, cx.kernels, cx.cfg);
        let spec = cfg.conv(c.layer);
        let e = layer_err(c.layer);
        let shape = shape(&spec).map_err(&e)?;
        let [a, b, ws] = cx.bufs([c.src, c.dst, BufId::WScratch])?;
        let (weights, bias) = float_params(model, cfg.precision, c.layer, as_f32(ws)?);
        let out = as_f32(b)?;
        let p = ConvF32 {
            weights,
            bias,
            relu: spec.relu,
        };
        run(k, &shape, as_f32(a)?, &p, out).map_err(e)?;
        self.round(out);
        Ok(())
    }

    /// Rounds a stored activation to f16 in the f16 engine.
    fn round(&self, v: &mut [f32]) {
        if self.f16 {
            v.iter_mut().for_each(|x| *x = round_f16(*x));
        }
    }
}

/// What a kernel returns.
type Ran = Result<(), KernelError>;

/// Rounds an f32 to the nearest f16 and back (the f16 storage precision).
#[inline]
fn round_f16(x: f32) -> f32 {
    half::f16::from_f32(x).to_f32()
}

/// The f32 weights and bias of a layer; for f16 files the weights are widened into `scratch`.
pub(super) fn float_params<'s>(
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

impl Exec for FloatExec {
    const REPORTS_ADD: bool = true;
    const STATE_AFTER_FUSION: bool = false;

    /// Channel-major `(rgb - 128) / 128`.
    fn prep(&mut self, cx: &mut Ctx<'_, '_>, image: &[u8], dst: BufId) -> Result<(), EngineError> {
        let n = cx.cfg.image().len();
        let [dst] = cx.bufs([dst])?;
        let dst = as_f32(dst)?;
        for (p, px) in image.chunks_exact(3).enumerate() {
            for (c, &v) in px.iter().enumerate() {
                if let Some(d) = dst.get_mut(c * n + p) {
                    *d = (f32::from(v) - 128.0) / 128.0;
                }
            }
        }
        Ok(())
    }

    fn conv2d(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        dims: Dims2,
    ) -> Result<(), EngineError> {
        let shape = |s: &ConvSpec| Conv2dShape::from_spec(s, dims);
        self.conv(cx, c, shape, |k, s, a, p, o| k.conv2d_f32(s, a, p, o))
    }

    fn gdp(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        [l1, l2, l3]: [BufId; 3],
        depth: BufId,
        dst: BufId,
    ) -> Result<(), EngineError> {
        let (cfg, k) = (cx.cfg, cx.kernels);
        let [l1, l2, l3, d, vp, vd, g] =
            cx.bufs([l1, l2, l3, depth, BufId::VoxPix, BufId::VoxDepth, dst])?;
        let lat = [&*as_f32(l1)?, &*as_f32(l2)?, &*as_f32(l3)?];
        let g = as_f32(g)?;
        k.gdp_f32(&cfg, lat, as_u16(d)?, as_u32(vp)?, as_u16(vd)?, g)
            .map_err(EngineError::Gdp)?;
        self.round(g);
        Ok(())
    }

    fn conv3d(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        dims: Dims3,
    ) -> Result<(), EngineError> {
        let shape = |s: &ConvSpec| Conv3dShape::from_spec(s, dims);
        self.conv(cx, c, shape, |k, s, a, p, o| k.conv3d_f32(s, a, p, o))
    }

    fn add(&mut self, cx: &mut Ctx<'_, '_>, op: &UpAdd) -> Result<(), EngineError> {
        let (k, cfg, level) = (cx.kernels, cx.cfg, op.level as usize);
        let [a, s] = cx.bufs([op.acc.0, op.src.0])?;
        let a = as_f32(a)?;
        let channels = state_channels(&cfg, level);
        k.add_upsampled_f32(channels, cfg.grid(level), a, as_f32(s)?)
            .map_err(|x| EngineError::Kernel(op.stage, x))?;
        self.round(a);
        Ok(())
    }

    fn fusion(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        level: usize,
        (prev, wmap): (BufId, BufId),
        warp: Option<&Rigid>,
        probe: &mut dyn Probe,
    ) -> Result<(), EngineError> {
        let (model, k, cfg) = (cx.model, cx.kernels, cx.cfg);
        let e = layer_err(c.layer);
        let shape = fusion_shape(&cfg, c.layer, level)?;
        let [a, hp, hn, wm, ws] = cx.bufs([c.src, prev, c.dst, wmap, BufId::WScratch])?;
        let wm = as_u32(wm)?;
        let hp = as_f32(hp)?;
        let init = model.init_f32(level);
        let b = fusion_input(k, &cfg, level, warp, (&*hp, wm, init), probe)?;
        let (weights, bias) = float_params(model, cfg.precision, c.layer, as_f32(ws)?);
        let out = as_f32(hn)?;
        let p = ConvF32 {
            weights,
            bias,
            relu: true,
        };
        k.fusion1x1_f32(&shape, as_f32(a)?, b, &p, out).map_err(e)?;
        self.round(out);
        Ok(())
    }

    fn class_argmax(&mut self, cx: &mut Ctx<'_, '_>, c: &Conv<BufId>) -> Result<(), EngineError> {
        let (model, k, cfg) = (cx.model, cx.kernels, cx.cfg);
        let spec = cfg.conv(c.layer);
        let e = layer_err(c.layer);
        let shape = PointwiseShape::new(spec.cin, spec.cout, cfg.grid(0).len()).map_err(&e)?;
        let [hd, lab, ws] = cx.bufs([c.src, c.dst, BufId::WScratch])?;
        let (weights, bias) = float_params(model, cfg.precision, c.layer, as_f32(ws)?);
        let p = ConvF32 {
            weights,
            bias,
            relu: false,
        };
        k.class_argmax_f32(&shape, as_f32(hd)?, &p, lab).map_err(e)
    }

    fn report(&self, cx: &Ctx<'_, '_>, buf: BufId, act: ActId, probe: &mut dyn Probe) {
        if let Some(Ok(v)) = cx.bytes(buf).map(bytemuck::try_cast_slice::<u8, f32>) {
            probe.act(act, ActView::F32(v));
        }
    }
}
