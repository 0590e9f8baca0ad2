//! Charts: the per-layer SQNR and the agreement-by-margin bar charts, and the training curves.
//!
//! Axes get "nice" ticks (1, 2 or 5 times a power of ten); values are placed by f64 arithmetic
//! and rounding only (no transcendental functions), so the pixels are the same everywhere.

use super::canvas::{Canvas, Rgb, BLACK, GLYPH, WHITE};
use super::PictureError;

const GAP: usize = 8;
const TITLE_H: usize = 2 * GLYPH + GAP;
const GRID_RGB: Rgb = [225, 225, 225];
/// Colour of the SQNR bars (no text or axis uses it).
pub const SQNR_BAR_RGB: Rgb = [70, 130, 180];

/// One curve of [`training_curves`]: drawn in its own panel, all panels sharing the x axis.
#[derive(Clone, Copy, Debug)]
pub struct Series<'a> {
    /// Name shown above the panel (e.g. "loss", "val mIoU %").
    pub name: &'a str,
    /// (x, y) points in drawing order, e.g. (step, value); non-finite points are skipped.
    pub points: &'a [(f64, f64)],
    /// Line colour.
    pub color: Rgb,
}

/// A tick step near `range / target` of the form {1, 2, 5} x 10^k (`range` > 0).
fn nice_step(range: f64, target: usize) -> f64 {
    let raw = range / target.max(1) as f64;
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let mut mag = 1.0f64;
    for _ in 0..400 {
        if mag <= raw {
            break;
        }
        mag /= 10.0;
    }
    for _ in 0..400 {
        if mag * 10.0 > raw {
            break;
        }
        mag *= 10.0;
    }
    let r = raw / mag;
    let m = if r <= 1.0 {
        1.0
    } else if r <= 2.0 {
        2.0
    } else if r <= 5.0 {
        5.0
    } else {
        10.0
    };
    m * mag
}

/// Decimals needed to print multiples of `step` exactly enough (0..=6).
fn decimals(step: f64) -> usize {
    let mut s = step.abs();
    let mut d = 0;
    while d < 6 && (s - s.round()).abs() > 1e-6 * s.max(1.0) {
        s *= 10.0;
        d += 1;
    }
    d
}

/// A linear axis: [lo, hi] on nice ticks.
#[derive(Clone, Copy, Debug)]
struct Axis {
    lo: f64,
    hi: f64,
    step: f64,
}

impl Axis {
    /// The nice axis covering `min..=max` with about `target` ticks.
    fn covering(min: f64, max: f64, target: usize) -> Axis {
        let (mut min, mut max) = if min.is_finite() && max.is_finite() && min <= max {
            (min, max)
        } else {
            (0.0, 1.0)
        };
        if max == min {
            let pad = if min == 0.0 { 1.0 } else { min.abs() * 0.1 };
            min -= pad;
            max += pad;
        }
        let step = nice_step(max - min, target);
        let lo = (min / step).floor() * step;
        let mut hi = (max / step).ceil() * step;
        if hi <= lo {
            hi = lo + step;
        }
        Axis { lo, hi, step }
    }

    /// Tick values lo, lo + step, ..., hi.
    fn ticks(&self) -> Vec<f64> {
        let n = ((self.hi - self.lo) / self.step).round().clamp(0.0, 100.0) as usize;
        (0..=n).map(|k| self.lo + k as f64 * self.step).collect()
    }

    /// Pixel offset of `v` along a `len`-pixel axis (0 at lo, len - 1 at hi), clamped.
    fn pos(&self, v: f64, len: usize) -> i64 {
        let t = ((v - self.lo) / (self.hi - self.lo)).clamp(-0.01, 1.01);
        (t * (len.saturating_sub(1)) as f64).round() as i64
    }

