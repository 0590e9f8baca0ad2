//! Cross-layer equalization of a float model before quantization (`slcf quantize --equalize`).
//!
//! int8 activations are quantized per tensor: every channel of a tensor gets the same step, so
//! a channel that spans a tenth of the tensor's range is represented with a tenth of the
//! resolution. Every activation of SLCF-S between two convs is a ReLU output, an add of two of
//! them, the GDP sum of the laterals (linear), or a nearest warp / upsample of one; all commute
//! with a positive per-channel factor. Multiplying output channel `c` of the producing conv(s)
//! (weight row and bias) and of the learned initial state by `s_c > 0`, and input column `c` of
//! every consuming conv by `1 / s_c`, therefore leaves the float network's function unchanged
//! (up to f32 rounding) while channel `c`'s values grow by `s_c` (Nagel et al., "Data-Free
//! Quantization Through Weight Equalization and Bias Correction", ICCV 2019; here driven by
//! measured activation ranges, as the weights are per output channel already).
//!
//! The factor trades activation error against weight error: the consumer's weight column
//! shrinks by `1 / s_c` under an unchanged per-output-channel step. [`apply`] therefore
//! moves each channel's range only part of the way to the tensor's widest channel:
//! `s_c = (r_max / r_c)^beta`, clamped to `1..=MAX_GAIN` (`r_c`: the channel's
//! [`RANGE_PERCENTILE`] on the calibration frames, `beta` in `(0, 1]`).
//!
//! The groups of channels that must share one factor follow the graph: an add's two operands
//! and its result (`e1`, `u2`, `add1`; `e2`, `u3`, `add2`), the three laterals and GDP; a
//! recurrent state's producer (`f1` / `f2`), its initial value and both its consumers (the head
//! / `u2` and the next frame's fusion). The class logits are never scaled (the argmax compares
//! them across channels).

use std::collections::BTreeMap;

use slcf_core::config::{Config, LayerId, Precision};
use slcf_core::graph::{ActView, Probe};
use slcf_core::model::quant::{ActId, ACTS, NUM_ACTS};
use slcf_core::model::tensor::{required_tensors, TensorId};
use slcf_core::model::ModelFile;

use super::producer;
use crate::model_io::{ModelWriter, TensorData};

/// Default largest factor applied to one channel (2 bits of extra resolution at most). The
/// factor's cost is on the consumer's weights (module docs); on SLCF-S, sequence 09, a cap of
/// 4 beat 2, 16 and 64 (models/README.md, "Cross-layer equalization").
pub const MAX_GAIN: f32 = 4.0;

/// Percentile of a channel's calibration values taken as its range (the maximum is an outlier
/// statistic; the per-tensor range estimators clip the tails anyway).
pub const RANGE_PERCENTILE: f64 = 99.99;

/// Keep one value in this many per channel and tensor (bounded memory).
const SAMPLE_STRIDE: usize = 61;

/// Probe key of `add1`'s output (reported under `ActId::H1` before the new h1).
const ADD1: u8 = NUM_ACTS as u8;
/// Probe key of `add2`'s output (reported under `ActId::H2` before the new h2).
const ADD2: u8 = NUM_ACTS as u8 + 1;

/// A consumer's input columns: the first half (the fused add) or the second half (the warped
/// state) of a fusion layer, or all of a plain conv's inputs.
#[derive(Clone, Copy, Debug)]
enum Cols {
    All(LayerId),
    First(LayerId),
    Second(LayerId),
}

/// One set of channels that share a factor: where it is measured, produced and consumed.
struct Group {
    /// Display name.
    name: &'static str,
    /// Probe keys of the tensors made of these channels.
    sites: &'static [u8],
    /// Convs whose output channels these are (rows and bias scaled by `s`).
    rows: &'static [LayerId],
    /// The learned initial state of this level, when the group is a recurrent state.
    init: Option<usize>,
    /// Convs that read these channels (columns scaled by `1 / s`).
    cols: &'static [Cols],
}

const fn key(id: ActId) -> u8 {
    id as u8
}

