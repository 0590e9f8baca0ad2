//! A prepared frame: everything the trainer needs from one SemanticKITTI frame, computed once
//! from the dataset (crop, sparse depth, depth prior, voxel-pixel table, ground truth) and cached
//! on disk, plus its conversion to burn tensors (with augmentation).
//!
//! The GDP weight is not cached: the cache keeps the voxel depth and the depth prior at each
//! voxel's pixel, so that `--sigma` can change without rebuilding. With the horizontal flip
//! (MonoScene's augmentation) the image is mirrored and each voxel reads the mirrored pixel
//! column; the prior at that mirrored pixel of the mirrored prior is the original value, so the
//! weight is unchanged and the volume and targets stay as they are.

use std::io::{Read, Write};
use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::Rng;
use slcf_core::config::Config;

use super::error::TrainError;
use super::fast::gather::GatherMaps;
use super::net::FrameTensors;

/// Pixel index of a voxel outside the FoV (the contract's `NO_PIXEL`).
pub const NO_PIXEL: u32 = u32::MAX;
/// Warp index of a voxel whose source lies outside the previous grid (the contract's `OUTSIDE`).
pub const OUTSIDE: u32 = u32::MAX;

const MAGIC: &[u8; 8] = b"SLCFTRF3";

/// One frame, prepared for training and evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct PreparedFrame {
    /// Sequence name ("00").
    pub seq: String,
    /// Frame number.
    pub frame: u32,
    /// Network input image: RGB u8, interleaved HWC, `img_w x img_h` (the crop / img_div).
    pub image: Vec<u8>,
    /// Image width in pixels.
    pub img_w: u32,
    /// Image height in pixels.
    pub img_h: u32,
    /// Voxel-to-pixel table of L1 (image-space pixel index or [`NO_PIXEL`]).
    pub vox_pix: Vec<u32>,
    /// Depth of each L1 voxel centre (1/256 m; 0 outside the FoV).
    pub vox_depth: Vec<u16>,
    /// Dense depth prior at each L1 voxel's pixel (1/256 m; 0 = no prior there).
    pub vox_prior: Vec<u16>,
    /// Ground truth at L1 (0..classes, 255 unknown).
    pub labels_l1: Vec<u8>,
    /// Ground truth at 1:1 (256x256x32, 0..classes, 255 unknown), for evaluation.
    pub labels_full: Vec<u8>,
    /// Single-scan occupancy at 1:1 (1 byte per voxel, 0/1): the baseline's prediction.
    pub scan_occ: Vec<u8>,
    /// FoV mask at 1:1 (1 byte per voxel, 0/1).
    pub fov_full: Vec<u8>,
    /// LiDAR-frame pose `T_velo` of this frame, row-major 4x4.
    pub t_velo: [f64; 16],
    /// Class (1..classes) of the nearest labelled LiDAR return at each network-image pixel
    /// (row-major `img_h x img_w`), [`NO_LABEL`] where no return with a class landed: the
    /// target of the auxiliary 2D semantic loss (docs/training.md, "Auxiliary 2D loss").
    pub pix_labels: Vec<u8>,
}

/// Pixel label where no labelled LiDAR return landed (ignored by the losses).
pub const NO_LABEL: u8 = 255;

fn put<W: Write>(w: &mut W, bytes: &[u8]) -> std::io::Result<()> {
    w.write_all(&(bytes.len() as u64).to_le_bytes())?;
    w.write_all(bytes)
}

fn get<R: Read>(r: &mut R) -> std::io::Result<Vec<u8>> {
    let mut n = [0u8; 8];
    r.read_exact(&mut n)?;
    let n = u64::from_le_bytes(n) as usize;
    if n > 1 << 30 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "array too long",
        ));
    }
    let mut v = vec![0u8; n];
    r.read_exact(&mut v)?;
    Ok(v)
}

