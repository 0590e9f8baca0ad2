//! Fake quantization for quantization-aware training (QAT): the float forward with the int8
//! engine's rounding put back in.
//!
//! The int8 engine quantizes every activation per tensor (`ActId`: scale and zero point from a
//! calibrated `.int8.slcf`) and every conv weight per output channel, symmetric, at
//! `max |w| / 127` (docs/conventions.md "Numerics"). [`FakeQuant`] applies the same quantize-dequantize
//! steps to burn tensors, so that the network can be trained to give the same labels with and
//! without them. Gradients use the straight-through estimator: the rounding passes the gradient
//! unchanged, the clamp to the int8 range stops it outside the range (what the engine clips
//! cannot be moved by a small change of the input).
//!
//! Where the engine needs one quantization for several tensors (the three laterals share
//! `Lat`; the `add2` output, h2 and the warped / initial h2 share `H2`; the same for h1), this
//! applies that one quantization to each of them, as the engine does.

use std::path::Path;

use burn::tensor::Tensor;
use slcf_core::config::{Config, Precision};
use slcf_core::model::quant::{ActId, QuantParams, ACTS};

use super::error::TrainError;

/// The int8 code range of an activation.
const Q_MIN: f32 = -128.0;
const Q_MAX: f32 = 127.0;

/// One activation's fake quantization: real value of a step, and the real range the int8 codes
/// cover (`(-128 - zp) * scale ..= (127 - zp) * scale`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActFake {
    /// Real value of one quantization step (> 0).
    pub scale: f32,
    /// Smallest representable real value.
    pub lo: f32,
    /// Largest representable real value.
    pub hi: f32,
}

/// The fake quantization of a whole network: one [`ActFake`] per [`ActId`] (from an int8
/// model file's quantization parameters), and whether conv weights are rounded too.
#[derive(Clone, Debug, PartialEq)]
pub struct FakeQuant {
    acts: Vec<ActFake>,
    /// Round conv weights per output channel to the int8 grid (`max |w| / 127`).
    pub weights: bool,
    /// Which activations are quantized (all by default; studies switch some off).
    pub enabled: Vec<bool>,
}

impl FakeQuant {
    /// The fake quantization of `q` (an int8 file's activation parameters), weights included.
    pub fn from_params(q: &QuantParams) -> Self {
        let acts = ACTS
            .iter()
            .map(|&id| {
                let a = q.get(id);
                let s = a.scale.max(f32::MIN_POSITIVE);
                let zp = a.zero_point as f32;
                ActFake {
                    scale: s,
                    lo: (Q_MIN - zp) * s,
                    hi: (Q_MAX - zp) * s,
                }
            })
            .collect();
        FakeQuant {
            acts,
            weights: true,
            enabled: vec![true; ACTS.len()],
        }
    }

    /// Reads the activation quantization of an int8 `.slcf` file (`slcf quantize`'s output) of
    /// the network configuration `cfg` (the precision aside). Errors: the file cannot be read,
    /// is not a model, is not int8, or is of another configuration.
    pub fn from_int8_file(path: &Path, cfg: &Config) -> Result<Self, TrainError> {
        let bad = |why: String| TrainError::Model {
            path: path.to_path_buf(),
            why,
        };
        let loaded = crate::model_io::LoadedModel::load(path)?;
        let file = loaded.file();
        if file.config().precision != Precision::Int8 {
            return Err(bad(format!(
                "QAT needs an int8 file for its activation ranges; this one is {:?} \
                 (make one with `slcf quantize`)",
                file.config().precision
            )));
        }
        let mut want = *cfg;
        want.precision = Precision::Int8;
        if *file.config() != want {
            return Err(bad(
                "the int8 file is of another network configuration than the one trained".into(),
            ));
        }
        let q = file
            .quant()
            .ok_or_else(|| bad("the int8 file has no quantization parameters".into()))?;
        Ok(Self::from_params(q))
    }

    /// Studies of how many bits the activations need: `bits`-bit steps over the same ranges
    /// (the step divided by `(2^bits - 1) / 255`; 8 = the int8 engine). The weights are not
    /// affected.
    pub fn with_act_bits(mut self, bits: u32) -> Self {
        let factor = ((1u64 << bits.min(31)) - 1) as f32 / 255.0;
        for a in &mut self.acts {
            a.scale /= factor;
        }
        self
    }

    /// The fake quantization of activation `id`.
    pub fn act_params(&self, id: ActId) -> Option<ActFake> {
        self.acts.get(id.index()).copied()
    }

    /// Quantize-dequantize `x` as the engine stores activation `id` (clamp to the int8 range,
    /// round to the step; straight-through gradient inside the range). Identity when `id` is
    /// switched off.
    pub fn act<const D: usize>(&self, x: Tensor<D>, id: ActId) -> Tensor<D> {
        let on = self.enabled.get(id.index()).copied().unwrap_or(false);
        match self.act_params(id) {
            Some(a) if on => {
                let c = x.clamp(a.lo, a.hi);
                let q = c.clone().div_scalar(a.scale).round().mul_scalar(a.scale);
                c.clone() + (q - c).detach()
            }
            _ => x,
        }
    }

