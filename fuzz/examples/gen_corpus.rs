//! Writes the seed corpora of the fuzz targets from real files:
//!
//! ```text
//! cargo run --release --example gen_corpus -- /work/shared/kitti-mini fuzz/corpus
//! ```
//!
//! Seeds are small on purpose (the committed corpus stays well under 2 MB): text files cut to
//! 20 lines, binary files to their first 4 KiB, a 48x16 crop of a real image, frames of a 4x3
//! image, tiny-config model files plus one SLCF-T int8 model.

use std::fs;
use std::path::{Path, PathBuf};

use slcf_core::config::{Config, Precision, LAYERS};
use slcf_core::model::TensorId;
use slcf_firmware::codec::{encode_frame, encode_stop, request_bytes, DepthData};
use slcf_firmware::wire::{self, DepthKind, FrameHeader, Request, VERSION};
use slcf_fuzz::TINY;
use slcf_host::kitti::image::{read_png, write_png, BitDepth, ColorType};
use slcf_host::kitti::poses::read_poses;
use slcf_host::kitti::Calib;
use slcf_host::model_io::{ModelWriter, TensorData};
use slcf_host::synth::random_f32_model;

type R<T> = Result<T, Box<dyn std::error::Error>>;

fn put(dir: &Path, name: &str, bytes: &[u8]) -> R<()> {
    fs::create_dir_all(dir)?;
    fs::write(dir.join(name), bytes)?;
    println!("{:>8} {}", bytes.len(), dir.join(name).display());
    Ok(())
}

fn head(bytes: &[u8], n: usize) -> &[u8] {
    &bytes[..n.min(bytes.len())]
}

fn head_lines(text: &str, n: usize) -> String {
    text.lines().take(n).map(|l| format!("{l}\n")).collect()
}

fn prefixed(sel: u8, bytes: &[u8]) -> Vec<u8> {
    let mut v = vec![sel];
    v.extend_from_slice(bytes);
    v
}

