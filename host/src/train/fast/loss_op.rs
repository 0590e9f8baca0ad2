//! The fused frame loss ([`super::loss`]) as a burn operation: logits `[C, L]` in, the loss
//! `[1]` out, its hand-written gradient under `Autodiff<Flex>`.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::TensorMetadata;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::{Tensor, TensorData};

use super::loss::{self, LossForward, LossTargets};

/// The fused loss of the fast training ops.
#[backend_extension(Flex, Autodiff)]
pub trait LossBackend: Backend {
    /// `CE + sem_scal + geo_scal` of `logits` `[C, L]` against `targets`, as a `[1]` tensor.
    fn slcf_frame_loss(logits: FloatTensor<Self>, targets: Arc<LossTargets>) -> FloatTensor<Self>;
}

/// The loss of one frame through the fused op: `logits` `[C, L]`.
pub fn frame_loss(logits: Tensor<2>, targets: Arc<LossTargets>) -> Tensor<1> {
    Tensor::from_dispatch(<Dispatch as LossBackend>::slcf_frame_loss(
        logits.into_dispatch(),
        targets,
    ))
}

fn run(logits: &FlexTensor, t: &LossTargets) -> LossForward {
    let z = logits.to_contiguous();
    match z.as_slice::<f32>() {
        Some(v) => loss::forward(v, t),
        None => loss::forward(&[], t),
    }
}

fn scalar(v: f32) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(vec![v], [1]))
}

impl LossBackend for Flex {
    fn slcf_frame_loss(logits: FlexTensor, targets: Arc<LossTargets>) -> FlexTensor {
        scalar(run(&logits, &targets).total)
    }
}

/// The backward step of [`LossBackend::slcf_frame_loss`].
#[derive(Debug)]
struct LossBackward;

/// The forward's probabilities and sums, shared with the step (no copy).
#[derive(Clone, Debug)]
struct LossState {
    fwd: Arc<LossForward>,
    targets: Arc<LossTargets>,
    shape: Vec<usize>,
}

impl Backward<Flex, 1> for LossBackward {
    type State = LossState;

    fn backward(self, ops: Ops<LossState, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node] = ops.parents;
        let up = grads.consume::<Flex>(&ops.node);
        let Some(node) = node else { return };
        let scale = up
            .to_contiguous()
            .as_slice::<f32>()
            .and_then(|s| s.first().copied())
            .unwrap_or(0.0);
        let st = ops.state;
        let dz = loss::backward(&st.fwd, &st.targets, scale);
        grads.register::<Flex>(
            node.id,
            FlexTensor::from_data(TensorData::new(dz, st.shape)),
        );
    }
}

impl<C: CheckpointStrategy> LossBackend for Autodiff<Flex, C> {
    fn slcf_frame_loss(logits: FloatTensor<Self>, targets: Arc<LossTargets>) -> FloatTensor<Self> {
        let prep = LossBackward
            .prepare::<C>([logits.node()])
            .compute_bound()
            .stateful();
        let fwd = run(logits.primitive(), &targets);
        let out = scalar(fwd.total);
        match prep {
            OpsKind::Tracked(prep) => {
                let state = LossState {
                    fwd: Arc::new(fwd),
                    targets,
                    shape: logits.primitive().shape().to_vec(),
                };
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}