/// The equalization groups of SLCF-S (every activation between two convs).
const GROUPS: [Group; 13] = [
    Group {
        name: "c0",
        sites: &[key(ActId::C0)],
        rows: &[LayerId::C0],
        init: None,
        cols: &[Cols::All(LayerId::C1)],
    },
    Group {
        name: "c1",
        sites: &[key(ActId::C1)],
        rows: &[LayerId::C1],
        init: None,
        cols: &[Cols::All(LayerId::C2), Cols::All(LayerId::Lat1)],
    },
    Group {
        name: "c2",
        sites: &[key(ActId::C2)],
        rows: &[LayerId::C2],
        init: None,
        cols: &[Cols::All(LayerId::C3), Cols::All(LayerId::Lat2)],
    },
    Group {
        name: "c3",
        sites: &[key(ActId::C3)],
        rows: &[LayerId::C3],
        init: None,
        cols: &[Cols::All(LayerId::Lat3)],
    },
    Group {
        name: "lat+gdp",
        sites: &[key(ActId::Lat), key(ActId::Gdp)],
        rows: &[LayerId::Lat1, LayerId::Lat2, LayerId::Lat3],
        init: None,
        cols: &[Cols::All(LayerId::E1)],
    },
    Group {
        name: "e1+u2+add1",
        sites: &[key(ActId::E1), key(ActId::U2), ADD1],
        rows: &[LayerId::E1, LayerId::U2],
        init: None,
        cols: &[Cols::All(LayerId::D1), Cols::First(LayerId::F1)],
    },
    Group {
        name: "d1",
        sites: &[key(ActId::D1)],
        rows: &[LayerId::D1],
        init: None,
        cols: &[Cols::All(LayerId::E2)],
    },
    Group {
        name: "e2+u3+add2",
        sites: &[key(ActId::E2), key(ActId::U3), ADD2],
        rows: &[LayerId::E2, LayerId::U3],
        init: None,
        cols: &[Cols::All(LayerId::D2), Cols::First(LayerId::F2)],
    },
    Group {
        name: "d2",
        sites: &[key(ActId::D2)],
        rows: &[LayerId::D2],
        init: None,
        cols: &[Cols::All(LayerId::E3)],
    },
    Group {
        name: "e3",
        sites: &[key(ActId::E3)],
        rows: &[LayerId::E3],
        init: None,
        cols: &[Cols::All(LayerId::U3)],
    },
    Group {
        name: "h2",
        sites: &[key(ActId::H2)],
        rows: &[LayerId::F2],
        init: Some(1),
        cols: &[Cols::All(LayerId::U2), Cols::Second(LayerId::F2)],
    },
    Group {
        name: "h1",
        sites: &[key(ActId::H1)],
        rows: &[LayerId::F1],
        init: Some(0),
        cols: &[Cols::All(LayerId::Hd), Cols::Second(LayerId::F1)],
    },
    Group {
        name: "hd",
        sites: &[key(ActId::Hd)],
        rows: &[LayerId::Hd],
        init: None,
        cols: &[Cols::All(LayerId::Cls)],
    },
];

/// Calibration statistics of one channel.
#[derive(Clone, Debug, Default)]
struct ChannelStat {
    max: f32,
    sample: Vec<f32>,
}

impl ChannelStat {
    /// The [`RANGE_PERCENTILE`] of the sample (the maximum without one).
    fn range(&self) -> f32 {
        if self.sample.is_empty() {
            return self.max.max(0.0);
        }
        let mut v = self.sample.clone();
        v.sort_by(f32::total_cmp);
        let i = (RANGE_PERCENTILE / 100.0 * (v.len() - 1) as f64).round() as usize;
        v.get(i.min(v.len() - 1)).copied().unwrap_or(0.0).max(0.0)
    }
}

/// A [`Probe`] that records per-channel statistics of every equalized tensor of the f32
/// engine (run it over the calibration frames in sequence order, as the range calibration).
pub struct ChannelProbe {
    channels: BTreeMap<u8, usize>,
    stats: BTreeMap<u8, Vec<ChannelStat>>,
    /// Whether the next `ActId::H1` / `ActId::H2` report is the add's output (it comes first).
    next_is_add: [bool; 2],
}

impl ChannelProbe {
    /// A probe for models of `cfg`.
    pub fn new(cfg: &Config) -> Self {
        let out = |l: LayerId| cfg.conv(l).cout;
        let channels = ACTS
            .iter()
            .filter_map(|&id| producer(id).map(|l| (key(id), out(l))))
            .chain([(ADD1, out(LayerId::E1)), (ADD2, out(LayerId::E2))])
            .collect();
        Self {
            channels,
            stats: BTreeMap::new(),
            next_is_add: [true; 2],
        }
    }

