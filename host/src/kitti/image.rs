//! `image_2/NNNNNN.png`: 8-bit RGB camera images, and the network crop of docs/conventions.md ("Camera").
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use super::{KittiError, Result};

pub use png::{BitDepth, ColorType};

/// An interleaved 8-bit RGB image (HWC, row-major, `3 * width * height` bytes).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Interleaved RGB bytes, row by row.
    pub rgb: Vec<u8>,
    /// The file it came from (empty for an image built in memory); named in errors.
    pub path: PathBuf,
}

/// Largest decoded image [`read_png`] accepts, in bytes of RGB (256 MiB, about 9400 x 9400
/// pixels; a KITTI image is 1.4 MB). A larger declared size is [`KittiError::PngTooLarge`].
pub const MAX_PNG_BYTES: usize = 256 << 20;

/// Reads a PNG that must be 8-bit RGB (no alpha, not grey, not palette, not 16-bit).
///
/// Any other format is [`KittiError::PngFormat`]; a corrupt file is [`KittiError::Png`]; a
/// header declaring more than [`MAX_PNG_BYTES`] is [`KittiError::PngTooLarge`].
pub fn read_png(path: &Path) -> Result<RgbImage> {
    let file = File::open(path).map_err(|source| KittiError::Io {
        path: path.into(),
        source,
    })?;
    decode_png(BufReader::new(file), path)
}

/// Decodes the bytes of a PNG file (see [`read_png`], same checks and errors); `path` is only
/// used in errors and as the image's [`RgbImage::path`]. The byte-slice twin exists for the
/// fuzz targets (`fuzz/`).
pub fn parse_png(bytes: &[u8], path: &Path) -> Result<RgbImage> {
    decode_png(bytes, path)
}

fn decode_png<R: std::io::Read>(input: R, path: &Path) -> Result<RgbImage> {
    let mut dec = png::Decoder::new(input);
    dec.set_transformations(png::Transformations::IDENTITY);
    let png_err = |source| KittiError::Png {
        path: path.into(),
        source,
    };
    let mut reader = dec.read_info().map_err(png_err)?;
    let (color, depth) = {
        let info = reader.info();
        (info.color_type, info.bit_depth)
    };
    if color != png::ColorType::Rgb || depth != png::BitDepth::Eight {
        return Err(KittiError::PngFormat {
            path: path.into(),
            color: format!("{color:?}"),
            bits: depth as u8,
        });
    }
    // The declared size, before allocating for it: a corrupt header (found by `fuzz/`, target
    // kitti_binary) claimed 48 x 1.6e9 pixels and the 232 GB allocation aborted the process.
    let (w, h) = (reader.info().width, reader.info().height);
    if 3 * u64::from(w) * u64::from(h) > MAX_PNG_BYTES as u64 {
        return Err(KittiError::PngTooLarge {
            path: path.into(),
            width: w,
            height: h,
        });
    }
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let out = reader.next_frame(&mut buf).map_err(png_err)?;
    let (width, height) = (out.width as usize, out.height as usize);
    buf.truncate(out.buffer_size());
    // With the identity transformation an 8-bit RGB frame is exactly 3 bytes a pixel, no padding.
    if buf.len() != width * height * 3 {
        return Err(KittiError::PngFormat {
            path: path.into(),
            color: format!("{color:?}"),
            bits: 8,
        });
    }
    Ok(RgbImage {
        width,
        height,
        rgb: buf,
        path: path.into(),
    })
}

/// Writes `data` as a PNG of any colour type and bit depth (rows packed, 16-bit samples big
/// endian). Tools and tests use it to make images, including ones [`read_png`] must refuse.
pub fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    color: ColorType,
    depth: BitDepth,
    data: &[u8],
) -> Result<()> {
    let file = File::create(path).map_err(|source| KittiError::Io {
        path: path.into(),
        source,
    })?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(color);
    enc.set_depth(depth);
    let enc_err = |e: png::EncodingError| KittiError::Io {
        path: path.into(),
        source: std::io::Error::other(e.to_string()),
    };
    let mut w = enc.write_header().map_err(enc_err)?;
    w.write_image_data(data).map_err(enc_err)?;
    w.finish().map_err(enc_err)
}

impl RgbImage {
    /// Writes the image as an 8-bit RGB PNG.
    pub fn write(&self, path: &Path) -> Result<()> {
        write_png(
            path,
            self.width as u32,
            self.height as u32,
            ColorType::Rgb,
            BitDepth::Eight,
            &self.rgb,
        )
    }

    /// The top-left `w` x `h` crop (KITTI images vary slightly in size: 1241x376, 1226x370, ...).
    pub fn crop_top_left(&self, w: usize, h: usize) -> Result<RgbImage> {
        if w > self.width || h > self.height || self.rgb.len() != 3 * self.width * self.height {
            return Err(KittiError::ImageTooSmall {
                path: self.path.clone(),
                width: self.width,
                height: self.height,
                crop_w: w,
                crop_h: h,
            });
        }
        let mut rgb = Vec::with_capacity(3 * w * h);
        for row in self.rgb.chunks_exact(3 * self.width).take(h) {
            rgb.extend_from_slice(row.get(..3 * w).unwrap_or_default());
        }
        Ok(RgbImage {
            width: w,
            height: h,
            rgb,
            path: self.path.clone(),
        })
    }

