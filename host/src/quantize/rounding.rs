//! Data-aware rounding of the int8 weights (`slcf quantize --rounding optimized`).
//!
//! Nearest rounding makes every weight's error small but ignores how the errors add up in a
//! conv's output. With `p` a patch of the layer's real (f32) input and `d` the rounding error
//! of one output channel's weights, that channel's output error is `d . p`, whose mean square
//! over the data is `d^T C d` with `C = E[p p^T]`. This is the objective of OBQ / AdaRound
//! (Nagel et al., "Up or Down? Adaptive Rounding for Post-Training Quantization", ICML 2020);
//! we keep AdaRound's search space (each weight goes to one of its two neighbouring grid
//! points, the per-channel scale is unchanged) and solve it greedily: coordinate descent from
//! nearest rounding, accepting a flip whenever it lowers `d^T C d`, until no flip does. The
//! result is never worse than nearest rounding on the calibration data.
//!
//! [`Moments`] accumulates `C` for every conv with a single input tensor (the 2D encoder, the
//! laterals, the 3D convs and the class conv; the fusion convs `f1`/`f2` also read the warped
//! hidden state, which the probe does not see, and keep nearest rounding) from a fixed number
//! of sampled output positions per frame, during the calibration run.
//! `quant_blame --optimize` (tests/examples) measured the effect of this rounding alone.

use slcf_core::config::{conv_out, Config, Dims3, LayerId, LAYERS};
use slcf_core::model::quant::ActId;

use super::layer_acts;

/// How the quantizer rounds the weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Rounding {
    /// Each weight to the nearest grid point.
    Nearest,
    /// Minimum output error on the calibration data ([`optimize_channel`]); needs the
    /// calibration to collect [`Moments`].
    #[default]
    Optimized,
}

/// Output positions sampled per layer and frame.
pub const SAMPLES_PER_FRAME: usize = 400;

/// Largest patch (`cin * k^dims`) whose moments are collected (`C` has its square).
pub const MAX_PATCH: usize = 1024;

/// Second moments of one layer's input patches.
#[derive(Clone, Debug)]
pub struct LayerMoments {
    /// The layer.
    pub layer: LayerId,
    /// Patch length `cin * k^dims`.
    pub kdim: usize,
    /// `sum p p^T` over the samples (row-major `kdim x kdim`, upper triangle while
    /// collecting, symmetric after [`Moments::finish`]).
    pub c: Vec<f64>,
    /// Patches accumulated (all-zero patches are skipped: they add nothing).
    pub samples: u64,
    /// Input geometry `(x, y, z)` (2D: `(1, rows, cols)`) and whether it is a volume.
    dims: Dims3,
    volume: bool,
}

/// Patch moments of every supported layer, filled by the calibration probe.
#[derive(Clone, Debug)]
pub struct Moments {
    /// One entry per supported layer.
    pub layers: Vec<LayerMoments>,
    /// The configuration the patches are cut for.
    cfg: Config,
    /// Reports of each activation seen in the current frame (H1/H2 are reported twice).
    seen: Vec<u8>,
    rng: u64,
    finished: bool,
}

/// The input size of `l` in configuration `cfg`, as `(x, y, z)` and whether it is a volume.
fn input_dims(cfg: &Config, l: LayerId) -> (Dims3, bool) {
    let img = |d: slcf_core::config::Dims2| Dims3 {
        x: 1,
        y: d.h,
        z: d.w,
    };
    match l {
        LayerId::C0 => (img(cfg.image()), false),
        LayerId::C1 => (img(cfg.enc_dims(0)), false),
        LayerId::C2 | LayerId::Lat1 => (img(cfg.enc_dims(1)), false),
        LayerId::C3 | LayerId::Lat2 => (img(cfg.enc_dims(2)), false),
        LayerId::Lat3 => (img(cfg.enc_dims(3)), false),
        LayerId::E1 | LayerId::D1 | LayerId::F1 | LayerId::Hd | LayerId::Cls => (cfg.grid(0), true),
        LayerId::E2 | LayerId::D2 | LayerId::F2 | LayerId::U2 => (cfg.grid(1), true),
        LayerId::E3 | LayerId::U3 => (cfg.grid(2), true),
    }
}

/// Which report of its input activation (0-based, within a frame) a layer reads: the add
/// outputs share the ids of the hidden states and come first.
fn report_of(l: LayerId) -> u8 {
    match l {
        LayerId::U2 | LayerId::Hd => 1,
        _ => 0,
    }
}

impl Moments {
    /// Empty moments for every supported layer of `cfg`.
    pub fn new(cfg: &Config) -> Self {
        let layers = LAYERS
            .iter()
            .filter(|&&l| !matches!(l, LayerId::F1 | LayerId::F2))
            .filter_map(|&l| {
                let kdim = cfg.conv(l).weights_per_out();
                let (dims, volume) = input_dims(cfg, l);
                (kdim <= MAX_PATCH).then(|| LayerMoments {
                    layer: l,
                    kdim,
                    c: vec![0.0; kdim * kdim],
                    samples: 0,
                    dims,
                    volume,
                })
            })
            .collect();
        Moments {
            layers,
            cfg: *cfg,
            seen: vec![0; slcf_core::model::quant::NUM_ACTS],
            rng: 0x9E37_79B9_7F4A_7C15,
            finished: false,
        }
    }

