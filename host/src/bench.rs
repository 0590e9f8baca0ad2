//! Per-stage timing of the engine on real frames (`slcf bench`).
//!
//! A [`StageTimer`] probe takes the time at every [`Stage`] the engine reports as done, so one
//! frame splits into prep, depth prior, each conv, GDP, the warp maps, the adds and the class
//! argmax with nothing changed in the engine's code path (the probe calls are the same no-ops
//! in production, where [`slcf_core::graph::NoProbe`] is used). Frames 0 and 1 of a sequence
//! are stepped alternately with the state carried, so every frame after the first is a
//! steady-state frame (warp included); the first is discarded as warm-up.

use std::time::Instant;

use slcf_core::config::Config;
use slcf_core::graph::{ActView, Engine, EngineError, Probe, Stage};
use slcf_core::kernels::Kernels;
use slcf_core::model::{ActId, ModelFile};
use slcf_core::plan::arena_len;

use crate::frames::FrameData;

/// Times every stage of a frame (wall clock, seconds).
pub struct StageTimer {
    last: Instant,
    /// `(stage, seconds since the previous stage ended)`, in execution order.
    pub times: Vec<(Stage, f64)>,
}

impl StageTimer {
    /// A timer whose first interval starts now.
    pub fn start() -> Self {
        StageTimer {
            last: Instant::now(),
            times: Vec::with_capacity(32),
        }
    }
}

impl Probe for StageTimer {
    fn act(&mut self, _id: ActId, _view: ActView<'_>) {}
    fn stage_done(&mut self, stage: Stage) {
        let now = Instant::now();
        self.times
            .push((stage, now.duration_since(self.last).as_secs_f64()));
        self.last = now;
    }
}

/// The multiply-accumulates of a stage (its conv's; 0 for the other stages).
pub fn stage_macs(cfg: &Config, s: Stage) -> u64 {
    match s {
        Stage::Layer(l) => cfg.layer_macs(l),
        _ => 0,
    }
}

/// One row of [`BenchReport`]: a stage with its median time.
#[derive(Clone, Debug)]
pub struct StageRow {
    /// The stage.
    pub stage: Stage,
    /// Median milliseconds over the timed frames.
    pub ms: f64,
    /// Multiply-accumulates (convs only).
    pub macs: u64,
}

/// Per-stage medians of a run.
#[derive(Clone, Debug)]
pub struct BenchReport {
    /// Stages in execution order.
    pub rows: Vec<StageRow>,
    /// Median milliseconds of the whole frame (`Engine::step`, timed outside the probe).
    pub frame_ms: f64,
    /// Frames timed (after the warm-up).
    pub frames: usize,
    /// `(layer, computed, total)` output rows of each int8 encoder conv in the last frame
    /// (the FoV saving; zeros for a float model).
    pub encoder_rows: [(slcf_core::config::LayerId, usize, usize); slcf_core::graph::ENCODER.len()],
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => 0.0,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Steps `frames` alternately (state carried) `reps + 1` times with `kernels` and reports the
/// per-stage and whole-frame medians of the last `reps` (the first is warm-up). `row_skip`
/// turns the FoV saving of the int8 encoder convs on or off ([`Engine::set_row_skip`]).
pub fn run(
    model: &ModelFile<'_>,
    camera: &slcf_core::camera::Camera,
    frames: &[FrameData],
    kernels: &'static dyn Kernels,
    reps: usize,
    row_skip: bool,
) -> Result<BenchReport, EngineError> {
    let cfg = *model.config();
    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut engine = Engine::new(model, &mut arena, camera)?;
    engine.set_kernels(kernels);
    engine.set_row_skip(row_skip);
    let mut per_stage: Vec<(Stage, Vec<f64>)> = Vec::new();
    let mut whole = Vec::with_capacity(reps);
    for i in 0..=reps {
        let Some(f) = frames.get(i % frames.len().max(1)) else {
            break;
        };
        let mut t = StageTimer::start();
        let t0 = Instant::now();
        engine.step_probed(&f.inputs(i == 0), &mut t)?;
        let dt = t0.elapsed().as_secs_f64();
        if i == 0 {
            continue;
        }
        whole.push(dt * 1e3);
        for (k, (stage, secs)) in t.times.into_iter().enumerate() {
            match per_stage.get_mut(k) {
                Some((s, v)) if *s == stage => v.push(secs * 1e3),
                _ => {
                    // The stage list of a steady-state frame is fixed; a new one starts a row.
                    per_stage.insert(k, (stage, vec![secs * 1e3]));
                }
            }
        }
    }
    let rows = per_stage
        .into_iter()
        .map(|(stage, mut v)| StageRow {
            stage,
            ms: median(&mut v),
            macs: stage_macs(&cfg, stage),
        })
        .collect();
    Ok(BenchReport {
        rows,
        frame_ms: median(&mut whole),
        frames: whole.len(),
        encoder_rows: engine.encoder_rows(),
    })
}