fn u32s(v: &[u32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn u16s(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn to_u32s(b: &[u8]) -> Vec<u32> {
    b.chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}
fn to_u16s(b: &[u8]) -> Vec<u16> {
    b.chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect()
}

impl PreparedFrame {
    /// Writes the frame to a cache file (a private little-endian format, versioned by magic).
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let io = |source| TrainError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        // A temporary name of this writer's own: two trainers (or tests) preparing the same
        // frame at once each rename a complete file into place (the last one wins; both are
        // the same bytes) instead of one renaming the other's half-written file away.
        static WRITER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = WRITER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = path.with_extension(format!("tmp.{}.{n}", std::process::id()));
        let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(io)?);
        let mut go = || -> std::io::Result<()> {
            w.write_all(MAGIC)?;
            put(&mut w, self.seq.as_bytes())?;
            w.write_all(&self.frame.to_le_bytes())?;
            w.write_all(&self.img_w.to_le_bytes())?;
            w.write_all(&self.img_h.to_le_bytes())?;
            put(&mut w, &self.image)?;
            put(&mut w, &u32s(&self.vox_pix))?;
            put(&mut w, &u16s(&self.vox_depth))?;
            put(&mut w, &u16s(&self.vox_prior))?;
            put(&mut w, &self.labels_l1)?;
            put(&mut w, &self.labels_full)?;
            put(&mut w, &self.scan_occ)?;
            put(&mut w, &self.fov_full)?;
            for v in self.t_velo {
                w.write_all(&v.to_le_bytes())?;
            }
            put(&mut w, &self.pix_labels)?;
            w.flush()
        };
        go().map_err(io)?;
        drop(w);
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a cache file written by [`save`](Self::save); `None` when it is absent or stale.
    pub fn load(path: &Path) -> Option<PreparedFrame> {
        let f = std::fs::File::open(path).ok()?;
        let mut r = std::io::BufReader::new(f);
        let mut go = || -> std::io::Result<PreparedFrame> {
            let mut m = [0u8; 8];
            r.read_exact(&mut m)?;
            if &m != MAGIC {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    "magic",
                ));
            }
            let seq = String::from_utf8_lossy(&get(&mut r)?).into_owned();
            let mut b4 = [0u8; 4];
            r.read_exact(&mut b4)?;
            let frame = u32::from_le_bytes(b4);
            r.read_exact(&mut b4)?;
            let img_w = u32::from_le_bytes(b4);
            r.read_exact(&mut b4)?;
            let img_h = u32::from_le_bytes(b4);
            let image = get(&mut r)?;
            let vox_pix = to_u32s(&get(&mut r)?);
            let vox_depth = to_u16s(&get(&mut r)?);
            let vox_prior = to_u16s(&get(&mut r)?);
            let labels_l1 = get(&mut r)?;
            let labels_full = get(&mut r)?;
            let scan_occ = get(&mut r)?;
            let fov_full = get(&mut r)?;
            let mut t_velo = [0f64; 16];
            for v in t_velo.iter_mut() {
                let mut b8 = [0u8; 8];
                r.read_exact(&mut b8)?;
                *v = f64::from_le_bytes(b8);
            }
            let pix_labels = get(&mut r)?;
            Ok(PreparedFrame {
                seq,
                frame,
                image,
                img_w,
                img_h,
                vox_pix,
                vox_depth,
                vox_prior,
                labels_l1,
                labels_full,
                scan_occ,
                fov_full,
                t_velo,
                pix_labels,
            })
        };
        go().ok()
    }

    /// Checks every array length against `cfg` (a stale or foreign cache file is rebuilt).
    pub fn fits(&self, cfg: &Config) -> bool {
        let img = cfg.image();
        let l1 = cfg.grid(0).len();
        let full = 256 * 256 * 32;
        self.img_w as usize == img.w
            && self.img_h as usize == img.h
            && self.image.len() == img.len() * 3
            && self.vox_pix.len() == l1
            && self.vox_depth.len() == l1
            && self.vox_prior.len() == l1
            && self.labels_l1.len() == l1
            && self.labels_full.len() == full
            && self.scan_occ.len() == full
            && self.fov_full.len() == full
            && self.pix_labels.len() == img.len()
    }
}

