//! The fast conv as a burn operation: a backend extension ([`ConvBackend`]) implemented for
//! burn's flex CPU backend (forward only) and for `Autodiff<Flex>` (forward plus the
//! hand-written backward of [`super::conv`]), with bias and the optional ReLU fused in.
//!
//! Anything the kernels do not cover — a batch other than 1, a dtype other than f32, a
//! geometry [`ConvGeom::new`] refuses — goes to burn's own conv (and ReLU) instead, so the op
//! is never wrong, only sometimes not fast. Under autodiff the state kept for the backward is
//! the forward's input, weights and (with ReLU) output: flex tensors share their storage, so
//! this copies nothing.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::TensorMetadata;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, Tensor, TensorData};

use super::conv::{self, ConvGeom};
use super::shift;

/// The fused conv + bias (+ ReLU) of the fast training ops, on any backend that implements it.
#[backend_extension(Flex, Autodiff)]
pub trait ConvBackend: Backend {
    /// `relu?(conv(x, weight) + bias)` with the same stride, padding and dilation on every
    /// spatial axis; `x` `[1, cin, ..spatial]` (2 or 3 spatial axes), `weight`
    /// `[cout, cin, ..kernel]`, `bias` `[cout]`.
    fn slcf_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        pad: usize,
        dil: usize,
        relu: bool,
    ) -> FloatTensor<Self>;

    /// A pointwise conv on the channel concatenation of `a` and `b` (both `[1, c, ..]`, same
    /// spatial shape), without building it: `relu?(conv(cat(a, b), weight) + bias)`.
    #[allow(clippy::too_many_arguments)]
    fn slcf_conv_cat(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        pad: usize,
        dil: usize,
        relu: bool,
    ) -> FloatTensor<Self>;
}

/// `relu?(conv(x, w) + b)` through the fast op (on flex, with or without autodiff); the
/// stride, padding and dilation `geom = [s, p, d]` apply to every spatial axis.
pub fn conv<const D: usize>(
    x: Tensor<D>,
    w: Tensor<D>,
    b: Tensor<1>,
    geom: [usize; 3],
    relu: bool,
) -> Tensor<D> {
    let [s, p, d] = geom;
    Tensor::from_dispatch(<Dispatch as ConvBackend>::slcf_conv(
        x.into_dispatch(),
        w.into_dispatch(),
        b.into_dispatch(),
        s,
        p,
        d,
        relu,
    ))
}

/// [`conv()`](fn@conv) of a pointwise layer on `cat([a, b], 1)`, through the fast op that reads `a` and
/// `b` where they are (falls back to burn's `cat` + conv outside the kernels' cover).
pub fn conv_cat<const D: usize>(
    a: Tensor<D>,
    b: Tensor<D>,
    w: Tensor<D>,
    bias: Tensor<1>,
    geom: [usize; 3],
    relu: bool,
) -> Tensor<D> {
    let [s, p, d] = geom;
    Tensor::from_dispatch(<Dispatch as ConvBackend>::slcf_conv_cat(
        a.into_dispatch(),
        b.into_dispatch(),
        w.into_dispatch(),
        bias.into_dispatch(),
        s,
        p,
        d,
        relu,
    ))
}

/// The whole pointwise geometry of `slcf_conv_cat(a, b, w, bias)` and `a`'s channels, or
/// `None` (then burn's cat and conv run).
fn cat_geometry(
    a: &FlexTensor,
    b: &FlexTensor,
    w: &FlexTensor,
    bias: &FlexTensor,
    spd: [usize; 3],
) -> Option<(ConvGeom, usize)> {
    if a.dtype() != DType::F32 || b.dtype() != DType::F32 {
        return None;
    }
    let (sa, sb) = (a.shape().to_vec(), b.shape().to_vec());
    if sa.len() != sb.len() || sa.len() < 3 || sa[0] != 1 || sb[0] != 1 || sa[2..] != sb[2..] {
        return None;
    }
    let (ca, cb) = (sa[1], sb[1]);
    let mut sx = sa.clone();
    sx[1] = ca + cb;
    let g = geometry_of(&sx, w, bias, spd)?;
    g.is_pointwise().then_some((g, ca))
}

