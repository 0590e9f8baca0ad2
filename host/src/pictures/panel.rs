//! The per-frame comparison panel: prediction | ground truth | differences to a reference
//! prediction (int8 against f32), with titles and a colour legend, as the paper's Fig. 3.
//!
//! The difference view draws every column where the two predictions differ in any voxel in
//! [`DIFF_RGB`] (black: no class colour is black and empty columns are white), and every other
//! column as the reference's bird's-eye view faded towards white, for context. The FoV shading
//! applies to all three views.

use super::bev::{render_columns, ColumnMask, Volume, EMPTY_RGB, FOV_SHADE, UNKNOWN_RGB};
use super::canvas::{mix_rgb, scale_rgb, Canvas, Rgb, BLACK, GLYPH, WHITE};
use super::PictureError;
use slcf_core::classes::{color_rgb, NAMES};

/// Colour of a column where the prediction and the reference differ.
pub const DIFF_RGB: Rgb = BLACK;
/// How far agreeing columns of the difference view are faded towards white (of 256).
const FADE: u16 = 190;
/// Space around and between the views, in pixels.
const GAP: usize = 8;
/// Height of the title strip above each view: two lines of text.
const TITLE_H: usize = 2 * (GLYPH + 2) + 4;
/// Legend swatch side and row height.
const SWATCH: usize = 10;
const LEGEND_ROW: usize = 14;
/// Width of one legend entry: swatch, space, 13 characters ("other-vehicle"), space.
const LEGEND_CELL: usize = SWATCH + 4 + 13 * GLYPH + 12;

/// What one panel shows.
#[derive(Clone, Copy, Debug)]
pub struct PanelInput<'a> {
    /// The prediction to show first (e.g. int8), any scale.
    pub prediction: Volume<'a>,
    /// The ground truth, any scale (255 = unknown, drawn faint).
    pub ground_truth: Volume<'a>,
    /// The reference prediction (f32) for the difference view, same dimensions as
    /// `prediction`; `None` draws only the first two views.
    pub reference: Option<Volume<'a>>,
    /// Per-column FoV mask at any resolution; `None` shades nothing.
    pub fov: Option<ColumnMask<'a>>,
    /// Titles of the three views; the third gets ": N columns differ" appended.
    pub titles: [&'a str; 3],
    /// Side of each view in pixels; must be a multiple of every volume's X and Y (256 fits
    /// every scale: 1 pixel per voxel at 1:1, 2 at 1:2).
    pub side: usize,
}

/// Counts behind the difference view.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PanelStats {
    /// Columns with at least one voxel labelled differently by prediction and reference.
    pub differing_columns: usize,
    /// Voxels labelled differently.
    pub differing_voxels: usize,
}

fn px_for(vol: &Volume<'_>, side: usize, what: &'static str) -> Result<usize, PictureError> {
    let [dx, dy, _] = vol.dims();
    if side == 0 || dx != dy || !side.is_multiple_of(dx) {
        return Err(PictureError::BadInput {
            what,
            why: format!(
                "a square grid whose side {dx}x{dy} divides the view side {side} is required"
            ),
        });
    }
    Ok(side / dx)
}

/// Renders the panel and returns it with the difference counts (zero without a reference).
pub fn panel(input: &PanelInput<'_>) -> Result<(Canvas, PanelStats), PictureError> {
    let side = input.side;
    let fov = input.fov.as_ref();
    let pred_px = px_for(&input.prediction, side, "prediction")?;
    let gt_px = px_for(&input.ground_truth, side, "ground truth")?;
    let mut views = vec![
        (
            render_columns(dims2(&input.prediction), pred_px, fov, |x, y| {
                input.prediction.column(x, y).color()
            })?,
            input.titles[0].to_string(),
        ),
        (
            render_columns(dims2(&input.ground_truth), gt_px, fov, |x, y| {
                input.ground_truth.column(x, y).color()
            })?,
            input.titles[1].to_string(),
        ),
    ];
    let mut stats = PanelStats::default();
    if let Some(reference) = &input.reference {
        if reference.dims() != input.prediction.dims() {
            return Err(PictureError::BadDims {
                what: "reference",
                expected: input.prediction.dims(),
                got: reference.dims(),
            });
        }
        let [dx, dy, _] = reference.dims();
        let mut differs = vec![false; dx * dy];
        for x in 0..dx {
            for y in 0..dy {
                let a = input.prediction.column_labels(x, y);
                let b = reference.column_labels(x, y);
                let n = a.iter().zip(b.iter()).filter(|(p, q)| p != q).count();
                if n > 0 {
                    if let Some(d) = differs.get_mut(x * dy + y) {
                        *d = true;
                    }
                    stats.differing_columns += 1;
                    stats.differing_voxels += n;
                }
            }
        }
        let view = render_columns([dx, dy], pred_px, fov, |x, y| {
            if differs.get(x * dy + y).copied().unwrap_or(false) {
                DIFF_RGB
            } else {
                mix_rgb(reference.column(x, y).color(), WHITE, FADE)
            }
        })?;
        views.push((
            view,
            format!(
                "{}: {} columns differ",
                input.titles[2], stats.differing_columns
            ),
        ));
    }

    let n = views.len();
    let w = n * side + (n + 1) * GAP;
    let per_row = ((w - 2 * GAP) / LEGEND_CELL).max(1);
    let entries = legend_entries(input.reference.is_some(), input.fov.is_some());
    let legend_h = entries.len().div_ceil(per_row) * LEGEND_ROW;
    let h = GAP + TITLE_H + side + GAP + legend_h + GAP;
    let mut c = Canvas::new(w, h, WHITE)?;
    for (i, (view, title)) in views.iter().enumerate() {
        let x0 = (GAP + i * (side + GAP)) as i64;
        for (k, line) in wrap(title, side / GLYPH, 2).iter().enumerate() {
            c.text(x0, (GAP + k * (GLYPH + 2)) as i64, line, 1, BLACK);
        }
        c.blit(view, x0, (GAP + TITLE_H) as i64);
    }
    let ly = GAP + TITLE_H + side + GAP;
    for (k, (colour, name)) in entries.iter().enumerate() {
        let x = (GAP + (k % per_row) * LEGEND_CELL) as i64;
        let y = (ly + (k / per_row) * LEGEND_ROW) as i64;
        c.fill_rect(x, y, SWATCH, SWATCH, *colour);
        c.rect(x, y, SWATCH, SWATCH, [96, 96, 96]);
        c.text(x + (SWATCH + 4) as i64, y + 1, name, 1, BLACK);
    }
    Ok((c, stats))
}

