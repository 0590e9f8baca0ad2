//! The fast training ops: hand-written forward and backward passes for the convolutions (and
//! the training loss) plugged into burn as backend-extension operations, so that training
//! stays a burn program — modules, autodiff, optimizer — while its heaviest operations run
//! kernels written for this network's shapes (docs/training.md, "Fast ops").
//!
//! - [`conv`]: tiled im2col + GEMM conv kernels (forward, input and weight gradients) on f32
//!   slices, 2D and 3D, any stride, padding and dilation;
//! - [`shift`]: direct conv kernels on a zero-padded, parity-split flat layout (AVX2 + FMA
//!   with a portable twin): the forward of every non-pointwise conv, the input gradient of
//!   the stride-1 ones, the weight gradients;
//! - [`conv_op`]: those kernels as a burn operation with bias and ReLU fused, for flex and
//!   `Autodiff<Flex>`;
//! - [`up_add`]: the skip connections' `up2(u) + e` with its backward;
//! - [`loss`]: the frame loss (weighted CE + sem_scal + geo_scal) and its gradient in one
//!   pass; [`loss_op`]: the same as a burn operation.
//!
//! [`OpSet::Burn`] keeps every operation burn's own: the reference the fast ops are tested
//! against (`slcf train --ops burn`).

pub mod conv;
pub mod conv_op;
pub mod loss;
pub mod loss_op;
pub mod shift;
pub mod up_add;

/// Which implementation the network's convolutions (and loss) use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum OpSet {
    /// The fast ops of this module (the default).
    #[default]
    Fast,
    /// Burn's own operations throughout (the reference).
    Burn,
}

impl OpSet {
    /// The `--ops` spelling.
    pub fn name(self) -> &'static str {
        match self {
            OpSet::Fast => "fast",
            OpSet::Burn => "burn",
        }
    }
}
