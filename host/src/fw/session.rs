//! One `fw-run` session: frames to messages, the emulator run, the host reference, the
//! comparison.
//!
//! The requests are the first `frames` frames of a sequence from `start` (the first with
//! `seq_start`). With `inject_bad`, five broken variants of the second frame are sent before
//! it (truncated, wrong CRC, wrong image size, NaN pose, out of order), each of which must be
//! answered with its error, and the frames after them must still match the host. The host
//! reference is the `slcf-core` engine run directly on the same inputs ([`crate::frames`]), or
//! the firmware's fake inference when no model is given.

use std::path::{Path, PathBuf};
use std::time::Duration;

use slcf_core::graph::Engine;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_firmware::codec::{
    cobs_frame, decode_answers, encode_frame, encode_stop, request_bytes, Decoded, DepthData,
};
use slcf_firmware::infer::{FakeInference, FrameInput, Inference};
use slcf_firmware::wire::{
    ByeMsg, Calib, DepthKind, ErrorKind, FrameHeader, ReadyMsg, Request, TickUnit, CRC32, VERSION,
};

use super::qemu::{self, Target};
use super::FwError;
use crate::frames::{FrameData, SequenceInputs};
use crate::kitti::Dataset;
use crate::model_io::LoadedModel;

/// What to run.
#[derive(Clone, Debug)]
pub struct Options {
    /// The emulated target.
    pub target: Target,
    /// Dataset root (the folder holding `dataset/sequences`).
    pub data: PathBuf,
    /// Sequence name.
    pub seq: String,
    /// First frame.
    pub start: u32,
    /// Number of frames.
    pub frames: u32,
    /// int8 model of the target's configuration; `None`: the fake inference on both sides.
    pub model: Option<PathBuf>,
    /// Firmware ELF; `None`: found with [`qemu::find_elf`].
    pub elf: Option<PathBuf>,
    /// Send raw LiDAR points (projected on the target) instead of the sparse depth image.
    pub points: bool,
    /// Send broken frames before the second frame.
    pub inject_bad: bool,
    /// Emulator time limit.
    pub timeout: Duration,
    /// Keep the working files here (else a temporary folder, removed on success).
    pub keep: Option<PathBuf>,
}

/// One good frame's comparison.
#[derive(Clone, Debug)]
pub struct FrameReport {
    /// Frame number.
    pub frame: u32,
    /// The firmware's count for the inference step.
    pub ticks: u64,
    /// What it counts.
    pub unit: TickUnit,
    /// Its resolution.
    pub resolution: u32,
    /// Instructions of the step (= ticks: under `-icount shift=0` a cycle of the A53 PMU and a
    /// virtual nanosecond of the M7 timer are one instruction).
    pub instructions: u64,
    /// Instructions per multiply-accumulate of the configuration's convs.
    pub instr_per_mac: f64,
    /// Stack high-water after the step, bytes.
    pub stack_high_water: u32,
    /// Arena high-water reported by the firmware, bytes.
    pub arena_high_water: u32,
    /// CRC-32 of the firmware's labels.
    pub crc: u32,
    /// CRC-32 of the host's labels.
    pub host_crc: u32,
    /// Labels identical, byte for byte.
    pub identical: bool,
    /// Voxels that differ.
    pub differing: usize,
}

/// The result of a session.
#[derive(Clone, Debug)]
pub struct Report {
    /// The target.
    pub target: Target,
    /// The ELF that ran.
    pub elf: PathBuf,
    /// The firmware's boot message.
    pub ready: ReadyMsg,
    /// The good frames.
    pub frames: Vec<FrameReport>,
    /// Error answers received for the injected bad frames (kind, claimed frame).
    pub rejected: Vec<(ErrorKind, Option<u32>)>,
    /// The session summary.
    pub bye: ByeMsg,
    /// Multiply-accumulates per frame of the configuration.
    pub frame_macs: u64,
    /// The decoded defmt log (`None`: defmt-print not installed).
    pub defmt_log: Option<String>,
    /// QEMU's console output.
    pub console: String,
    /// Wall-clock seconds of the emulator run.
    pub wall_s: f64,
    /// Where the working files are (if kept).
    pub workdir: Option<PathBuf>,
}

impl Report {
    /// Frames whose labels are identical to the host's.
    pub fn identical(&self) -> usize {
        self.frames.iter().filter(|f| f.identical).count()
    }
}

