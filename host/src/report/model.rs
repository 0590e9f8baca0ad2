//! The report's data model (serde) and the accumulator that fills it frame by frame.
//!
//! Aggregates are computed as the official evaluator does: the confusion matrices of all frames
//! are summed and the scores computed once from the sum (not a mean of per-frame scores).

use super::ReportError;
use serde::{Deserialize, Serialize};
use slcf_core::classes::NAMES;
use slcf_core::metrics::{Agreement, ConfusionMatrix, Mask, SscMetrics, CLASSES};
use std::path::Path;

/// Version of the `report.json` layout; bumped on incompatible changes.
pub const SCHEMA: u32 = 1;

/// Which ground truth the scores are computed against. Every output says which.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum GtKind {
    /// The official SemanticKITTI voxel labels (`voxels/*.label` + `.invalid`).
    #[serde(rename = "official")]
    Official,
    /// Accumulated from labelled scans of the following frames (sparser than the official
    /// ground truth; never to be reported as official figures).
    #[serde(rename = "accumulated-GT")]
    Accumulated,
}

impl GtKind {
    /// The name used in every output: "official" or "accumulated-GT".
    pub fn label(self) -> &'static str {
        match self {
            GtKind::Official => "official",
            GtKind::Accumulated => "accumulated-GT",
        }
    }

    /// A one-line caveat for readers of the figures.
    pub fn caveat(self) -> &'static str {
        match self {
            GtKind::Official => "ground truth: official SemanticKITTI voxel labels",
            GtKind::Accumulated => {
                "ground truth: accumulated-GT (labelled scans of the following frames, sparser than \
                 the official labels; not official figures)"
            }
        }
    }
}

/// The official SSC scores of one confusion matrix, as stored in the report (fractions 0..=1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Completion IoU (occupied vs empty).
    pub iou: f64,
    /// Completion precision.
    pub precision: f64,
    /// Completion recall.
    pub recall: f64,
    /// Official mIoU: mean over the 19 semantic classes, absent classes counting 0.
    pub miou: f64,
    /// mIoU over the semantic classes present in prediction or ground truth only.
    // (`default` on this and the next three: older trainer checkpoints stored scores without them.)
    #[serde(default)]
    pub miou_present: f64,
    /// Number of semantic classes present (the divisor of `miou_present`).
    #[serde(default)]
    pub present_classes: u32,
    /// IoU of classes 1..=19, in the order of [`Report::class_names`].
    #[serde(default)]
    pub class_iou: Vec<f64>,
    /// Voxels evaluated.
    #[serde(default)]
    pub voxels: u64,
    /// The summed confusion matrix `counts[pred][gt]` (aggregates only; absent per frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confusion: Option<ConfusionMatrix>,
}

impl Scores {
    /// The scores of `cm`, keeping the matrix when `keep_matrix`.
    pub fn from_confusion(cm: &ConfusionMatrix, keep_matrix: bool) -> Scores {
        let m = SscMetrics::from_confusion(cm);
        Scores {
            iou: m.iou,
            precision: m.precision,
            recall: m.recall,
            miou: m.miou,
            miou_present: m.miou_present,
            present_classes: m.present_semantic(),
            class_iou: m.class_iou.get(1..).unwrap_or(&[]).to_vec(),
            voxels: m.evaluated,
            confusion: keep_matrix.then_some(*cm),
        }
    }
}

/// Scores of one frame for one precision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameReport {
    /// Frame id, six digits ("000005").
    pub frame: String,
    /// In the camera FoV (the paper's evaluation region).
    pub fov: Scores,
    /// On the full grid.
    pub full: Scores,
    /// Wall time of the frame's inference, ms.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_ms: Option<f64>,
}

/// Temporal consistency (SLCF-Net Table III) over the consecutive frame pairs of the sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConsistencyReport {
    /// Number of (t-1, t) pairs.
    pub pairs: usize,
    /// Where it is measured, e.g. "overlap" or "overlap in the FoV".
    pub region: String,
    /// Scores of prediction t against warped prediction t-1 (as ground truth), summed over pairs:
    /// `iou` is the consistency IoU, `miou` the consistency mIoU.
    pub scores: Scores,
}

