//! Shared helpers of the slcf fuzz targets: the SLCF-T models the engine target runs, a KITTI
//! camera, and a small reference decoder of the firmware's request frames (the oracle of the
//! `frame_decoder` target). See `fuzz/README.md`.

use std::sync::OnceLock;

use slcf_core::config::{Config, Precision, SLCF_T};
use slcf_core::graph::{Engine, FrameInputs};
use slcf_core::model::{AlignedBytes, ModelFile};
use slcf_core::plan::arena_len;
use slcf_core::pose::Rigid;
use slcf_firmware::wire::{DepthKind, FrameHeader, Request, CRC32, MAX_HEADER_LEN, VERSION};
use slcf_host::quantize::{quantize_model, Collector, Estimator};
use slcf_host::synth::random_f32_model;

pub use slcf_host::synth::{kitti_camera, KITTI_P2, KITTI_TR};

/// The smallest valid configuration: 2 channels everywhere, L1 at 1:8, image at 1:4 (fast
/// executions of the engine target; SLCF-T covers the real shapes).
pub const TINY: Config = Config {
    classes: 20,
    precision: Precision::F32,
    ..slcf_core::config::TINY
};

/// The models of the engine target, built once per process.
pub struct Models {
    /// Random-weight f32 SLCF-T (`slcf_host::synth`, seed 7).
    pub f32: AlignedBytes,
    /// The same model quantized to int8 (min-max calibration on two synthetic frames).
    pub int8: AlignedBytes,
    /// Random-weight f32 [`TINY`] (seed 5).
    pub tiny_f32: AlignedBytes,
    /// [`TINY`] quantized to int8.
    pub tiny_int8: AlignedBytes,
}

/// A deterministic synthetic frame of `cfg` (`k` picks the pattern): a smooth image and a
/// sparse depth with values on about one pixel in 7.
pub fn synthetic_frame(cfg: &Config, k: u32) -> (Vec<u8>, Vec<u16>) {
    let img = cfg.image();
    let (h, w) = (img.h, img.w);
    let mut image = vec![0u8; 3 * h * w];
    let mut depth = vec![0u16; h * w];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            for c in 0..3 {
                image[3 * i + c] = ((x * (c + 1) + y * 3 + k as usize * 17) % 256) as u8;
            }
            if (x * 13 + y * 7 + k as usize).is_multiple_of(7) {
                // 5 m .. 45 m, in 1/256 m
                depth[i] = (256 * (5 + (x + y + k as usize) % 40)) as u16;
            }
        }
    }
    (image, depth)
}

/// Quantizes a float model file to int8: min-max calibration of the f32 engine on two
/// [`synthetic_frame`]s (the KITTI camera, a 0.5 m step between them).
pub fn quantize_synthetic(f32_file: &[u8]) -> Result<Vec<u8>, String> {
    let f32 = AlignedBytes::from_slice(f32_file);
    let model = ModelFile::parse(f32.as_bytes()).map_err(|e| format!("parse f32: {e:?}"))?;
    let cfg = *model.config();
    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut col = Collector {
        stride: 17,
        ..Default::default()
    };
    {
        let mut eng =
            Engine::new(&model, &mut arena, &kitti_camera()).map_err(|e| format!("{e:?}"))?;
        for k in 0..2u32 {
            let (image, depth) = synthetic_frame(&cfg, k);
            let inp = FrameInputs {
                image: &image,
                sparse_depth: &depth,
                pose: Rigid::translation([0.5 * k as f64, 0.0, 0.0]),
                seq_start: k == 0,
            };
            eng.step_probed(&inp, &mut col)
                .map_err(|e| format!("calibration step: {e:?}"))?;
        }
    }
    quantize_model(&model, &col, Estimator::MinMax).map_err(|e| format!("{e}"))
}