/// Augmentation of one frame (drawn per training step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augment {
    /// Mirror the image horizontally (and the pixel columns of the voxel-pixel table).
    pub flip: bool,
    /// Brightness factor (1 = none).
    pub brightness: f32,
    /// Contrast factor around the mean grey (1 = none).
    pub contrast: f32,
    /// Saturation factor around each pixel's grey (1 = none).
    pub saturation: f32,
    /// Zoom of the image about a random point, applied before the flip ([`Zoom::NONE`] = none).
    pub zoom: Zoom,
}

/// A zoom of the network image (docs/training.md, "Zoom augmentation"): a source pixel whose
/// centre is at `(u, v)` (pixels) lands at `(u * scale + tx, v * scale + ty)` in the augmented
/// image of the same size. Every voxel reads the augmented pixel its own pixel lands on (none
/// when it leaves the image: GDP weight 0, like a voxel outside the FoV), so the volume, the
/// depth prior and the 3D targets stay as they are — a camera with another focal length and
/// principal point, seen by the same voxels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Zoom {
    /// Augmented pixels per source pixel (1 = none).
    pub scale: f32,
    /// Column offset of the augmented image, pixels.
    pub tx: f32,
    /// Row offset of the augmented image, pixels.
    pub ty: f32,
}

impl Zoom {
    /// No zoom.
    pub const NONE: Zoom = Zoom {
        scale: 1.0,
        tx: 0.0,
        ty: 0.0,
    };

    /// Draws a scale log-uniform in `[1 / max, max]` and an offset uniform over the positions
    /// where the smaller of the two images lies inside the larger (an `img_w x img_h` image);
    /// [`Zoom::NONE`] without drawing when `max` is 1.
    pub fn random<R: Rng>(rng: &mut R, max: f32, img_w: u32, img_h: u32) -> Zoom {
        if max <= 1.0 {
            return Zoom::NONE;
        }
        let l = max.ln();
        let scale = rng.gen_range(-l..l).exp();
        let mut offset = |n: u32| {
            let room = n as f32 * (1.0 - scale);
            let (a, b) = if room < 0.0 { (room, 0.0) } else { (0.0, room) };
            if b > a {
                rng.gen_range(a..b)
            } else {
                0.0
            }
        };
        let tx = offset(img_w);
        let ty = offset(img_h);
        Zoom { scale, tx, ty }
    }

    fn is_none(&self) -> bool {
        *self == Zoom::NONE
    }

    /// The source position (pixel-index coordinates, `(column, row)`) of augmented pixel
    /// `(c, r)`'s centre.
    fn source(&self, c: usize, r: usize) -> (f32, f32) {
        (
            (c as f32 + 0.5 - self.tx) / self.scale - 0.5,
            (r as f32 + 0.5 - self.ty) / self.scale - 0.5,
        )
    }
}

impl Augment {
    /// No augmentation (evaluation, the float reference).
    pub const NONE: Augment = Augment {
        flip: false,
        brightness: 1.0,
        contrast: 1.0,
        saturation: 1.0,
        zoom: Zoom::NONE,
    };

    /// Draws a flip with probability 1/2 and colour jitter factors in `1 +- jitter`.
    pub fn random<R: Rng>(rng: &mut R, jitter: f32) -> Augment {
        let mut f = || {
            if jitter > 0.0 {
                rng.gen_range(1.0 - jitter..1.0 + jitter)
            } else {
                1.0
            }
        };
        let brightness = f();
        let contrast = f();
        let saturation = f();
        Augment {
            flip: rng.gen_bool(0.5),
            brightness,
            contrast,
            saturation,
            zoom: Zoom::NONE,
        }
    }

