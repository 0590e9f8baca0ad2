//! [`Inference`] for the real `slcf-core` engine.
//!
//! The engine needs the camera at construction, and the camera comes with the first frame, so
//! the engine is built lazily on the first `seq_start` frame; a new calibration (only allowed
//! with `seq_start`, see [`crate::app`]) rebuilds the FoV tables with `set_camera`. The frame's
//! camera-0 pose becomes the engine's LiDAR-frame pose by `T_velo = Tr^-1 * Pose * Tr`.

use super::{FrameInput, Inference, StepOut};
use crate::wire::{Calib, StateStart};
use slcf_core::camera::{Camera, CameraError};
use slcf_core::graph::{
    ActView, Engine, EngineError, FrameInputs, Probe, Stage, StateStart as CoreStart, ARENA_PAINT,
};
use slcf_core::model::quant::ActId;
use slcf_core::model::ModelFile;
use slcf_core::pose::{velo_pose, PoseError, Rigid};

/// Errors of [`EngineInference`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EngineFwError {
    /// The engine rejected its construction or a step.
    Engine(EngineError),
    /// The calibration does not make a camera (validated before; kept for completeness).
    Camera(CameraError),
    /// The pose or `Tr` is not rigid (validated before; kept for completeness).
    Pose(PoseError),
    /// The first frame did not start a sequence.
    NotStarted,
    /// An earlier construction failed; the arena is gone.
    Failed,
}

// The engine is held by value (no heap to box it in); there is one `Slot` per firmware.
#[allow(clippy::large_enum_variant)]
enum Slot<'m, 'a> {
    Arena(&'a mut [u8]),
    Running(Engine<'m, 'a>, Calib),
    Failed,
}

/// A tick source for per-stage profiling: the target's cycle or instruction counter.
pub type StageClock = fn() -> u64;

/// Logs the ticks of every stage of a frame as it completes (`stage NAME: N ticks`, one defmt
/// line each; `slcf fw-run` turns them into a per-stage table).
struct StageTimer {
    clock: StageClock,
    last: u64,
}

impl Probe for StageTimer {
    fn act(&mut self, _id: ActId, _view: ActView<'_>) {}
    fn stage_done(&mut self, stage: Stage) {
        let now = (self.clock)();
        let ticks = now.wrapping_sub(self.last);
        fw_println!("stage {=str}: {=u64} ticks", stage.name(), ticks);
        // Re-read after logging, so the log line's own cost is not charged to the next stage.
        self.last = (self.clock)();
    }
}

/// The engine behind the frame loop.
pub struct EngineInference<'m, 'a> {
    model: &'m ModelFile<'m>,
    slot: Slot<'m, 'a>,
    arena_len: usize,
    /// Report the painted-arena high-water ([`Engine::arena_high_water`]) instead of the plan's.
    measure_arena: bool,
    /// Log per-stage ticks of this clock (see [`EngineInference::with_stage_clock`]).
    stage_clock: Option<StageClock>,
}

impl<'m, 'a> EngineInference<'m, 'a> {
    /// An inference over a parsed model and an arena of at least `plan::arena_len` bytes
    /// (checked by the engine at the first frame).
    pub fn new(model: &'m ModelFile<'m>, arena: &'a mut [u8]) -> Self {
        let arena_len = arena.len();
        Self {
            model,
            slot: Slot::Arena(arena),
            arena_len,
            measure_arena: false,
            stage_clock: None,
        }
    }

    /// Logs the ticks of `clock` spent in every stage of every frame (a profile of the target:
    /// under QEMU `-icount shift=0` the A53 cycle counter counts instructions).
    pub fn with_stage_clock(self, clock: StageClock) -> Self {
        Self {
            stage_clock: Some(clock),
            ..self
        }
    }

    /// [`EngineInference::new`] over an arena painted with [`ARENA_PAINT`] here, reporting the
    /// measured high-water (an O(arena) scan per frame: for the simulator and soak tests; the
    /// targets report the plan's figure, which costs nothing).
    pub fn new_painted(model: &'m ModelFile<'m>, arena: &'a mut [u8]) -> Self {
        arena.fill(ARENA_PAINT);
        Self {
            measure_arena: true,
            ..Self::new(model, arena)
        }
    }

