//! The firmware frame loop on the host simulator: good frames give the reference labels, every
//! kind of bad frame gives an error answer, the loop goes on and the recurrent state survives.

use slcf_firmware::app::LoopConfig;
use slcf_firmware::codec::{
    cobs_frame, encode_frame, encode_stop, request_bytes, Decoded, DepthData,
};
use slcf_firmware::infer::{FakeInference, FrameInput, Inference};
use slcf_firmware::sim;
use slcf_firmware::wire::{Calib, DepthKind, ErrorKind, FrameHeader, Request, TickUnit, VERSION};

/// A 1/20-size image keeps the test fast; the loop only checks that sizes match the inference.
const W: u16 = 61;
const H: u16 = 18;
const LABELS: usize = 4096;
const CLASSES: u8 = 20;

/// Sequence 00 calibration (calib.txt of kitti-mini).
const CALIB: Calib = Calib {
    p2: [
        718.856,
        0.0,
        607.1928,
        45.38225,
        0.0,
        718.856,
        185.2157,
        -0.1130887,
        0.0,
        0.0,
        1.0,
        0.003779761,
    ],
    tr: [
        4.276802385584e-04,
        -9.999672484946e-01,
        -8.084491683471e-03,
        -1.198459927713e-02,
        -7.210626507497e-03,
        8.081198471645e-03,
        -9.999413164504e-01,
        -5.403984729748e-02,
        9.999738645903e-01,
        4.859485810390e-04,
        -7.206933692422e-03,
        -2.921968648686e-01,
    ],
};

fn header(frame: u32, seq_start: bool) -> FrameHeader {
    FrameHeader {
        version: VERSION,
        frame,
        seq_start,
        img_w: W,
        img_h: H,
        depth: DepthKind::Sparse,
        pose: [
            1.0,
            0.0,
            0.0,
            0.01 * frame as f64,
            0.0,
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.8 * frame as f64,
        ],
        calib: CALIB,
    }
}

struct Frame {
    h: FrameHeader,
    image: Vec<u8>,
    depth: Vec<u16>,
}

fn frame(n: u32, seq_start: bool) -> Frame {
    let px = W as usize * H as usize;
    let image = (0..px * 3)
        .map(|i| (i as u32 * 31 + n * 17) as u8)
        .collect();
    let depth = (0..px)
        .map(|i| {
            if i.is_multiple_of(5) {
                (i as u32 * 97 + n * 1000) as u16
            } else {
                0
            }
        })
        .collect();
    Frame {
        h: header(n, seq_start),
        image,
        depth,
    }
}

fn enc(f: &Frame) -> Vec<u8> {
    encode_frame(&f.h, &f.image, DepthData::Sparse(&f.depth))
}

fn decoded(f: &Frame) -> Vec<u8> {
    request_bytes(
        &Request::Frame(f.h),
        &f.image,
        Some(DepthData::Sparse(&f.depth)),
    )
}

/// Labels the fake gives for a sequence of frames run in order from a reset.
fn reference(frames: &[&Frame]) -> Vec<Vec<u8>> {
    let mut state = vec![0u8; LABELS];
    let mut labels = vec![0u8; LABELS];
    let mut inf = FakeInference::new(&mut state, &mut labels, W, H, CLASSES);
    let mut out = Vec::new();
    for f in frames {
        let input = FrameInput {
            frame: f.h.frame,
            seq_start: f.h.seq_start,
            image_rgb: &f.image,
            sparse_depth: &f.depth,
            pose: &f.h.pose,
            calib: &f.h.calib,
        };
        out.push(inf.step(&input).unwrap().labels.to_vec());
    }
    out
}

/// What an answer should be: a result for frame n, or an error of a kind.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Want {
    Ok(u32),
    Err(ErrorKind, Option<u32>),
}

fn run(stream: Vec<u8>, chunk: usize) -> (Vec<Decoded>, sim::SimRun) {
    let mut state = vec![0u8; LABELS];
    let mut labels = vec![0u8; LABELS];
    let inf = FakeInference::new(&mut state, &mut labels, W, H, CLASSES);
    let r = sim::run(inf, stream, chunk, 0, LoopConfig { min_idle_ns: 1000 });
    let answers = r.answers.clone().expect("answers decode");
    (answers, r)
}