fn f16_model(cfg: Config) -> R<Vec<u8>> {
    let f32 = random_f32_model(&cfg, 3)?;
    let a = slcf_core::model::AlignedBytes::from_slice(&f32);
    let m = slcf_core::model::ModelFile::parse(a.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let cfg16 = Config {
        precision: Precision::F16,
        ..cfg
    };
    let mut w = ModelWriter::new(cfg16, None);
    let mut halves = Vec::new();
    for l in LAYERS {
        halves.push(
            m.weights_f32(l)
                .iter()
                .map(|&v| half::f16::from_f32(v))
                .collect::<Vec<_>>(),
        );
    }
    for (l, h) in LAYERS.iter().zip(&halves) {
        w.add(TensorId::Weight(*l), TensorData::F16(h));
        w.add(TensorId::Bias(*l), TensorData::F32(m.bias_f32(*l)));
    }
    w.add(TensorId::H1Init, TensorData::F32(m.init_f32(0)));
    w.add(TensorId::H2Init, TensorData::F32(m.init_f32(1)));
    Ok(w.finish().map_err(|e| format!("{e:?}"))?)
}

fn main() -> R<()> {
    let args: Vec<String> = std::env::args().collect();
    let root = PathBuf::from(args.get(1).ok_or("usage: gen_corpus KITTI_ROOT OUT_DIR")?);
    let out = PathBuf::from(args.get(2).ok_or("usage: gen_corpus KITTI_ROOT OUT_DIR")?);
    let seq = root.join("dataset/sequences/09");
    let seq03 = root.join("dataset/sequences/03");

    // kitti_text: real calib.txt (two drives), poses.txt and times.txt cut to 20 lines.
    let d = out.join("kitti_text");
    put(&d, "calib-09.txt", &fs::read(seq.join("calib.txt"))?)?;
    put(&d, "calib-03.txt", &fs::read(seq03.join("calib.txt"))?)?;
    let poses_txt = fs::read_to_string(seq.join("poses.txt"))?;
    put(
        &d,
        "poses-09-head.txt",
        head_lines(&poses_txt, 20).as_bytes(),
    )?;
    let times_txt = fs::read_to_string(seq.join("times.txt"))?;
    put(
        &d,
        "times-09-head.txt",
        head_lines(&times_txt, 20).as_bytes(),
    )?;

    // kitti_binary: selector byte + the first 4 KiB of real files; a 48x16 crop of a real image.
    let d = out.join("kitti_binary");
    let velo = fs::read(seq.join("velodyne/000000.bin"))?;
    put(&d, "0-velodyne-head", &prefixed(0, head(&velo, 4096)))?;
    let labels = fs::read(seq.join("labels/000000.label"))?;
    put(&d, "1-labels-head", &prefixed(1, head(&labels, 2048)))?;
    let inv = fs::read(seq.join("voxels/000000.invalid"))?;
    put(&d, "2-invalid-head", &prefixed(2, head(&inv, 4096)))?;
    let occ = fs::read(seq.join("voxels/000000.occluded"))?;
    put(&d, "3-occluded-head", &prefixed(3, head(&occ, 4096)))?;
    let bin = fs::read(seq.join("voxels/000000.bin"))?;
    put(&d, "4-voxel-bin-head", &prefixed(4, head(&bin, 4096)))?;
    let img = read_png(&seq.join("image_2/000000.png"))?.crop_top_left(48, 16)?;
    let tmp = std::env::temp_dir().join(format!("slcf-gen-corpus-{}.png", std::process::id()));
    img.write(&tmp)?;
    put(&d, "5-png-rgb-crop", &prefixed(5, &fs::read(&tmp)?))?;
    let grey: Vec<u8> = img.rgb.iter().step_by(3).copied().collect();
    write_png(&tmp, 48, 16, ColorType::Grayscale, BitDepth::Eight, &grey)?;
    put(&d, "6-png-grey-crop", &prefixed(6, &fs::read(&tmp)?))?;
    fs::remove_file(&tmp)?;

    // frame_decoder: set-up bytes (4x3 image, 8 points, raw link buffer / chunking) + frames
    // made by the firmware codec from a real pose, calibration, image crop and scan.
    let d = out.join("frame_decoder");
    let calib = Calib::read(&seq.join("calib.txt"))?;
    let poses = read_poses(&seq.join("poses.txt"))?;
    let small = img.crop_top_left(4, 3)?;
    let depth: Vec<u16> = (0..12u16)
        .map(|i| if i % 3 == 0 { 2560 + 97 * i } else { 0 })
        .collect();
    let pts: Vec<f32> = velo
        .chunks_exact(4)
        .take(20)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let mut h = FrameHeader {
        version: VERSION,
        frame: 0,
        seq_start: true,
        img_w: 4,
        img_h: 3,
        depth: DepthKind::Sparse,
        pose: poses[0],
        calib: wire::Calib {
            p2: calib.p2(),
            tr: calib.tr,
        },
    };
    let sparse = encode_frame(&h, &small.rgb, DepthData::Sparse(&depth));
    let mut hp = h;
    hp.frame = 1;
    hp.seq_start = false;
    hp.pose = poses[1];
    hp.depth = DepthKind::Points { n: 5 };
    let points = encode_frame(&hp, &small.rgb, DepthData::Points(&pts));
    let stop = encode_stop();
    let mut stream = Vec::new();
    stream.extend_from_slice(&sparse);
    stream.extend_from_slice(&points);
    stream.push(0);
    stream.extend_from_slice(&stop);
    // set-up: w = 1 + 3, h = 1 + 2, 8 points; byte 3 = link buffer | chunking << 2 | mode.
    put(&d, "stream-4096", &[&[3u8, 2, 8, 0][..], &stream].concat())?;
    put(
        &d,
        "stream-raw1-chunk3",
        &[&[3u8, 2, 8, 1 | 2 << 2][..], &stream].concat(),
    )?;
    put(
        &d,
        "sparse-raw64-chunk17",
        &[&[3u8, 2, 8, 3 | 3 << 2][..], &sparse].concat(),
    )?;
    // Structured mode: `len u16, body` records; the harness adds CRC and COBS.
    let mut rec = vec![3u8, 2, 8, 0x10 | 2];
    h.frame = 2;
    for (req, depth) in [
        (Request::Frame(h), Some(DepthData::Sparse(&depth))),
        (Request::Frame(hp), Some(DepthData::Points(&pts))),
        (Request::Stop, None),
    ] {
        let b = request_bytes(&req, &small.rgb, depth);
        let body = &b[..b.len() - 4];
        rec.extend_from_slice(&(body.len() as u16).to_le_bytes());
        rec.extend_from_slice(body);
    }
    put(&d, "structured-frames", &rec)?;

    // model_file: tiny f32 / f16 / int8 files (a few KiB) and the SLCF-T int8 model the engine
    // target runs.
    let d = out.join("model_file");
    let tiny32 = random_f32_model(&TINY, 5)?;
    put(&d, "tiny.f32.slcf", &tiny32)?;
    put(&d, "tiny.f16.slcf", &f16_model(TINY)?)?;
    put(
        &d,
        "tiny.int8.slcf",
        &slcf_fuzz::quantize_synthetic(&tiny32)?,
    )?;
    put(&d, "slcf-t.int8.slcf", slcf_fuzz::models().int8.as_bytes())?;

    // engine_step: deterministic pseudo-random inputs of a few lengths (the input is decoded
    // with `arbitrary::Unstructured`, so any bytes are a valid input).
    let d = out.join("engine_step");
    let mut x = 0x2545_F491_4F6C_DD1Du64;
    for (i, len) in [32usize, 96, 256, 700].into_iter().enumerate() {
        let v: Vec<u8> = (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 24) as u8
            })
            .collect();
        put(&d, &format!("random-{i}-{len}"), &v)?;
    }
    Ok(())
}