    /// Label of a tick.
    fn label(&self, v: f64) -> String {
        let d = decimals(self.step);
        // Avoid "-0".
        let v = if v.abs() < self.step * 1e-9 { 0.0 } else { v };
        format!("{v:.d$}")
    }
}

/// Horizontal bar chart of per-layer SQNR in dB: one labelled bar per layer (names on the left,
/// dB on the bottom axis, each value printed at its bar's end). `+inf` (an exact layer) draws
/// a full bar labelled "inf", NaN draws no bar and "n/a". Errors when `layers` is empty.
pub fn sqnr_chart<S: AsRef<str>>(title: &str, layers: &[(S, f64)]) -> Result<Canvas, PictureError> {
    if layers.is_empty() {
        return Err(PictureError::BadInput {
            what: "SQNR chart",
            why: "no layers".into(),
        });
    }
    bar_chart(title, "SQNR (dB)", layers, None)
}

/// Horizontal bar chart of label agreement in percent on a fixed 0-100 axis, one labelled bar
/// per row (e.g. per f32 margin bin); NaN draws no bar and "n/a" (an empty bin). Errors when
/// `rows` is empty.
pub fn agreement_chart<S: AsRef<str>>(
    title: &str,
    rows: &[(S, f64)],
) -> Result<Canvas, PictureError> {
    if rows.is_empty() {
        return Err(PictureError::BadInput {
            what: "agreement chart",
            why: "no rows".into(),
        });
    }
    bar_chart(
        title,
        "label agreement with f32 (%)",
        rows,
        Some((0.0, 100.0)),
    )
}

/// Draws `label` in black at size 1, centred horizontally on `x`, its top at `y` (an x-axis
/// tick label).
fn centred_label(c: &mut Canvas, x: i64, y: i64, label: &str) {
    c.text(
        x - (Canvas::text_width(label, 1) / 2) as i64,
        y,
        label,
        1,
        BLACK,
    );
}