/// The bad frames sent with `inject_bad`, and the error each must get.
fn bad_variants(h: &FrameHeader, image: &[u8], depth: DepthData<'_>) -> Vec<(Vec<u8>, ErrorKind)> {
    let mut v = Vec::new();
    let good = request_bytes(&Request::Frame(*h), image, Some(depth));
    v.push((cobs_frame(&good[..good.len() / 2]), ErrorKind::Truncated));
    let mut c = good.clone();
    let mid = c.len() / 2;
    c[mid] ^= 0x01;
    v.push((cobs_frame(&c), ErrorKind::Crc));
    let mut wide = *h;
    wide.img_w += 1;
    let px = usize::from(wide.img_w) * usize::from(wide.img_h);
    v.push((
        encode_frame(&wide, &vec![0; px * 3], DepthData::Sparse(&vec![0; px])),
        ErrorKind::ImageSize,
    ));
    let mut nan = *h;
    nan.pose[3] = f64::NAN;
    v.push((encode_frame(&nan, image, depth), ErrorKind::NonFinite));
    let mut ooo = *h;
    ooo.frame += 1;
    v.push((encode_frame(&ooo, image, depth), ErrorKind::OutOfOrder));
    v
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> FwError + '_ {
    move |source| FwError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn describe(c: &slcf_core::config::Config) -> String {
    format!(
        "img_div {} l1 1:{} ch {:?} {:?} init {:?}",
        c.img_div, c.l1_scale, c.ch, c.precision, c.init
    )
}

/// Runs a session: builds the requests, runs the firmware, runs the host reference, compares.
pub fn run(o: &Options) -> Result<Report, FwError> {
    let t = o.target;
    let cfg = t.config();
    let elf = match &o.elf {
        Some(p) => p.clone(),
        None => qemu::find_elf(t)?,
    };
    let data = Dataset::open(&o.data)?;
    let seq = SequenceInputs::open(&data, &o.seq)?;
    let kcalib = seq.sequence().calib()?;
    let calib = Calib {
        p2: kcalib.p2(),
        tr: kcalib.tr,
    };
    let loaded = o.model.as_deref().map(LoadedModel::load).transpose()?;
    if let Some(m) = &loaded {
        if !m.file().config().runs_on(&cfg) {
            return Err(FwError::ModelConfig {
                path: m.path().to_path_buf(),
                target: t.name(),
                got: describe(m.file().config()),
                want: describe(&cfg),
            });
        }
    }
    let model = loaded.as_ref().map(LoadedModel::file);

    // Requests, and the host inputs of the good frames.
    let mut stream = Vec::new();
    let mut expect: Vec<Option<ErrorKind>> = Vec::new();
    let mut good: Vec<(FrameHeader, FrameData)> = Vec::new();
    let img = cfg.image();
    for i in 0..o.frames {
        let frame = o.start + i;
        let fd = seq.load(&cfg, frame)?;
        let pose = seq.sequence().pose_of(&seq.poses, frame)?;
        let scan;
        let points: Vec<f32>;
        let depth = if o.points {
            scan = seq.sequence().scan(frame)?;
            points = scan.points.iter().flatten().copied().collect();
            DepthData::Points(&points)
        } else {
            DepthData::Sparse(&fd.sparse_depth)
        };
        let h = FrameHeader {
            version: VERSION,
            frame,
            seq_start: i == 0,
            img_w: img.w as u16,
            img_h: img.h as u16,
            depth: match depth {
                DepthData::Sparse(_) => DepthKind::Sparse,
                DepthData::Points(p) => DepthKind::Points {
                    n: (p.len() / 4) as u32,
                },
            },
            pose,
            calib,
        };
        if o.inject_bad && i == 1 {
            for (bytes, kind) in bad_variants(&h, &fd.image, depth) {
                stream.extend(bytes);
                expect.push(Some(kind));
            }
        }
        stream.extend(encode_frame(&h, &fd.image, depth));
        expect.push(None);
        good.push((h, fd));
    }
    stream.extend(encode_stop());

    // Working folder with the semihosting files.
    let workdir = match &o.keep {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!(
            "slcf-fw-{}-{}-{}",
            t.name(),
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0)
        )),
    };
    std::fs::create_dir_all(&workdir).map_err(io(&workdir))?;
    for f in ["answers.bin", "defmt.bin", "model.slcf"] {
        let _ = std::fs::remove_file(workdir.join(f));
    }
    let frames_path = workdir.join("frames.bin");
    std::fs::write(&frames_path, &stream).map_err(io(&frames_path))?;
    if let Some(p) = &o.model {
        let dst = workdir.join("model.slcf");
        std::fs::copy(p, &dst).map_err(io(&dst))?;
    }

    let qr = qemu::run(t, &elf, &workdir, o.timeout)?;
    if qr.status != Some(0) {
        return Err(FwError::FirmwareFailed {
            status: format!("{:?}", qr.status),
            workdir,
            tail: qr
                .output
                .chars()
                .rev()
                .take(400)
                .collect::<String>()
                .chars()
                .rev()
                .collect(),
        });
    }
    let answers_path = workdir.join("answers.bin");
    let raw = std::fs::read(&answers_path).map_err(io(&answers_path))?;
    let answers = decode_answers(&raw).map_err(|source| FwError::Decode {
        path: answers_path.clone(),
        source,
    })?;
    let defmt_log = qemu::decode_defmt(&elf, &workdir.join("defmt.bin"))?;

    // Host reference labels of the good frames.
    let host_labels = reference(&cfg, model, &seq, &good)?;

    // Walk the answers.
    let proto = |index: usize, what: String| FwError::Protocol { index, what };
    let mut it = answers.iter().enumerate();
    let ready = match it.next() {
        Some((_, Decoded::Ready(r))) => *r,
        other => {
            return Err(proto(
                0,
                format!("expected the boot message, got {other:?}"),
            ))
        }
    };
    let mut frames = Vec::new();
    let mut rejected = Vec::new();
    let mut g = 0usize;
    for want in &expect {
        let (index, a) = it
            .next()
            .ok_or_else(|| proto(answers.len(), "missing answer".into()))?;
        match (want, a) {
            (Some(kind), Decoded::Error(e)) if e.kind == *kind => rejected.push((e.kind, e.frame)),
            (None, Decoded::Result { msg, labels }) => {
                let (h, _) = &good[g];
                let host = &host_labels[g];
                if msg.frame != h.frame {
                    return Err(proto(
                        index,
                        format!("result for frame {}, expected {}", msg.frame, h.frame),
                    ));
                }
                let differing = if labels.len() == host.len() {
                    labels.iter().zip(host).filter(|(a, b)| a != b).count()
                } else {
                    labels.len().max(host.len())
                };
                let macs = cfg.frame_macs();
                frames.push(FrameReport {
                    frame: msg.frame,
                    ticks: msg.ticks,
                    unit: msg.tick_unit,
                    resolution: msg.tick_resolution,
                    instructions: msg.ticks,
                    instr_per_mac: msg.ticks as f64 / macs as f64,
                    stack_high_water: msg.stack_high_water,
                    arena_high_water: msg.arena_high_water,
                    crc: msg.labels_crc,
                    host_crc: CRC32.checksum(host),
                    identical: labels == host,
                    differing,
                });
                g += 1;
            }
            (w, a) => {
                return Err(proto(
                    index,
                    format!(
                        "expected {}, got {a:?}",
                        match w {
                            Some(k) => format!("error {k:?}"),
                            None => "a result".into(),
                        }
                    ),
                ))
            }
        }
    }
    let bye = match it.next() {
        Some((_, Decoded::Bye(b))) => *b,
        other => {
            return Err(proto(
                answers.len(),
                format!("expected the bye message, got {other:?}"),
            ))
        }
    };
    let keep = o.keep.is_some();
    if !keep {
        let _ = std::fs::remove_dir_all(&workdir);
    }
    Ok(Report {
        target: t,
        elf,
        ready,
        frames,
        rejected,
        bye,
        frame_macs: cfg.frame_macs(),
        defmt_log,
        console: qr.output,
        wall_s: qr.wall_s,
        workdir: keep.then_some(workdir),
    })
}

