//! `report.md`: the report as Markdown tables, scores in percent with two decimals.
//!
//! The main tables follow the paper's Table I: rows = precisions, columns = IoU, mIoU and the
//! 19 class IoUs; one table in the camera FoV (the paper's region) and one on the full grid.
//! Then completion precision / recall, temporal consistency (Table III), agreement with f32,
//! per-layer SQNR, time per frame and the per-frame scores. Every heading names the
//! ground-truth kind.

use super::model::{PrecisionReport, Report, Scores, SEQ08_FRAMES};
use slcf_core::classes::NAMES;
use std::fmt::Write;

/// A fraction as a percentage with two decimals ("43.64").
pub fn pct(v: f64) -> String {
    format!("{:.2}", v * 100.0)
}

/// An optional fraction as a percentage, "-" when absent.
pub fn opt_pct(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), pct)
}

/// A dB value with one decimal ("inf" for an exact layer).
pub fn db(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.1}")
    } else if v.is_nan() {
        "n/a".to_string()
    } else if v > 0.0 {
        "inf".to_string()
    } else {
        "-inf".to_string()
    }
}

fn esc(s: &str) -> String {
    s.replace('|', "\\|")
}

fn row(out: &mut String, cells: &[String]) {
    let _ = writeln!(out, "| {} |", cells.join(" | "));
}

fn header(out: &mut String, cells: &[String], first_left: bool) {
    row(out, cells);
    let align: Vec<String> = (0..cells.len())
        .map(|i| {
            if i == 0 && first_left {
                ":---".into()
            } else {
                "---:".into()
            }
        })
        .collect();
    row(out, &align);
}

/// The Table I layout for one region.
fn table_one(out: &mut String, report: &Report, region: impl Fn(&PrecisionReport) -> &Scores) {
    let mut head = vec!["precision".to_string(), "IoU".into(), "mIoU".into()];
    head.extend(report.class_names.iter().map(|n| esc(n)));
    header(out, &head, true);
    for p in &report.precisions {
        let s = region(p);
        let mut cells = vec![esc(&p.precision), pct(s.iou), pct(s.miou)];
        cells.extend(s.class_iou.iter().map(|&v| pct(v)));
        row(out, &cells);
    }
}

/// `secs` as `1 h 02 min`, `12 min 05 s` or `42 s`.
pub fn duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, sec) => format!("{sec} s"),
        (0, m, sec) => format!("{m} min {sec:02} s"),
        (h, m, _) => format!("{h} h {m:02} min"),
    }
}

