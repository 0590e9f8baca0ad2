//! Weighted gathers as one burn operation each: the GDP (three lateral feature maps gathered
//! per L1 voxel, summed, times the depth-prior weight) and the warp of a hidden state (one
//! gather times a 0/1 mask): `out[c][v] = w[v] * sum_s src_s[c][idx_s[v]]`, summed in source
//! order as burn's select + add + mul do. The backward scatters `w[v] * dout[c][v]` back into
//! each source, one task per channel (no two tasks write the same element), where burn's
//! select backward fills and scatters one tensor per source.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::tensor::{DType, Tensor, TensorData};
use rayon::prelude::*;

use super::conv_op::values;

/// The host-side maps of one weighted gather: `idx[s][v]`, the flat position in source `s`'s
/// per-channel map that output `v` reads (any in-range value where `weight[v]` is 0), and
/// `weight[v]`.
#[derive(Clone, Debug)]
pub struct GatherMaps {
    /// Per source, one index per output position.
    pub idx: Vec<Vec<u32>>,
    /// One weight per output position.
    pub weight: Vec<f32>,
}

impl GatherMaps {
    /// Whether every index is inside a source of `lens[s]` positions and the lengths agree.
    pub fn fits(&self, lens: &[usize]) -> bool {
        self.idx.len() == lens.len()
            && self.idx.iter().zip(lens).all(|(ix, &n)| {
                ix.len() == self.weight.len() && ix.iter().all(|&i| (i as usize) < n)
            })
    }
}

/// The fused weighted gathers of the fast training ops.
#[backend_extension(Flex, Autodiff)]
pub trait GatherBackend: Backend {
    /// One source `[1, C, ..]`: `out [1, C, ..shape] = w * src[idx]`.
    fn slcf_gather1(
        a: FloatTensor<Self>,
        maps: Arc<GatherMaps>,
        shape: Vec<usize>,
    ) -> FloatTensor<Self>;
    /// Three sources: `out = w * (a[i0] + b[i1] + c[i2])`.
    fn slcf_gather3(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        c: FloatTensor<Self>,
        maps: Arc<GatherMaps>,
        shape: Vec<usize>,
    ) -> FloatTensor<Self>;
}

/// Channels and per-channel positions of a `[1, C, ..]` f32 tensor.
fn rows(t: &FlexTensor) -> Option<(usize, usize)> {
    let s = t.shape().to_vec();
    if t.dtype() != DType::F32 || s.len() < 2 || s[0] != 1 {
        return None;
    }
    Some((s[1], s[2..].iter().product()))
}

/// The forward on slices: `out[c][v] = w[v] * sum_s src_s[c][idx_s[v]]`.
pub fn forward(srcs: &[&[f32]], lens: &[usize], maps: &GatherMaps, chans: usize) -> Vec<f32> {
    let n = maps.weight.len();
    let mut out = vec![0f32; chans * n];
    out.par_chunks_mut(n).enumerate().for_each(|(c, o)| {
        let rows: Vec<&[f32]> = srcs
            .iter()
            .zip(lens)
            .map(|(s, &len)| &s[c * len..(c + 1) * len])
            .collect();
        for (v, o) in o.iter_mut().enumerate() {
            let mut acc = rows[0][maps.idx[0][v] as usize];
            for (r, ix) in rows.iter().zip(&maps.idx).skip(1) {
                acc += r[ix[v] as usize];
            }
            *o = acc * maps.weight[v];
        }
    });
    out
}

/// The gradient of source `s`: `d[c][i] = sum over v with idx_s[v] = i of w[v] dout[c][v]`.
pub fn grad_source(
    dout: &[f32],
    maps: &GatherMaps,
    s: usize,
    len: usize,
    chans: usize,
) -> Vec<f32> {
    let n = maps.weight.len();
    let mut d = vec![0f32; chans * len];
    d.par_chunks_mut(len).enumerate().for_each(|(c, dr)| {
        let g = &dout[c * n..(c + 1) * n];
        for ((&i, &w), &gv) in maps.idx[s].iter().zip(&maps.weight).zip(g) {
            if w != 0.0 {
                dr[i as usize] += w * gv;
            }
        }
    });
    d
}

/// `w * sum_s src_s[idx_s]` through the fused op, or `None` when the maps do not fit the
/// sources (the caller then runs burn's select + add + mul). `srcs`: 1 or 3 tensors
/// `[1, C, ..]` of equal `C`; `shape`: the output's `[1, C, ..]`.
pub fn gather<const D: usize, const E: usize>(
    srcs: Vec<Tensor<D>>,
    maps: &Arc<GatherMaps>,
    shape: [usize; E],
) -> Option<Tensor<E>> {
    let lens: Vec<usize> = srcs
        .iter()
        .map(|t| t.dims().iter().skip(2).product())
        .collect();
    if !maps.fits(&lens)
        || shape.iter().skip(2).product::<usize>() != maps.weight.len()
        || srcs.iter().any(|t| t.dtype() != DType::F32)
    {
        return None;
    }
    let shape = shape.to_vec();
    let mut it = srcs.into_iter().map(Tensor::into_dispatch);
    let out = match (it.next(), it.next(), it.next(), it.next()) {
        (Some(a), None, None, None) => {
            <Dispatch as GatherBackend>::slcf_gather1(a, maps.clone(), shape)
        }
        (Some(a), Some(b), Some(c), None) => {
            <Dispatch as GatherBackend>::slcf_gather3(a, b, c, maps.clone(), shape)
        }
        _ => return None,
    };
    Some(Tensor::from_dispatch(out))
}