    /// The augmented pixel `(row, column)` of source pixel index `p` of a `w x h` image (zoom,
    /// then flip); `None` where `p` is [`NO_PIXEL`], outside the image or zoomed out of it.
    pub fn pixel(&self, w: usize, h: usize, p: u32) -> Option<(usize, usize)> {
        if p == NO_PIXEL || w == 0 {
            return None;
        }
        let p = p as usize;
        let (r, c) = (p / w, p % w);
        if r >= h {
            return None;
        }
        let (r, c) = if self.zoom.is_none() {
            (r, c)
        } else {
            let z = &self.zoom;
            let x = ((c as f32 + 0.5) * z.scale + z.tx).floor();
            let y = ((r as f32 + 0.5) * z.scale + z.ty).floor();
            if !(x >= 0.0 && y >= 0.0 && x < w as f32 && y < h as f32) {
                return None;
            }
            (y as usize, x as usize)
        };
        Some((r, if self.flip { w - 1 - c } else { c }))
    }

    /// The source pixel `(row, column)` nearest to augmented pixel `(r, c)`'s centre (flip
    /// undone, then zoom); `None` where it falls outside the `w x h` source image.
    fn source_pixel(&self, w: usize, h: usize, r: usize, c: usize) -> Option<(usize, usize)> {
        let c = if self.flip { w - 1 - c } else { c };
        if self.zoom.is_none() {
            return Some((r, c));
        }
        let (u, v) = self.zoom.source(c, r);
        let (u, v) = ((u + 0.5).floor(), (v + 0.5).floor());
        (u >= 0.0 && v >= 0.0 && u < w as f32 && v < h as f32).then_some((v as usize, u as usize))
    }
}

/// The GDP weight of every L1 voxel (`slcf_core::gdp::weight_f32`, the engine's formula):
/// `exp(-(z - d)^2 / (2 sigma^2))` with `z` the voxel depth and `d` the prior at its pixel
/// (metres), `no_prior_weight` where there is no prior, 0 outside the FoV and where `aug`'s
/// zoom moves the voxel's pixel out of the image.
pub fn gdp_weights(cfg: &Config, f: &PreparedFrame, aug: &Augment) -> Vec<f32> {
    let (w, h) = (f.img_w as usize, f.img_h as usize);
    f.vox_pix
        .iter()
        .zip(f.vox_depth.iter().zip(&f.vox_prior))
        .map(|(&p, (&z, &d))| {
            if aug.pixel(w, h, p).is_none() {
                0.0
            } else {
                slcf_core::gdp::weight_f32(cfg, z, d)
            }
        })
        .collect()
}

/// The network input `(rgb - 128) / 128` as `[3][h][w]` with the augmentation applied (a
/// zoom samples the source bilinearly, grey 128 = 0 outside it; the colour jitter follows).
pub fn image_planes(f: &PreparedFrame, aug: &Augment) -> Vec<f32> {
    let (w, h) = (f.img_w as usize, f.img_h as usize);
    let n = w * h;
    let jitter = aug.brightness != 1.0 || aug.contrast != 1.0 || aug.saturation != 1.0;
    let mean = if jitter {
        f.image.iter().map(|&v| v as f32).sum::<f32>() / (3 * n).max(1) as f32
    } else {
        0.0
    };
    let texel = |r: usize, c: usize| -> [f32; 3] {
        let i = 3 * (r * w + c);
        match f.image.get(i..i + 3) {
            Some(px) => [px[0] as f32, px[1] as f32, px[2] as f32],
            None => [128.0; 3],
        }
    };
    let sample = |r: usize, c: usize| -> [f32; 3] {
        let c = if aug.flip { w - 1 - c } else { c };
        if aug.zoom.is_none() {
            return texel(r, c);
        }
        let (u, v) = aug.zoom.source(c, r);
        if !(u > -1.0 && v > -1.0 && u < w as f32 && v < h as f32) {
            return [128.0; 3];
        }
        // Bilinear over the (edge-clamped) 2x2 neighbourhood.
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let clamp = |x: f32, n: usize| (x.max(0.0) as usize).min(n - 1);
        let (ca, cb) = (clamp(u0, w), clamp(u0 + 1.0, w));
        let (ra, rb) = (clamp(v0, h), clamp(v0 + 1.0, h));
        let (p00, p01, p10, p11) = (texel(ra, ca), texel(ra, cb), texel(rb, ca), texel(rb, cb));
        core::array::from_fn(|k| {
            let top = p00[k] + (p01[k] - p00[k]) * fu;
            let bottom = p10[k] + (p11[k] - p10[k]) * fu;
            top + (bottom - top) * fv
        })
    };
    let mut out = vec![0f32; 3 * n];
    for r in 0..h {
        for c in 0..w {
            let mut rgb = sample(r, c);
            if jitter {
                let grey = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2];
                for v in rgb.iter_mut() {
                    let s = grey + (*v - grey) * aug.saturation;
                    let k = mean + (s - mean) * aug.contrast;
                    *v = (k * aug.brightness).clamp(0.0, 255.0).round();
                }
            }
            for (ch, v) in rgb.iter().enumerate() {
                out[ch * n + r * w + c] = (v - 128.0) / 128.0;
            }
        }
    }
    out
}

