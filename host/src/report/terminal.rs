//! The terminal summary: aligned plain-text tables (first column left, numbers right).
//!
//! One summary table (rows = precisions: completion and semantic scores in the FoV and on the
//! full grid, agreement with f32, consistency, time) and the per-class IoUs in the FoV
//! transposed (rows = classes, columns = precisions) so it fits a terminal; between them, one
//! line per compared precision with its occupied-voxel agreement by the f32 top-2 margin.

use super::markdown::{duration, opt_pct, pct};
use super::model::{Report, SEQ08_FRAMES};
use std::fmt::Write;

/// Lays out `rows` (the first is the header) in columns separated by two spaces, with a rule
/// under the header; the first column is left-aligned, the others right-aligned.
pub fn align(rows: &[Vec<String>]) -> String {
    let ncol = rows.iter().map(Vec::len).max().unwrap_or(0);
    let widths: Vec<usize> = (0..ncol)
        .map(|c| {
            rows.iter()
                .filter_map(|r| r.get(c))
                .map(|s| s.chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    for (i, r) in rows.iter().enumerate() {
        let mut line = String::new();
        for (c, w) in widths.iter().enumerate() {
            let cell = r.get(c).map_or("", String::as_str);
            if c > 0 {
                line.push_str("  ");
            }
            if c == 0 {
                let _ = write!(line, "{cell:<w$}");
            } else {
                let _ = write!(line, "{cell:>w$}");
            }
        }
        out.push_str(line.trim_end());
        out.push('\n');
        if i == 0 {
            let total = widths.iter().sum::<usize>() + 2 * widths.len().saturating_sub(1);
            out.push_str(&"-".repeat(total));
            out.push('\n');
        }
    }
    out
}

/// The terminal tables of `report`, headed by the sequence and the ground-truth kind.
pub fn to_table(report: &Report) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "slcf eval: sequence {}, model {}",
        report.sequence, report.model
    );
    let _ = writeln!(o, "{}", report.gt.caveat());
    let _ = writeln!(
        o,
        "scores in % ({}); mIoU over all 19 classes as the official evaluator\n",
        report.gt.label()
    );
    let s = |v: &str| v.to_string();
    let mut rows = vec![vec![
        s("precision"),
        s("IoU fov"),
        s("P fov"),
        s("R fov"),
        s("mIoU fov"),
        s("IoU full"),
        s("mIoU full"),
        s("agree fov"),
        s("agree occ"),
        s("cons IoU"),
        s("cons mIoU"),
        s("ms/frame"),
        s("frames/s"),
    ]];
    for p in &report.precisions {
        let a = p.agreement.as_ref();
        let c = p.consistency.as_ref();
        rows.push(vec![
            p.precision.clone(),
            pct(p.fov.iou),
            pct(p.fov.precision),
            pct(p.fov.recall),
            pct(p.fov.miou),
            pct(p.full.iou),
            pct(p.full.miou),
            opt_pct(a.and_then(|a| a.fov)),
            opt_pct(a.and_then(|a| a.occupied_fov)),
            opt_pct(c.map(|c| c.scores.iou)),
            opt_pct(c.map(|c| c.scores.miou)),
            p.time_ms_median
                .map_or_else(|| "-".into(), |t| format!("{t:.1}")),
            p.frames_per_second
                .map_or_else(|| "-".into(), |f| format!("{f:.2}")),
        ]);
    }
    o.push_str(&align(&rows));
    let estimates: Vec<String> = report
        .precisions
        .iter()
        .filter_map(|p| Some(format!("{} {}", p.precision, duration(p.seq08_estimate_s?))))
        .collect();
    if !estimates.is_empty() {
        let _ = writeln!(
            o,
            "a {SEQ08_FRAMES}-frame sequence (SemanticKITTI 08) at these rates, inference only: {}",
            estimates.join(", ")
        );
    }
    for p in report.precisions.iter() {
        if p.agreement_by_margin.is_empty() {
            continue;
        }
        let bins: Vec<String> = p
            .agreement_by_margin
            .iter()
            .map(|b| {
                let agree = b
                    .agreement_pct
                    .map_or_else(|| "-".to_string(), |v| format!("{v:.1}"));
                format!("{}: {agree} ({:.1} % of voxels)", b.range(), b.share_pct)
            })
            .collect();
        let _ = writeln!(
            o,
            "{} agree occ by f32 top-2 margin (logits): {}",
            p.precision,
            bins.join(", ")
        );
    }
    let _ = writeln!(o, "\nclass IoU in the FoV (%, {}):", report.gt.label());
    let mut head = vec![s("class")];
    head.extend(report.precisions.iter().map(|p| p.precision.clone()));
    let mut rows = vec![head];
    for (k, name) in report.class_names.iter().enumerate() {
        let mut r = vec![name.clone()];
        r.extend(report.precisions.iter().map(|p| {
            p.fov
                .class_iou
                .get(k)
                .map_or_else(|| "-".into(), |&v| pct(v))
        }));
        rows.push(r);
    }
    o.push_str(&align(&rows));
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_align() {
        let t = align(&[
            vec!["a".into(), "bb".into()],
            vec!["long".into(), "1".into()],
        ]);
        assert_eq!(t, "a     bb\n--------\nlong   1\n");
    }
}