/// The whole report as Markdown.
pub fn to_markdown(report: &Report) -> String {
    let gt = report.gt.label();
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# slcf accuracy report: sequence {}\n",
        esc(&report.sequence)
    );
    let _ = writeln!(o, "- **Ground truth: {gt}.** {}.", report.gt.caveat());
    let _ = writeln!(
        o,
        "- Model: `{}`; scored on the 1:{} grid; written by {}.",
        report.model, report.eval_scale, report.tool
    );
    let _ = writeln!(
        o,
        "- Scores in percent, as the official semantic-kitti-api evaluator computes them (confusion \
         matrices summed over frames); mIoU is the mean over all 19 classes, a class absent from \
         prediction and ground truth counting 0.\n"
    );

    let _ = writeln!(o, "## Semantic scene completion in the camera FoV ({gt})\n");
    table_one(&mut o, report, |p| &p.fov);
    let _ = writeln!(
        o,
        "\n## Semantic scene completion on the full grid ({gt})\n"
    );
    table_one(&mut o, report, |p| &p.full);

    let _ = writeln!(o, "\n## Scene completion ({gt})\n");
    let head: Vec<String> = [
        "precision",
        "region",
        "IoU",
        "precision",
        "recall",
        "mIoU",
        "mIoU (present classes)",
        "classes present",
        "voxels",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    header(&mut o, &head, true);
    for p in &report.precisions {
        for (region, s) in [("FoV", &p.fov), ("full grid", &p.full)] {
            row(
                &mut o,
                &[
                    esc(&p.precision),
                    region.into(),
                    pct(s.iou),
                    pct(s.precision),
                    pct(s.recall),
                    pct(s.miou),
                    pct(s.miou_present),
                    s.present_classes.to_string(),
                    s.voxels.to_string(),
                ],
            );
        }
    }

    if report.precisions.iter().any(|p| p.consistency.is_some()) {
        let _ = writeln!(
            o,
            "\n## Temporal consistency (Table III layout: prediction t vs warped prediction t-1)\n"
        );
        let head: Vec<String> = ["precision", "IoU", "mIoU", "pairs", "region"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        header(&mut o, &head, true);
        for p in &report.precisions {
            if let Some(c) = &p.consistency {
                row(
                    &mut o,
                    &[
                        esc(&p.precision),
                        pct(c.scores.iou),
                        pct(c.scores.miou),
                        c.pairs.to_string(),
                        esc(&c.region),
                    ],
                );
            }
        }
    }

    let agreeing: Vec<&PrecisionReport> = report
        .precisions
        .iter()
        .filter(|p| p.agreement.is_some())
        .collect();
    if !agreeing.is_empty() {
        let _ = writeln!(
            o,
            "\n## Label agreement with the reference precision (percent of voxels)\n"
        );
        let head: Vec<String> = [
            "precision",
            "reference",
            "all voxels",
            "FoV voxels",
            "occupied in reference, FoV",
            "occupied in reference, full grid",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        header(&mut o, &head, true);
        for p in &agreeing {
            if let Some(a) = &p.agreement {
                row(
                    &mut o,
                    &[
                        esc(&p.precision),
                        esc(&a.reference),
                        opt_pct(a.all),
                        opt_pct(a.fov),
                        opt_pct(a.occupied_fov),
                        opt_pct(a.occupied),
                    ],
                );
            }
        }
        let _ = writeln!(
            o,
            "\nPer reference class, in the FoV (\"-\": the reference has no voxel of the class):\n"
        );
        let mut head = vec!["precision".to_string()];
        head.extend(NAMES.iter().map(|n| esc(n)));
        header(&mut o, &head, true);
        for p in &agreeing {
            if let Some(a) = &p.agreement {
                let mut cells = vec![esc(&p.precision)];
                cells.extend(a.class_fov.iter().map(|v| opt_pct(*v)));
                row(&mut o, &cells);
            }
        }
    }

    let by_margin: Vec<&PrecisionReport> = report
        .precisions
        .iter()
        .filter(|p| !p.agreement_by_margin.is_empty())
        .collect();
    if let Some(first) = by_margin.first() {
        let _ = writeln!(
            o,
            "\nBy the f32 top-2 logit margin of the voxels f32 calls occupied in the FoV (share \
             of those voxels, then the percent of them each precision keeps): near-ties flip under \
             any perturbation, confident voxels measure the quantization itself.\n"
        );
        let mut head = vec!["f32 margin (logits)".to_string(), "share".to_string()];
        head.extend(by_margin.iter().map(|p| esc(&p.precision)));
        header(&mut o, &head, true);
        for (i, bin) in first.agreement_by_margin.iter().enumerate() {
            let mut cells = vec![bin.range(), format!("{:.2}", bin.share_pct)];
            cells.extend(by_margin.iter().map(|p| {
                p.agreement_by_margin
                    .get(i)
                    .and_then(|b| b.agreement_pct)
                    .map_or_else(|| "-".to_string(), |v| format!("{v:.2}"))
            }));
            row(&mut o, &cells);
        }
    }

    let with_sqnr: Vec<&PrecisionReport> = report
        .precisions
        .iter()
        .filter(|p| !p.sqnr.is_empty())
        .collect();
    if !with_sqnr.is_empty() {
        let _ = writeln!(o, "\n## Per-layer SQNR against f32 (dB)\n");
        let mut head = vec!["layer".to_string()];
        head.extend(with_sqnr.iter().map(|p| esc(&p.precision)));
        header(&mut o, &head, true);
        let mut layers: Vec<&str> = Vec::new();
        for p in &with_sqnr {
            for l in &p.sqnr {
                if !layers.contains(&l.layer.as_str()) {
                    layers.push(&l.layer);
                }
            }
        }
        for name in layers {
            let mut cells = vec![esc(name)];
            for p in &with_sqnr {
                cells.push(
                    p.sqnr
                        .iter()
                        .find(|l| l.layer == name)
                        .map_or_else(|| "-".into(), |l| db(l.db)),
                );
            }
            row(&mut o, &cells);
        }
    }

    if report.precisions.iter().any(|p| p.time_ms_median.is_some()) {
        let _ = writeln!(o, "\n## Time per frame\n");
        header(
            &mut o,
            &[
                "precision".to_string(),
                "median ms / frame".into(),
                "frames / s".into(),
                format!("{SEQ08_FRAMES} frames (SemanticKITTI 08)"),
                "frames".into(),
            ],
            true,
        );
        for p in &report.precisions {
            let t = p
                .time_ms_median
                .map_or_else(|| "-".into(), |t| format!("{t:.1}"));
            let fps = p
                .frames_per_second
                .map_or_else(|| "-".into(), |f| format!("{f:.2}"));
            let est = p.seq08_estimate_s.map_or_else(|| "-".into(), duration);
            let n = p.frames.len().to_string();
            row(&mut o, &[esc(&p.precision), t, fps, est, n]);
        }
        let _ = writeln!(
            o,
            "\nThe estimate is the inference time alone at the median rate (no scoring, pictures \
             or I/O)."
        );
    }

    let _ = writeln!(o, "\n## Per frame, in the camera FoV ({gt})\n");
    header(
        &mut o,
        &[
            "frame".to_string(),
            "precision".into(),
            "IoU".into(),
            "mIoU".into(),
            "precision (completion)".into(),
            "recall".into(),
            "ms".into(),
        ],
        true,
    );
    for p in &report.precisions {
        for f in &p.frames {
            let t = f.time_ms.map_or_else(|| "-".into(), |t| format!("{t:.1}"));
            row(
                &mut o,
                &[
                    esc(&f.frame),
                    esc(&p.precision),
                    pct(f.fov.iou),
                    pct(f.fov.miou),
                    pct(f.fov.precision),
                    pct(f.fov.recall),
                    t,
                ],
            );
        }
    }

    if !report.notes.is_empty() {
        let _ = writeln!(o, "\n## Notes\n");
        for n in &report.notes {
            let _ = writeln!(o, "- {n}");
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::duration;

    #[test]
    fn durations_read_as_hours_minutes_or_seconds() {
        assert_eq!(duration(42.4), "42 s");
        assert_eq!(duration(725.0), "12 min 05 s");
        assert_eq!(duration(3600.0 + 125.0), "1 h 02 min");
        assert_eq!(duration(-3.0), "0 s");
    }
}
