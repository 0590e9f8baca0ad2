//! One pass of `slcf eval` over a sequence: per precision a [`Runner`] (its engine and its
//! report [`Column`]), and [`Pass`], what one frame does with them — step every engine on the
//! same inputs, score each column (ground truth, consistency, agreement with f32, the margins),
//! write the submission files and the pictures.

use std::path::{Path, PathBuf};
use std::time::Instant;

use slcf_core::config::Config;
use slcf_core::fov::{self, NO_PIXEL};
use slcf_core::graph::{Engine, FrameInputs};
use slcf_core::grid::{upsample_nearest, Grid, FULL, FULL_LEN};
use slcf_core::metrics::{accumulate_consistency, ConfusionMatrix, Mask, MetricsError};
use slcf_core::model::quant::ActId;
use slcf_core::model::ModelFile;
use slcf_core::pose::{cur_to_prev, Rigid};
use slcf_core::warp::{self, OUTSIDE};

use super::{
    figures, margin, truth, Capture, EvalError, EvalOptions, EvalPrecision, FloatReference,
    SqnrAccumulator, BASE, CONSISTENCY_REGION,
};
use crate::frames::{FrameData, SequenceInputs};
use crate::gt::InvalidSource;
use crate::kitti::dataset::frame_stem;
use crate::pictures::column_mask_pixels;
use crate::report::model::median;
use crate::report::{
    write_submission, GtKind, LayerSqnr, PrecisionAccumulator, PrecisionReport, ReportError,
};

/// One column of the report (a precision, or the float reference) and what is accumulated
/// for it frame by frame.
pub(super) struct Column {
    pub(super) name: &'static str,
    acc: PrecisionAccumulator,
    /// This frame's labels at 1:1.
    pub(super) labels: Vec<u8>,
    /// The previous frame's labels at 1:1.
    prev: Vec<u8>,
    /// Inference time per frame, ms.
    pub(super) times: Vec<f64>,
}

/// What scoring a frame needs besides a column's labels.
struct FrameCtx<'c> {
    stem: &'c str,
    seq: &'c str,
    truth: Option<&'c truth::FrameTruth>,
    fov: &'c [u32],
    /// The consistency warp (1:1) from the previous frame; `None` on the first frame.
    warp: Option<&'c [u32]>,
    out: &'c Path,
}

impl Column {
    pub(super) fn new(name: &'static str) -> Column {
        Column {
            name,
            acc: PrecisionAccumulator::new(name),
            labels: vec![0u8; FULL_LEN],
            prev: vec![0u8; FULL_LEN],
            times: Vec::new(),
        }
    }

    /// Scores this frame's labels: ground truth, consistency with the previous frame,
    /// agreement with `f32` (the core f32 labels; `None` for f32 itself); writes the
    /// submission file.
    fn score(&mut self, c: &FrameCtx<'_>, f32: Option<&[u8]>) -> Result<(), EvalError> {
        let merr = |what: &'static str, source: MetricsError| EvalError::Metrics {
            what,
            frame: c.stem.to_string(),
            source,
        };
        let fov = Mask::IncludePixels(c.fov);
        if let Some(reference) = f32 {
            let mut all = ConfusionMatrix::new();
            all.accumulate(&self.labels, reference, &[])
                .map_err(|e| merr("agreement", e))?;
            let mut in_fov = ConfusionMatrix::new();
            in_fov
                .accumulate(&self.labels, reference, &[fov])
                .map_err(|e| merr("agreement", e))?;
            self.acc.add_agreement(BASE, &all, &in_fov);
        }
        if let Some(t) = c.truth {
            self.acc.add_frame(
                c.stem,
                &self.labels,
                &t.classes,
                fov,
                &[],
                self.times.last().copied(),
            )?;
        }
        if let Some(w) = c.warp {
            let mut cm = ConfusionMatrix::new();
            accumulate_consistency(&mut cm, &self.labels, &self.prev, w, &[fov])
                .map_err(|e| merr("consistency", e))?;
            self.acc.add_consistency(&cm, CONSISTENCY_REGION);
        }
        write_submission(c.out, self.name, c.seq, c.stem, &self.labels, 1)?;
        Ok(())
    }

    /// This frame becomes the previous one.
    fn advance(&mut self) {
        std::mem::swap(&mut self.labels, &mut self.prev);
    }

    /// The finished report, with the median time over every frame run.
    pub(super) fn finish(self, sqnr: Vec<LayerSqnr>) -> PrecisionReport {
        let mut pr = self.acc.finish(sqnr);
        pr.set_time_ms_median(median(&self.times));
        pr
    }
}

