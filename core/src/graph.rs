//! The SLCF graph: 2D encoder -> GDP -> recurrent 3D U-Net -> labels, over one arena.
//!
//! [`Engine`] owns nothing but borrows: the validated model file (flash on a target) and the
//! caller's arena, carved by [`crate::plan`]. See `engine.rs` for the step order.

pub mod arena;
mod engine;

pub use engine::{
    ActView, Engine, EngineError, FrameInputs, LayerOrStage, MotionLimit, NoProbe, Probe, Stage,
    StateStart, ARENA_PAINT, ENCODER,
};