    /// Takes one f32 activation report of the calibration run (the engine's probe order).
    pub fn observe(&mut self, id: ActId, v: &[f32]) {
        if id == ActId::Img {
            self.seen.iter_mut().for_each(|s| *s = 0);
        }
        let Some(seen) = self.seen.get_mut(id.index()) else {
            return;
        };
        let report = *seen;
        *seen = seen.saturating_add(1);
        for lm in &mut self.layers {
            if layer_acts(lm.layer).0 != id || report_of(lm.layer) != report {
                continue;
            }
            let spec = self.cfg.conv(lm.layer);
            let d = lm.dims;
            if v.len() != spec.cin * d.x * d.y * d.z {
                continue;
            }
            sample_patches(lm, spec, v, &mut self.rng);
        }
    }

    /// Fills the lower triangles (call once, after the calibration run).
    pub fn finish(&mut self) {
        if self.finished {
            return;
        }
        for lm in &mut self.layers {
            let k = lm.kdim;
            for a in 0..k {
                for b in 0..a {
                    lm.c[a * k + b] = lm.c[b * k + a];
                }
            }
        }
        self.finished = true;
    }

    /// The moments of `l`, when collected from at least one patch.
    pub fn of(&self, l: LayerId) -> Option<&LayerMoments> {
        self.layers
            .iter()
            .find(|m| m.layer == l && m.samples > 0 && self.finished)
    }
}

/// Adds [`SAMPLES_PER_FRAME`] patches of `v` (the layer's input, `[cin][x][y][z]`) at random
/// output positions to `lm`.
fn sample_patches(
    lm: &mut LayerMoments,
    spec: slcf_core::config::ConvSpec,
    v: &[f32],
    rng: &mut u64,
) {
    let d = lm.dims;
    let kx = if lm.volume { spec.k } else { 1 };
    let o = |n: usize, k: usize| conv_out(n, k, spec.stride, spec.pad, spec.dil);
    let (ox, oy, oz) = (
        if lm.volume { o(d.x, spec.k) } else { 1 },
        o(d.y, spec.k),
        o(d.z, spec.k),
    );
    if ox == 0 || oy == 0 || oz == 0 {
        return;
    }
    let mut next = || {
        *rng ^= *rng << 13;
        *rng ^= *rng >> 7;
        *rng ^= *rng << 17;
        *rng
    };
    let at = |o: usize, k: usize, n: usize, on_axis: bool| {
        if !on_axis {
            return Some(o);
        }
        (o * spec.stride + k * spec.dil)
            .checked_sub(spec.pad)
            .filter(|&i| i < n)
    };
    let mut patch = vec![0f64; lm.kdim];
    for _ in 0..SAMPLES_PER_FRAME {
        let r = next();
        let (px, py, pz) = (
            (r % ox as u64) as usize,
            ((r >> 21) % oy as u64) as usize,
            ((r >> 42) % oz as u64) as usize,
        );
        let mut any = false;
        let mut i = 0;
        for ci in 0..spec.cin {
            for a in 0..kx {
                for b in 0..spec.k {
                    for c in 0..spec.k {
                        let val = match (
                            at(px, a, d.x, lm.volume),
                            at(py, b, d.y, true),
                            at(pz, c, d.z, true),
                        ) {
                            (Some(ix), Some(iy), Some(iz)) => v
                                .get(((ci * d.x + ix) * d.y + iy) * d.z + iz)
                                .map_or(0.0, |&x| f64::from(x)),
                            _ => 0.0,
                        };
                        any |= val != 0.0;
                        if let Some(p) = patch.get_mut(i) {
                            *p = val;
                        }
                        i += 1;
                    }
                }
            }
        }
        if !any {
            continue;
        }
        let k = lm.kdim;
        for a in 0..k {
            let pa = patch[a];
            if pa == 0.0 {
                continue;
            }
            for (cv, &pb) in lm.c[a * k + a..(a + 1) * k].iter_mut().zip(&patch[a..]) {
                *cv += pa * pb;
            }
        }
        lm.samples += 1;
    }
}

