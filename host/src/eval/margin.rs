//! Label agreement by the f32 model's confidence: how often a compared precision keeps the f32
//! label of an occupied FoV voxel, binned by that voxel's f32 top-2 logit margin.
//!
//! A voxel whose two best class logits are nearly tied flips under any small perturbation
//! (f16 rounding already flips some), so the overall occupied-voxel agreement mixes two things:
//! how large the int8 error is and how many voxels the float model is unsure about. Binning by
//! the margin separates them: the agreement of confident voxels measures the quantization, the
//! share of low-margin voxels measures the model. The margin is computed on the host from the
//! f32 engine's `hd` activation and the f32 file's class conv (the engine itself never
//! materializes logits), per L1 voxel, and carried to the 1:1 grid like the labels.

use serde::{Deserialize, Serialize};
use slcf_core::config::LayerId;
use slcf_core::fov::NO_PIXEL;
use slcf_core::model::ModelFile;

/// Upper edges of the margin bins in logits; the last bin is open (`>=` the last edge).
pub const EDGES: [f32; 4] = [0.25, 0.5, 1.0, 2.0];

/// Number of bins ([`EDGES`] plus the open one).
pub const BINS: usize = EDGES.len() + 1;

/// One bin of [`MarginAccumulator`]'s result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarginBin {
    /// Lower edge of the bin (f32 top-2 logit margin, inclusive).
    pub margin_from: f32,
    /// Upper edge (exclusive); `None` for the open last bin.
    pub margin_to: Option<f32>,
    /// Voxels of the bin: occupied in f32, in the camera FoV, 1:1 grid, all frames.
    pub voxels: u64,
    /// Of those, voxels whose label the compared precision keeps.
    pub agree: u64,
    /// Their share of all such voxels, percent.
    pub share_pct: f64,
    /// Percent of them whose label the compared precision keeps (`None` when the bin is empty).
    pub agreement_pct: Option<f64>,
}

impl MarginBin {
    /// The bin's margin range as tables and charts print it ("0.25-0.5", ">=2").
    pub fn range(&self) -> String {
        match self.margin_to {
            Some(hi) => format!("{}-{hi}", self.margin_from),
            None => format!(">={}", self.margin_from),
        }
    }
}

/// The bin of margin `m` (NaN goes to the first bin).
pub fn bin_of(m: f32) -> usize {
    if m.is_nan() {
        return 0;
    }
    EDGES.iter().position(|&e| m < e).unwrap_or(EDGES.len())
}

/// Errors of [`top2_margins`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MarginError {
    /// The class conv of the model is not a float tensor of the expected shape.
    #[error(
        "class conv: {weights} weights and {bias} biases for {classes} classes x {cin} inputs"
    )]
    ClassConv {
        /// Weights found.
        weights: usize,
        /// Biases found.
        bias: usize,
        /// Classes (outputs) of the configuration.
        classes: usize,
        /// Input channels of the configuration.
        cin: usize,
    },
    /// The `hd` activation does not hold `cin` channels of `voxels` values.
    #[error("hd activation: {got} values, expected {cin} x {voxels}")]
    Activation {
        /// Values found.
        got: usize,
        /// Input channels.
        cin: usize,
        /// Voxels of the output.
        voxels: usize,
    },
}

/// Writes, for every voxel, the difference between the largest and the second largest class
/// logit of the f32 class conv of `model` applied to `hd` (`[cin][voxels]`, the f32 engine's
/// activation) into `out` (`voxels` values, logits).
pub fn top2_margins(model: &ModelFile<'_>, hd: &[f32], out: &mut [f32]) -> Result<(), MarginError> {
    let spec = model.config().conv(LayerId::Cls);
    let (w, b) = (
        model.weights_f32(LayerId::Cls),
        model.bias_f32(LayerId::Cls),
    );
    let (classes, cin) = (spec.cout, spec.cin);
    if w.len() != classes * cin || b.len() != classes || classes < 2 {
        return Err(MarginError::ClassConv {
            weights: w.len(),
            bias: b.len(),
            classes,
            cin,
        });
    }
    let voxels = out.len();
    if hd.len() != cin * voxels {
        return Err(MarginError::Activation {
            got: hd.len(),
            cin,
            voxels,
        });
    }
    let mut x = vec![0f32; cin];
    for (v, m) in out.iter_mut().enumerate() {
        for (c, xc) in x.iter_mut().enumerate() {
            *xc = hd.get(c * voxels + v).copied().unwrap_or(0.0);
        }
        let (mut best, mut second) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
        for (row, &bias) in w.chunks_exact(cin).zip(b) {
            let l = row.iter().zip(&x).fold(bias, |a, (&wi, &xi)| a + wi * xi);
            if l > best {
                second = best;
                best = l;
            } else if l > second {
                second = l;
            }
        }
        *m = best - second;
    }
    Ok(())
}

/// Counts, per margin bin, the f32-occupied FoV voxels and those a compared precision keeps.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MarginAccumulator {
    voxels: [u64; BINS],
    agree: [u64; BINS],
}