#[test]
fn bad_frames_between_good_ones_get_errors_and_the_state_survives() {
    let good: Vec<Frame> = (0..7).map(|n| frame(n, n == 0)).collect();
    let want_labels = reference(&good.iter().collect::<Vec<_>>());

    let mut stream = Vec::new();
    let mut want = Vec::new();
    let mut push = |bytes: Vec<u8>, w: Option<Want>| {
        stream.extend(bytes);
        want.extend(w);
    };
    // A frame before any sequence start.
    push(
        enc(&frame(0, false)),
        Some(Want::Err(ErrorKind::NoSequence, Some(0))),
    );
    push(enc(&good[0]), Some(Want::Ok(0)));
    // Truncated: a well-formed frame that ends in the middle of the image.
    let t = decoded(&good[1]);
    push(
        cobs_frame(&t[..t.len() / 2]),
        Some(Want::Err(ErrorKind::Truncated, Some(1))),
    );
    // Cut on the link: the COBS bytes end inside a block, then the next delimiter.
    let mut t = enc(&good[1]);
    t.truncate(t.len() / 2);
    t.push(0);
    push(t, Some(Want::Err(ErrorKind::Cobs, Some(1))));
    push(enc(&good[1]), Some(Want::Ok(1)));
    // Wrong CRC: one payload bit flipped.
    let mut c = decoded(&good[2]);
    let mid = c.len() / 2;
    c[mid] ^= 0x10;
    push(cobs_frame(&c), Some(Want::Err(ErrorKind::Crc, Some(2))));
    push(enc(&good[2]), Some(Want::Ok(2)));
    // Wrong sizes, with a valid CRC: image one column wider, and too few depth values.
    let mut wide = frame(3, false);
    wide.h.img_w = W + 1;
    wide.image = vec![1; (W as usize + 1) * H as usize * 3];
    wide.depth = vec![0; (W as usize + 1) * H as usize];
    push(enc(&wide), Some(Want::Err(ErrorKind::ImageSize, Some(3))));
    let mut short_depth = frame(3, false);
    short_depth.depth.pop();
    push(
        enc(&short_depth),
        Some(Want::Err(ErrorKind::Truncated, Some(3))),
    );
    push(enc(&good[3]), Some(Want::Ok(3)));
    // NaN pose, and a non-rigid pose.
    let mut nan = frame(4, false);
    nan.h.pose[5] = f64::NAN;
    push(enc(&nan), Some(Want::Err(ErrorKind::NonFinite, Some(4))));
    let mut skew = frame(4, false);
    skew.h.pose[0] = 1.5;
    push(enc(&skew), Some(Want::Err(ErrorKind::NotRigid, Some(4))));
    push(enc(&good[4]), Some(Want::Ok(4)));
    // Out of order: a skipped frame and a repeated one.
    push(
        enc(&frame(6, false)),
        Some(Want::Err(ErrorKind::OutOfOrder, Some(6))),
    );
    push(
        enc(&good[4]),
        Some(Want::Err(ErrorKind::OutOfOrder, Some(4))),
    );
    // Bad COBS (the delimiter inside a block), a header that is not a request, bytes after the
    // CRC, a new calibration without seq_start, an unknown version.
    push(vec![9, 1, 2, 3, 0], Some(Want::Err(ErrorKind::Cobs, None)));
    let mut junk = vec![3u8, 0, 0xFF, 0xFF, 0xFF];
    let crc = slcf_firmware::wire::CRC32.checksum(&junk);
    junk.extend_from_slice(&crc.to_le_bytes());
    push(cobs_frame(&junk), Some(Want::Err(ErrorKind::Header, None)));
    let mut over = decoded(&good[5]);
    over.push(7);
    push(
        cobs_frame(&over),
        Some(Want::Err(ErrorKind::Overlong, Some(5))),
    );
    let mut recal = frame(5, false);
    recal.h.calib.p2[0] = 700.0;
    push(
        enc(&recal),
        Some(Want::Err(ErrorKind::CalibChanged, Some(5))),
    );
    let mut v2 = frame(5, false);
    v2.h.version = VERSION + 1;
    push(enc(&v2), Some(Want::Err(ErrorKind::Version, Some(5))));
    // Idle delimiters between frames are ignored.
    push(vec![0, 0], None);
    push(enc(&good[5]), Some(Want::Ok(5)));
    push(enc(&good[6]), Some(Want::Ok(6)));
    // A new sequence from frame 0 again: the state is reset.
    push(enc(&good[0]), Some(Want::Ok(0)));
    stream.extend(encode_stop());

    for chunk in [1usize, 7, 4096] {
        let (answers, r) = run(stream.clone(), chunk);
        assert!(
            matches!(answers.first(), Some(Decoded::Ready(m)) if m.img_w == W && m.n_labels == LABELS as u32)
        );
        let Some(Decoded::Bye(bye)) = answers.last() else {
            panic!("no bye: {:?}", answers.last())
        };
        let body = &answers[1..answers.len() - 1];
        assert_eq!(body.len(), want.len(), "chunk {chunk}");
        let mut ok = 0;
        for (i, (a, w)) in body.iter().zip(&want).enumerate() {
            match (a, w) {
                (Decoded::Result { msg, labels }, Want::Ok(n)) => {
                    assert_eq!(msg.frame, *n, "answer {i}");
                    let expect = if i == body.len() - 1 {
                        &want_labels[0]
                    } else {
                        &want_labels[*n as usize]
                    };
                    assert_eq!(labels, expect, "labels of frame {n} (answer {i})");
                    assert_eq!(msg.tick_unit, TickUnit::Nanoseconds);
                    assert_eq!(msg.arena_high_water, 2 * LABELS as u32);
                    ok += 1;
                }
                (Decoded::Error(e), Want::Err(kind, frame)) => {
                    assert_eq!((e.kind, e.frame), (*kind, *frame), "answer {i}");
                    if *kind == ErrorKind::OutOfOrder {
                        assert_eq!(e.detail, 5, "expected frame 5 next");
                    }
                }
                _ => panic!("answer {i}: got {a:?}, want {w:?}"),
            }
        }
        assert_eq!(bye.frames_ok, ok);
        assert_eq!(bye.frames_rejected as usize, want.len() - ok as usize);
        let s = r.summary.unwrap();
        assert!(s.stopped);
        // One busy pulse per inference, low at the end; one idle delay per request.
        assert_eq!((r.pin.rises, r.pin.falls, r.pin.high), (ok, ok, false));
        assert_eq!(r.delay_ns, 1000 * want.len() as u64);
    }
}

