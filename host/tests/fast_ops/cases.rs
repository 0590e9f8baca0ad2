//! The random conv cases of the op comparison: one conv run through the fast op and burn's,
//! forward and gradients.

use super::*;

/// One conv of the random comparison: `[1, cin, ..inp]` (2 or 3 spatial axes), cubic kernel
/// `k`, stride, padding and dilation on every axis.
#[derive(Clone, Debug)]
pub(super) struct Case {
    pub(super) cin: usize,
    pub(super) cout: usize,
    pub(super) inp: Vec<usize>,
    pub(super) k: usize,
    pub(super) spd: [usize; 3],
    pub(super) relu: bool,
    /// Whether the input is a leaf that requires a gradient (the image into `c0` is not).
    pub(super) x_grad: bool,
}

/// What one run of a conv gives: the output and the gradients of `sum(y * r)`.
pub(super) struct ConvRun {
    pub(super) y: Vec<f32>,
    pub(super) dx: Option<Vec<f32>>,
    pub(super) dw: Option<Vec<f32>>,
    pub(super) db: Option<Vec<f32>>,
}

/// Runs `c` with the fast op (`fast`) or burn's conv + ReLU on the autodiff device, from the
/// given values, and backpropagates `sum(y * r)`.
pub(super) fn run_case(
    c: &Case,
    x: &[f32],
    w: &[f32],
    b: &[f32],
    r: &[f32],
    fast: bool,
) -> ConvRun {
    let ad = Device::flex().autodiff();
    let n = c.inp.len();
    let mut xs = vec![1, c.cin];
    xs.extend(&c.inp);
    let mut ws = vec![c.cout, c.cin];
    ws.extend(std::iter::repeat_n(c.k, n));
    let [s, p, d] = c.spd;
    macro_rules! go {
        ($dim:literal, $burn:ident) => {{
            let mut xt = Tensor::<$dim>::from_data(TensorData::new(x.to_vec(), xs), &ad);
            if c.x_grad {
                xt = xt.require_grad();
            }
            let wt = Tensor::<$dim>::from_data(TensorData::new(w.to_vec(), ws), &ad).require_grad();
            let bt =
                Tensor::<1>::from_data(TensorData::new(b.to_vec(), [c.cout]), &ad).require_grad();
            let y = if fast {
                conv_op::conv(xt.clone(), wt.clone(), bt.clone(), c.spd, c.relu)
            } else {
                let y = $burn(
                    xt.clone(),
                    wt.clone(),
                    Some(bt.clone()),
                    ConvOptions::new([s; $dim - 2], [p; $dim - 2], [d; $dim - 2], 1),
                );
                if c.relu {
                    relu(y)
                } else {
                    y
                }
            };
            let dims = y.dims();
            let rt = Tensor::<$dim>::from_data(
                TensorData::new(r[..dims.iter().product()].to_vec(), dims),
                &ad,
            );
            let grads = (y.clone() * rt).sum().backward();
            ConvRun {
                y: vals(y),
                dx: grad(&xt, &grads),
                dw: grad(&wt, &grads),
                db: grad(&bt, &grads),
            }
        }};
    }
    match n {
        2 => go!(4, conv2d),
        3 => go!(5, conv3d),
        _ => unreachable!(),
    }
}

/// The fast op's forward on the plain flex device (no autodiff: what validation runs).
pub(super) fn plain_forward(c: &Case, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
    let dev = Device::flex();
    let mut xs = vec![1, c.cin];
    xs.extend(&c.inp);
    let mut ws = vec![c.cout, c.cin];
    ws.extend(std::iter::repeat_n(c.k, c.inp.len()));
    let bt = Tensor::<1>::from_data(TensorData::new(b.to_vec(), [c.cout]), &dev);
    if c.inp.len() == 2 {
        let xt = Tensor::<4>::from_data(TensorData::new(x.to_vec(), xs), &dev);
        let wt = Tensor::<4>::from_data(TensorData::new(w.to_vec(), ws), &dev);
        vals(conv_op::conv(xt, wt, bt, c.spd, c.relu))
    } else {
        let xt = Tensor::<5>::from_data(TensorData::new(x.to_vec(), xs), &dev);
        let wt = Tensor::<5>::from_data(TensorData::new(w.to_vec(), ws), &dev);
        vals(conv_op::conv(xt, wt, bt, c.spd, c.relu))
    }
}

/// Checks one case; returns a description of each comparison over the tolerance, and whether
/// burn's output was all zero (every ReLU output cut: a case that checks little).
pub(super) fn check_case(c: &Case, rng: &mut Rng) -> (Vec<String>, bool) {
    // The kernels must cover the case (else the op falls back to burn and the comparison
    // would be burn against itself).
    let n = c.inp.len();
    let geom = if n == 3 {
        ConvGeom::new(
            c.cin,
            c.cout,
            [c.inp[0], c.inp[1], c.inp[2]],
            [c.k; 3],
            [c.spd[0]; 3],
            [c.spd[1]; 3],
            [c.spd[2]; 3],
        )
    } else {
        ConvGeom::new(
            c.cin,
            c.cout,
            [1, c.inp[0], c.inp[1]],
            [1, c.k, c.k],
            [1, c.spd[0], c.spd[0]],
            [0, c.spd[1], c.spd[1]],
            [1, c.spd[2], c.spd[2]],
        )
    };
    let geom = geom.unwrap_or_else(|e| panic!("{c:?}: the kernels refuse it: {e:?}"));
    let x = rng.vec(c.cin * c.inp.iter().product::<usize>());
    let w = rng.vec(c.cout * c.cin * c.k.pow(n as u32));
    let b = rng.vec(c.cout);
    let r = rng.vec(c.cout * geom.out_len());
    let fast = run_case(c, &x, &w, &b, &r, true);
    let burn = run_case(c, &x, &w, &b, &r, false);
    let dead = burn.y.iter().all(|&v| v == 0.0);
    let mut bad = Vec::new();
    let mut cmp = |what: &str, a: &Option<Vec<f32>>, b: &Option<Vec<f32>>| match (a, b) {
        (Some(a), Some(b)) => {
            let e = rel_l2(a, b);
            if e.is_nan() || e > TOL {
                bad.push(format!("{c:?}: {what} rel L2 {e:.3e}"));
            }
        }
        (None, None) => {}
        _ => bad.push(format!(
            "{c:?}: {what} present in one run only (fast {}, burn {})",
            a.is_some(),
            b.is_some()
        )),
    };
    cmp("y", &Some(fast.y.clone()), &Some(burn.y.clone()));
    cmp(
        "y (plain flex)",
        &Some(plain_forward(c, &x, &w, &b)),
        &Some(burn.y),
    );
    cmp("dx", &fast.dx, &burn.dx);
    cmp("dw", &fast.dw, &burn.dw);
    cmp("db", &fast.db, &burn.db);
    assert_eq!(burn.dx.is_some(), c.x_grad, "{c:?}");
    assert!(burn.dw.is_some() && burn.db.is_some(), "{c:?}");
    (bad, dead)
}
