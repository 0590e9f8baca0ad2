//! Host side of the wire protocol (feature `std`): encode requests, decode answers.
//!
//! Used by the simulator tests and by `slcf fw-run`; it shares the framing code with the
//! firmware ([`crate::cobs`], [`crate::rle`]) so both ends cannot drift apart.

use crate::cobs::{DecodeError, Decoder, Encoder};
use crate::rle;
use crate::wire::{Answer, ByeMsg, ErrorMsg, FrameHeader, ReadyMsg, Request, ResultMsg, CRC32};
use std::fmt;

/// The depth part of a frame.
#[derive(Clone, Copy, Debug)]
pub enum DepthData<'a> {
    /// Sparse depth image, u16 in 1/256 m per image pixel.
    Sparse(&'a [u16]),
    /// LiDAR points, 4 f32 per point (x, y, z, remission).
    Points(&'a [f32]),
}

/// The decoded bytes of a request frame (length prefix, header, payload, CRC), before COBS.
/// Tests corrupt these to make bad frames.
pub fn request_bytes(req: &Request, image: &[u8], depth: Option<DepthData<'_>>) -> Vec<u8> {
    let hdr = postcard::to_stdvec(req).unwrap_or_default();
    let mut v = Vec::with_capacity(hdr.len() + image.len() + 8);
    v.extend_from_slice(&(hdr.len() as u16).to_le_bytes());
    v.extend_from_slice(&hdr);
    v.extend_from_slice(image);
    match depth {
        Some(DepthData::Sparse(d)) => d.iter().for_each(|x| v.extend_from_slice(&x.to_le_bytes())),
        Some(DepthData::Points(p)) => p.iter().for_each(|x| v.extend_from_slice(&x.to_le_bytes())),
        None => {}
    }
    let crc = CRC32.checksum(&v);
    v.extend_from_slice(&crc.to_le_bytes());
    v
}

/// COBS-encodes decoded bytes into one frame, delimiter included.
pub fn cobs_frame(decoded: &[u8]) -> Vec<u8> {
    let mut e = Encoder::new(Vec::with_capacity(decoded.len() + decoded.len() / 254 + 2));
    // Writing to a Vec cannot fail.
    let _ = e.write(decoded);
    let _ = e.finish();
    std::mem::take(e.inner_mut())
}

/// One complete frame request, COBS-framed.
pub fn encode_frame(h: &FrameHeader, image: &[u8], depth: DepthData<'_>) -> Vec<u8> {
    cobs_frame(&request_bytes(&Request::Frame(*h), image, Some(depth)))
}

/// The `Stop` request, COBS-framed.
pub fn encode_stop() -> Vec<u8> {
    cobs_frame(&request_bytes(&Request::Stop, &[], None))
}

/// A decoded answer of the firmware.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Decoded {
    /// Boot message.
    Ready(ReadyMsg),
    /// Result with its labels (RLE decoded, CRC checked).
    Result {
        /// The header.
        msg: ResultMsg,
        /// The raw labels.
        labels: Vec<u8>,
    },
    /// A rejected frame.
    Error(ErrorMsg),
    /// End of the session.
    Bye(ByeMsg),
}

/// Why an answer stream could not be decoded; `index` is the answer's position (0-based) and
/// `offset` the byte offset of its frame in the stream.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CodecError {
    /// Invalid COBS.
    Cobs {
        /// Answer index.
        index: usize,
        /// Byte offset of the frame.
        offset: usize,
    },
    /// The frame is shorter than its header says (or the stream ends inside a frame).
    Truncated {
        /// Answer index.
        index: usize,
        /// Byte offset of the frame.
        offset: usize,
    },
    /// Frame CRC mismatch.
    Crc {
        /// Answer index.
        index: usize,
        /// Byte offset of the frame.
        offset: usize,
    },
    /// The header is not a valid answer.
    Header {
        /// Answer index.
        index: usize,
        /// Byte offset of the frame.
        offset: usize,
    },
    /// The labels do not decode, or their CRC does not match.
    Labels {
        /// Answer index.
        index: usize,
        /// Frame number of the result.
        frame: u32,
    },
}

impl fmt::Display for CodecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CodecError::Cobs { index, offset } => {
                write!(f, "answer {index} at byte {offset}: bad COBS")
            }
            CodecError::Truncated { index, offset } => {
                write!(f, "answer {index} at byte {offset}: truncated")
            }
            CodecError::Crc { index, offset } => {
                write!(f, "answer {index} at byte {offset}: CRC mismatch")
            }
            CodecError::Header { index, offset } => {
                write!(f, "answer {index} at byte {offset}: bad header")
            }
            CodecError::Labels { index, frame } => {
                write!(
                    f,
                    "answer {index} (frame {frame}): labels do not decode or fail their CRC"
                )
            }
        }
    }
}

impl std::error::Error for CodecError {}

/// Decodes a whole answer stream (as written by the firmware).
pub fn decode_answers(stream: &[u8]) -> Result<Vec<Decoded>, CodecError> {
    let mut out = Vec::new();
    let mut offset = 0usize;
    let mut rest = stream;
    while !rest.is_empty() {
        let end = rest
            .iter()
            .position(|&b| b == 0)
            .map(|z| z + 1)
            .unwrap_or(rest.len());
        let (raw, tail) = rest.split_at(end);
        let index = out.len();
        let mut dec: Decoder<&[u8], 4096> = Decoder::new(raw);
        dec.begin_frame();
        let mut bytes = vec![0u8; raw.len()];
        let n = match dec.read_decoded(&mut bytes) {
            Ok(n) => n,
            Err(DecodeError::Cobs) => return Err(CodecError::Cobs { index, offset }),
            Err(_) => return Err(CodecError::Truncated { index, offset }),
        };
        bytes.truncate(n);
        if !bytes.is_empty() {
            out.push(decode_one(&bytes, index, offset)?);
        }
        offset += raw.len();
        rest = tail;
    }
    Ok(out)
}

fn decode_one(b: &[u8], index: usize, offset: usize) -> Result<Decoded, CodecError> {
    let trunc = CodecError::Truncated { index, offset };
    if b.len() < 6 {
        return Err(trunc);
    }
    let (body, crc) = b.split_at(b.len() - 4);
    let crc = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if CRC32.checksum(body) != crc {
        return Err(CodecError::Crc { index, offset });
    }
    let hlen = usize::from(u16::from_le_bytes([body[0], body[1]]));
    let hdr = body.get(2..2 + hlen).ok_or(trunc.clone())?;
    let payload = body.get(2 + hlen..).ok_or(trunc.clone())?;
    let ans: Answer =
        postcard::from_bytes(hdr).map_err(|_| CodecError::Header { index, offset })?;
    let need = match ans {
        Answer::Result(m) => m.rle_len as usize,
        _ => 0,
    };
    if payload.len() != need {
        return Err(trunc);
    }
    Ok(match ans {
        Answer::Ready(m) => Decoded::Ready(m),
        Answer::Error(m) => Decoded::Error(m),
        Answer::Bye(m) => Decoded::Bye(m),
        Answer::Result(msg) => {
            let bad = CodecError::Labels {
                index,
                frame: msg.frame,
            };
            let mut labels = vec![0u8; msg.n_labels as usize];
            rle::decode_into(payload, &mut labels).map_err(|_| bad.clone())?;
            if CRC32.checksum(&labels) != msg.labels_crc {
                return Err(bad);
            }
            Decoded::Result { msg, labels }
        }
    })
}