/// One precision's engine, its column and its activations.
pub(super) struct Runner<'m, 'a> {
    pub(super) prec: EvalPrecision,
    engine: Engine<'m, 'a>,
    capture: Capture,
    pub(super) sqnr: SqnrAccumulator,
    /// Agreement with f32 by the f32 top-2 margin (unused for f32 itself).
    pub(super) margins: margin::MarginAccumulator,
    pub(super) col: Column,
}

impl<'m, 'a> Runner<'m, 'a> {
    /// The engine of `model` (`prec`) on `arena`, for the sequence's camera; `compare`: capture
    /// its activations (for the SQNR against f32).
    pub(super) fn new(
        prec: EvalPrecision,
        model: &'m ModelFile<'m>,
        arena: &'a mut [u8],
        seq: &SequenceInputs,
        compare: bool,
    ) -> Result<Self, EvalError> {
        let engine = Engine::new(model, arena, &seq.camera).map_err(|err| EvalError::Engine {
            precision: prec.name(),
            seq: seq.name.clone(),
            frame: "setup".into(),
            err,
        })?;
        // The float engines run the host's SIMD f32 kernels (the int8 ones are the same).
        #[cfg(feature = "train")]
        let engine = {
            let mut e = engine;
            e.set_kernels(crate::float_kernels::for_model(model));
            e
        };
        Ok(Runner {
            prec,
            engine,
            capture: Capture::new(compare),
            sqnr: SqnrAccumulator::for_model(model).map_err(|e| EvalError::Equalization {
                precision: prec.name(),
                why: e.to_string(),
            })?,
            margins: margin::MarginAccumulator::default(),
            col: Column::new(prec.name()),
        })
    }

    /// Steps the engine on one frame (activations captured, time recorded without the capture's
    /// own time) and brings its labels to 1:1.
    fn step(&mut self, inputs: &FrameInputs<'_>, seq: &str, stem: &str) -> Result<(), EvalError> {
        let prec = self.prec.name();
        let eerr = |err| EvalError::Engine {
            precision: prec,
            seq: seq.to_string(),
            frame: stem.to_string(),
            err,
        };
        self.capture.begin();
        let t0 = Instant::now();
        self.engine
            .step_probed(inputs, &mut self.capture)
            .map_err(eerr)?;
        let dt = t0.elapsed().saturating_sub(self.capture.spent);
        self.col.times.push(dt.as_secs_f64() * 1e3);
        self.engine.labels_full(&mut self.col.labels).map_err(eerr)
    }
}

/// The state one evaluation carries from frame to frame besides the engines: the FoV, the
/// buffers reused every frame, and what the report's notes and the outcome list.
pub(super) struct Pass<'o> {
    opts: &'o EvalOptions,
    l1_grid: Grid,
    /// The 1:1 FoV table (pixel or `NO_PIXEL` per voxel) and its column mask for pictures.
    fov: Vec<u32>,
    fov_cols: Vec<bool>,
    pub(super) gt_kind: GtKind,
    pic_dir: PathBuf,
    img: (usize, usize),
    warp_buf: Vec<u32>,
    hd_buf: Vec<f32>,
    margin_l1: Vec<f32>,
    margin_full: Vec<f32>,
    prev_pose: Option<Rigid>,
    /// Every picture written.
    pub(super) pictures: Vec<PathBuf>,
    /// Prediction files written.
    pub(super) predictions: usize,
    /// Frames scored, and of those the ones with a real and a computed invalid mask.
    pub(super) scored: Vec<u32>,
    pub(super) invalid_real: Vec<u32>,
    pub(super) invalid_computed: Vec<u32>,
    /// Scans accumulated into each scored frame's ground truth.
    pub(super) scans: Vec<usize>,
}