#[test]
fn end_of_input_inside_a_frame_is_truncated_and_the_loop_ends_cleanly() {
    let f = frame(0, true);
    let mut stream = enc(&f);
    let cut = enc(&frame(1, false));
    stream.extend_from_slice(&cut[..cut.len() / 3]);
    let (answers, r) = run(stream, 64);
    assert!(matches!(answers[1], Decoded::Result { .. }));
    assert!(matches!(answers[2], Decoded::Error(e) if e.kind == ErrorKind::Truncated));
    assert!(matches!(answers[3], Decoded::Bye(b) if b.frames_ok == 1 && b.frames_rejected == 1));
    assert!(!r.summary.unwrap().stopped);
}

#[test]
fn lidar_points_are_projected_like_a_sparse_depth_image() {
    // Two points in front of the car; the same frame as points and as the core's projection.
    let points: Vec<f32> = vec![
        10.0, 0.5, -0.2, 0.3, 25.0, -3.0, 0.4, 0.1, -5.0, 0.0, 0.0, 0.2,
    ];
    // Full SLCF-T-sized image so that image space matches the crop / 2 rule.
    let (w, h) = (610u16, 185u16);
    let px = w as usize * h as usize;
    let mut hdr = header(0, true);
    hdr.img_w = w;
    hdr.img_h = h;
    hdr.depth = DepthKind::Points { n: 3 };
    let image: Vec<u8> = (0..px * 3).map(|i| i as u8).collect();
    let cam = slcf_core::camera::Camera::new(&CALIB.p2, &CALIB.tr).unwrap();
    let mut depth = vec![0u16; px];
    let st = slcf_core::sparse_depth::project_scan(&cam, &points, 2, &mut depth).unwrap();
    assert_eq!(st.projected, 2);

    let mut s1 = encode_frame(&hdr, &image, DepthData::Points(&points));
    let mut hdr2 = hdr;
    hdr2.depth = DepthKind::Sparse;
    s1.extend(encode_frame(&hdr2, &image, DepthData::Sparse(&depth)));
    // Too many points for the buffer.
    let mut hdr3 = hdr;
    hdr3.depth = DepthKind::Points { n: 5 };
    s1.extend(encode_frame(&hdr3, &image, DepthData::Points(&[0.0; 20])));

    let mut state = vec![0u8; LABELS];
    let mut labels = vec![0u8; LABELS];
    let inf = FakeInference::new(&mut state, &mut labels, w, h, CLASSES);
    let r = sim::run(inf, s1, 4096, 4, LoopConfig::default());
    let a = r.answers.unwrap();
    let (Decoded::Result { labels: l1, .. }, Decoded::Result { labels: l2, .. }) = (&a[1], &a[2])
    else {
        panic!("{a:?}")
    };
    assert_eq!(l1, l2, "points and their projection give the same labels");
    assert!(matches!(a[3], Decoded::Error(e) if e.kind == ErrorKind::DepthSize && e.detail == 16));
}
