//! The pictures of an evaluation, written under `DIR/pictures/` (see [`crate::pictures`]):
//!
//! - `NNNNNN_f32.png`: bird's-eye view of the f32 prediction | ground truth;
//! - `NNNNNN_int8.png`, `NNNNNN_f16.png`: prediction | ground truth | differences to f32;
//! - `NNNNNN_input.png`: the network's input image with the sparse LiDAR depth overlaid;
//! - `sqnr_int8.png`, `sqnr_f16.png`: per-layer SQNR bar charts against f32;
//! - `margin_int8.png`, `margin_f16.png`: agreement with f32 on the voxels f32 calls occupied
//!   in the FoV, by their f32 top-2 logit margin ([`super::margin`]).
//!
//! All views are of the 1:1 grid, 2 pixels per voxel, the area outside the camera FoV shaded,
//! unknown ground-truth voxels faint.

use std::path::{Path, PathBuf};

use slcf_core::classes::IGNORE;
use slcf_core::grid::FULL;

use super::margin::MarginBin;
use super::EvalError;
use crate::frames::FrameData;
use crate::pictures::{self, ColumnMask, OverlayOptions, PanelInput, Volume};
use crate::report::LayerSqnr;

/// Side of each bird's-eye view in pixels (2 per 1:1 voxel).
pub const VIEW_SIDE: usize = 2 * FULL[0];

/// Writes the panel of one precision's prediction on one frame.
///
/// `gt`: the frame's ground truth (1:1; `None`: not scored, drawn all unknown); `reference`:
/// the f32 prediction for the difference view (`None` for f32 itself); `fov`: per-column FoV
/// mask of the 1:1 grid.
pub fn frame_panel(
    path: &Path,
    precision: &str,
    prediction: &[u8],
    gt: Option<&[u8]>,
    gt_label: &str,
    reference: Option<&[u8]>,
    fov: &[bool],
) -> Result<PathBuf, EvalError> {
    let unknown;
    let gt = match gt {
        Some(g) => g,
        None => {
            unknown = vec![IGNORE; prediction.len()];
            &unknown
        }
    };
    let reference = reference.map(|r| Volume::at_scale(r, 1)).transpose()?;
    let t_pred = format!("{precision} prediction");
    let t_gt = format!("ground truth ({gt_label})");
    let t_diff = format!("{precision} vs f32");
    let input = PanelInput {
        prediction: Volume::at_scale(prediction, 1)?,
        ground_truth: Volume::at_scale(gt, 1)?,
        reference,
        fov: Some(ColumnMask::new(fov, [FULL[0], FULL[1]])?),
        titles: [&t_pred, &t_gt, &t_diff],
        side: VIEW_SIDE,
    };
    let (canvas, _) = pictures::panel(&input)?;
    canvas.save_png(path)?;
    Ok(path.to_path_buf())
}

/// Writes the input image of a frame with its sparse depth overlaid (image-space resolution).
pub fn input_overlay(
    path: &Path,
    frame: &FrameData,
    w: usize,
    h: usize,
) -> Result<PathBuf, EvalError> {
    let c = pictures::depth_overlay(
        &frame.image,
        w,
        h,
        &frame.sparse_depth,
        &OverlayOptions::default(),
    )?;
    c.save_png(path)?;
    Ok(path.to_path_buf())
}

/// Writes the per-layer SQNR bar chart of one precision.
pub fn sqnr_chart(path: &Path, title: &str, layers: &[LayerSqnr]) -> Result<PathBuf, EvalError> {
    let rows: Vec<(&str, f64)> = layers.iter().map(|l| (l.layer.as_str(), l.db)).collect();
    let c = pictures::sqnr_chart(title, &rows)?;
    c.save_png(path)?;
    Ok(path.to_path_buf())
}

/// Writes the agreement-by-margin bar chart of one precision (one bar per margin bin, labelled
/// with the bin and its share of the voxels).
pub fn margin_chart(path: &Path, title: &str, bins: &[MarginBin]) -> Result<PathBuf, EvalError> {
    let rows: Vec<(String, f64)> = bins
        .iter()
        .map(|b| {
            let name = format!("{} ({:.1} %)", b.range(), b.share_pct);
            (name, b.agreement_pct.unwrap_or(f64::NAN))
        })
        .collect();
    let c = pictures::agreement_chart(title, &rows)?;
    c.save_png(path)?;
    Ok(path.to_path_buf())
}