/// Flat lateral-map index of each L1 voxel at lateral scale `s` (stride `4 << s`):
/// `min(row / stride, h - 1) * w + min(col / stride, w - 1)` of the voxel's augmented pixel
/// ([`Augment::pixel`]: zoomed, then mirrored under the flip); 0 outside the FoV or the
/// zoomed image (the GDP weight is 0 there).
pub fn lateral_index(cfg: &Config, f: &PreparedFrame, s: usize, aug: &Augment) -> Vec<i64> {
    let (w, h) = (f.img_w as usize, f.img_h as usize);
    let stride = Config::lateral_stride(s);
    let ld = cfg.lateral_dims(s);
    f.vox_pix
        .iter()
        .map(|&p| match aug.pixel(w, h, p) {
            None => 0,
            // The core's GDP clamps to the map (never needed for the 1220x370 crop).
            Some((r, c)) => ((r / stride).min(ld.h - 1) * ld.w + (c / stride).min(ld.w - 1)) as i64,
        })
        .collect()
}

/// The auxiliary 2D loss's target on lateral map `s` (`cfg.lateral_dims(s)`, row-major):
/// for each map cell the most frequent class among the labelled pixels it covers (the cells of
/// [`lateral_index`]: `min(row / stride, h - 1)`, `min(col / stride, w - 1)` of the augmented
/// image, each augmented pixel carrying the label of its nearest source pixel), ties to the
/// smallest class; [`NO_LABEL`] where no pixel of the cell is labelled.
pub fn lateral_labels(cfg: &Config, f: &PreparedFrame, s: usize, aug: &Augment) -> Vec<u8> {
    let (w, h) = (f.img_w as usize, f.img_h as usize);
    let stride = Config::lateral_stride(s);
    let ld = cfg.lateral_dims(s);
    let classes = cfg.classes as usize;
    let cells = ld.h * ld.w;
    let mut hist = vec![0u16; cells * classes];
    for r in 0..h {
        for c in 0..w {
            let Some((sr, sc)) = aug.source_pixel(w, h, r, c) else {
                continue;
            };
            let Some(&y) = f.pix_labels.get(sr * w + sc) else {
                continue;
            };
            if (y as usize) >= classes {
                continue;
            }
            let cell = (r / stride).min(ld.h - 1) * ld.w + (c / stride).min(ld.w - 1);
            if let Some(n) = hist.get_mut(cell * classes + y as usize) {
                *n = n.saturating_add(1);
            }
        }
    }
    hist.chunks_exact(classes)
        .map(|hc| {
            let (best, n) = hc
                .iter()
                .enumerate()
                .fold((0, 0), |b, (k, &n)| if n > b.1 { (k, n) } else { b });
            if n == 0 {
                NO_LABEL
            } else {
                best as u8
            }
        })
        .collect()
}