/// Label agreement of a precision with the reference precision (f32).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgreementReport {
    /// The reference precision's name ("f32").
    pub reference: String,
    /// Over all voxels of the grid.
    pub all: Option<f64>,
    /// Over the voxels in the FoV.
    pub fov: Option<f64>,
    /// Over the voxels the reference calls occupied (classes 1..=19), full grid.
    pub occupied: Option<f64>,
    /// Over the voxels the reference calls occupied, in the FoV.
    pub occupied_fov: Option<f64>,
    /// Per reference class 0..20 (index = class, 0 = empty), in the FoV; `None` where the
    /// reference has no voxel of the class.
    pub class_fov: Vec<Option<f64>>,
    /// The counts behind the full-grid figures.
    pub counts_all: Agreement,
    /// The counts behind the FoV figures.
    pub counts_fov: Agreement,
}

impl AgreementReport {
    /// The report of full-grid and FoV confusion matrices `conf[pred][reference]`.
    pub fn from_confusions(
        reference: &str,
        all: &ConfusionMatrix,
        fov: &ConfusionMatrix,
    ) -> AgreementReport {
        let a = Agreement::from_confusion(all);
        let f = Agreement::from_confusion(fov);
        AgreementReport {
            reference: reference.to_string(),
            all: a.fraction(),
            fov: f.fraction(),
            occupied: a.occupied_fraction(),
            occupied_fov: f.occupied_fraction(),
            class_fov: (0..CLASSES).map(|c| f.class_fraction(c)).collect(),
            counts_all: a,
            counts_fov: f,
        }
    }
}

/// Quantization error of one layer's activations: SQNR in dB of the dequantized int8 (or f16)
/// activations against the f32 activations of the same engine on the same inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayerSqnr {
    /// Layer name (`LayerId::name`, e.g. "e1").
    pub layer: String,
    /// SQNR in dB: `10 log10(signal power / error power)`; `inf` for an exact layer. Stored in
    /// JSON as a number, or as the string "inf" / "-inf" / "nan".
    #[serde(with = "nonfinite")]
    pub db: f64,
}

/// Everything measured for one precision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrecisionReport {
    /// "f32", "f16", "int8", or "reference" (the training framework's float forward pass).
    pub precision: String,
    /// Aggregate over all frames, in the camera FoV.
    pub fov: Scores,
    /// Aggregate over all frames, full grid.
    pub full: Scores,
    /// Per-frame scores, in sequence order.
    pub frames: Vec<FrameReport>,
    /// Temporal consistency; `None` with fewer than two frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub consistency: Option<ConsistencyReport>,
    /// Agreement with the reference precision; `None` for the reference itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agreement: Option<AgreementReport>,
    /// Per-layer SQNR against f32, in layer order; empty for f32 itself.
    #[serde(default)]
    pub sqnr: Vec<LayerSqnr>,
    /// Agreement with f32 on the voxels f32 calls occupied in the FoV, by their f32 top-2
    /// logit margin (`eval::margin`); empty for f32 itself and the float reference.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub agreement_by_margin: Vec<crate::eval::margin::MarginBin>,
    /// Median inference time per frame, ms.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_ms_median: Option<f64>,
    /// Frames per second at that median (`1000 / time_ms_median`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames_per_second: Option<f64>,
    /// Seconds a sequence of [`SEQ08_FRAMES`] frames (the size of SemanticKITTI's validation
    /// sequence 08) would take at that rate, inference only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq08_estimate_s: Option<f64>,
}

/// Frames of SemanticKITTI sequence 08 (the validation sequence), the size the report's time
/// estimate is for.
pub const SEQ08_FRAMES: usize = 4071;