/// The geometry of a call the kernels cover, or `None` (then burn's conv runs).
fn geometry(x: &FlexTensor, w: &FlexTensor, b: &FlexTensor, spd: [usize; 3]) -> Option<ConvGeom> {
    if x.dtype() != DType::F32 {
        return None;
    }
    geometry_of(&x.shape().to_vec(), w, b, spd)
}

/// [`geometry`] for an f32 input of shape `xs`.
fn geometry_of(xs: &[usize], w: &FlexTensor, b: &FlexTensor, spd: [usize; 3]) -> Option<ConvGeom> {
    if w.dtype() != DType::F32 || b.dtype() != DType::F32 {
        return None;
    }
    let ws = w.shape().to_vec();
    let [s, p, d] = spd;
    let (inp, k, st, pd, dl) = match (xs, ws.as_slice()) {
        (&[1, ci, a, bb, c], &[_, wci, k0, k1, k2]) if ci == wci => {
            ([a, bb, c], [k0, k1, k2], [s; 3], [p; 3], [d; 3])
        }
        // 2D as 3D with a unit x axis, so that the long runs are along the image rows.
        (&[1, ci, a, bb], &[_, wci, k0, k1]) if ci == wci => {
            ([1, a, bb], [1, k0, k1], [1, s, s], [0, p, p], [1, d, d])
        }
        _ => return None,
    };
    let (cin, cout) = (xs[1], ws[0]);
    if b.shape().to_vec() != [cout] {
        return None;
    }
    ConvGeom::new(cin, cout, inp, k, st, pd, dl).ok()
}

/// The f32 values of a flex tensor in row-major order (a copy only when it is strided).
pub(crate) fn values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(
            t.to_contiguous()
                .as_slice::<f32>()
                .map(<[f32]>::to_vec)
                .unwrap_or_default(),
        ),
    }
}

/// A flex f32 tensor of this shape holding `v`.
fn tensor(v: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(v, shape))
}

/// The output shape `[1, cout, ..out]` (rank of `x`).
fn out_shape(g: &ConvGeom, rank: usize) -> Vec<usize> {
    if rank == 5 {
        vec![1, g.cout, g.out[0], g.out[1], g.out[2]]
    } else {
        vec![1, g.cout, g.out[1], g.out[2]]
    }
}

/// The forward kernel for `g`: a pointwise conv is one GEMM on the input itself
/// ([`conv::forward`]), any other the direct shift kernel ([`shift::forward`]).
pub fn forward_kernel(g: &ConvGeom, x: &[f32], w: &[f32], b: &[f32], relu: bool, y: &mut [f32]) {
    if g.is_pointwise() {
        conv::forward(g, x, w, b, relu, y)
    } else {
        shift::forward(g, x, w, b, relu, y)
    }
}

/// The input-gradient kernel for `g`: the shift kernel on the transposed conv for stride 1,
/// per input parity class on the padded output gradient for a strided conv
/// ([`shift::input_grad_strided_into`]); pointwise by GEMM ([`conv::input_grad`]).
pub fn input_grad_kernel(g: &ConvGeom, dy: &[f32], w: &[f32], dx: &mut [f32]) {
    if g.is_pointwise() {
        return conv::input_grad(g, dy, w, dx);
    }
    let simd = shift::has_simd();
    let dxu = shift::as_uninit(dx);
    if !shift::input_grad_strided_into(g, dy, w, dxu, simd)
        && !shift::input_grad_into(g, dy, w, dxu)
    {
        conv::input_grad(g, dy, w, dx)
    }
}

/// Whether `g`'s weight gradient runs on the shift layout ([`weight_grad_kernel`]).
fn shift_weight_grad(g: &ConvGeom) -> bool {
    // The shift layout computes every flat index, output position or not: on the small L3
    // grids (e3: 36x36x8 flat indices for 32x32x4 outputs) the im2col GEMM does less work.
    !g.is_pointwise() && shift::Plan::new(g).span < 2 * g.out_len()
}

/// The weight- and bias-gradient kernel for `g`: im2col + GEMM for a pointwise conv and where
/// the shift layout would compute twice the output positions or more, the shift layout's
/// dot-product kernel otherwise.
pub fn weight_grad_kernel(g: &ConvGeom, x: &[f32], dy: &[f32], dw: &mut [f32], db: &mut [f32]) {
    weight_grad_with(g, x, None, dy, dw, db)
}

