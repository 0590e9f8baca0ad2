//! The firmware's receive path (COBS framing, length prefix, postcard header, payload, CRC):
//! `slcf_firmware::rx::Receiver` reading a fuzzed byte stream until `Closed`.
//!
//! Input: 4 bytes of set-up (expected image width and height, 1..=8 each; points capacity,
//! 0..=15 points; link buffer size, read chunking and mode), then the raw link bytes, or in
//! structured mode (`byte3 & 0x10`) length-prefixed frame bodies that get a correct CRC and
//! COBS framing from the harness.
//!
//! Oracle: an independent reference decoder (`slcf_fuzz::reference_frame`) splits the stream at
//! its delimiters. Each delimited frame that does not decode to zero bytes yields exactly one
//! `Frame`/`Stop`/`Rejected`, and `Frame`/`Stop` exactly when the reference accepts it, with the
//! same header and payload in the buffers; raw bytes after the last delimiter are one `Rejected`
//! (an unterminated frame is never accepted). The receiver never panics, never reports a link
//! failure on a link that cannot fail, and `Closed` is final.
#![no_main]

use libfuzzer_sys::fuzz_target;
use slcf_firmware::codec::cobs_frame;
use slcf_firmware::rx::{FrameBuffers, Received, Receiver};
use slcf_firmware::wire::{DepthKind, CRC32};
use slcf_fuzz::{cobs_decode, reference_frame, RefFrame, RxShape};

/// A byte link handing out at most `chunk` bytes per read (exercises partial reads).
struct Chunked<'a> {
    data: &'a [u8],
    chunk: usize,
}

impl embedded_io::ErrorType for Chunked<'_> {
    type Error = core::convert::Infallible;
}

impl embedded_io::Read for Chunked<'_> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let n = buf.len().min(self.chunk).min(self.data.len());
        buf[..n].copy_from_slice(&self.data[..n]);
        self.data = &self.data[n..];
        Ok(n)
    }
}

#[allow(clippy::large_enum_variant)]
#[derive(Debug, PartialEq)]
enum Want {
    Ref(RefFrame),
    Truncated,
}

fn expected(stream: &[u8], shape: RxShape) -> Vec<Want> {
    let mut out = Vec::new();
    let mut pieces: Vec<&[u8]> = stream.split(|&b| b == 0).collect();
    // The piece after the last delimiter is unterminated.
    let tail = pieces.pop().unwrap_or(&[]);
    for p in pieces {
        if p.is_empty() {
            continue;
        }
        match cobs_decode(p) {
            Some(d) if d.is_empty() => {}
            Some(d) => out.push(Want::Ref(reference_frame(&d, shape))),
            None => out.push(Want::Ref(RefFrame::Bad)),
        }
    }
    if !tail.is_empty() {
        out.push(Want::Truncated);
    }
    out
}

fn run<const RAW: usize>(stream: &[u8], chunk: usize, shape: RxShape) {
    let img = usize::from(shape.img_w) * usize::from(shape.img_h);
    let mut image = vec![0xA5u8; 3 * img];
    let mut depth = vec![0xA5A5u16; img];
    let mut points = vec![f32::from_bits(0xA5A5_A5A5); shape.points];
    let mut rx: Receiver<_, RAW> = Receiver::new(Chunked {
        data: stream,
        chunk,
    });
    let want = expected(stream, shape);
    let mut got = 0usize;
    loop {
        let mut bufs = FrameBuffers {
            image: &mut image,
            depth: &mut depth,
            points: &mut points,
        };
        let r = match rx.next(&mut bufs, shape.img_w, shape.img_h) {
            Ok(r) => r,
            Err(e) => panic!("link failure on an infallible link: {e:?}"),
        };
        if r == Received::Closed {
            break;
        }
        let w = want.get(got);
        got += 1;
        assert!(got <= want.len(), "more outcomes than frames: {r:?}");
        match (w, r) {
            // Cut before its CRC it is Truncated; with a wrong CRC already read it may be Crc.
            (Some(Want::Truncated), Received::Rejected(_)) => {}
            (Some(Want::Ref(RefFrame::Bad)), Received::Rejected(_)) => {}
            (Some(Want::Ref(RefFrame::Stop)), Received::Stop) => {}
            (
                Some(Want::Ref(RefFrame::Frame {
                    header,
                    image: ri,
                    depth: rd,
                })),
                Received::Frame(h),
            ) => {
                // Bitwise (NaN poses compare unequal as floats).
                assert_eq!(
                    postcard::to_stdvec(&h).ok(),
                    postcard::to_stdvec(header).ok()
                );
                assert_eq!(&image, ri, "image payload");
                let bytes: Vec<u8> = match h.depth {
                    DepthKind::Sparse => depth.iter().flat_map(|v| v.to_le_bytes()).collect(),
                    DepthKind::Points { .. } => points
                        .iter()
                        .take(rd.len() / 4)
                        .flat_map(|v| v.to_bits().to_le_bytes())
                        .collect(),
                };
                assert_eq!(&bytes, rd, "depth payload");
            }
            (w, r) => panic!("outcome {}: expected {w:?}, receiver said {r:?}", got - 1),
        }
    }
    assert_eq!(got, want.len(), "frames without an outcome: {want:?}");
    let mut bufs = FrameBuffers {
        image: &mut image,
        depth: &mut depth,
        points: &mut points,
    };
    assert_eq!(
        rx.next(&mut bufs, shape.img_w, shape.img_h).ok(),
        Some(Received::Closed),
        "Closed is final"
    );
}

/// Structured mode: the input is `len: u16 LE, body[len]` records; each body gets its correct
/// CRC and COBS framing, so that mutations reach the header and size checks behind the CRC.
fn frames_with_crc(mut r: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while r.len() >= 2 {
        let n = usize::from(u16::from_le_bytes([r[0], r[1]]) % 2048).min(r.len() - 2);
        let body = &r[2..2 + n];
        r = &r[2 + n..];
        let mut v = body.to_vec();
        v.extend_from_slice(&CRC32.checksum(body).to_le_bytes());
        out.extend(cobs_frame(&v));
    }
    out
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let shape = RxShape {
        img_w: 1 + u16::from(data[0] % 8),
        img_h: 1 + u16::from(data[1] % 8),
        points: 4 * usize::from(data[2] % 16),
    };
    let chunk = [usize::MAX, 1, 3, 17][usize::from(data[3] >> 2) % 4];
    let framed;
    let stream = if data[3] & 0x10 != 0 {
        framed = frames_with_crc(&data[4..]);
        &framed[..]
    } else {
        &data[4..]
    };
    match data[3] % 4 {
        0 => run::<4096>(stream, chunk, shape),
        1 => run::<1>(stream, chunk, shape),
        2 => run::<5>(stream, chunk, shape),
        _ => run::<64>(stream, chunk, shape),
    }
});