impl PrecisionReport {
    /// Sets the median time per frame (ms) and the rates that follow from it: frames per second
    /// and the time of a [`SEQ08_FRAMES`]-frame sequence.
    pub fn set_time_ms_median(&mut self, median_ms: Option<f64>) {
        let t = median_ms.filter(|t| t.is_finite() && *t > 0.0);
        self.time_ms_median = median_ms;
        self.frames_per_second = t.map(|t| 1e3 / t);
        self.seq08_estimate_s = t.map(|t| t * SEQ08_FRAMES as f64 / 1e3);
    }
}

/// The whole report of one `slcf eval` run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// [`SCHEMA`] of this file.
    pub schema: u32,
    /// The tool that wrote it ("slcf 0.1.0").
    pub tool: String,
    /// Sequence id ("09").
    pub sequence: String,
    /// The model file evaluated (as given on the command line).
    pub model: String,
    /// Ground-truth kind of every score in the file.
    pub gt: GtKind,
    /// The grid the scores are computed on, as 1:k (1 = the 256x256x32 SemanticKITTI grid).
    pub eval_scale: usize,
    /// Names of the 19 semantic classes, the order of every `class_iou`.
    pub class_names: Vec<String>,
    /// One entry per precision, in the order evaluated.
    pub precisions: Vec<PrecisionReport>,
    /// Free-form notes (e.g. how the ground truth was built).
    #[serde(default)]
    pub notes: Vec<String>,
}

impl Report {
    /// An empty report for `sequence` and `model` against `gt`, scored on the 1:`eval_scale` grid.
    pub fn new(sequence: &str, model: &str, gt: GtKind, eval_scale: usize) -> Report {
        Report {
            schema: SCHEMA,
            tool: format!("slcf {}", env!("CARGO_PKG_VERSION")),
            sequence: sequence.to_string(),
            model: model.to_string(),
            gt,
            eval_scale,
            class_names: NAMES.iter().skip(1).map(|s| s.to_string()).collect(),
            precisions: Vec::new(),
            notes: Vec::new(),
        }
    }

    /// The report of precision `name`, if present.
    pub fn precision(&self, name: &str) -> Option<&PrecisionReport> {
        self.precisions.iter().find(|p| p.precision == name)
    }