/// The int8 weights of one output channel: `w` (real) on the grid of step `s` (`|q| <= 127`),
/// rounded to minimize `d^T C d` (`C`: `w.len()` squared, symmetric) by greedy coordinate
/// descent from nearest rounding (see the module doc). Never worse than nearest rounding.
pub fn optimize_channel(w: &[f32], s: f64, c: &[f64]) -> Vec<i8> {
    let k = w.len();
    let mut q: Vec<f64> = w
        .iter()
        .map(|&x| (f64::from(x) / s).round().clamp(-127.0, 127.0))
        .collect();
    if c.len() != k * k || s.is_nan() || s <= 0.0 {
        return q.iter().map(|&x| x as i8).collect();
    }
    let mut d: Vec<f64> = q
        .iter()
        .zip(w)
        .map(|(&qi, &x)| qi * s - f64::from(x))
        .collect();
    // cd = C d, kept up to date on every accepted flip.
    let mut cd: Vec<f64> = c
        .chunks_exact(k)
        .map(|row| row.iter().zip(&d).map(|(a, b)| a * b).sum())
        .collect();
    for _pass in 0..8 {
        let mut changed = false;
        for i in 0..k {
            // The other grid point next to w_i.
            let step = if d[i] > 0.0 { -1.0 } else { 1.0 };
            let nq = q[i] + step;
            if !(-127.0..=127.0).contains(&nq) {
                continue;
            }
            let sd = step * s;
            let gain = 2.0 * sd * cd[i] + sd * sd * c[i * k + i];
            if gain < -1e-12 * (1.0 + c[i * k + i] * s * s) {
                q[i] = nq;
                d[i] += sd;
                for (v, row) in cd.iter_mut().zip(c.chunks_exact(k)) {
                    *v += sd * row[i];
                }
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    q.iter().map(|&x| x as i8).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(w: &[f32], q: &[i8], s: f64, c: &[f64]) -> f64 {
        let d: Vec<f64> = q
            .iter()
            .zip(w)
            .map(|(&qi, &x)| f64::from(qi) * s - f64::from(x))
            .collect();
        let k = d.len();
        (0..k)
            .map(|i| (0..k).map(|j| d[i] * c[i * k + j] * d[j]).sum::<f64>())
            .sum()
    }

    /// On random correlated inputs the optimized rounding is never worse than nearest rounding
    /// per channel and far better in total, every weight stays within one grid step of its
    /// real value and in -127..=127; with `C = I` (independent inputs) nearest rounding is
    /// already optimal.
    #[test]
    fn optimized_rounding_beats_nearest_and_stays_on_the_neighbouring_grid_points() {
        let mut x = 7u64;
        let mut rnd = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let k = 27;
        // C = A A^T over 200 correlated patches (a shared component).
        let mut c = vec![0f64; k * k];
        for _ in 0..200 {
            let common = rnd();
            let p: Vec<f64> = (0..k).map(|_| common + 0.3 * rnd()).collect();
            for a in 0..k {
                for b in 0..k {
                    c[a * k + b] += p[a] * p[b];
                }
            }
        }
        let (mut tot_n, mut tot_o) = (0f64, 0f64);
        for _ in 0..20 {
            let w: Vec<f32> = (0..k).map(|_| rnd() as f32).collect();
            let s = f64::from(w.iter().fold(0f32, |m, &v| m.max(v.abs()))) / 127.0;
            let near: Vec<i8> = w
                .iter()
                .map(|&v| (f64::from(v) / s).round().clamp(-127.0, 127.0) as i8)
                .collect();
            let opt = optimize_channel(&w, s, &c);
            let (en, eo) = (err(&w, &near, s, &c), err(&w, &opt, s, &c));
            assert!(eo <= en + 1e-12, "optimized {eo} vs nearest {en}");
            tot_n += en;
            tot_o += eo;
            for (&q, &v) in opt.iter().zip(&w) {
                assert!((f64::from(q) - f64::from(v) / s).abs() < 1.0 + 1e-9);
                assert!((-127..=127).contains(&q));
            }
        }
        // Measured: about 10x lower in total (some channels start at a local optimum: nearest
        // rounding whose sum of errors is already near zero, where no single flip helps).
        assert!(
            tot_o < 0.2 * tot_n,
            "total output error: optimized {tot_o:.3e} vs nearest {tot_n:.3e}"
        );
        let mut eye = vec![0f64; k * k];
        for i in 0..k {
            eye[i * k + i] = 1.0;
        }
        let w: Vec<f32> = (0..k).map(|_| rnd() as f32).collect();
        let s = 0.01;
        let near: Vec<i8> = w
            .iter()
            .map(|&v| (f64::from(v) / s).round().clamp(-127.0, 127.0) as i8)
            .collect();
        assert_eq!(optimize_channel(&w, s, &eye), near);
    }

    #[test]
    fn moments_cover_the_single_input_convs_and_skip_the_fusions() {
        let m = Moments::new(&slcf_core::config::SLCF_S);
        let names: Vec<_> = m.layers.iter().map(|l| l.layer).collect();
        assert!(!names.contains(&LayerId::F1) && !names.contains(&LayerId::F2));
        assert!(names.contains(&LayerId::E3) && names.contains(&LayerId::Cls));
        assert!(names.contains(&LayerId::C0) && names.contains(&LayerId::Lat3));
        assert!(m.of(LayerId::E1).is_none(), "nothing observed yet");
    }
}
