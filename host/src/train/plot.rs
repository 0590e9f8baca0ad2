//! The training curve as a PNG, drawn by the report's chart code
//! ([`crate::pictures::training_curves`]: numbered axes, one panel per series, shared step
//! axis). Panels: training loss (running mean over the last 10 steps, the raw per-step loss is
//! in `log.jsonl`), then validation IoU and mIoU in the camera FoV, in percent.

use std::path::Path;

use super::error::TrainError;
use crate::pictures::{training_curves, Series, BLACK};

/// Steps averaged by the loss panel's running mean.
const MEAN_OF: usize = 10;

/// Running mean of the last `n` values of `loss` (step, value), as chart points.
fn running_mean(loss: &[(u64, f64)], n: usize) -> Vec<(f64, f64)> {
    (0..loss.len())
        .map(|i| {
            let lo = (i + 1).saturating_sub(n.max(1));
            let w = &loss[lo..=i];
            let m = w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64;
            (loss[i].0 as f64, m)
        })
        .collect()
}

/// Draws the curve of `loss` (step, value) and `val` (step, FoV IoU, FoV mIoU as fractions)
/// into `path`.
pub fn draw(path: &Path, loss: &[(u64, f64)], val: &[(u64, f64, f64)]) -> Result<(), TrainError> {
    let err = |why: String| TrainError::Png {
        path: path.to_path_buf(),
        why,
    };
    let mean = running_mean(loss, MEAN_OF);
    let iou: Vec<(f64, f64)> = val.iter().map(|v| (v.0 as f64, 100.0 * v.1)).collect();
    let miou: Vec<(f64, f64)> = val.iter().map(|v| (v.0 as f64, 100.0 * v.2)).collect();
    let loss_name = format!("training loss (mean of {MEAN_OF} steps)");
    let canvas = training_curves(
        "training (x: step)",
        &[
            Series {
                name: &loss_name,
                points: &mean,
                color: BLACK,
            },
            Series {
                name: "validation IoU % (FoV)",
                points: &iou,
                color: [30, 60, 220],
            },
            Series {
                name: "validation mIoU % (FoV)",
                points: &miou,
                color: [220, 30, 30],
            },
        ],
    )
    .map_err(|e| err(e.to_string()))?;
    canvas.save_png(path).map_err(|e| err(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_mean_averages_the_last_steps() {
        let loss: Vec<(u64, f64)> = (1..=4).map(|s| (s, s as f64)).collect();
        let m = running_mean(&loss, 2);
        assert_eq!(m, vec![(1.0, 1.0), (2.0, 1.5), (3.0, 2.5), (4.0, 3.5)]);
    }

    #[test]
    fn draws_a_png_with_every_panel() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("curve.png");
        let loss: Vec<(u64, f64)> = (1..=50).map(|s| (s, 10.0 / s as f64)).collect();
        draw(&p, &loss, &[(25, 0.2, 0.01), (50, 0.3, 0.02)]).unwrap();
        let img = image_size(&p);
        assert!(img.0 > 500 && img.1 > 400, "{img:?}");
        // A path that cannot be written is a typed error, not a panic.
        let bad = dir.path().join("no/such/dir/curve.png");
        assert!(matches!(
            draw(&bad, &loss, &[]),
            Err(TrainError::Png { .. })
        ));
    }

    fn image_size(p: &Path) -> (u32, u32) {
        let d = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
        let r = d.read_info().unwrap();
        (r.info().width, r.info().height)
    }
}
