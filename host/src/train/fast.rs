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
//! - [`gather`]: the GDP's three weighted lateral gathers and the hidden-state warp, each one
//!   op with a per-channel scatter backward;
//! - [`up_add`]: the skip connections' `up2(u) + e` with its backward;
//! - [`loss`]: the frame loss (weighted CE + sem_scal + geo_scal) and its gradient in one
//!   pass; [`loss_op`]: the same as a burn operation.
//!
//! [`OpSet::Burn`] keeps every operation burn's own: the reference the fast ops are tested
//! against (`slcf train --ops burn`).

pub mod conv;
pub mod conv_op;
pub mod gather;
pub mod loss;
pub mod loss_op;
pub mod shift;
pub mod up_add;

/// Tunes the process's allocator for training: glibc returns every freed block above its mmap
/// threshold (128 KiB at first) to the kernel, so each of a step's many multi-MiB tensors
/// came back as fresh pages that the kernel faulted in and zeroed again (~12 % of a step
/// here). Raising the mmap and trim thresholds keeps freed tensors in the heap for reuse.
/// Process-wide and idempotent; a no-op on other C libraries.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // 1 GiB: larger than any tensor of the trainer.
        const LIMIT: libc::c_int = 1 << 30;
        // SAFETY: mallopt only sets allocator parameters; these two are documented glibc
        // options, valid at any time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, LIMIT);
            libc::mallopt(libc::M_TRIM_THRESHOLD, LIMIT);
        }
    }
}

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