    /// Quantize-dequantize conv weights `[cout, ...]` per output channel, symmetric, step
    /// `max |w| / 127` (the quantizer's nearest-rounding grid; its data-aware rounding moves a
    /// weight by at most one step from this). Straight-through gradient; the step itself is
    /// not differentiated.
    pub fn weight<const D: usize>(&self, w: Tensor<D>) -> Tensor<D> {
        if !self.weights {
            return w;
        }
        let dims = w.dims();
        let cout = dims[0];
        let per = w.shape().num_elements() / cout.max(1);
        let flat = w.clone().reshape([cout, per]);
        let step = flat
            .clone()
            .detach()
            .abs()
            .max_dim(1)
            .div_scalar(Q_MAX)
            .clamp_min(f32::MIN_POSITIVE);
        let q = flat.clone().div(step.clone()).round().mul(step);
        (flat.clone() + (q - flat).detach()).reshape(dims)
    }
}

/// Label agreement of a quantized prediction with the float one on the 1:1 grid: `(agree,
/// total)` over all voxels, the camera-FoV voxels, and the FoV voxels the float prediction
/// calls occupied (label != 0) — the three figures `slcf eval` reports for int8 vs f32.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Agreement(pub [(u64, u64); 3]);

impl Agreement {
    /// Adds one frame: float labels, quantized labels and the FoV mask (non-zero inside), all
    /// the same length (extra entries of a longer slice are ignored).
    pub fn add(&mut self, float: &[u8], quant: &[u8], fov: &[u8]) {
        for ((&a, &b), &v) in float.iter().zip(quant).zip(fov) {
            let same = u64::from(a == b);
            self.0[0].0 += same;
            self.0[0].1 += 1;
            if v != 0 {
                self.0[1].0 += same;
                self.0[1].1 += 1;
                if a != 0 {
                    self.0[2].0 += same;
                    self.0[2].1 += 1;
                }
            }
        }
    }

    /// The three agreements in percent (`[all, fov, occupied fov]`; 100 for an empty set).
    pub fn percent(&self) -> [f64; 3] {
        self.0.map(|(a, n)| {
            if n == 0 {
                100.0
            } else {
                100.0 * a as f64 / n as f64
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn fq() -> FakeQuant {
        let mut q = FakeQuant {
            acts: vec![
                ActFake {
                    scale: 0.5,
                    lo: 0.0,
                    hi: 127.5,
                };
                ACTS.len()
            ],
            weights: true,
            enabled: vec![true; ACTS.len()],
        };
        q.acts[ActId::E1.index()] = ActFake {
            scale: 0.25,
            lo: -2.0,
            hi: 1.0,
        };
        q
    }

    fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        super::super::net::tensor_vec(t.into_data())
    }

    #[test]
    fn agreement_counts_all_fov_and_occupied_fov_voxels() {
        let mut a = Agreement::default();
        // float, quant, fov: voxel 0 empty agree outside; 1 occupied disagree in FoV;
        // 2 occupied agree in FoV; 3 empty disagree in FoV.
        a.add(&[0, 3, 4, 0], &[0, 5, 4, 2], &[0, 1, 1, 1]);
        assert_eq!(a.0, [(2, 4), (1, 3), (1, 2)]);
        assert_eq!(a.percent(), [50.0, 100.0 / 3.0, 50.0]);
    }

    #[test]
    fn activations_round_to_the_step_and_clamp_to_the_range() {
        let d = Device::flex();
        let x = Tensor::<1>::from_data(
            TensorData::new(vec![-3.0f32, -0.3, 0.1, 0.13, 0.9, 5.0], [6]),
            &d,
        );
        let y = vals(fq().act(x, ActId::E1));
        assert_eq!(y, vec![-2.0, -0.25, 0.0, 0.25, 1.0, 1.0]);
    }

    #[test]
    fn a_switched_off_activation_is_left_alone() {
        let d = Device::flex();
        let mut q = fq();
        q.enabled[ActId::E1.index()] = false;
        let x = Tensor::<1>::from_data(TensorData::new(vec![-3.0f32, 0.13], [2]), &d);
        assert_eq!(vals(q.act(x, ActId::E1)), vec![-3.0, 0.13]);
    }

    #[test]
    fn act_bits_divide_the_step_and_keep_the_range() {
        let base = fq();
        let ten = base.clone().with_act_bits(10);
        for id in ACTS {
            let (a, b) = (base.act_params(id).unwrap(), ten.act_params(id).unwrap());
            assert!((a.scale / b.scale - 1023.0 / 255.0).abs() < 1e-4);
            assert_eq!((a.lo, a.hi), (b.lo, b.hi));
        }
        assert_eq!(
            base.clone().with_act_bits(8).act_params(ACTS[0]),
            base.act_params(ACTS[0])
        );
    }

    #[test]
    fn weights_round_per_output_channel_at_max_over_127() {
        let d = Device::flex();
        // Channel 0: max 127 -> step 1; channel 1: max 1.27 -> step 0.01.
        let w = Tensor::<2>::from_data(
            TensorData::new(vec![127.0f32, 0.4, -2.6, 1.27, 0.004, -0.016], [2, 3]),
            &d,
        );
        let y = vals(fq().weight(w));
        let want = [127.0, 0.0, -3.0, 1.27, 0.0, -0.02];
        for (a, b) in y.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{y:?}");
        }
    }

    #[test]
    fn the_gradient_passes_inside_the_range_and_stops_outside() {
        let d = Device::flex().autodiff();
        let x = Tensor::<1>::from_data(TensorData::new(vec![-3.0f32, 0.13, 0.9, 5.0], [4]), &d)
            .require_grad();
        let y = fq().act(x.clone(), ActId::E1).sum();
        let g = y.backward();
        let gx = vals(x.grad(&g).expect("x has a gradient"));
        assert_eq!(gx, vec![0.0, 1.0, 1.0, 0.0]);
    }
}