/// [`weight_grad_kernel`], on the forward's split input when it was kept.
fn weight_grad_with(
    g: &ConvGeom,
    x: &[f32],
    split: Option<&shift::Pooled>,
    dy: &[f32],
    dw: &mut [f32],
    db: &mut [f32],
) {
    if !shift_weight_grad(g) {
        return conv::weight_grad(g, x, dy, dw, db);
    }
    match split {
        Some(src) => shift::weight_grad_split(g, &shift::Plan::new(g), src, dy, dw, db),
        None => shift::weight_grad(g, x, dy, dw, db),
    }
}

/// A vector of `n` floats written by `fill`, without zeroing it first.
///
/// # Safety
/// `fill` must write every element of its argument (or panic).
unsafe fn written(n: usize, fill: impl FnOnce(&mut [shift::Uninit])) -> Vec<f32> {
    let mut v = Vec::with_capacity(n);
    fill(&mut v.spare_capacity_mut()[..n]);
    // SAFETY: the capacity is `n`, and `fill` initialized all `n` elements (the contract).
    unsafe { v.set_len(n) };
    v
}

/// The fast forward on flex tensors, and the split input when `keep` asks for it and the
/// weight gradient will use it.
fn forward(
    g: &ConvGeom,
    x: &FlexTensor,
    w: &FlexTensor,
    b: &FlexTensor,
    relu: bool,
    keep: bool,
) -> (FlexTensor, Option<std::sync::Arc<shift::Pooled>>) {
    let n = g.cout * g.out_len();
    let shape = out_shape(g, x.shape().num_dims());
    let (x, w, b) = (values(x), values(w), values(b));
    if g.is_pointwise() {
        let mut y = vec![0f32; n];
        conv::forward(g, &x, &w, &b, relu, &mut y);
        return (tensor(y, shape), None);
    }
    let plan = shift::Plan::new(g);
    let src = shift::split(g, &plan, &x);
    let simd = shift::has_simd();
    // SAFETY: `forward_split` writes every element of `y` (or panics).
    let y = unsafe {
        written(n, |y| {
            shift::forward_split(g, &plan, &src, &w, &b, relu, y, simd)
        })
    };
    let kept = (keep && shift_weight_grad(g)).then(|| std::sync::Arc::new(src));
    (tensor(y, shape), kept)
}

/// The fast forward of [`ConvBackend::slcf_conv_cat`] on flex tensors.
fn forward_cat(
    g: &ConvGeom,
    [a, b]: [&FlexTensor; 2],
    w: &FlexTensor,
    bias: &FlexTensor,
    relu: bool,
) -> FlexTensor {
    let mut y = vec![0f32; g.cout * g.out_len()];
    let (va, vb) = (values(a), values(b));
    conv::forward_parts(g, &[&va, &vb], &values(w), &values(bias), relu, &mut y);
    tensor(y, out_shape(g, a.shape().num_dims()))
}

/// Burn's own `cat([a, b], 1)` on backend `B`: the cat conv's fallback.
fn burn_cat<B: Backend>(a: FloatTensor<B>, b: FloatTensor<B>) -> FloatTensor<B> {
    B::float_cat(vec![a, b], 1)
}

/// Burn's own conv (2D or 3D by rank) and ReLU on backend `B`: the fallback.
fn burn_conv<B: Backend>(
    x: FloatTensor<B>,
    w: FloatTensor<B>,
    b: FloatTensor<B>,
    [s, p, d]: [usize; 3],
    relu: bool,
) -> FloatTensor<B> {
    let y = if x.shape().num_dims() == 4 {
        B::conv2d(x, w, Some(b), ConvOptions::new([s; 2], [p; 2], [d; 2], 1))
    } else {
        B::conv3d(x, w, Some(b), ConvOptions::new([s; 3], [p; 3], [d; 3], 1))
    };
    if relu {
        B::relu(y)
    } else {
        y
    }
}

impl ConvBackend for Flex {
    fn slcf_conv(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        stride: usize,
        pad: usize,
        dil: usize,
        relu: bool,
    ) -> FlexTensor {
        match geometry(&x, &weight, &bias, [stride, pad, dil]) {
            Some(g) => forward(&g, &x, &weight, &bias, relu, false).0,
            None => burn_conv::<Flex>(x, weight, bias, [stride, pad, dil], relu),
        }
    }

