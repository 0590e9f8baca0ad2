//! Per-layer SQNR: the activations of one frame captured from each engine, and the signal and
//! noise energies accumulated per activation over the sequence.
//!
//! The f32 engine's activations are the signal; the f16 (f32 views) or int8 (dequantized,
//! `scale * (q - zero_point)`) activations of the same frame minus the signal are the noise.
//! The engines report the same [`ActId`] a different number of times in a few places (float
//! engines also report the add outputs under `H2`/`H1`, before the new hidden state, int8
//! engines only the hidden state), so occurrences are paired per id from the *last* one
//! backwards: the new hidden states always meet.

use std::time::{Duration, Instant};

use slcf_core::graph::{ActView, Probe};
use slcf_core::model::quant::{ActId, ACTS, NUM_ACTS};
use slcf_core::model::ModelFile;

use crate::quantize::producer;
use crate::report::LayerSqnr;

/// One captured activation tensor.
#[derive(Clone, Debug)]
enum Values {
    F32(Vec<f32>),
    I8 {
        q: Vec<i8>,
        scale: f32,
        zero_point: i32,
    },
}

impl Values {
    fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::I8 { q, .. } => q.len(),
        }
    }
}

/// A [`Probe`] that copies every activation of a frame (reusing its buffers frame after frame)
/// and measures the time spent copying, so that the caller can subtract it from the step time.
#[derive(Debug, Default)]
pub struct Capture {
    acts: Vec<(ActId, Values)>,
    used: usize,
    /// When false the probe records nothing (the engine's time is then measured bare).
    pub enabled: bool,
    /// Time spent inside [`Probe::act`] since the last [`Capture::begin`].
    pub spent: Duration,
}

impl Capture {
    /// A capture that records (`enabled`) or ignores every activation.
    pub fn new(enabled: bool) -> Capture {
        Capture {
            enabled,
            ..Capture::default()
        }
    }

    /// Forgets the previous frame (keeps the buffers) and resets [`Capture::spent`].
    pub fn begin(&mut self) {
        self.used = 0;
        self.spent = Duration::ZERO;
    }

    /// Number of activations captured in this frame.
    pub fn len(&self) -> usize {
        self.used
    }

    /// True when nothing was captured in this frame.
    pub fn is_empty(&self) -> bool {
        self.used == 0
    }

    /// Writes the real values of the last capture of `id` in this frame into `out` (int8:
    /// `scale * (q - zero_point)`); false (and `out` empty) when `id` was not captured.
    pub fn last_real(&self, id: ActId, out: &mut Vec<f32>) -> bool {
        out.clear();
        let Some((_, v)) = self.frame().iter().rev().find(|(a, _)| *a == id) else {
            return false;
        };
        match v {
            Values::F32(x) => out.extend_from_slice(x),
            Values::I8 {
                q,
                scale,
                zero_point,
            } => out.extend(
                q.iter()
                    .map(|&x| *scale * (i32::from(x) - *zero_point) as f32),
            ),
        }
        true
    }

    fn frame(&self) -> &[(ActId, Values)] {
        self.acts.get(..self.used).unwrap_or(&[])
    }
}

impl Probe for Capture {
    fn act(&mut self, id: ActId, view: ActView<'_>) {
        if !self.enabled {
            return;
        }
        let t0 = Instant::now();
        if self.acts.len() <= self.used {
            self.acts.push((id, Values::F32(Vec::new())));
        }
        let Some(slot) = self.acts.get_mut(self.used) else {
            return;
        };
        slot.0 = id;
        match (view, &mut slot.1) {
            (ActView::F32(v), Values::F32(dst)) => {
                dst.clear();
                dst.extend_from_slice(v);
            }
            (ActView::F32(v), other) => *other = Values::F32(v.to_vec()),
            (
                ActView::I8 {
                    q,
                    scale,
                    zero_point,
                },
                Values::I8 {
                    q: dst,
                    scale: s,
                    zero_point: z,
                },
            ) => {
                dst.clear();
                dst.extend_from_slice(q);
                *s = scale;
                *z = zero_point;
            }
            (
                ActView::I8 {
                    q,
                    scale,
                    zero_point,
                },
                other,
            ) => {
                *other = Values::I8 {
                    q: q.to_vec(),
                    scale,
                    zero_point,
                }
            }
        }
        self.used += 1;
        self.spent += t0.elapsed();
    }
}

/// A pair of captures that cannot be compared: same activation, different sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SizeMismatch {
    /// The activation.
    pub act: ActId,
    /// Values in the reference (f32) capture.
    pub reference: usize,
    /// Values in the compared capture.
    pub other: usize,
}