/// Splits `text` into at most `lines` lines of at most `width` characters, at spaces where
/// possible; what does not fit is cut.
fn wrap(text: &str, width: usize, lines: usize) -> Vec<String> {
    let width = width.max(1);
    let mut out: Vec<String> = Vec::new();
    let mut cur = String::new();
    for word in text.split(' ') {
        let need = if cur.is_empty() {
            word.chars().count()
        } else {
            cur.chars().count() + 1 + word.chars().count()
        };
        if need <= width {
            if !cur.is_empty() {
                cur.push(' ');
            }
            cur.push_str(word);
            continue;
        }
        if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
        cur = word.chars().take(width).collect();
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out.truncate(lines);
    out
}

fn dims2(v: &Volume<'_>) -> [usize; 2] {
    let [x, y, _] = v.dims();
    [x, y]
}

/// The legend: the 19 class colours, then unknown, outside-FoV and difference swatches.
fn legend_entries(with_diff: bool, with_fov: bool) -> Vec<(Rgb, String)> {
    let mut e: Vec<(Rgb, String)> = (1..NAMES.len())
        .map(|c| (color_rgb(c as u8), NAMES[c].to_string()))
        .collect();
    e.push((UNKNOWN_RGB, "unknown".into()));
    if with_fov {
        e.push((scale_rgb(EMPTY_RGB, FOV_SHADE), "outside FoV".into()));
    }
    if with_diff {
        e.push((DIFF_RGB, "differs".into()));
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn titles_wrap_at_spaces() {
        assert_eq!(
            wrap("int8 vs f32: 12 columns differ", 16, 2),
            vec!["int8 vs f32: 12", "columns differ"]
        );
        assert_eq!(wrap("abcdefghij", 4, 2), vec!["abcd"]);
        assert_eq!(wrap("a b c d e f", 3, 2), vec!["a b", "c d"]);
    }

    #[test]
    fn diff_counts_and_layout() {
        let a = [0u8, 9, 9, 1];
        let b = [0u8, 9, 0, 1];
        let gt = [255u8; 4];
        let input = PanelInput {
            prediction: Volume::new(&a, [2, 2, 1]).unwrap(),
            ground_truth: Volume::new(&gt, [2, 2, 1]).unwrap(),
            reference: Some(Volume::new(&b, [2, 2, 1]).unwrap()),
            fov: None,
            titles: ["int8", "gt", "int8 vs f32"],
            side: 4,
        };
        let (c, s) = panel(&input).unwrap();
        assert_eq!(
            s,
            PanelStats {
                differing_columns: 1,
                differing_voxels: 1
            }
        );
        assert_eq!(c.width(), 3 * 4 + 4 * GAP);
        // Column (x=1, y=0) differs: x = 1 is the top half, y = 0 the right half of a view.
        let x0 = GAP + 2 * (4 + GAP);
        let y0 = GAP + TITLE_H;
        assert_eq!(c.get(x0 + 3, y0), Some(DIFF_RGB));
        // (x=0, y=1): road in both, faded; (x=0, y=0): empty in both.
        assert_eq!(c.get(x0, y0 + 3), Some(mix_rgb(color_rgb(9), WHITE, FADE)));
        assert_eq!(c.get(x0 + 3, y0 + 3), Some(mix_rgb(EMPTY_RGB, WHITE, FADE)));
        // The first view shows the prediction: (x=1, y=0) road at the top right.
        assert_eq!(c.get(GAP + 3, y0), Some(color_rgb(9)));
        // Bad side and mismatched reference are errors.
        let mut bad = input;
        bad.side = 5;
        assert!(panel(&bad).is_err());
        let c3 = [0u8; 8];
        let mut bad = input;
        bad.reference = Some(Volume::new(&c3, [2, 2, 2]).unwrap());
        assert!(matches!(panel(&bad), Err(PictureError::BadDims { .. })));
    }
}
