//! The int8 arithmetic of the runner: integer-only kernels, each activation at its file
//! quantization, and the FoV row saving chained through the encoder 3D convs ([`ENCODER`]).

use crate::config::{Config, Dims2, Dims3, LayerId};
use crate::gdp::GdpQuant;
use crate::kernels::requant::AddQuant;
use crate::kernels::{
    image_to_planes_i8, Column, Conv2dShape, Conv3dShape, ConvI8, PointwiseShape, RowWindow,
};
use crate::model::quant::ActQuant;
use crate::model::{ActId, ModelFile, QuantParams};
use crate::plan::BufId;
use crate::pose::Rigid;

use super::arena::{as_i8, as_u16, as_u32};
use super::engine::{ActView, EngineError, LayerOrStage, Probe, ENCODER};
use super::runner::{fusion_input, fusion_shape, layer_err, state_channels, Ctx, Exec};
use super::stages::{Conv, UpAdd};

/// The int8 engine's [`Exec`].
pub(super) struct Int8Exec<'r> {
    /// The model's quantization parameters.
    q: QuantParams,
    /// The inactive column of the next encoder conv's input (`None`: compute every row).
    col: Option<Column>,
    /// `(computed, total)` output rows of each [`ENCODER`] conv, written as they run.
    rows: &'r mut [(usize, usize); ENCODER.len()],
}

impl<'r> Int8Exec<'r> {
    /// The arithmetic of `q`; with `row_skip`, the FoV saving starts from GDP's zero point as
    /// `e1`'s inactive input column.
    pub fn new(
        cfg: &Config,
        q: QuantParams,
        row_skip: bool,
        rows: &'r mut [(usize, usize); ENCODER.len()],
    ) -> Self {
        let gdp_zp = act(&q, ActId::Gdp).zero_point as i8;
        let col = if row_skip {
            Column::uniform(cfg.conv(LayerId::E1).cin, cfg.grid(0).z, gdp_zp)
        } else {
            None
        };
        Int8Exec { q, col, rows }
    }

    /// The requantized conv parameters of `layer` between activations `a_in` and `a_out`.
    fn conv<'m>(
        &self,
        model: &'m ModelFile<'m>,
        layer: LayerId,
        (a_in, a_out): (ActId, ActId),
        relu: bool,
    ) -> ConvI8<'m> {
        ConvI8 {
            weights: model.weights_i8(layer),
            bias: model.bias_i32(layer),
            mult: model.mult(layer),
            shift: model.shift(layer),
            zp_in: act(&self.q, a_in).zero_point,
            zp_out: act(&self.q, a_out).zero_point,
            relu,
        }
    }
}

/// The quantization of an activation.
fn act(q: &QuantParams, id: ActId) -> ActQuant {
    // `ActId::index` is below `NUM_ACTS` by construction; the fallback is never taken.
    q.act.get(id.index()).copied().unwrap_or(ActQuant::IMAGE)
}