    /// The engine, once the first frame has built it.
    pub fn engine(&self) -> Option<&Engine<'m, 'a>> {
        match &self.slot {
            Slot::Running(e, _) => Some(e),
            _ => None,
        }
    }
}

impl Inference for EngineInference<'_, '_> {
    type Error = EngineFwError;

    fn image_dims(&self) -> (u16, u16) {
        let d = self.model.config().image();
        (
            u16::try_from(d.w).unwrap_or(0),
            u16::try_from(d.h).unwrap_or(0),
        )
    }
    fn label_len(&self) -> usize {
        self.model.config().grid(0).len()
    }
    fn arena_len(&self) -> usize {
        self.arena_len
    }
    fn model_len(&self) -> usize {
        self.model.as_bytes().len()
    }
    fn step(&mut self, input: &FrameInput<'_>) -> Result<StepOut<'_>, EngineFwError> {
        let cam = Camera::new(&input.calib.p2, &input.calib.tr).map_err(EngineFwError::Camera)?;
        let tr = Rigid::from_3x4(&input.calib.tr).map_err(EngineFwError::Pose)?;
        let pose = Rigid::from_3x4(input.pose).map_err(EngineFwError::Pose)?;
        let slot = core::mem::replace(&mut self.slot, Slot::Failed);
        let (mut engine, calib) = match slot {
            Slot::Arena(arena) if input.seq_start => (
                Engine::new(self.model, arena, &cam).map_err(EngineFwError::Engine)?,
                *input.calib,
            ),
            Slot::Arena(arena) => {
                self.slot = Slot::Arena(arena);
                return Err(EngineFwError::NotStarted);
            }
            Slot::Running(mut e, c) => {
                if input.seq_start && c != *input.calib {
                    e.set_camera(&cam).map_err(EngineFwError::Engine)?;
                }
                (e, *input.calib)
            }
            Slot::Failed => return Err(EngineFwError::Failed),
        };
        let inputs = FrameInputs {
            image: input.image_rgb,
            sparse_depth: input.sparse_depth,
            pose: velo_pose(&pose, &tr),
            seq_start: input.seq_start,
        };
        let r = match self.stage_clock {
            Some(clock) => {
                let mut t = StageTimer {
                    clock,
                    last: clock(),
                };
                engine.step_probed(&inputs, &mut t).map(|_| ())
            }
            None => engine.step(&inputs).map(|_| ()),
        };
        let used = if self.measure_arena {
            engine.arena_high_water()
        } else {
            engine.plan().used_len()
        };
        let state = match engine.last_state_start() {
            CoreStart::PoseJump => StateStart::PoseJump,
            CoreStart::Carried => StateStart::Carried,
            CoreStart::Initial | CoreStart::None => StateStart::Initial,
        };
        self.slot = Slot::Running(engine, calib);
        r.map_err(EngineFwError::Engine)?;
        match &self.slot {
            Slot::Running(e, _) => Ok(StepOut {
                labels: e.labels(),
                arena_high_water: used,
                state,
            }),
            _ => Err(EngineFwError::Failed),
        }
    }
    fn error_code(err: &EngineFwError) -> u32 {
        match err {
            EngineFwError::NotStarted => 1,
            EngineFwError::Failed => 2,
            EngineFwError::Camera(_) => 3,
            EngineFwError::Pose(_) => 4,
            EngineFwError::Engine(e) => {
                100 + match e {
                    EngineError::ArenaTooSmall { .. } => 1,
                    EngineError::Config(_) => 2,
                    EngineError::MissingQuant => 3,
                    EngineError::ImageLen { .. } => 4,
                    EngineError::DepthLen { .. } => 5,
                    EngineError::OutputLen { .. } => 6,
                    EngineError::Arena(_) => 7,
                    EngineError::Kernel(..) => 8,
                    EngineError::Depth(_) => 9,
                    EngineError::Gdp(_) => 10,
                    EngineError::Fov(_) => 11,
                    EngineError::Warp(_) => 12,
                    EngineError::Grid(_) => 13,
                }
            }
        }
    }
}
