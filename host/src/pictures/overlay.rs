//! The input image with the sparse LiDAR depth drawn over it, colour-mapped by depth
//! (near = red, far = blue, a jet-like ramp), with a colour bar in metres below.
//!
//! Points are drawn far first, near last, so near points stay on top; ties keep pixel order.
//! Depth is u16 in 1/256 m (`DEPTH_UNITS_PER_M`, docs/contracts.md), 0 = no depth.

use super::canvas::{Canvas, Rgb, BLACK, GLYPH, WHITE};
use super::PictureError;
use slcf_core::sparse_depth::DEPTH_UNITS_PER_M;

/// How the overlay is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OverlayOptions {
    /// Depth mapped to the far end of the colour ramp, in metres (deeper points clamp to it).
    pub max_depth_m: f32,
    /// Each point is a square of side `2 * radius + 1` pixels.
    pub radius: usize,
    /// Add the colour bar with its metre labels below the image.
    pub colorbar: bool,
}

impl Default for OverlayOptions {
    fn default() -> Self {
        OverlayOptions {
            max_depth_m: 50.0,
            radius: 1,
            colorbar: true,
        }
    }
}

/// Height added below the image by the colour bar, in pixels.
const BAR_H: usize = 4 + 10 + 4 + GLYPH + 4;

/// Ramp value of `t` in 0..=1: 0 = dark blue, 0.5 = green, 1 = dark red (the classic "jet":
/// each channel `clamp(1.5 - |4t - k|)` with k = 3, 2, 1 for red, green, blue).
fn jet(t: f32) -> Rgb {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        1.0
    };
    let ch = |k: f32| ((1.5 - (4.0 * t - k).abs()).clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    [ch(3.0), ch(2.0), ch(1.0)]
}

/// Colour of a depth in metres: pure red at 0, through yellow, green and cyan, to pure blue at
/// `max_m` and beyond (the ramp's part 0.875 ..= 0.125, without the dark ends).
pub fn depth_color(depth_m: f32, max_m: f32) -> Rgb {
    let t = if max_m > 0.0 && depth_m.is_finite() {
        (depth_m / max_m).clamp(0.0, 1.0)
    } else {
        1.0
    };
    jet(0.875 - 0.75 * t)
}

/// Draws `depth` (u16 per pixel, 1/256 m, 0 = none) over the RGB image `rgb` (`w * h * 3`
/// bytes, interleaved), returning the picture (`w` x `h`, plus the colour bar when asked).
pub fn depth_overlay(
    rgb: &[u8],
    w: usize,
    h: usize,
    depth: &[u16],
    opts: &OverlayOptions,
) -> Result<Canvas, PictureError> {
    let n = w.checked_mul(h).ok_or(PictureError::BadSize { w, h })?;
    if rgb.len() != n * 3 {
        return Err(PictureError::BadLen {
            what: "image (RGB)",
            expected: n * 3,
            got: rgb.len(),
        });
    }
    if depth.len() != n {
        return Err(PictureError::BadLen {
            what: "sparse depth",
            expected: n,
            got: depth.len(),
        });
    }
    if !(opts.max_depth_m.is_finite() && opts.max_depth_m > 0.0) {
        return Err(PictureError::BadInput {
            what: "max_depth_m",
            why: format!("{} is not a positive depth", opts.max_depth_m),
        });
    }
    let bar = if opts.colorbar { BAR_H } else { 0 };
    let mut c = Canvas::new(w, h + bar, WHITE)?;
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        c.put((i % w) as i64, (i / w) as i64, [px[0], px[1], px[2]]);
    }
    let mut points: Vec<(u16, usize)> = depth
        .iter()
        .enumerate()
        .filter(|(_, &d)| d != 0)
        .map(|(i, &d)| (d, i))
        .collect();
    // Far first; equal depths in pixel order (a total order: deterministic).
    points.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    let r = opts.radius as i64;
    let side = 2 * opts.radius + 1;
    for &(d, i) in &points {
        let col = depth_color(d as f32 / DEPTH_UNITS_PER_M as f32, opts.max_depth_m);
        c.fill_rect((i % w) as i64 - r, (i / w) as i64 - r, side, side, col);
    }
    if opts.colorbar {
        draw_bar(&mut c, w, h, opts.max_depth_m);
    }
    Ok(c)
}

/// The colour bar under the image: the ramp over the middle of the width, "0 m" and the maximum.
fn draw_bar(c: &mut Canvas, w: usize, h: usize, max_m: f32) {
    let left_label = "0 m";
    let right_label = format!("{max_m:.0} m");
    let lw = Canvas::text_width(left_label, 1) + 8;
    let rw = Canvas::text_width(&right_label, 1) + 8;
    let y = (h + 4) as i64;
    let x0 = lw as i64;
    let len = w.saturating_sub(lw + rw).max(1);
    for k in 0..len {
        let t = k as f32 / len.saturating_sub(1).max(1) as f32;
        c.fill_rect(x0 + k as i64, y, 1, 10, depth_color(t * max_m, max_m));
    }
    let ty = y + 1;
    c.text(4, ty, left_label, 1, BLACK);
    c.text(x0 + len as i64 + 4, ty, &right_label, 1, BLACK);
    c.text(x0, y + 14, "sparse LiDAR depth", 1, BLACK);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_ends() {
        assert_eq!(depth_color(0.0, 50.0), [255, 0, 0]);
        assert_eq!(depth_color(50.0, 50.0), [0, 0, 255]);
        assert_eq!(depth_color(500.0, 50.0), [0, 0, 255]);
        assert_eq!(depth_color(25.0, 50.0), [128, 255, 128]);
        let near = depth_color(5.0, 50.0);
        assert!(near[0] > near[2], "near is warm: {near:?}");
    }

    #[test]
    fn near_point_on_top_and_sizes_checked() {
        let (w, h) = (5, 3);
        let rgb = vec![10u8; w * h * 3];
        let mut depth = vec![0u16; w * h];
        depth[7] = 40 * 256; // (2, 1), far
        depth[8] = 2 * 256; // (3, 1), near: its square covers (2, 1) too
        let o = OverlayOptions {
            colorbar: false,
            ..Default::default()
        };
        let c = depth_overlay(&rgb, w, h, &depth, &o).unwrap();
        assert_eq!((c.width(), c.height()), (5, 3));
        assert_eq!(c.get(2, 1), Some(depth_color(2.0, 50.0)));
        assert_eq!(c.get(0, 0), Some([10, 10, 10]));
        assert!(depth_overlay(&rgb, w, h, &depth[1..], &o).is_err());
        assert!(depth_overlay(&rgb[1..], w, h, &depth, &o).is_err());
        let bad = OverlayOptions {
            max_depth_m: 0.0,
            ..o
        };
        assert!(depth_overlay(&rgb, w, h, &depth, &bad).is_err());
    }
}