impl<'o> Pass<'o> {
    /// The pass of `opts` over `seq` (frames `frames`) for a model of `cfg`: FoV tables, the
    /// kind of ground truth, the picture folder (created when pictures are on).
    pub(super) fn new(
        opts: &'o EvalOptions,
        seq: &SequenceInputs,
        cfg: &Config,
        frames: &[u32],
    ) -> Result<Self, EvalError> {
        let l1_grid = Grid::new(cfg.grid_scale(0)).map_err(|e| EvalError::Geometry {
            seq: seq.name.clone(),
            what: format!("L1 grid: {e:?}"),
        })?;
        let fov = fov_full(seq, cfg.img_div as usize)?;
        let fov_cols = column_mask_pixels(&fov, FULL)?;
        let pic_dir = opts.out.join("pictures");
        if opts.pictures {
            std::fs::create_dir_all(&pic_dir).map_err(|source| ReportError::Io {
                path: pic_dir.clone(),
                source,
            })?;
        }
        let img = cfg.image();
        Ok(Pass {
            opts,
            l1_grid,
            fov,
            fov_cols,
            gt_kind: truth::kind_for(seq.sequence(), frames),
            pic_dir,
            img: (img.w, img.h),
            warp_buf: vec![OUTSIDE; FULL_LEN],
            hd_buf: Vec::new(),
            margin_l1: Vec::new(),
            margin_full: vec![0f32; FULL_LEN],
            prev_pose: None,
            pictures: Vec::new(),
            predictions: 0,
            scored: Vec::new(),
            invalid_real: Vec::new(),
            invalid_computed: Vec::new(),
            scans: Vec::new(),
        })
    }

    /// Frame `f` (the `i`-th of the pass): every engine steps, then each column is scored and
    /// drawn; `f32_model` gives the top-2 margins of the f32 engine's head.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn frame(
        &mut self,
        i: usize,
        f: u32,
        seq: &SequenceInputs,
        cfg: &Config,
        runners: &mut [Runner<'_, '_>],
        mut reference: Option<&mut (FloatReference, Column)>,
        f32_model: &ModelFile<'_>,
    ) -> Result<(), EvalError> {
        let stem = frame_stem(f);
        let fd = seq.load(cfg, f)?;
        step_all(runners, &fd.inputs(i == 0), seq, &stem, self.opts.parallel)?;
        if let Some((net, col)) = reference.as_deref_mut() {
            let t0 = Instant::now();
            let l1 = net.step(&fd, i == 0)?;
            col.times.push(t0.elapsed().as_secs_f64() * 1e3);
            upsample_nearest(&self.l1_grid, &l1, &Grid::full(), &mut col.labels)
                .map_err(|e| EvalError::Reference(format!("frame {stem}: labels to 1:1: {e:?}")))?;
        }
        let truth = truth::load(seq.sequence(), f, self.gt_kind)?;
        if let Some(t) = &truth {
            self.scored.push(f);
            match t.invalid {
                Some(InvalidSource::Real) => self.invalid_real.push(f),
                Some(InvalidSource::Computed) => self.invalid_computed.push(f),
                None => {}
            }
            self.scans.push(t.scans);
        }
        if let Some(prev) = &self.prev_pose {
            consistency_warp(seq, prev, &fd.pose, &self.fov, &mut self.warp_buf)?;
        }
        let Some((first, rest)) = runners.split_first_mut() else {
            return Ok(());
        };
        if !rest.is_empty() {
            self.margins(first, f32_model, seq, &stem)?;
        }
        let ctx = FrameCtx {
            stem: &stem,
            seq: &seq.name,
            truth: truth.as_ref(),
            fov: &self.fov,
            warp: self.prev_pose.is_some().then_some(self.warp_buf.as_slice()),
            out: &self.opts.out,
        };
        first.col.score(&ctx, None)?;
        for r in rest.iter_mut() {
            r.sqnr
                .add(&first.capture, &r.capture)
                .map_err(|m| EvalError::Activation {
                    precision: r.prec.name(),
                    act: m.act.name(),
                    reference: m.reference,
                    other: m.other,
                })?;
            r.col.score(&ctx, Some(&first.col.labels))?;
            r.margins.add(
                &self.margin_full,
                &first.col.labels,
                &r.col.labels,
                &self.fov,
            );
        }
        if let Some((_, col)) = reference.as_deref_mut() {
            col.score(&ctx, Some(&first.col.labels))?;
        }
        self.predictions += runners.len() + usize::from(reference.is_some());
        if self.opts.pictures {
            let gt = truth.as_ref().map(|t| t.classes.as_slice());
            let mut cols: Vec<&Column> = runners.iter().map(|r| &r.col).collect();
            if let Some((_, col)) = reference.as_deref() {
                cols.push(col);
            }
            self.draw(&stem, &cols, gt, &fd)?;
        }
        for r in runners.iter_mut() {
            r.col.advance();
        }
        if let Some((_, col)) = reference {
            col.advance();
        }
        self.prev_pose = Some(fd.pose);
        Ok(())
    }

    /// The f32 engine's top-2 class margins from its hd activation, carried to 1:1.
    fn margins(
        &mut self,
        f32_runner: &Runner<'_, '_>,
        f32_model: &ModelFile<'_>,
        seq: &SequenceInputs,
        stem: &str,
    ) -> Result<(), EvalError> {
        let merr = |source| EvalError::Margin {
            frame: stem.to_string(),
            source,
        };
        // Not captured: `hd_buf` stays empty and the length check names it.
        f32_runner.capture.last_real(ActId::Hd, &mut self.hd_buf);
        self.margin_l1.resize(self.l1_grid.len(), 0.0);
        margin::top2_margins(f32_model, &self.hd_buf, &mut self.margin_l1).map_err(merr)?;
        upsample_nearest(
            &self.l1_grid,
            &self.margin_l1,
            &Grid::full(),
            &mut self.margin_full,
        )
        .map_err(|e| EvalError::Geometry {
            seq: seq.name.clone(),
            what: format!("margins to 1:1: {e:?}"),
        })
    }

    /// The frame's pictures: one panel per column (`cols[0]` is f32, the others drawn against
    /// it) and the input overlay.
    fn draw(
        &mut self,
        stem: &str,
        cols: &[&Column],
        gt: Option<&[u8]>,
        fd: &FrameData,
    ) -> Result<(), EvalError> {
        let f32_labels = cols.first().map(|c| c.labels.as_slice()).unwrap_or(&[]);
        for col in cols {
            let p = self.pic_dir.join(format!("{stem}_{}.png", col.name));
            let against = (col.name != BASE).then_some(f32_labels);
            self.pictures.push(figures::frame_panel(
                &p,
                col.name,
                &col.labels,
                gt,
                self.gt_kind.label(),
                against,
                &self.fov_cols,
            )?);
        }
        let p = self.pic_dir.join(format!("{stem}_input.png"));
        let (w, h) = self.img;
        self.pictures.push(figures::input_overlay(&p, fd, w, h)?);
        Ok(())
    }

    /// The picture folder (`OUT/pictures`).
    pub(super) fn pic_dir(&self) -> &Path {
        &self.pic_dir
    }
}

