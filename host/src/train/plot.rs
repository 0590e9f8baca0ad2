//! The training curve as a PNG (no font rendering: the axes are described in the caption that
//! `models/README.md` and the run log give). Top panel: training loss per step (grey) and its
//! running mean (black), y from 0 to the largest loss. Bottom panel: validation IoU (blue) and
//! mIoU (red) in the FoV, y from 0 to 1, with grid lines every 0.1. x: step 0..last step.

use std::path::Path;

use super::error::TrainError;

const W: usize = 800;
const H: usize = 600;

struct Canvas {
    px: Vec<u8>,
}

impl Canvas {
    fn new() -> Self {
        Canvas {
            px: vec![255u8; W * H * 3],
        }
    }
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < W && (y as usize) < H {
            let i = 3 * (y as usize * W + x as usize);
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(&mut self, a: (i64, i64), b: (i64, i64), c: [u8; 3]) {
        let (mut x0, mut y0) = a;
        let (x1, y1) = b;
        let dx = (x1 - x0).abs();
        let dy = -(y1 - y0).abs();
        let sx = if x0 < x1 { 1 } else { -1 };
        let sy = if y0 < y1 { 1 } else { -1 };
        let mut err = dx + dy;
        loop {
            self.set(x0, y0, c);
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }
    fn polyline(&mut self, pts: &[(i64, i64)], c: [u8; 3]) {
        for w in pts.windows(2) {
            self.line(w[0], w[1], c);
        }
        if let [p] = pts {
            self.set(p.0, p.1, c);
        }
    }
}

/// Draws the curve of `loss` (step, value) and `val` (step, IoU, mIoU) into `path`.
pub fn draw(path: &Path, loss: &[(u64, f64)], val: &[(u64, f64, f64)]) -> Result<(), TrainError> {
    let mut cv = Canvas::new();
    let last = loss
        .iter()
        .map(|p| p.0)
        .chain(val.iter().map(|p| p.0))
        .max()
        .unwrap_or(1)
        .max(1);
    let (l, r) = (50i64, (W - 20) as i64);
    let panels = [(20i64, 280i64), (320i64, 580i64)];
    let xs = |s: u64| l + ((r - l) as f64 * s as f64 / last as f64).round() as i64;
    let grey = [190, 190, 190];
    for &(t, b) in &panels {
        cv.line((l, t), (l, b), [0, 0, 0]);
        cv.line((l, b), (r, b), [0, 0, 0]);
        for k in 1..10 {
            let y = b - (b - t) * k / 10;
            cv.line((l + 1, y), (r, y), [235, 235, 235]);
        }
    }
    let lmax = loss
        .iter()
        .map(|p| p.1)
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-9);
    let (t, b) = panels[0];
    let ys = |v: f64| b - ((b - t) as f64 * (v / lmax).clamp(0.0, 1.0)).round() as i64;
    let raw: Vec<(i64, i64)> = loss.iter().map(|&(s, v)| (xs(s), ys(v))).collect();
    cv.polyline(&raw, grey);
    let k = (loss.len() / 50).max(1);
    let mut smooth = Vec::new();
    for i in 0..loss.len() {
        let lo = i.saturating_sub(k);
        let m = loss[lo..=i].iter().map(|p| p.1).sum::<f64>() / (i - lo + 1) as f64;
        smooth.push((xs(loss[i].0), ys(m)));
    }
    cv.polyline(&smooth, [0, 0, 0]);
    let (t, b) = panels[1];
    let ys = |v: f64| b - ((b - t) as f64 * v.clamp(0.0, 1.0)).round() as i64;
    let iou: Vec<(i64, i64)> = val.iter().map(|&(s, v, _)| (xs(s), ys(v))).collect();
    let miou: Vec<(i64, i64)> = val.iter().map(|&(s, _, v)| (xs(s), ys(v))).collect();
    cv.polyline(&iou, [30, 60, 220]);
    cv.polyline(&miou, [220, 30, 30]);
    for p in iou.iter().chain(miou.iter()) {
        for d in -2..=2 {
            cv.set(p.0 + d, p.1, [0, 0, 0]);
            cv.set(p.0, p.1 + d, [0, 0, 0]);
        }
    }
    let err = |why: String| TrainError::Png {
        path: path.to_path_buf(),
        why,
    };
    let f = std::fs::File::create(path).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), W as u32, H as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc.write_header().map_err(|e| err(e.to_string()))?;
    wr.write_image_data(&cv.px)
        .map_err(|e| err(e.to_string()))?;
    wr.finish().map_err(|e| err(e.to_string()))
}