    fn slcf_conv_cat(
        a: FlexTensor,
        b: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        stride: usize,
        pad: usize,
        dil: usize,
        relu: bool,
    ) -> FlexTensor {
        let spd = [stride, pad, dil];
        match cat_geometry(&a, &b, &weight, &bias, spd) {
            Some((g, _)) => forward_cat(&g, [&a, &b], &weight, &bias, relu),
            None => burn_conv::<Flex>(burn_cat::<Flex>(a, b), weight, bias, spd, relu),
        }
    }
}

/// Whether a gradient buffer of `len` floats is exactly the conv's output (contiguous, no
/// offset), so that it can be masked in place.
fn dy_is_plain(len: usize, g: &ConvGeom) -> bool {
    len == g.cout * g.out_len()
}

/// The output gradient through the fused ReLU (`y`, the forward's output, when there was
/// one): masked in place when this step owns the gradient (the usual case, `None` returned),
/// else into a copy.
fn through_relu(dy: &mut FlexTensor, y: Option<&FlexTensor>, g: &ConvGeom) -> Option<Vec<f32>> {
    let y = values(y?);
    let plain = dy.is_contiguous() && dy.layout().start_offset() == 0;
    match dy.try_storage_mut::<f32>().filter(|_| plain) {
        Some(d) if dy_is_plain(d.len(), g) => {
            conv::relu_mask_in_place(d, &y);
            None
        }
        _ => Some(conv::relu_mask(&values(dy), &y)),
    }
}

/// The backward step of [`ConvBackend::slcf_conv`] under autodiff.
#[derive(Debug)]
struct ConvBackward;

/// What the backward needs: the forward's input and weights, and its output when a ReLU was
/// fused (the gradient passes where the output is positive).
#[derive(Clone, Debug)]
struct ConvState {
    geom: ConvGeom,
    x: FlexTensor,
    w: FlexTensor,
    y: Option<FlexTensor>,
    /// The forward's split input, for the weight gradient on the shift layout.
    split: Option<std::sync::Arc<shift::Pooled>>,
}

impl Backward<Flex, 3> for ConvBackward {
    type State = ConvState;

    fn backward(self, ops: Ops<ConvState, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let st = ops.state;
        let g = &st.geom;
        let mut dy = grads.consume::<Flex>(&ops.node);
        let masked = through_relu(&mut dy, st.y.as_ref(), g);
        let dy = match masked {
            Some(m) => std::borrow::Cow::Owned(m),
            None => values(&dy),
        };
        if let Some(node) = node_x {
            let n = g.cin * g.in_len();
            let w = values(&st.w);
            let dx = if g.stride != [1; 3] {
                let simd = shift::has_simd();
                // SAFETY: for a strided conv `input_grad_strided_into` writes all of `dx`.
                unsafe {
                    written(n, |dx| {
                        shift::input_grad_strided_into(g, &dy, &w, dx, simd);
                    })
                }
            } else if !g.is_pointwise() && shift::transposed(g).is_some() {
                // SAFETY: with a transposed geometry `input_grad_into` writes all of `dx`.
                unsafe {
                    written(n, |dx| {
                        shift::input_grad_into(g, &dy, &w, dx);
                    })
                }
            } else {
                let mut dx = vec![0f32; n];
                input_grad_kernel(g, &dy, &w, &mut dx);
                dx
            };
            grads.register::<Flex>(node.id, tensor(dx, st.x.shape().to_vec()));
        }
        if node_w.is_some() || node_b.is_some() {
            let mut dw = vec![0f32; g.weight_len()];
            let mut db = vec![0f32; g.cout];
            let split = st.split.as_deref();
            weight_grad_with(g, &values(&st.x), split, &dy, &mut dw, &mut db);
            if let Some(node) = node_w {
                grads.register::<Flex>(node.id, tensor(dw, st.w.shape().to_vec()));
            }
            if let Some(node) = node_b {
                grads.register::<Flex>(node.id, tensor(db, vec![g.cout]));
            }
        }
    }
}