/// Labels of the good frames from the host: the core engine, or the fake.
fn reference(
    cfg: &slcf_core::config::Config,
    model: Option<&ModelFile<'_>>,
    seq: &SequenceInputs,
    good: &[(FrameHeader, FrameData)],
) -> Result<Vec<Vec<u8>>, FwError> {
    let mut out = Vec::new();
    match model {
        Some(m) => {
            let mut arena = vec![0u8; arena_len(cfg)];
            let first = good.first().map(|(h, _)| h.frame).unwrap_or(0);
            let mut e = Engine::new(m, &mut arena, &seq.camera).map_err(|e| FwError::Engine {
                frame: first,
                what: format!("{e:?}"),
            })?;
            for (i, (h, fd)) in good.iter().enumerate() {
                let l = e.step(&fd.inputs(i == 0)).map_err(|e| FwError::Engine {
                    frame: h.frame,
                    what: format!("{e:?}"),
                })?;
                out.push(l.to_vec());
            }
        }
        None => {
            let n = cfg.grid(0).len();
            let (mut state, mut labels) = (vec![0u8; n], vec![0u8; n]);
            let img = cfg.image();
            let mut f = FakeInference::new(
                &mut state,
                &mut labels,
                img.w as u16,
                img.h as u16,
                cfg.classes as u8,
            );
            for (h, fd) in good {
                let inp = FrameInput {
                    frame: h.frame,
                    seq_start: h.seq_start,
                    image_rgb: &fd.image,
                    sparse_depth: &fd.sparse_depth,
                    pose: &h.pose,
                    calib: &h.calib,
                };
                let s = f.step(&inp).map_err(|e| FwError::Engine {
                    frame: h.frame,
                    what: format!("{e:?}"),
                })?;
                out.push(s.labels.to_vec());
            }
        }
    }
    Ok(out)
}