/// The bar chart of [`sqnr_chart`] and [`agreement_chart`]: `axis_title` under the bottom axis,
/// which covers `fixed` or else the finite values (and 0).
fn bar_chart<S: AsRef<str>>(
    title: &str,
    axis_title: &str,
    rows: &[(S, f64)],
    fixed: Option<(f64, f64)>,
) -> Result<Canvas, PictureError> {
    let finite: Vec<f64> = rows.iter().map(|l| l.1).filter(|v| v.is_finite()).collect();
    let (mn, mx) = finite
        .iter()
        .fold((0.0f64, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let axis = match fixed {
        Some((lo, hi)) => Axis::covering(lo, hi, 5),
        None if finite.is_empty() => Axis::covering(0.0, 10.0, 6),
        None => Axis::covering(mn.min(0.0), mx.max(1.0), 6),
    };
    let name_w = rows
        .iter()
        .map(|l| l.0.as_ref().chars().count())
        .max()
        .unwrap_or(0)
        .max(5)
        * GLYPH;
    let row_h = GLYPH + 8;
    let plot_w = 480usize;
    let left = GAP + name_w + GAP;
    let right = 10 * GLYPH + GAP;
    let top = GAP + TITLE_H;
    let plot_h = rows.len() * row_h;
    let bottom = 6 + GLYPH + 6 + GLYPH + GAP;
    let (w, h) = (left + plot_w + right, top + plot_h + bottom);
    let mut c = Canvas::new(w, h, WHITE)?;
    c.text(GAP as i64, GAP as i64, title, 2, BLACK);

    let x_of = |v: f64| left as i64 + axis.pos(v, plot_w);
    for t in axis.ticks() {
        let x = x_of(t);
        c.line(x, top as i64, x, (top + plot_h) as i64, GRID_RGB);
        c.line(
            x,
            (top + plot_h) as i64,
            x,
            (top + plot_h + 4) as i64,
            BLACK,
        );
        centred_label(&mut c, x, (top + plot_h + 6) as i64, &axis.label(t));
    }
    c.text(
        left as i64 + (plot_w / 2) as i64 - (Canvas::text_width(axis_title, 1) / 2) as i64,
        (top + plot_h + 6 + GLYPH + 6) as i64,
        axis_title,
        1,
        BLACK,
    );
    let x0 = x_of(0.0);
    for (k, (name, v)) in rows.iter().enumerate() {
        let y = (top + k * row_h) as i64;
        let name = name.as_ref();
        c.text(
            left as i64 - GAP as i64 - Canvas::text_width(name, 1) as i64,
            y + 4,
            name,
            1,
            BLACK,
        );
        let (end, label) = if v.is_nan() {
            (None, "n/a".to_string())
        } else if *v == f64::INFINITY {
            (Some(x_of(axis.hi)), "inf".to_string())
        } else if *v == f64::NEG_INFINITY {
            (Some(x_of(axis.lo)), "-inf".to_string())
        } else {
            (Some(x_of(*v)), format!("{v:.1}"))
        };
        let mut label_x = x0.max(left as i64) + 4;
        if let Some(e) = end {
            let (a, b) = (x0.min(e), x0.max(e));
            c.fill_rect(a, y + 3, (b - a + 1) as usize, row_h - 6, SQNR_BAR_RGB);
            label_x = b + 4;
        }
        c.text(label_x, y + 4, &label, 1, BLACK);
    }
    c.line(x0, top as i64, x0, (top + plot_h) as i64, BLACK);
    c.line(
        left as i64,
        (top + plot_h) as i64,
        (left + plot_w) as i64,
        (top + plot_h) as i64,
        BLACK,
    );
    Ok(c)
}

/// Training curves: one panel per series (e.g. loss, mIoU), stacked, sharing the x axis
/// ("step"), each with its own y axis and ticks. Errors when `series` is empty.
pub fn training_curves(title: &str, series: &[Series<'_>]) -> Result<Canvas, PictureError> {
    if series.is_empty() {
        return Err(PictureError::BadInput {
            what: "training curves",
            why: "no series".into(),
        });
    }
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let xs: Vec<f64> = series
        .iter()
        .flat_map(|s| s.points.iter().filter(finite).map(|p| p.0))
        .collect();
    let (xmin, xmax) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let xaxis = if xs.is_empty() {
        Axis::covering(0.0, 1.0, 8)
    } else {
        Axis::covering(xmin, xmax, 8)
    };
    let plot_w = 560usize;
    let plot_h = 160usize;
    let left = GAP + 10 * GLYPH + GAP;
    let panel_h = GLYPH + 6 + plot_h + 6 + GLYPH + GAP;
    let top = GAP + TITLE_H;
    let (w, h) = (
        left + plot_w + 2 * GAP,
        top + series.len() * panel_h + GLYPH + GAP,
    );
    let mut c = Canvas::new(w, h, WHITE)?;
    c.text(GAP as i64, GAP as i64, title, 2, BLACK);
    for (k, s) in series.iter().enumerate() {
        let py = top + k * panel_h;
        let y0 = py + GLYPH + 6;
        c.text(left as i64, py as i64, s.name, 1, s.color);
        let pts: Vec<(f64, f64)> = s.points.iter().filter(finite).copied().collect();
        let (ymin, ymax) = pts
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.1), b.max(p.1))
            });
        let yaxis = if pts.is_empty() {
            Axis::covering(0.0, 1.0, 4)
        } else {
            Axis::covering(ymin, ymax, 4)
        };
        let to_px = |p: (f64, f64)| {
            (
                left as i64 + xaxis.pos(p.0, plot_w),
                (y0 + plot_h - 1) as i64 - yaxis.pos(p.1, plot_h),
            )
        };
        for t in yaxis.ticks() {
            let y = (y0 + plot_h - 1) as i64 - yaxis.pos(t, plot_h);
            c.line(left as i64, y, (left + plot_w - 1) as i64, y, GRID_RGB);
            c.line(left as i64 - 4, y, left as i64, y, BLACK);
            let lab = yaxis.label(t);
            c.text(
                left as i64 - 6 - Canvas::text_width(&lab, 1) as i64,
                y - (GLYPH / 2) as i64,
                &lab,
                1,
                BLACK,
            );
        }
        for t in xaxis.ticks() {
            let x = left as i64 + xaxis.pos(t, plot_w);
            c.line(x, (y0 + plot_h) as i64, x, (y0 + plot_h + 3) as i64, BLACK);
            centred_label(&mut c, x, (y0 + plot_h + 6) as i64, &xaxis.label(t));
        }
        c.rect(left as i64, y0 as i64, plot_w, plot_h, BLACK);
        if pts.is_empty() {
            c.text(left as i64 + 8, y0 as i64 + 8, "(no data)", 1, BLACK);
        }
        for pair in pts.windows(2) {
            let (a, b) = (to_px(pair[0]), to_px(pair[1]));
            c.line(a.0, a.1, b.0, b.1, s.color);
        }
        if let [p] = pts.as_slice() {
            let (x, y) = to_px(*p);
            c.fill_rect(x - 1, y - 1, 3, 3, s.color);
        }
    }
    let xl = "step";
    c.text(
        left as i64 + (plot_w / 2) as i64 - (Canvas::text_width(xl, 1) / 2) as i64,
        (h - GLYPH - GAP / 2) as i64,
        xl,
        1,
        BLACK,
    );
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks() {
        assert_eq!(nice_step(10.0, 5), 2.0);
        assert_eq!(nice_step(47.0, 6), 10.0);
        assert_eq!(nice_step(0.3, 3), 0.1);
        let a = Axis::covering(-3.2, 41.0, 6);
        assert_eq!((a.lo, a.hi, a.step), (-10.0, 50.0, 10.0));
        assert_eq!(a.ticks().len(), 7);
        assert_eq!(a.label(20.0), "20");
        let b = Axis::covering(0.12, 0.48, 4);
        assert_eq!(b.label(b.lo), "0.1");
        let flat = Axis::covering(5.0, 5.0, 4);
        assert!(flat.lo < 5.0 && flat.hi > 5.0);
        assert_eq!(decimals(0.25), 2);
    }

    #[test]
    fn bar_lengths_follow_values() {
        let c = sqnr_chart(
            "t",
            &[
                ("a", 10.0),
                ("bb", 40.0),
                ("c", f64::NAN),
                ("d", f64::INFINITY),
            ],
        )
        .unwrap();
        let bar_len = |row: usize| {
            let y = GAP + TITLE_H + row * (GLYPH + 8) + (GLYPH + 8) / 2;
            (0..c.width())
                .filter(|&x| c.get(x, y) == Some(SQNR_BAR_RGB))
                .count()
        };
        let (a, b, n, inf) = (bar_len(0), bar_len(1), bar_len(2), bar_len(3));
        assert!(a > 0 && b > 3 * a && b < 5 * a, "{a} {b}");
        assert_eq!(n, 0);
        assert!(inf >= b);
        assert!(sqnr_chart::<&str>("t", &[]).is_err());
    }

    #[test]
    fn curves_draw_lines() {
        let loss = [(0.0, 2.0), (50.0, 1.0), (100.0, 0.5)];
        let miou = [(100.0, 12.5)];
        let red = [200, 0, 0];
        let c = training_curves(
            "train",
            &[
                Series {
                    name: "loss",
                    points: &loss,
                    color: red,
                },
                Series {
                    name: "mIoU",
                    points: &miou,
                    color: [0, 0, 200],
                },
            ],
        )
        .unwrap();
        let reds = c.data().chunks(3).filter(|p| *p == red).count();
        assert!(reds > 100, "{reds}");
        assert!(training_curves("t", &[]).is_err());
    }
}
