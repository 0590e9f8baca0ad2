//! A small RGB raster with the few drawing primitives the pictures need, and its PNG writer.
//!
//! Integer arithmetic only (lines by Bresenham, text from the 8x8 bitmap font of `font8x8`), so
//! a picture is the same bytes on every machine.

use super::PictureError;
use std::io::BufWriter;
use std::path::Path;

/// An RGB colour, 8 bits per channel.
pub type Rgb = [u8; 3];

/// White, the background of charts and of empty bird's-eye-view columns.
pub const WHITE: Rgb = [255, 255, 255];
/// Black, for axes and text.
pub const BLACK: Rgb = [0, 0, 0];

/// Height of one text line at scale 1, in pixels (the glyphs are 8x8).
pub const GLYPH: usize = 8;

/// Largest picture side accepted, in pixels (guards against absurd sizes from bad input).
pub const MAX_SIDE: usize = 16_384;

/// An RGB8 image, row-major, `w * h * 3` bytes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Canvas {
    w: usize,
    h: usize,
    data: Vec<u8>,
}

impl Canvas {
    /// A `w` x `h` canvas filled with `bg`. Errors when a side is 0 or above [`MAX_SIDE`].
    pub fn new(w: usize, h: usize, bg: Rgb) -> Result<Canvas, PictureError> {
        if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
            return Err(PictureError::BadSize { w, h });
        }
        let mut data = Vec::with_capacity(w * h * 3);
        for _ in 0..w * h {
            data.extend_from_slice(&bg);
        }
        Ok(Canvas { w, h, data })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.w
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.h
    }

    /// The RGB bytes, row-major.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Colour at (x, y), `None` outside.
    pub fn get(&self, x: usize, y: usize) -> Option<Rgb> {
        if x >= self.w || y >= self.h {
            return None;
        }
        let i = (y * self.w + x) * 3;
        let p = self.data.get(i..i + 3)?;
        Some([p[0], p[1], p[2]])
    }

    /// Sets (x, y) to `c`; pixels outside are ignored (clipping).
    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x < 0 || y < 0 || x as usize >= self.w || y as usize >= self.h {
            return;
        }
        let i = (y as usize * self.w + x as usize) * 3;
        if let Some(p) = self.data.get_mut(i..i + 3) {
            p.copy_from_slice(&c);
        }
    }

    /// Fills the rectangle at (x, y) of size w x h, clipped to the canvas.
    pub fn fill_rect(&mut self, x: i64, y: i64, w: usize, h: usize, c: Rgb) {
        for yy in y.max(0)..(y + h as i64).min(self.h as i64) {
            for xx in x.max(0)..(x + w as i64).min(self.w as i64) {
                self.put(xx, yy, c);
            }
        }
    }

    /// Draws the outline of a rectangle (1 pixel wide).
    pub fn rect(&mut self, x: i64, y: i64, w: usize, h: usize, c: Rgb) {
        if w == 0 || h == 0 {
            return;
        }
        let (x1, y1) = (x + w as i64 - 1, y + h as i64 - 1);
        self.line(x, y, x1, y, c);
        self.line(x, y1, x1, y1, c);
        self.line(x, y, x, y1, c);
        self.line(x1, y, x1, y1, c);
    }

    /// Draws a 1-pixel line from (x0, y0) to (x1, y1) inclusive (Bresenham).
    pub fn line(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        // At most max(dx, -dy) + 1 steps; the bound also guards against huge coordinates.
        for _ in 0..=dx.max(-dy).min(4 * MAX_SIDE as i64) {
            self.put(x, y, c);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Writes `text` with its top-left corner at (x, y), glyphs scaled by `scale` (>= 1).
    /// Characters outside printable ASCII are drawn as `?`.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: usize, c: Rgb) {
        let s = scale.max(1);
        let mut cx = x;
        for ch in text.chars() {
            let code = if (' '..='~').contains(&ch) {
                ch as usize
            } else {
                '?' as usize
            };
            let glyph = font8x8::legacy::BASIC_LEGACY
                .get(code)
                .copied()
                .unwrap_or([0; 8]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    // Bit 0 is the leftmost pixel of a row.
                    if bits & (1 << col) != 0 {
                        let px = cx + (col * s) as i64;
                        let py = y + (row * s) as i64;
                        self.fill_rect(px, py, s, s, c);
                    }
                }
            }
            cx += (GLYPH * s) as i64;
        }
    }

    /// Width of `text` in pixels at `scale`.
    pub fn text_width(text: &str, scale: usize) -> usize {
        text.chars().count() * GLYPH * scale.max(1)
    }

    /// Copies `src` onto this canvas with its top-left corner at (x, y), clipped.
    pub fn blit(&mut self, src: &Canvas, x: i64, y: i64) {
        for sy in 0..src.h {
            for sx in 0..src.w {
                if let Some(c) = src.get(sx, sy) {
                    self.put(x + sx as i64, y + sy as i64, c);
                }
            }
        }
    }

    /// Encodes the canvas as an 8-bit RGB PNG.
    pub fn encode_png(&self) -> Result<Vec<u8>, png::EncodingError> {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, self.w as u32, self.h as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut wr = enc.write_header()?;
            wr.write_image_data(&self.data)?;
            wr.finish()?;
        }
        Ok(out)
    }

    /// Writes the canvas to `path` as a PNG (creating or truncating the file).
    pub fn save_png(&self, path: &Path) -> Result<(), PictureError> {
        let file = std::fs::File::create(path).map_err(|source| PictureError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut enc = png::Encoder::new(BufWriter::new(file), self.w as u32, self.h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let png_err = |source| PictureError::Png {
            path: path.to_path_buf(),
            source,
        };
        let mut wr = enc.write_header().map_err(png_err)?;
        wr.write_image_data(&self.data).map_err(png_err)?;
        wr.finish().map_err(png_err)?;
        Ok(())
    }
}

/// Scales a colour by `num / 256` (darkening for `num < 256`).
pub fn scale_rgb(c: Rgb, num: u16) -> Rgb {
    c.map(|v| ((v as u32 * num as u32) / 256).min(255) as u8)
}

/// Mixes `a` and `b`: `(a * (256 - t) + b * t) / 256`, `t` in 0..=256.
pub fn mix_rgb(a: Rgb, b: Rgb, t: u16) -> Rgb {
    let t = t.min(256) as u32;
    let mut out = [0u8; 3];
    for ((o, &x), &y) in out.iter_mut().zip(a.iter()).zip(b.iter()) {
        *o = ((x as u32 * (256 - t) + y as u32 * t) / 256) as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_clip_and_draw() {
        let mut c = Canvas::new(10, 6, WHITE).unwrap();
        c.fill_rect(-2, -2, 4, 4, BLACK);
        assert_eq!(c.get(1, 1), Some(BLACK));
        assert_eq!(c.get(2, 2), Some(WHITE));
        c.line(0, 5, 9, 5, [1, 2, 3]);
        assert_eq!(c.get(9, 5), Some([1, 2, 3]));
        c.put(100, 100, BLACK);
        assert_eq!(c.get(10, 0), None);
        assert!(Canvas::new(0, 5, WHITE).is_err());
        assert!(Canvas::new(5, MAX_SIDE + 1, WHITE).is_err());
    }

    #[test]
    fn glyph_bits_are_left_to_right() {
        // 'L' in font8x8: a vertical stroke on the left and a foot to the right on the last row.
        let mut c = Canvas::new(8, 8, WHITE).unwrap();
        c.text(0, 0, "L", 1, BLACK);
        let dark_left = (0..4).filter(|&x| c.get(x, 3) == Some(BLACK)).count();
        let dark_right = (4..8).filter(|&x| c.get(x, 3) == Some(BLACK)).count();
        assert!(dark_left > 0 && dark_right == 0, "{dark_left} {dark_right}");
        assert_eq!(Canvas::text_width("abc", 2), 48);
    }

    #[test]
    fn colour_helpers() {
        assert_eq!(scale_rgb([200, 100, 0], 128), [100, 50, 0]);
        assert_eq!(mix_rgb([0, 0, 0], [255, 255, 255], 256), [255, 255, 255]);
        assert_eq!(mix_rgb([10, 20, 30], [255, 255, 255], 0), [10, 20, 30]);
    }

    #[test]
    fn png_roundtrip() {
        let mut c = Canvas::new(3, 2, [9, 8, 7]).unwrap();
        c.put(2, 1, [1, 2, 3]);
        let bytes = c.encode_png().unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (3, 2));
        assert_eq!(&buf[..info.buffer_size()], c.data());
    }
}