/// Steps every engine on `inputs`: one after the other, or (`parallel`) one thread each.
fn step_all(
    runners: &mut [Runner<'_, '_>],
    inputs: &FrameInputs<'_>,
    seq: &SequenceInputs,
    stem: &str,
    parallel: bool,
) -> Result<(), EvalError> {
    if !parallel {
        for r in runners.iter_mut() {
            r.step(inputs, &seq.name, stem)?;
        }
        return Ok(());
    }
    let done: Vec<Result<(), EvalError>> = std::thread::scope(|sc| {
        let handles: Vec<_> = runners
            .iter_mut()
            .map(|r| sc.spawn(|| r.step(inputs, &seq.name, stem)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(EvalError::Worker(format!("frame {stem}"))))
            })
            .collect()
    });
    done.into_iter().collect()
}

/// The 1:1 FoV table of the sequence's camera (image-space pixel or `NO_PIXEL` per voxel).
pub(super) fn fov_full(seq: &SequenceInputs, img_div: usize) -> Result<Vec<u32>, EvalError> {
    let mut pix = vec![NO_PIXEL; FULL_LEN];
    let mut depth = vec![0u16; FULL_LEN];
    fov::voxel_pixel_table(&seq.camera, &Grid::full(), img_div, &mut pix, &mut depth).map_err(
        |e| EvalError::Geometry {
            seq: seq.name.clone(),
            what: format!("FoV table: {e:?}"),
        },
    )?;
    Ok(pix)
}

/// The consistency warp at 1:1 from frame t-1 (`prev`) to frame t (`cur`): previous-grid voxel
/// per current voxel, `OUTSIDE` where it leaves the previous grid or the previous FoV.
fn consistency_warp(
    seq: &SequenceInputs,
    prev: &Rigid,
    cur: &Rigid,
    fov: &[u32],
    out: &mut [u32],
) -> Result<(), EvalError> {
    warp::warp_map(&Grid::full(), &cur_to_prev(prev, cur), out).map_err(|e| {
        EvalError::Geometry {
            seq: seq.name.clone(),
            what: format!("warp map: {e:?}"),
        }
    })?;
    for w in out.iter_mut() {
        if *w != OUTSIDE && fov.get(*w as usize).is_none_or(|&p| p == NO_PIXEL) {
            *w = OUTSIDE;
        }
    }
    Ok(())
}