    /// Per-channel ranges of a probe key (empty when never observed).
    fn ranges(&self, site: u8) -> Vec<f32> {
        self.stats
            .get(&site)
            .map(|v| v.iter().map(ChannelStat::range).collect())
            .unwrap_or_default()
    }
}

impl Probe for ChannelProbe {
    fn act(&mut self, id: ActId, view: ActView<'_>) {
        let ActView::F32(v) = view else { return };
        let site = match id {
            ActId::H1 | ActId::H2 => {
                let level = usize::from(id == ActId::H2);
                let add = self.next_is_add[level];
                self.next_is_add[level] = !add;
                match (add, level) {
                    (true, 0) => ADD1,
                    (true, _) => ADD2,
                    _ => key(id),
                }
            }
            _ => key(id),
        };
        let Some(&c) = self.channels.get(&site) else {
            return;
        };
        if c == 0 || !v.len().is_multiple_of(c) {
            return;
        }
        let stats = self
            .stats
            .entry(site)
            .or_insert_with(|| vec![ChannelStat::default(); c]);
        for (s, plane) in stats.iter_mut().zip(v.chunks_exact(v.len() / c)) {
            s.max = plane.iter().fold(s.max, |m, &x| m.max(x));
            s.sample
                .extend(plane.iter().step_by(SAMPLE_STRIDE).copied());
        }
    }
}

/// The factors chosen for one group.
#[derive(Clone, Debug)]
pub struct GroupGains {
    /// The group's name (its tensors).
    pub name: &'static str,
    /// Factor per channel (1 = unchanged).
    pub gains: Vec<f32>,
    /// Widest channel range over narrowest live channel range before equalization.
    pub spread: f32,
}