fn build_models() -> Result<Models, String> {
    let f32 = random_f32_model(&SLCF_T, 7).map_err(|e| format!("synth: {e:?}"))?;
    let int8 = quantize_synthetic(&f32)?;
    let tiny = random_f32_model(&TINY, 5).map_err(|e| format!("synth: {e:?}"))?;
    let tiny_int8 = quantize_synthetic(&tiny)?;
    Ok(Models {
        f32: AlignedBytes::from_slice(&f32),
        int8: AlignedBytes::from_slice(&int8),
        tiny_f32: AlignedBytes::from_slice(&tiny),
        tiny_int8: AlignedBytes::from_slice(&tiny_int8),
    })
}

/// The models of the engine target (built on first use; a failure here is a harness bug).
pub fn models() -> &'static Models {
    static M: OnceLock<Models> = OnceLock::new();
    M.get_or_init(|| match build_models() {
        Ok(m) => m,
        Err(e) => panic!("cannot build the SLCF-T fuzz models: {e}"),
    })
}

/// What the reference decoder says a request frame is.
// Moved by value once per frame, like the firmware's `Received`.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum RefFrame {
    /// A valid frame for these buffers: the header and the decoded payload (image, then depth
    /// bytes as on the wire).
    Frame {
        /// The header.
        header: FrameHeader,
        /// Image bytes.
        image: Vec<u8>,
        /// Depth bytes (u16 LE or f32 LE values).
        depth: Vec<u8>,
    },
    /// A valid `Stop`.
    Stop,
    /// Anything else.
    Bad,
}

/// Strict whole-frame COBS decoding of the bytes between two delimiters (delimiter excluded).
pub fn cobs_decode(raw: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(raw.len());
    let mut i = 0;
    while i < raw.len() {
        let code = raw[i] as usize;
        if code == 0 {
            return None;
        }
        let data = raw.get(i + 1..i + code)?;
        if data.contains(&0) {
            return None;
        }
        out.extend_from_slice(data);
        i += code;
        if code < 0xFF && i < raw.len() {
            out.push(0);
        }
    }
    Some(out)
}

/// The firmware's buffer sizes a request is checked against.
#[derive(Clone, Copy, Debug)]
pub struct RxShape {
    /// Expected image width.
    pub img_w: u16,
    /// Expected image height.
    pub img_h: u16,
    /// Capacity of the points buffer in f32 values (a multiple of 4).
    pub points: usize,
}

/// Reference reading of one decoded (un-COBSed) request frame, written from the protocol
/// description in `firmware-sim/src/wire.rs` independently of `rx.rs`.
pub fn reference_frame(d: &[u8], shape: RxShape) -> RefFrame {
    if d.len() < 2 + 4 {
        return RefFrame::Bad;
    }
    let (body, crc) = d.split_at(d.len() - 4);
    if CRC32.checksum(body) != u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]) {
        return RefFrame::Bad;
    }
    let hlen = usize::from(u16::from_le_bytes([body[0], body[1]]));
    if hlen == 0 || hlen > MAX_HEADER_LEN {
        return RefFrame::Bad;
    }
    let Some(hdr) = body.get(2..2 + hlen) else {
        return RefFrame::Bad;
    };
    let payload = &body[2 + hlen..];
    let Ok(req) = postcard::from_bytes::<Request>(hdr) else {
        return RefFrame::Bad;
    };
    let h = match req {
        Request::Stop if payload.is_empty() => return RefFrame::Stop,
        Request::Stop => return RefFrame::Bad,
        Request::Frame(h) => h,
    };
    let img = usize::from(shape.img_w) * usize::from(shape.img_h);
    if h.img_w != shape.img_w || h.img_h != shape.img_h || h.version != VERSION {
        return RefFrame::Bad;
    }
    let depth_bytes = match h.depth {
        DepthKind::Sparse => 2 * img,
        DepthKind::Points { n } => {
            let vals = n as u64 * 4;
            if vals > shape.points as u64 {
                return RefFrame::Bad;
            }
            vals as usize * 4
        }
    };
    if payload.len() != 3 * img + depth_bytes {
        return RefFrame::Bad;
    }
    let (image, depth) = payload.split_at(3 * img);
    RefFrame::Frame {
        header: h,
        image: image.to_vec(),
        depth: depth.to_vec(),
    }
}