impl MarginAccumulator {
    /// Adds one frame (1:1 grid): `margins` of the f32 model, its `reference` labels, the
    /// compared `labels`, and the FoV pixel table (`NO_PIXEL` outside). Voxels the reference
    /// calls empty (0) or that lie outside the FoV are skipped; so are voxels past the
    /// shortest of the four slices.
    pub fn add(&mut self, margins: &[f32], reference: &[u8], labels: &[u8], fov: &[u32]) {
        for (((&m, &r), &l), &p) in margins.iter().zip(reference).zip(labels).zip(fov) {
            if r == 0 || p == NO_PIXEL {
                continue;
            }
            let b = bin_of(m);
            if let (Some(v), Some(a)) = (self.voxels.get_mut(b), self.agree.get_mut(b)) {
                *v += 1;
                *a += u64::from(l == r);
            }
        }
    }

    /// The bins, in margin order.
    pub fn finish(&self) -> Vec<MarginBin> {
        let total: u64 = self.voxels.iter().sum();
        (0..BINS)
            .map(|b| {
                let (n, a) = (self.voxels[b], self.agree[b]);
                MarginBin {
                    margin_from: if b == 0 { 0.0 } else { EDGES[b - 1] },
                    margin_to: EDGES.get(b).copied(),
                    voxels: n,
                    agree: a,
                    share_pct: if total > 0 {
                        100.0 * n as f64 / total as f64
                    } else {
                        0.0
                    },
                    agreement_pct: (n > 0).then(|| 100.0 * a as f64 / n as f64),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_follow_the_edges() {
        assert_eq!(bin_of(0.0), 0);
        assert_eq!(bin_of(0.2499), 0);
        assert_eq!(bin_of(0.25), 1);
        assert_eq!(bin_of(0.75), 2);
        assert_eq!(bin_of(1.0), 3);
        assert_eq!(bin_of(1.99), 3);
        assert_eq!(bin_of(2.0), 4);
        assert_eq!(bin_of(50.0), 4);
        assert_eq!(bin_of(f32::NAN), 0);
    }

    /// The running top-2 equals the gap between the two largest of the sorted logits, on a
    /// random model's class conv; a wrong activation length is a typed error.
    #[test]
    fn top2_margins_are_the_gap_of_the_sorted_logits() {
        let cfg = slcf_core::config::SLCF_S;
        let bytes = crate::synth::random_f32_model(&cfg, 3).expect("model");
        let bytes = crate::model_io::AlignedModelBytes::from_slice(&bytes);
        let model = ModelFile::parse(bytes.as_bytes()).expect("parses");
        let spec = cfg.conv(LayerId::Cls);
        let voxels = 5;
        let hd: Vec<f32> = (0..spec.cin * voxels)
            .map(|i| ((i * 37) % 17) as f32 / 4.0)
            .collect();
        let mut got = vec![0f32; voxels];
        top2_margins(&model, &hd, &mut got).expect("margins");
        let (w, b) = (
            model.weights_f32(LayerId::Cls),
            model.bias_f32(LayerId::Cls),
        );
        for (v, &g) in got.iter().enumerate() {
            let mut logits: Vec<f32> = (0..spec.cout)
                .map(|k| {
                    (0..spec.cin).fold(b[k], |a, c| a + w[k * spec.cin + c] * hd[c * voxels + v])
                })
                .collect();
            logits.sort_by(|a, b| b.total_cmp(a));
            assert!(g >= 0.0);
            assert!((g - (logits[0] - logits[1])).abs() <= 1e-5 * logits[0].abs().max(1.0));
        }
        assert!(matches!(
            top2_margins(&model, &hd[1..], &mut got),
            Err(MarginError::Activation {
                cin: 8,
                voxels: 5,
                ..
            })
        ));
    }

    /// Hand-counted: five voxels, one empty in the reference, one outside the FoV.
    #[test]
    fn accumulator_counts_occupied_fov_voxels_per_bin() {
        let mut acc = MarginAccumulator::default();
        let margins = [0.1, 0.1, 3.0, 3.0, 0.6, 0.1];
        let reference = [5, 5, 9, 9, 0, 7];
        let labels = [5, 6, 9, 9, 3, 7];
        let fov = [1, 2, 3, 4, 5, NO_PIXEL];
        acc.add(&margins, &reference, &labels, &fov);
        let bins = acc.finish();
        assert_eq!(bins.len(), BINS);
        assert_eq!(bins[0].voxels, 2);
        assert_eq!(bins[0].agree, 1);
        assert_eq!(bins[0].agreement_pct, Some(50.0));
        assert_eq!(bins[0].share_pct, 50.0);
        assert_eq!(bins[4].voxels, 2);
        assert_eq!(bins[4].agreement_pct, Some(100.0));
        assert_eq!(bins[4].margin_to, None);
        assert_eq!(bins[4].margin_from, 2.0);
        assert_eq!(
            bins[2].voxels, 0,
            "the voxel the reference calls empty is skipped"
        );
        assert_eq!(bins[2].agreement_pct, None);
        assert_eq!((bins[1].margin_from, bins[1].margin_to), (0.25, Some(0.5)));
        assert_eq!(
            (bins[1].range().as_str(), bins[4].range().as_str()),
            ("0.25-0.5", ">=2")
        );
    }
}