/// Errors of [`apply`] and [`gains`].
#[derive(Debug, thiserror::Error)]
pub enum EqualizeError {
    /// `beta` outside `(0, 1]`.
    #[error("equalization strength {0} is outside (0, 1]")]
    Beta(f32),
    /// A largest factor below 1 or not finite.
    #[error("largest equalization factor {0} is not a finite number >= 1")]
    MaxGain(f32),
    /// The model is not a float model.
    #[error("equalization needs an f32 model, found {0:?}")]
    NotFloat(Precision),
    /// A tensor has a length the configuration does not explain.
    #[error("tensor {0} does not have the configuration's shape")]
    Shape(&'static str),
    /// The probe saw no calibration values for a group.
    #[error("no calibration values for {0}")]
    Unobserved(&'static str),
    /// Writing the equalized model failed.
    #[error("equalized model: {0}")]
    Write(String),
}

/// The factors of every group from the probe's statistics (see the module docs).
/// `max_gain` (>= 1) bounds every factor.
pub fn gains(
    cfg: &Config,
    probe: &ChannelProbe,
    beta: f32,
    max_gain: f32,
) -> Result<Vec<GroupGains>, EqualizeError> {
    if !(beta > 0.0 && beta <= 1.0) {
        return Err(EqualizeError::Beta(beta));
    }
    if !(max_gain >= 1.0 && max_gain.is_finite()) {
        return Err(EqualizeError::MaxGain(max_gain));
    }
    GROUPS
        .iter()
        .map(|g| {
            let c = g.rows.first().map_or(0, |&l| cfg.conv(l).cout);
            let mut r = vec![0f32; c];
            for &site in g.sites {
                let s = probe.ranges(site);
                if s.len() != c {
                    return Err(EqualizeError::Unobserved(g.name));
                }
                r.iter_mut().zip(&s).for_each(|(a, &b)| *a = a.max(b));
            }
            let top = r.iter().fold(0f32, |m, &x| m.max(x));
            let live_min = r
                .iter()
                .copied()
                .filter(|&x| x > top * 1e-6)
                .fold(f32::INFINITY, f32::min);
            let gains = r
                .iter()
                .map(|&x| {
                    if top > 0.0 && x > top * 1e-6 {
                        (top / x).powf(beta).clamp(1.0, max_gain)
                    } else {
                        1.0
                    }
                })
                .collect();
            Ok(GroupGains {
                name: g.name,
                gains,
                spread: if live_min.is_finite() && live_min > 0.0 {
                    top / live_min
                } else {
                    1.0
                },
            })
        })
        .collect()
}

/// The factors per producing layer (every layer whose output channels a group scales), as
/// stored in the int8 file's optional `L.eq` tensors; empty without equalization.
pub fn layer_factors(gains: &[GroupGains]) -> Vec<(LayerId, Vec<f32>)> {
    GROUPS
        .iter()
        .zip(gains)
        .flat_map(|(g, gg)| g.rows.iter().map(|&l| (l, gg.gains.clone())))
        .collect()
}

/// The float model with every group's factors applied (an f32 `.slcf` file's bytes).
pub fn apply(model: &ModelFile<'_>, gains: &[GroupGains]) -> Result<Vec<u8>, EqualizeError> {
    let cfg = *model.config();
    if cfg.precision != Precision::F32 {
        return Err(EqualizeError::NotFloat(cfg.precision));
    }
    let mut w: BTreeMap<usize, Vec<f32>> = BTreeMap::new();
    let mut b: BTreeMap<usize, Vec<f32>> = BTreeMap::new();
    let mut init = [model.init_f32(0).to_vec(), model.init_f32(1).to_vec()];
    for (g, gg) in GROUPS.iter().zip(gains) {
        let s = &gg.gains;
        for &l in g.rows {
            let spec = cfg.conv(l);
            let per = spec.weights_per_out();
            let wl = w
                .entry(l as usize)
                .or_insert_with(|| model.weights_f32(l).to_vec());
            let bl = b
                .entry(l as usize)
                .or_insert_with(|| model.bias_f32(l).to_vec());
            if spec.cout != s.len() || wl.len() != per * s.len() || bl.len() != s.len() {
                return Err(EqualizeError::Shape(l.name()));
            }
            for ((row, bias), &f) in wl.chunks_exact_mut(per).zip(bl.iter_mut()).zip(s) {
                row.iter_mut().for_each(|x| *x *= f);
                *bias *= f;
            }
        }
        if let Some(level) = g.init {
            let v = &mut init[level];
            if s.is_empty() || !v.len().is_multiple_of(s.len()) {
                return Err(EqualizeError::Shape("initial state"));
            }
            let plane_len = v.len() / s.len();
            for (plane, &f) in v.chunks_exact_mut(plane_len).zip(s) {
                plane.iter_mut().for_each(|x| *x *= f);
            }
        }
        for &col in g.cols {
            let (l, offset) = match col {
                Cols::All(l) | Cols::First(l) => (l, 0),
                Cols::Second(l) => (l, cfg.conv(l).cin / 2),
            };
            let spec = cfg.conv(l);
            let per = spec.weights_per_out();
            let taps = per / spec.cin.max(1);
            let wl = w
                .entry(l as usize)
                .or_insert_with(|| model.weights_f32(l).to_vec());
            if offset + s.len() > spec.cin || wl.len() != per * spec.cout {
                return Err(EqualizeError::Shape(l.name()));
            }
            for row in wl.chunks_exact_mut(per) {
                for (i, &f) in s.iter().enumerate() {
                    let at = (offset + i) * taps;
                    if let Some(tap) = row.get_mut(at..at + taps) {
                        tap.iter_mut().for_each(|x| *x /= f);
                    }
                }
            }
        }
    }
    let mut out = ModelWriter::new(cfg, None);
    let lut = model.lut();
    for id in required_tensors(Precision::F32) {
        let data = match id {
            TensorId::Weight(l) => {
                TensorData::F32(w.get(&(l as usize)).map_or(model.weights_f32(l), |v| v))
            }
            TensorId::Bias(l) => {
                TensorData::F32(b.get(&(l as usize)).map_or(model.bias_f32(l), |v| v))
            }
            TensorId::H1Init => TensorData::F32(&init[0]),
            TensorId::H2Init => TensorData::F32(&init[1]),
            TensorId::GdpLut => TensorData::U16(lut),
            TensorId::Mult(_) | TensorId::Shift(_) | TensorId::Equalization(_) => continue,
        };
        out.add(id, data);
    }
    out.finish()
        .map_err(|e| EqualizeError::Write(format!("{e:?}")))
}