    /// The report as pretty-printed JSON.
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }

    /// Writes `report.json`-style JSON to `path`.
    pub fn write_json(&self, path: &Path) -> Result<(), ReportError> {
        let s = self.to_json().map_err(|source| ReportError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        super::write_file(path, s.as_bytes())
    }

    /// Reads a report written by [`Report::write_json`].
    pub fn read_json(path: &Path) -> Result<Report, ReportError> {
        let s = std::fs::read_to_string(path).map_err(|source| ReportError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&s).map_err(|source| ReportError::Json {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// Builds a [`PrecisionReport`] frame by frame.
///
/// Per frame: [`PrecisionAccumulator::add_frame`] with the labels (or
/// [`PrecisionAccumulator::add_frame_confusion`] with matrices computed elsewhere); per
/// consecutive pair: [`PrecisionAccumulator::add_consistency`]; for a quantized precision:
/// [`PrecisionAccumulator::add_agreement`]; then [`PrecisionAccumulator::finish`].
#[derive(Clone, Debug)]
pub struct PrecisionAccumulator {
    name: String,
    fov: ConfusionMatrix,
    full: ConfusionMatrix,
    frames: Vec<FrameReport>,
    times: Vec<f64>,
    consistency: ConfusionMatrix,
    pairs: usize,
    consistency_region: String,
    agree_ref: Option<String>,
    agree_all: ConfusionMatrix,
    agree_fov: ConfusionMatrix,
}

impl PrecisionAccumulator {
    /// An empty accumulator for precision `name` ("f32", "f16", "int8", "reference").
    pub fn new(name: &str) -> PrecisionAccumulator {
        PrecisionAccumulator {
            name: name.to_string(),
            fov: ConfusionMatrix::new(),
            full: ConfusionMatrix::new(),
            frames: Vec::new(),
            times: Vec::new(),
            consistency: ConfusionMatrix::new(),
            pairs: 0,
            consistency_region: "overlap".to_string(),
            agree_ref: None,
            agree_all: ConfusionMatrix::new(),
            agree_fov: ConfusionMatrix::new(),
        }
    }

    /// Scores one frame: `pred` and `gt` on the same grid (gt 255 = unknown, with `.invalid`
    /// already folded in or passed in `extra`), `fov` selecting the FoV voxels, `extra` masks
    /// applied to both regions (e.g. `Mask::ExcludeBits(invalid)`).
    pub fn add_frame(
        &mut self,
        frame: &str,
        pred: &[u8],
        gt: &[u8],
        fov: Mask<'_>,
        extra: &[Mask<'_>],
        time_ms: Option<f64>,
    ) -> Result<(), ReportError> {
        let err = |source| ReportError::Metrics {
            frame: frame.to_string(),
            source,
        };
        let mut full = ConfusionMatrix::new();
        full.accumulate(pred, gt, extra).map_err(err)?;
        let mut masks: Vec<Mask<'_>> = Vec::with_capacity(extra.len() + 1);
        masks.push(fov);
        masks.extend_from_slice(extra);
        let mut in_fov = ConfusionMatrix::new();
        in_fov.accumulate(pred, gt, &masks).map_err(err)?;
        self.add_frame_confusion(frame, &in_fov, &full, time_ms);
        Ok(())
    }

    /// Adds a frame scored elsewhere: its FoV and full-grid confusion matrices.
    pub fn add_frame_confusion(
        &mut self,
        frame: &str,
        fov: &ConfusionMatrix,
        full: &ConfusionMatrix,
        time_ms: Option<f64>,
    ) {
        self.fov.merge(fov);
        self.full.merge(full);
        if let Some(t) = time_ms.filter(|t| t.is_finite()) {
            self.times.push(t);
        }
        self.frames.push(FrameReport {
            frame: frame.to_string(),
            fov: Scores::from_confusion(fov, false),
            full: Scores::from_confusion(full, false),
            time_ms: time_ms.filter(|t| t.is_finite()),
        });
    }

    /// Adds one consecutive pair's consistency matrix (`metrics::accumulate_consistency`);
    /// `region` describes where it was measured ("overlap", "overlap in the FoV").
    pub fn add_consistency(&mut self, cm: &ConfusionMatrix, region: &str) {
        self.consistency.merge(cm);
        self.pairs += 1;
        self.consistency_region = region.to_string();
    }

    /// Adds one frame's agreement matrices `conf[this precision][reference]`, full grid and FoV.
    pub fn add_agreement(&mut self, reference: &str, all: &ConfusionMatrix, fov: &ConfusionMatrix) {
        self.agree_ref = Some(reference.to_string());
        self.agree_all.merge(all);
        self.agree_fov.merge(fov);
    }

    /// Number of frames added so far.
    pub fn frames(&self) -> usize {
        self.frames.len()
    }

    /// The finished report, with the per-layer SQNR (empty for the reference precision).
    pub fn finish(self, sqnr: Vec<LayerSqnr>) -> PrecisionReport {
        let consistency = (self.pairs > 0).then(|| ConsistencyReport {
            pairs: self.pairs,
            region: self.consistency_region.clone(),
            scores: Scores::from_confusion(&self.consistency, true),
        });
        let agreement = self
            .agree_ref
            .as_deref()
            .map(|r| AgreementReport::from_confusions(r, &self.agree_all, &self.agree_fov));
        let mut r = PrecisionReport {
            precision: self.name,
            fov: Scores::from_confusion(&self.fov, true),
            full: Scores::from_confusion(&self.full, true),
            frames: self.frames,
            consistency,
            agreement,
            sqnr,
            agreement_by_margin: Vec::new(),
            time_ms_median: None,
            frames_per_second: None,
            seq08_estimate_s: None,
        };
        r.set_time_ms_median(median(&self.times));
        r
    }
}

/// Median of `v` (mean of the two middle values for an even count), `None` when empty.
pub fn median(v: &[f64]) -> Option<f64> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    let mid = s.get(n / 2).copied()?;
    if n % 2 == 1 {
        Some(mid)
    } else {
        Some((s.get(n / 2 - 1).copied()? + mid) / 2.0)
    }
}

/// Serde of an f64 that may be infinite or NaN: finite as a JSON number, else as a string.
mod nonfinite {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else if v.is_nan() {
            s.serialize_str("nan")
        } else if *v > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum NumOrStr {
        Num(f64),
        Str(String),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        match NumOrStr::deserialize(d)? {
            NumOrStr::Num(v) => Ok(v),
            NumOrStr::Str(s) => match s.as_str() {
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                "nan" => Ok(f64::NAN),
                other => Err(serde::de::Error::custom(format!(
                    "expected a number, \"inf\", \"-inf\" or \"nan\", got {other:?}"
                ))),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[f64::NAN, 5.0]), Some(5.0));
    }

    #[test]
    fn time_gives_frames_per_second_and_the_seq08_estimate() {
        let mut r = PrecisionAccumulator::new("int8").finish(Vec::new());
        r.set_time_ms_median(Some(250.0));
        assert_eq!(r.frames_per_second, Some(4.0));
        assert_eq!(r.seq08_estimate_s, Some(0.25 * SEQ08_FRAMES as f64));
        // No time, or one that cannot be a rate: no rates either.
        for t in [None, Some(0.0), Some(f64::NAN)] {
            r.set_time_ms_median(t);
            assert_eq!((r.frames_per_second, r.seq08_estimate_s), (None, None));
        }
    }

    #[test]
    fn aggregate_is_score_of_summed_matrices() {
        let mut acc = PrecisionAccumulator::new("int8");
        // Frame a: road predicted right; frame b: road predicted as car.
        let all = [true; 2];
        acc.add_frame(
            "000000",
            &[9, 0],
            &[9, 0],
            Mask::Include(&all),
            &[],
            Some(3.0),
        )
        .unwrap();
        acc.add_frame(
            "000001",
            &[1, 0],
            &[9, 0],
            Mask::Include(&all),
            &[],
            Some(5.0),
        )
        .unwrap();
        let r = acc.finish(vec![]);
        // Summed: road tp 1, fn 1; car fp 1 -> road IoU 1/2, car 0; occupied tp 2 of 2.
        assert_eq!(r.fov.class_iou[8], 1.0 / (2.0 + 1e-15));
        assert_eq!(r.fov.iou, 1.0);
        assert_eq!(r.frames.len(), 2);
        assert_eq!(r.frames[1].fov.class_iou[8], 0.0);
        assert_eq!(r.time_ms_median, Some(4.0));
        assert!(r.consistency.is_none() && r.agreement.is_none());
        assert!(r.fov.confusion.is_some() && r.frames[0].fov.confusion.is_none());
    }

    #[test]
    fn frame_errors_name_the_frame() {
        let mut acc = PrecisionAccumulator::new("f32");
        let e = acc
            .add_frame(
                "000007",
                &[0, 1],
                &[0],
                Mask::Include(&[true, true]),
                &[],
                None,
            )
            .unwrap_err();
        assert!(e.to_string().starts_with("frame 000007:"), "{e}");
        assert_eq!(acc.frames(), 0);
    }

    #[test]
    fn sqnr_nonfinite_roundtrip() {
        let l = vec![
            LayerSqnr {
                layer: "e1".into(),
                db: 31.5,
            },
            LayerSqnr {
                layer: "c0".into(),
                db: f64::INFINITY,
            },
        ];
        let s = serde_json::to_string(&l).unwrap();
        assert!(s.contains("\"inf\""), "{s}");
        let back: Vec<LayerSqnr> = serde_json::from_str(&s).unwrap();
        assert_eq!(back, l);
        assert!(serde_json::from_str::<LayerSqnr>(r#"{"layer":"x","db":"big"}"#).is_err());
    }
}