/// Converts a warp map to a gather index (OUTSIDE -> 0) and its 0/1 mask.
pub fn warp_tensors(map: &[u32], device: &Device) -> (Tensor<1, Int>, Tensor<2>) {
    let n = map.len();
    let idx: Vec<i64> = map
        .iter()
        .map(|&i| if i == OUTSIDE { 0 } else { i as i64 })
        .collect();
    let mask: Vec<f32> = map
        .iter()
        .map(|&i| if i == OUTSIDE { 0.0 } else { 1.0 })
        .collect();
    (
        Tensor::from_data(TensorData::new(idx, [n]), device),
        Tensor::from_data(TensorData::new(mask, [1, n]), device),
    )
}

/// Builds the network's input tensors of one frame.
///
/// `warps` are the L1 and L2 warp maps from the previous frame (`None` on a first frame).
pub fn frame_tensors(
    cfg: &Config,
    f: &PreparedFrame,
    aug: &Augment,
    warps: Option<(&[u32], &[u32])>,
    device: &Device,
) -> FrameTensors {
    let img = cfg.image();
    let planes = image_planes(f, aug);
    let image = Tensor::from_data(TensorData::new(planes, [1, 3, img.h, img.w]), device);
    let l1 = f.vox_pix.len();
    let idx: [Vec<i64>; 3] = core::array::from_fn(|s| lateral_index(cfg, f, s, aug));
    let li = |s: usize| Tensor::<1, Int>::from_data(TensorData::new(idx[s].clone(), [l1]), device);
    let w = gdp_weights(cfg, f, aug);
    let gdp_weight = Tensor::from_data(TensorData::new(w.clone(), [1, l1]), device);
    let host = |v: &[i64]| {
        v.iter()
            .map(|&i| u32::try_from(i).unwrap_or(u32::MAX))
            .collect()
    };
    let gdp_maps = std::sync::Arc::new(GatherMaps {
        idx: idx.iter().map(|v| host(v)).collect(),
        weight: w,
    });
    let warp_map = |m: &[u32]| {
        std::sync::Arc::new(GatherMaps {
            idx: vec![m
                .iter()
                .map(|&i| if i == OUTSIDE { 0 } else { i })
                .collect()],
            weight: m
                .iter()
                .map(|&i| if i == OUTSIDE { 0.0 } else { 1.0 })
                .collect(),
        })
    };
    let (warp1, warp2, warp_maps) = match warps {
        Some((w1, w2)) => (
            Some(warp_tensors(w1, device)),
            Some(warp_tensors(w2, device)),
            Some([warp_map(w1), warp_map(w2)]),
        ),
        None => (None, None, None),
    };
    FrameTensors {
        image,
        lat_index: [li(0), li(1), li(2)],
        gdp_weight,
        warp1,
        warp2,
        gdp_maps,
        warp_maps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use slcf_core::config::SLCF_S;

    const FLIP: Augment = Augment {
        flip: true,
        ..Augment::NONE
    };

    fn frame(pix: Vec<u32>) -> PreparedFrame {
        let n = pix.len();
        PreparedFrame {
            seq: "00".into(),
            frame: 3,
            image: (0..1220 * 370 * 3).map(|i| (i % 251) as u8).collect(),
            img_w: 1220,
            img_h: 370,
            vox_pix: pix,
            vox_depth: vec![256 * 10; n],
            vox_prior: vec![256 * 10, 0, 256 * 13, 256 * 10],
            labels_l1: vec![],
            labels_full: vec![],
            scan_occ: vec![],
            fov_full: vec![],
            t_velo: [0.0; 16],
            pix_labels: vec![NO_LABEL; 1220 * 370],
        }
    }

    /// Writers of the same cache file at once (parallel tests, two trainers sharing a cache)
    /// each succeed and leave a complete file: each writes its own temporary file.
    #[test]
    fn concurrent_saves_of_one_frame_all_succeed() {
        let dir = std::env::temp_dir().join(format!("slcf-frame-save-{}", std::process::id()));
        let path = dir.join("000003.bin");
        let f = frame(vec![0, 1, 2, 3]);
        std::thread::scope(|s| {
            let hs: Vec<_> = (0..4)
                .map(|_| s.spawn(|| (0..5).try_for_each(|_| f.save(&path))))
                .collect();
            for h in hs {
                assert!(h.join().unwrap().is_ok());
            }
        });
        let back = PreparedFrame::load(&path).unwrap();
        assert_eq!(back.vox_pix, f.vox_pix);
        assert_eq!(back.image, f.image);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn lateral_index_and_flip_mirror_columns() {
        let f = frame(vec![0, 1219, 5 * 1220 + 17, NO_PIXEL]);
        let s4 = lateral_index(&SLCF_S, &f, 0, &Augment::NONE);
        assert_eq!(s4, vec![0, 304, 305 + 4, 0]);
        let flipped = lateral_index(&SLCF_S, &f, 0, &FLIP);
        assert_eq!(flipped, vec![304, 0, 305 + (1219 - 17) / 4, 0]);
        let s16 = lateral_index(&SLCF_S, &f, 2, &Augment::NONE);
        assert_eq!(s16[1], 76);
    }

    #[test]
    fn lateral_labels_take_the_mode_of_each_cell_and_follow_the_flip() {
        let mut f = frame(vec![0, 1, 2, 3]);
        let w = 1220;
        // Cell (0, 0) at stride 4: three pixels of class 9, two of class 4.
        for (i, y) in [(0, 9), (1, 9), (w + 2, 9), (2 * w, 4), (3 * w + 3, 4)] {
            f.pix_labels[i] = y;
        }
        // Cell (1, 2): a tie between 7 and 5 goes to the smaller class.
        f.pix_labels[4 * w + 8] = 7;
        f.pix_labels[5 * w + 9] = 5;
        let l = lateral_labels(&SLCF_S, &f, 0, &Augment::NONE);
        let ld = SLCF_S.lateral_dims(0);
        assert_eq!(l.len(), ld.h * ld.w);
        assert_eq!(l[0], 9);
        assert_eq!(l[ld.w + 2], 5);
        assert_eq!(l.iter().filter(|&&y| y != NO_LABEL).count(), 2);
        // Mirrored: column c lands in the cell of column w - 1 - c.
        let m = lateral_labels(&SLCF_S, &f, 0, &FLIP);
        assert_eq!(m[(w - 1) / 4], 9);
        assert_eq!(m[ld.w + (w - 1 - 8) / 4], 5);
        assert_eq!(m[0], NO_LABEL);
    }

    #[test]
    fn gdp_weight_is_gaussian_of_depth_gap() {
        let f = frame(vec![0, 1, 2, NO_PIXEL]);
        let mut cfg = SLCF_S;
        cfg.sigma_m = 3.0;
        let w = gdp_weights(&cfg, &f, &Augment::NONE);
        assert_eq!(w[0], 1.0);
        assert_eq!(w[1], 1.0); // no prior: the configured weight
        assert!((w[2] - (-9.0f32 / 18.0).exp()).abs() < 1e-6);
        assert_eq!(w[3], 0.0); // outside the FoV
    }

    #[test]
    fn cache_round_trip_and_flip_of_image() {
        let f = frame(vec![0, 1, 2, NO_PIXEL]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a/b.bin");
        f.save(&p).unwrap();
        assert_eq!(PreparedFrame::load(&p).unwrap(), f);
        let a = image_planes(&f, &Augment::NONE);
        let b = image_planes(
            &f,
            &Augment {
                flip: true,
                ..Augment::NONE
            },
        );
        assert_eq!(a[0], b[1219]);
        assert_eq!(a[1220 * 370 + 7], b[1220 * 370 + 1212]);
        assert_eq!(a[0], (f.image[0] as f32 - 128.0) / 128.0);
    }

    /// A zoomed voxel reads the augmented pixel its own pixel landed on: the image there shows
    /// what the source showed at the voxel's pixel, the lateral labels carry its class there,
    /// and a voxel zoomed out of the image gets no pixel and GDP weight 0.
    #[test]
    fn zoom_moves_voxel_pixels_with_the_image() {
        let (w, h) = (1220usize, 370usize);
        let spot = 200 * w + 600;
        let gone = 2 * w + 3; // near the top-left corner: leaves the image at scale 1.5
        let mut f = frame(vec![spot as u32, gone as u32, NO_PIXEL, 7]);
        f.image = vec![0; w * h * 3];
        // A 9x9 white square around the spot, labelled 11.
        for r in 196..=204 {
            for c in 596..=604 {
                f.image[3 * (r * w + c)..3 * (r * w + c) + 3].copy_from_slice(&[255; 3]);
                f.pix_labels[r * w + c] = 11;
            }
        }
        let aug = Augment {
            zoom: Zoom {
                scale: 1.5,
                tx: -300.0,
                ty: -90.0,
            },
            ..FLIP
        };
        let (r, c) = aug.pixel(w, h, spot as u32).unwrap();
        // (600.5 * 1.5 - 300, 200.5 * 1.5 - 90), then mirrored.
        assert_eq!((r, c), (210, w - 1 - 600));
        assert_eq!(aug.pixel(w, h, gone as u32), None);
        assert_eq!(aug.pixel(w, h, NO_PIXEL), None);
        let planes = image_planes(&f, &aug);
        assert!(
            (planes[r * w + c] - 127.0 / 128.0).abs() < 1e-6,
            "{}",
            planes[r * w + c]
        );
        // Outside the source: grey, 0 after normalisation (scale 0.5 leaves a border).
        let small = Augment {
            zoom: Zoom {
                scale: 0.5,
                tx: 100.0,
                ty: 50.0,
            },
            ..Augment::NONE
        };
        assert_eq!(image_planes(&f, &small)[10 * w + 10], 0.0);
        let idx = lateral_index(&SLCF_S, &f, 0, &aug);
        let ld = SLCF_S.lateral_dims(0);
        assert_eq!(idx[0], ((r / 4) * ld.w + c / 4) as i64);
        assert_eq!(idx[1], 0);
        let labels = lateral_labels(&SLCF_S, &f, 0, &aug);
        assert_eq!(labels[(r / 4) * ld.w + c / 4], 11);
        // The square is 9 source pixels wide: 13.5 augmented ones, over 3-5 cells per axis.
        let n = labels.iter().filter(|&&y| y == 11).count();
        assert!((9..=25).contains(&n), "{n}");
        let g = gdp_weights(&SLCF_S, &f, &aug);
        assert!(g[0] > 0.0);
        assert_eq!(g[1], 0.0);
        assert_eq!(g[2], 0.0);
    }

    /// `--zoom 1` draws nothing (runs without zoom keep their random stream); otherwise the
    /// scale stays in `[1 / max, max]` and the smaller image lies inside the larger.
    #[test]
    fn random_zoom_stays_in_range_and_draws_nothing_when_off() {
        use rand::SeedableRng;
        let mut a = rand::rngs::StdRng::seed_from_u64(5);
        let mut b = a.clone();
        assert_eq!(Zoom::random(&mut a, 1.0, 1220, 370), Zoom::NONE);
        assert_eq!(a.gen::<u64>(), b.gen::<u64>());
        for _ in 0..200 {
            let z = Zoom::random(&mut a, 1.25, 1220, 370);
            assert!((0.8 - 1e-6..=1.25 + 1e-6).contains(&z.scale), "{z:?}");
            for (t, n) in [(z.tx, 1220.0f32), (z.ty, 370.0)] {
                let room = n * (1.0 - z.scale);
                assert!(
                    t >= room.min(0.0) - 1e-3 && t <= room.max(0.0) + 1e-3,
                    "{z:?}"
                );
            }
        }
    }
}
