//! `up2(u) + e` as one burn operation: nearest-neighbour x2 upsampling of `u`
//! `[1, C, X, Y, Z]` added to `e` `[1, C, 2X, 2Y, 2Z]` (the U-Net's skip connections), with its
//! backward (`de = ds`, `du` = the sum of `ds` over each voxel's 8 children). Burn's
//! reshape + expand version materializes strided copies forward and backward.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::Shape;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::tensor::{DType, Tensor, TensorData};
use rayon::prelude::*;

/// The fused upsample-and-add of the fast training ops.
#[backend_extension(Flex, Autodiff)]
pub trait UpAddBackend: Backend {
    /// `up2(u) + e`; `u` `[1, C, X, Y, Z]`, `e` `[1, C, 2X, 2Y, 2Z]`.
    fn slcf_up2_add(u: FloatTensor<Self>, e: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// `up2(u) + e` through the fused op.
pub fn up2_add(u: Tensor<5>, e: Tensor<5>) -> Tensor<5> {
    Tensor::from_dispatch(<Dispatch as UpAddBackend>::slcf_up2_add(
        u.into_dispatch(),
        e.into_dispatch(),
    ))
}

/// `[c, x, y, z]` of `u` when `e` is its x2 and both are f32, batch 1.
fn dims(u: &FlexTensor, e: &FlexTensor) -> Option<[usize; 4]> {
    if u.dtype() != DType::F32 || e.dtype() != DType::F32 {
        return None;
    }
    match (u.shape().to_vec().as_slice(), e.shape().to_vec().as_slice()) {
        (&[1, c, x, y, z], &[1, c2, x2, y2, z2])
            if c == c2 && x2 == 2 * x && y2 == 2 * y && z2 == 2 * z =>
        {
            Some([c, x, y, z])
        }
        _ => None,
    }
}

/// The f32 values of a flex tensor (a copy when it is strided).
fn values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    super::conv_op::values(t)
}

/// The forward on slices: `s = up2(u) + e`.
pub fn forward(d: [usize; 4], u: &[f32], e: &[f32]) -> Vec<f32> {
    let [_, x, y, z] = d;
    let mut s = e.to_vec();
    let (y2, z2) = (2 * y, 2 * z);
    s.par_chunks_mut(2 * y2 * z2)
        .enumerate()
        .for_each(|(row, out)| {
            // row = c * x + a: the two output x planes 2a, 2a + 1
            let (c, a) = (row / x, row % x);
            let src = &u[(c * x + a) * y * z..(c * x + a + 1) * y * z];
            for plane in out.chunks_mut(y2 * z2) {
                for (bb, line) in plane.chunks_mut(z2).enumerate() {
                    let s_line = &src[(bb / 2) * z..(bb / 2 + 1) * z];
                    for (k, v) in line.iter_mut().enumerate() {
                        *v += s_line[k / 2];
                    }
                }
            }
        });
    s
}

/// The gradient of `u`: `du[c][a][b][k] = sum of ds over its 8 children`.
pub fn grad_u(d: [usize; 4], ds: &[f32]) -> Vec<f32> {
    let [_, x, y, z] = d;
    let (y2, z2) = (2 * y, 2 * z);
    let mut du = vec![0f32; d.iter().product()];
    du.par_chunks_mut(y * z).enumerate().for_each(|(row, out)| {
        let (c, a) = (row / x, row % x);
        for dx in 0..2 {
            let plane =
                &ds[((c * 2 * x) + 2 * a + dx) * y2 * z2..((c * 2 * x) + 2 * a + dx + 1) * y2 * z2];
            for (bb, line) in plane.chunks(z2).enumerate() {
                let o = &mut out[(bb / 2) * z..(bb / 2 + 1) * z];
                for (k, &v) in line.iter().enumerate() {
                    o[k / 2] += v;
                }
            }
        }
    });
    du
}

/// `up2(u) + e` with backend `B`'s own reshape, expand and add: the fallback.
fn burn_up2_add<B: Backend>(u: FloatTensor<B>, e: FloatTensor<B>) -> FloatTensor<B> {
    let d = u.shape().to_vec();
    let [n, c, a, b, z] = [d[0], d[1], d[2], d[3], d[4]];
    let t = B::float_reshape(u, Shape::new([n * c * a, 1, b, 1, z, 1]));
    let t = B::float_expand(t, Shape::new([n * c * a, 2, b, 2, z, 2]));
    let t = B::float_reshape(t, Shape::new([n, c, 2 * a, 2 * b, 2 * z]));
    B::float_add(t, e)
}

fn tensor(v: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(v, shape))
}

impl UpAddBackend for Flex {
    fn slcf_up2_add(u: FlexTensor, e: FlexTensor) -> FlexTensor {
        match dims(&u, &e) {
            Some(d) => tensor(forward(d, &values(&u), &values(&e)), e.shape().to_vec()),
            None => burn_up2_add::<Flex>(u, e),
        }
    }
}

/// The backward step of [`UpAddBackend::slcf_up2_add`].
#[derive(Debug)]
struct UpAddBackward;

impl Backward<Flex, 2> for UpAddBackward {
    type State = ([usize; 4], Vec<usize>);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_u, node_e] = ops.parents;
        let (d, e_shape) = ops.state;
        let ds = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node_u {
            let du = grad_u(d, &values(&ds));
            grads.register::<Flex>(node.id, tensor(du, vec![1, d[0], d[1], d[2], d[3]]));
        }
        if let Some(node) = node_e {
            grads.register::<Flex>(
                node.id,
                ds.reshape(Shape::new_raw(e_shape.into_iter().collect())),
            );
        }
    }
}

impl<C: CheckpointStrategy> UpAddBackend for Autodiff<Flex, C> {
    fn slcf_up2_add(u: FloatTensor<Self>, e: FloatTensor<Self>) -> FloatTensor<Self> {
        let Some(d) = dims(u.primitive(), e.primitive()) else {
            return burn_up2_add::<Self>(u, e);
        };
        let prep = UpAddBackward
            .prepare::<C>([u.node(), e.node()])
            .compute_bound()
            .stateful();
        let e_shape = e.primitive().shape().to_vec();
        let s = tensor(
            forward(d, &values(u.primitive()), &values(e.primitive())),
            e_shape.clone(),
        );
        match prep {
            OpsKind::Tracked(prep) => prep.finish((d, e_shape), s),
            OpsKind::UnTracked(prep) => prep.finish(s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn up2_add_and_its_gradient_by_hand() {
        // c = 1, 1x1x2 -> 2x2x4
        let u = [1.0, 2.0];
        let e: Vec<f32> = (0..16).map(|i| i as f32).collect();
        let s = forward([1, 1, 1, 2], &u, &e);
        for (i, v) in s.iter().enumerate() {
            let z = i % 4;
            assert_eq!(*v, i as f32 + u[z / 2], "voxel {i}");
        }
        let du = grad_u([1, 1, 1, 2], &e);
        // children of u[0]: z in {0, 1} of the 4 (x, y) lines
        let want0: f32 = (0..4).map(|l| (l * 4) as f32 + (l * 4 + 1) as f32).sum();
        let want1: f32 = (0..4)
            .map(|l| (l * 4 + 2) as f32 + (l * 4 + 3) as f32)
            .sum();
        assert_eq!(du, vec![want0, want1]);
    }
}