impl Exec for Int8Exec<'_> {
    const REPORTS_ADD: bool = false;
    const STATE_AFTER_FUSION: bool = true;

    /// `rgb - 128` planes (scale 1/128, zero point 0).
    fn prep(&mut self, cx: &mut Ctx<'_, '_>, image: &[u8], dst: BufId) -> Result<(), EngineError> {
        let n = cx.cfg.image().len();
        let [dst] = cx.bufs([dst])?;
        image_to_planes_i8(image, n, as_i8(dst));
        Ok(())
    }

    fn conv2d(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        dims: Dims2,
    ) -> Result<(), EngineError> {
        let (model, k, cfg) = (cx.model, cx.kernels, cx.cfg);
        let spec = cfg.conv(c.layer);
        let e = layer_err(c.layer);
        let shape = Conv2dShape::from_spec(&spec, dims).map_err(&e)?;
        let p = self.conv(model, c.layer, (c.act_in, c.act_out), spec.relu);
        let [a, b] = cx.bufs([c.src, c.dst])?;
        k.conv2d_i8(&shape, as_i8(a), &p, as_i8(b)).map_err(e)
    }

    fn gdp(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        [l1, l2, l3]: [BufId; 3],
        depth: BufId,
        dst: BufId,
    ) -> Result<(), EngineError> {
        let (model, k, cfg) = (cx.model, cx.kernels, cx.cfg);
        let [l1, l2, l3, d, vp, vd, g] =
            cx.bufs([l1, l2, l3, depth, BufId::VoxPix, BufId::VoxDepth, dst])?;
        let lat = [&*as_i8(l1), &*as_i8(l2), &*as_i8(l3)];
        let gq = GdpQuant {
            lut: model.lut(),
            lat_zp: act(&self.q, ActId::Lat).zero_point,
            out_zp: act(&self.q, ActId::Gdp).zero_point,
            multiplier: self.q.gdp.mult,
            shift: self.q.gdp.shift,
        };
        k.gdp_int8(
            &cfg,
            &gq,
            lat,
            as_u16(d)?,
            as_u32(vp)?,
            as_u16(vd)?,
            as_i8(g),
        )
        .map_err(EngineError::Gdp)
    }

    /// An [`ENCODER`] conv computes only the rows that read active input (when the FoV saving
    /// is on) and hands its output's inactive column to the next; the others compute all rows.
    fn conv3d(
        &mut self,
        cx: &mut Ctx<'_, '_>,
        c: &Conv<BufId>,
        dims: Dims3,
    ) -> Result<(), EngineError> {
        let (model, k, cfg) = (cx.model, cx.kernels, cx.cfg);
        let slot = ENCODER.iter().position(|&l| l == c.layer);
        let col = match slot {
            Some(_) => self.col.take(),
            None => None,
        };
        let spec = cfg.conv(c.layer);
        let e = layer_err(c.layer);
        let shape = Conv3dShape::from_spec(&spec, dims).map_err(&e)?;
        let p = self.conv(model, c.layer, (c.act_in, c.act_out), spec.relu);
        let [a, b] = cx.bufs([c.src, c.dst])?;
        let input = as_i8(a);
        let rows = match &col {
            Some(col) => RowWindow::active(&shape, input, &p, col).map_err(&e)?,
            None => RowWindow::all(),
        };
        let d = shape.output();
        if let Some(stat) = slot.and_then(|i| self.rows.get_mut(i)) {
            *stat = (rows.computed(d.x, d.y), d.x * d.y);
        }
        k.conv3d_i8_rows(&shape, input, &p, &rows, as_i8(b))
            .map_err(e)?;
        if slot.is_some() {
            self.col = rows.output_column().cloned();
        }
        Ok(())
    }

    fn add(&mut self, cx: &mut Ctx<'_, '_>, op: &UpAdd) -> Result<(), EngineError> {
        let (k, cfg, level) = (cx.kernels, cx.cfg, op.level as usize);
        let p = match op.stage {
            LayerOrStage::Add2 => self.q.add2,
            _ => self.q.add1,
        };
        let aq = AddQuant {
            zp_a: act(&self.q, op.acc.1).zero_point,
            mult_a: p.a_mult,
            shift_a: p.a_shift,
            zp_b: act(&self.q, op.src.1).zero_point,
            mult_b: p.b_mult,
            shift_b: p.b_shift,
            mult_out: p.out_mult,
            shift_out: p.out_shift,
            zp_out: act(&self.q, op.out).zero_point,
        };
        let c = state_channels(&cfg, level);
        let [a, s] = cx.bufs([op.acc.0, op.src.0])?;
        k.add_upsampled_i8(c, cfg.grid(level), as_i8(a), as_i8(s), &aq)
            .map_err(|x| EngineError::Kernel(op.stage, x))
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
        let p = self.conv(model, c.layer, (c.act_in, c.act_out), true);
        let [a, hp, hn, wm] = cx.bufs([c.src, prev, c.dst, wmap])?;
        let wm = as_u32(wm)?;
        let hp = as_i8(hp);
        let init = model.init_i8(level);
        let b = fusion_input(k, &cfg, level, warp, (&*hp, wm, init), probe)?;
        k.fusion1x1_i8(&shape, as_i8(a), b, &p, as_i8(hn))
            .map_err(e)
    }

    fn class_argmax(&mut self, cx: &mut Ctx<'_, '_>, c: &Conv<BufId>) -> Result<(), EngineError> {
        let (model, k, cfg) = (cx.model, cx.kernels, cx.cfg);
        let spec = cfg.conv(c.layer);
        let e = layer_err(c.layer);
        let shape = PointwiseShape::new(spec.cin, spec.cout, cfg.grid(0).len()).map_err(&e)?;
        let p = self.conv(model, c.layer, (c.act_in, c.act_out), false);
        let [hd, lab] = cx.bufs([c.src, c.dst])?;
        k.class_argmax_i8(&shape, as_i8(hd), &p, lab).map_err(e)
    }

    fn report(&self, cx: &Ctx<'_, '_>, buf: BufId, id: ActId, probe: &mut dyn Probe) {
        let a = act(&self.q, id);
        let q = cx.bytes(buf).map_or(&[][..], bytemuck::cast_slice);
        probe.act(
            id,
            ActView::I8 {
                q,
                scale: a.scale,
                zero_point: a.zero_point,
            },
        );
    }
}