impl<C: CheckpointStrategy> ConvBackend for Autodiff<Flex, C> {
    fn slcf_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        pad: usize,
        dil: usize,
        relu: bool,
    ) -> FloatTensor<Self> {
        let spd = [stride, pad, dil];
        let Some(g) = geometry(x.primitive(), weight.primitive(), bias.primitive(), spd) else {
            return burn_conv::<Self>(x, weight, bias, spd, relu);
        };
        let prep = ConvBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful();
        let tracked = matches!(prep, OpsKind::Tracked(_));
        let (y, split) = forward(
            &g,
            x.primitive(),
            weight.primitive(),
            bias.primitive(),
            relu,
            tracked,
        );
        match prep {
            OpsKind::Tracked(prep) => {
                let state = ConvState {
                    geom: g,
                    x: x.primitive().clone(),
                    w: weight.primitive().clone(),
                    y: relu.then(|| y.clone()),
                    split,
                };
                prep.finish(state, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }

    fn slcf_conv_cat(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        pad: usize,
        dil: usize,
        relu: bool,
    ) -> FloatTensor<Self> {
        let spd = [stride, pad, dil];
        let geom = cat_geometry(
            a.primitive(),
            b.primitive(),
            weight.primitive(),
            bias.primitive(),
            spd,
        );
        let Some((g, ca)) = geom else {
            return burn_conv::<Self>(burn_cat::<Self>(a, b), weight, bias, spd, relu);
        };
        let prep = ConvCatBackward
            .prepare::<C>([a.node(), b.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful();
        let y = forward_cat(
            &g,
            [a.primitive(), b.primitive()],
            weight.primitive(),
            bias.primitive(),
            relu,
        );
        match prep {
            OpsKind::Tracked(prep) => {
                let state = ConvCatState {
                    geom: g,
                    ca,
                    a: a.primitive().clone(),
                    b: b.primitive().clone(),
                    w: weight.primitive().clone(),
                    y: relu.then(|| y.clone()),
                };
                prep.finish(state, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// The backward step of [`ConvBackend::slcf_conv_cat`] under autodiff.
#[derive(Debug)]
struct ConvCatBackward;

/// What the cat conv's backward needs: both inputs, the weights, the output when a ReLU was
/// fused, and the channels of `a`.
#[derive(Clone, Debug)]
struct ConvCatState {
    geom: ConvGeom,
    ca: usize,
    a: FlexTensor,
    b: FlexTensor,
    w: FlexTensor,
    y: Option<FlexTensor>,
}

impl Backward<Flex, 4> for ConvCatBackward {
    type State = ConvCatState;

    fn backward(self, ops: Ops<ConvCatState, 4>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_a, node_b, node_w, node_bias] = ops.parents;
        let st = ops.state;
        let g = &st.geom;
        let mut dy = grads.consume::<Flex>(&ops.node);
        let masked = through_relu(&mut dy, st.y.as_ref(), g);
        let dy = match masked {
            Some(m) => std::borrow::Cow::Owned(m),
            None => values(&dy),
        };
        let w = values(&st.w);
        let p = g.out_len();
        let mut dw = node_w.as_ref().map(|_| vec![0f32; g.weight_len()]);
        for (node, t, c0) in [(node_a, &st.a, 0), (node_b, &st.b, st.ca)] {
            let x = values(t);
            let c = x.len() / p.max(1);
            let mut dx = node.as_ref().map(|_| vec![0f32; x.len()]);
            let mut dwp = dw.as_ref().map(|_| vec![0f32; g.cout * c]);
            conv::part_grads(g, (c0, &x), &dy, &w, dx.as_deref_mut(), dwp.as_deref_mut());
            if let (Some(node), Some(dx)) = (node, dx) {
                grads.register::<Flex>(node.id, tensor(dx, t.shape().to_vec()));
            }
            if let (Some(dw), Some(dwp)) = (dw.as_mut(), dwp) {
                for co in 0..g.cout {
                    dw[co * g.cin + c0..co * g.cin + c0 + c]
                        .copy_from_slice(&dwp[co * c..(co + 1) * c]);
                }
            }
        }
        if let (Some(node), Some(dw)) = (node_w, dw) {
            grads.register::<Flex>(node.id, tensor(dw, st.w.shape().to_vec()));
        }
        if let Some(node) = node_bias {
            let db: Vec<f32> = (0..g.cout)
                .map(|co| conv::sum(&dy[co * p..(co + 1) * p]))
                .collect();
            grads.register::<Flex>(node.id, tensor(db, vec![g.cout]));
        }
    }
}
