//! The SLCF graph: 2D encoder -> GDP -> recurrent 3D U-Net -> labels, over one arena.
//!
//! [`Engine`] owns nothing but borrows: the validated model file (flash on a target) and the
//! caller's arena, carved by [`crate::plan`]. A frame is the stage list [`stages::FRAME`], run by
//! `runner.rs` over the arithmetic of the model's precision.

pub mod arena;
mod engine;
mod run_float;
mod run_i8;
mod runner;
pub mod stages;

pub use engine::{
    ActView, Engine, EngineError, FrameInputs, LayerOrStage, MotionLimit, NoProbe, Probe, Stage,
    StateStart, ARENA_PAINT, ENCODER,
};