/// Signal and noise energy per activation, summed over frames.
#[derive(Clone, Debug)]
pub struct SqnrAccumulator {
    signal: [f64; NUM_ACTS],
    noise: [f64; NUM_ACTS],
    seen: [bool; NUM_ACTS],
    /// Per-channel factors by which the compared engine's activation holds the reference's
    /// (an equalized int8 file's `L.eq`), divided out before the comparison.
    factors: [Vec<f32>; NUM_ACTS],
}

impl Default for SqnrAccumulator {
    fn default() -> Self {
        SqnrAccumulator {
            signal: [0.0; NUM_ACTS],
            noise: [0.0; NUM_ACTS],
            seen: [false; NUM_ACTS],
            factors: Default::default(),
        }
    }
}

/// A bad `L.eq` tensor in the compared model.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("equalization factors of {layer}: {why}")]
pub struct BadFactors {
    /// The layer whose `L.eq` is bad.
    pub layer: &'static str,
    /// What is wrong.
    pub why: String,
}

impl SqnrAccumulator {
    /// An accumulator comparing against an int8 `model` that may be equalized: its `L.eq`
    /// factors (finite, positive) are divided out of the dequantized activations. The int8
    /// engine reports `H1` / `H2` only as the new hidden state (the fusion's output).
    pub fn for_model(model: &ModelFile<'_>) -> Result<Self, BadFactors> {
        let mut acc = Self::default();
        for id in ACTS {
            let Some(l) = producer(id) else { continue };
            let Some(f) = model.equalization(l) else {
                continue;
            };
            if let Some(bad) = f.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
                return Err(BadFactors {
                    layer: l.name(),
                    why: format!("{bad} is not a finite positive factor"),
                });
            }
            if let Some(slot) = acc.factors.get_mut(id.index()) {
                *slot = f.to_vec();
            }
        }
        Ok(acc)
    }

    /// Adds one frame: `reference` (f32 engine) against `other` (f16 or int8 engine), paired per
    /// activation from the last occurrence backwards (module docs).
    pub fn add(&mut self, reference: &Capture, other: &Capture) -> Result<(), SizeMismatch> {
        for id in ACTS {
            let refs = reference
                .frame()
                .iter()
                .filter(|(a, _)| *a == id)
                .map(|(_, v)| v)
                .rev();
            let oths = other
                .frame()
                .iter()
                .filter(|(a, _)| *a == id)
                .map(|(_, v)| v)
                .rev();
            for (r, o) in refs.zip(oths) {
                let Values::F32(sig) = r else { continue };
                if sig.len() != o.len() {
                    return Err(SizeMismatch {
                        act: id,
                        reference: sig.len(),
                        other: o.len(),
                    });
                }
                let k = id.index();
                let f = self.factors.get(k).map_or(&[][..], |v| v.as_slice());
                let (s, n) = energies(sig, o, f);
                if let (Some(ss), Some(nn), Some(seen)) = (
                    self.signal.get_mut(k),
                    self.noise.get_mut(k),
                    self.seen.get_mut(k),
                ) {
                    *ss += s;
                    *nn += n;
                    *seen = true;
                }
            }
        }
        Ok(())
    }

    /// SQNR in dB of every activation seen, in [`ACTS`] order: `10 log10(signal / noise)`,
    /// `+inf` when the noise is 0 (exact), `-inf` for noise on a zero signal.
    pub fn finish(&self) -> Vec<LayerSqnr> {
        ACTS.iter()
            .filter(|id| self.seen.get(id.index()).copied().unwrap_or(false))
            .map(|id| {
                let k = id.index();
                let s = self.signal.get(k).copied().unwrap_or(0.0);
                let n = self.noise.get(k).copied().unwrap_or(0.0);
                LayerSqnr {
                    layer: id.name().to_string(),
                    db: sqnr_db(s, n),
                }
            })
            .collect()
    }
}

/// `10 log10(signal / noise)` with the conventions of [`SqnrAccumulator::finish`].
pub fn sqnr_db(signal: f64, noise: f64) -> f64 {
    if noise == 0.0 {
        f64::INFINITY
    } else if signal == 0.0 {
        f64::NEG_INFINITY
    } else {
        10.0 * (signal / noise).log10()
    }
}