fn run(srcs: &[&FlexTensor], maps: &GatherMaps, shape: Vec<usize>) -> FlexTensor {
    let vals: Vec<_> = srcs.iter().map(|t| values(t)).collect();
    let slices: Vec<&[f32]> = vals.iter().map(|v| &v[..]).collect();
    let geo: Vec<(usize, usize)> = srcs.iter().filter_map(|t| rows(t)).collect();
    let chans = geo.first().map(|g| g.0).unwrap_or(0);
    let lens: Vec<usize> = geo.iter().map(|g| g.1).collect();
    FlexTensor::from_data(TensorData::new(forward(&slices, &lens, maps, chans), shape))
}

impl GatherBackend for Flex {
    fn slcf_gather1(a: FlexTensor, maps: Arc<GatherMaps>, shape: Vec<usize>) -> FlexTensor {
        run(&[&a], &maps, shape)
    }

    fn slcf_gather3(
        a: FlexTensor,
        b: FlexTensor,
        c: FlexTensor,
        maps: Arc<GatherMaps>,
        shape: Vec<usize>,
    ) -> FlexTensor {
        run(&[&a, &b, &c], &maps, shape)
    }
}

/// The backward step of the gathers (`N` sources).
#[derive(Debug)]
struct GatherBackward;

/// The maps and each source's `(shape, channels, positions)`.
type GatherState = (Arc<GatherMaps>, Vec<(Vec<usize>, usize, usize)>);

fn backward_n<const N: usize>(ops: Ops<GatherState, N>, grads: &mut Gradients) {
    let (maps, geo) = ops.state;
    let dout = grads.consume::<Flex>(&ops.node);
    let dout = values(&dout);
    for (s, node) in ops.parents.into_iter().enumerate() {
        let (Some(node), Some((shape, chans, len))) = (node, geo.get(s)) else {
            continue;
        };
        let d = grad_source(&dout, &maps, s, *len, *chans);
        grads.register::<Flex>(
            node.id,
            FlexTensor::from_data(TensorData::new(d, shape.clone())),
        );
    }
}

impl Backward<Flex, 1> for GatherBackward {
    type State = GatherState;
    fn backward(self, ops: Ops<GatherState, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        backward_n(ops, grads)
    }
}

impl Backward<Flex, 3> for GatherBackward {
    type State = GatherState;
    fn backward(self, ops: Ops<GatherState, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        backward_n(ops, grads)
    }
}

fn geometry(srcs: &[&FlexTensor]) -> Vec<(Vec<usize>, usize, usize)> {
    srcs.iter()
        .filter_map(|t| rows(t).map(|(c, n)| (t.shape().to_vec(), c, n)))
        .collect()
}

impl<C: CheckpointStrategy> GatherBackend for Autodiff<Flex, C> {
    fn slcf_gather1(
        a: FloatTensor<Self>,
        maps: Arc<GatherMaps>,
        shape: Vec<usize>,
    ) -> FloatTensor<Self> {
        let prep = GatherBackward
            .prepare::<C>([a.node()])
            .compute_bound()
            .stateful();
        let srcs = [a.primitive()];
        let out = run(&srcs, &maps, shape);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((maps, geometry(&srcs)), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn slcf_gather3(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        c: FloatTensor<Self>,
        maps: Arc<GatherMaps>,
        shape: Vec<usize>,
    ) -> FloatTensor<Self> {
        let prep = GatherBackward
            .prepare::<C>([a.node(), b.node(), c.node()])
            .compute_bound()
            .stateful();
        let srcs = [a.primitive(), b.primitive(), c.primitive()];
        let out = run(&srcs, &maps, shape);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((maps, geometry(&srcs)), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gather_and_its_scatter_by_hand() {
        // two channels, sources of 3 and 2 positions, 4 outputs
        let a = [1.0, 2.0, 3.0, 10.0, 20.0, 30.0];
        let b = [0.5, 0.25, 5.0, 2.5];
        let maps = GatherMaps {
            idx: vec![vec![2, 0, 0, 1], vec![1, 1, 0, 0]],
            weight: vec![1.0, 2.0, 0.0, 0.5],
        };
        assert!(maps.fits(&[3, 2]) && !maps.fits(&[2, 2]));
        let out = forward(&[&a, &b], &[3, 2], &maps, 2);
        assert_eq!(out, vec![3.25, 2.5, 0.0, 1.25, 32.5, 25.0, 0.0, 12.5]);
        let dout = [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0];
        assert_eq!(
            grad_source(&dout, &maps, 0, 3, 2),
            vec![2.0, 0.5, 1.0, 4.0, 1.0, 2.0]
        );
        assert_eq!(grad_source(&dout, &maps, 1, 2, 2), vec![0.5, 3.0, 1.0, 6.0]);
    }
}