    /// Box-downsamples by `div` (1: a copy; 2: each output pixel is the rounded mean
    /// `(a + b + c + d + 2) / 4` of a 2x2 block). The size must be divisible by `div`.
    pub fn downsample(&self, div: u8) -> Result<RgbImage> {
        let bad = || KittiError::BadDownsample {
            path: self.path.clone(),
            width: self.width,
            height: self.height,
            div,
        };
        match div {
            1 => Ok(self.clone()),
            2 if self.width.is_multiple_of(2)
                && self.height.is_multiple_of(2)
                && self.rgb.len() == 3 * self.width * self.height =>
            {
                let (w, h) = (self.width / 2, self.height / 2);
                let stride = 3 * self.width;
                let mut rgb = Vec::with_capacity(3 * w * h);
                for r in 0..h {
                    for c in 0..w {
                        for ch in 0..3 {
                            let at = |rr: usize, cc: usize| {
                                u16::from(
                                    self.rgb
                                        .get(rr * stride + 3 * cc + ch)
                                        .copied()
                                        .unwrap_or(0),
                                )
                            };
                            let s = at(2 * r, 2 * c)
                                + at(2 * r, 2 * c + 1)
                                + at(2 * r + 1, 2 * c)
                                + at(2 * r + 1, 2 * c + 1);
                            rgb.push(((s + 2) / 4) as u8);
                        }
                    }
                }
                Ok(RgbImage {
                    width: w,
                    height: h,
                    rgb,
                    path: self.path.clone(),
                })
            }
            _ => Err(bad()),
        }
    }

    /// The network input of `docs/contracts.md`: the top-left 1220x370 crop, box-downsampled by
    /// `img_div` (1 or 2).
    pub fn network_input(&self, img_div: u8) -> Result<RgbImage> {
        self.crop_top_left(slcf_core::config::CROP_W, slcf_core::config::CROP_H)?
            .downsample(img_div)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(w: usize, h: usize) -> RgbImage {
        let rgb = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        RgbImage {
            width: w,
            height: h,
            rgb,
            path: PathBuf::new(),
        }
    }

    #[test]
    fn png_round_trip_and_non_rgb_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        let i = img(4, 3);
        i.write(&p).unwrap();
        let r = read_png(&p).unwrap();
        assert_eq!((r.width, r.height, &r.rgb), (4, 3, &i.rgb));
        write_png(&p, 2, 2, ColorType::Rgba, BitDepth::Eight, &[0; 16]).unwrap();
        assert!(matches!(
            read_png(&p),
            Err(KittiError::PngFormat { bits: 8, .. })
        ));
        write_png(&p, 2, 2, ColorType::Grayscale, BitDepth::Eight, &[0; 4]).unwrap();
        assert!(matches!(read_png(&p), Err(KittiError::PngFormat { .. })));
        write_png(&p, 2, 2, ColorType::Rgb, BitDepth::Sixteen, &[0; 24]).unwrap();
        assert!(matches!(
            read_png(&p),
            Err(KittiError::PngFormat { bits: 16, .. })
        ));
        std::fs::write(&p, b"not a png").unwrap();
        assert!(matches!(read_png(&p), Err(KittiError::Png { .. })));
    }

    /// Regression (fuzz/corpus/kitti_binary/regress-png-huge-height): an IHDR of 48 x
    /// 1_610_612_752 pixels made the reader allocate 232 GB and abort; now a typed error.
    #[test]
    fn huge_declared_size_is_an_error_not_an_allocation() {
        let bytes = include_bytes!("testdata/png-huge-height.png");
        let e = parse_png(bytes, Path::new("h.png")).unwrap_err();
        assert!(
            matches!(
                e,
                KittiError::PngTooLarge {
                    width: 48,
                    height: 1_610_612_752,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().starts_with("h.png: "), "{e}");
    }

    #[test]
    fn crop_keeps_top_left() {
        let i = img(5, 4);
        let c = i.crop_top_left(2, 3).unwrap();
        assert_eq!((c.width, c.height, c.rgb.len()), (2, 3, 18));
        assert_eq!(&c.rgb[0..6], &i.rgb[0..6]);
        assert_eq!(&c.rgb[6..12], &i.rgb[15..21]);
        assert!(matches!(
            i.crop_top_left(6, 1),
            Err(KittiError::ImageTooSmall { .. })
        ));
    }

    #[test]
    fn downsample_by_two_rounds_the_mean() {
        let mut i = img(2, 2);
        i.rgb = vec![0, 1, 2, 1, 1, 2, 1, 2, 2, 1, 2, 3];
        let d = i.downsample(2).unwrap();
        // Sums per channel 3, 6, 9 -> (sum + 2) / 4 = 1, 2, 2.
        assert_eq!(d.rgb, vec![1, 2, 2]);
        assert!(matches!(
            img(3, 2).downsample(2),
            Err(KittiError::BadDownsample { .. })
        ));
        assert!(matches!(
            i.downsample(3),
            Err(KittiError::BadDownsample { .. })
        ));
    }
}