/// (sum x^2, sum (y / f - x)^2) of the reference `x` and the compared `y`, channel-major with
/// one factor `f` per channel (none: 1).
fn energies(x: &[f32], y: &Values, factors: &[f32]) -> (f64, f64) {
    let mut s = 0f64;
    let mut n = 0f64;
    let plane = match factors.len() {
        0 => 0,
        c if x.len().is_multiple_of(c) => x.len() / c,
        _ => 0,
    };
    let inv = |i: usize| -> f64 {
        match plane {
            0 => 1.0,
            p => factors.get(i / p).map_or(1.0, |&f| 1.0 / f64::from(f)),
        }
    };
    match y {
        Values::F32(v) => {
            for (i, (&a, &b)) in x.iter().zip(v).enumerate() {
                let a = f64::from(a);
                let e = f64::from(b) * inv(i) - a;
                s += a * a;
                n += e * e;
            }
        }
        Values::I8 {
            q,
            scale,
            zero_point,
        } => {
            let sc = f64::from(*scale);
            for (i, (&a, &b)) in x.iter().zip(q).enumerate() {
                let a = f64::from(a);
                let e = sc * f64::from(i32::from(b) - zero_point) * inv(i) - a;
                s += a * a;
                n += e * e;
            }
        }
    }
    (s, n)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn pairs_from_the_last_occurrence_and_dequantizes() {
        let mut r = Capture::new(true);
        r.begin();
        r.act(ActId::E2, ActView::F32(&[1.0, 2.0]));
        r.act(ActId::H2, ActView::F32(&[9.0, 9.0])); // the add output, float engines only
        r.act(ActId::H2, ActView::F32(&[1.0, -1.0]));
        let mut q = Capture::new(true);
        q.begin();
        q.act(
            ActId::E2,
            ActView::I8 {
                q: &[2, 4],
                scale: 0.5,
                zero_point: 0,
            },
        );
        // h2 dequantized: 0.5 * (3 - 1) = 1.0, 0.5 * (-1 - 1) = -1.0, plus an error of 0.5.
        q.act(
            ActId::H2,
            ActView::I8 {
                q: &[3, -2],
                scale: 0.5,
                zero_point: 1,
            },
        );
        let mut acc = SqnrAccumulator::default();
        acc.add(&r, &q).unwrap();
        let out = acc.finish();
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].layer, "e2");
        assert_eq!(out[0].db, f64::INFINITY);
        assert_eq!(out[1].layer, "h2");
        // signal 2, noise 0.25 -> 10 log10(8).
        assert!(
            (out[1].db - 10.0 * 8f64.log10()).abs() < 1e-12,
            "{}",
            out[1].db
        );
    }

    #[test]
    fn equalization_factors_are_divided_out_per_channel() {
        let mut r = Capture::new(true);
        r.begin();
        r.act(ActId::D1, ActView::F32(&[1.0, 2.0, 0.5, 0.25]));
        // Two channels of two values, held as 2x and 4x the reference.
        let mut q = Capture::new(true);
        q.begin();
        q.act(
            ActId::D1,
            ActView::I8 {
                q: &[4, 8, 4, 2],
                scale: 0.5,
                zero_point: 0,
            },
        );
        let mut plain = SqnrAccumulator::default();
        plain.add(&r, &q).unwrap();
        assert!(plain.finish()[0].db < 0.0);
        let mut acc = SqnrAccumulator::default();
        acc.factors[ActId::D1.index()] = vec![2.0, 4.0];
        acc.add(&r, &q).unwrap();
        assert_eq!(acc.finish()[0].db, f64::INFINITY);
        // One step of error in channel 1 (0.5 / 4 in reference units).
        let mut q2 = Capture::new(true);
        q2.begin();
        q2.act(
            ActId::D1,
            ActView::I8 {
                q: &[4, 8, 5, 2],
                scale: 0.5,
                zero_point: 0,
            },
        );
        let mut acc2 = SqnrAccumulator::default();
        acc2.factors[ActId::D1.index()] = vec![2.0, 4.0];
        acc2.add(&r, &q2).unwrap();
        let signal = 1.0 + 4.0 + 0.25 + 0.0625;
        let want = 10.0 * (signal / 0.125f64.powi(2)).log10();
        assert!((acc2.finish()[0].db - want).abs() < 1e-9);
    }

    #[test]
    fn buffers_are_reused_and_sizes_checked() {
        let mut r = Capture::new(true);
        r.begin();
        r.act(ActId::C0, ActView::F32(&[1.0, 2.0, 3.0]));
        r.begin();
        r.act(ActId::C0, ActView::F32(&[1.0]));
        assert_eq!(r.len(), 1);
        let mut q = Capture::new(true);
        q.begin();
        q.act(ActId::C0, ActView::F32(&[1.0, 2.0]));
        let e = SqnrAccumulator::default().add(&r, &q).unwrap_err();
        assert_eq!(
            e,
            SizeMismatch {
                act: ActId::C0,
                reference: 1,
                other: 2
            }
        );
        let mut off = Capture::new(false);
        off.begin();
        off.act(ActId::C0, ActView::F32(&[1.0]));
        assert!(off.is_empty());
    }

    #[test]
    fn db_conventions() {
        assert_eq!(sqnr_db(1.0, 0.0), f64::INFINITY);
        assert_eq!(sqnr_db(0.0, 1.0), f64::NEG_INFINITY);
        assert!((sqnr_db(100.0, 1.0) - 20.0).abs() < 1e-12);
    }
}
