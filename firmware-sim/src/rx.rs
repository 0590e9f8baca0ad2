//! Receiving requests: COBS frames decoded straight into the firmware's static buffers, with
//! every size checked against the header before a byte is stored, and the CRC checked before a
//! frame is handed on.
//!
//! Which error a broken frame gets: a frame that ends early is [`ErrorKind::Truncated`]; a frame
//! whose header does not decode or whose sizes do not fit is read to its end anyway and its CRC
//! checked, so a corrupted frame reports [`ErrorKind::Crc`] and only an intact but wrong frame
//! reports [`ErrorKind::Header`] / [`ErrorKind::ImageSize`] / [`ErrorKind::DepthSize`].

use crate::cobs::{DecodeError, Decoder};
use crate::wire::{
    DepthKind, ErrorKind, FrameHeader, Request, CRC32, CRC_LEN, LEN_PREFIX, MAX_HEADER_LEN, VERSION,
};
use embedded_io::Read;

/// The static buffers a frame payload is received into.
pub struct FrameBuffers<'a> {
    /// RGB u8 HWC; exactly `img_w * img_h * 3` bytes of the model's image.
    pub image: &'a mut [u8],
    /// Sparse depth, u16 per pixel; exactly `img_w * img_h` values.
    pub depth: &'a mut [u16],
    /// LiDAR points, 4 f32 per point; any multiple of 4 (may be empty: points not accepted).
    pub points: &'a mut [f32],
}

/// A frame rejected by the receiver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rejected {
    /// Frame number the header claimed, if it decoded.
    pub frame: Option<u32>,
    /// Why.
    pub kind: ErrorKind,
    /// Kind-specific detail (see [`ErrorKind`]).
    pub detail: u32,
}

/// What [`Receiver::next`] got.
// Headers are moved by value on purpose (no heap); 312 bytes once per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Received {
    /// A complete frame with a good CRC; its payload is in the buffers. Fields other than
    /// sizes and version are not validated yet.
    Frame(FrameHeader),
    /// The host ended the session.
    Stop,
    /// A broken frame (already skipped to its end).
    Rejected(Rejected),
    /// The link closed (end of input) between frames.
    Closed,
}

/// The link failed: the loop cannot go on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LinkFailed;

/// Request receiver over a byte link, with `RAW` bytes of link buffering.
pub struct Receiver<R, const RAW: usize> {
    dec: Decoder<R, RAW>,
}

type Digest = crc::Digest<'static, u32>;

/// Internal outcome of one read step.
enum Fail {
    Link,
    /// End of input in the middle of a frame.
    Eof,
    Reject(Rejected),
}

fn rej(frame: Option<u32>, kind: ErrorKind, detail: u32) -> Fail {
    Fail::Reject(Rejected {
        frame,
        kind,
        detail,
    })
}

impl<R: Read, const RAW: usize> Receiver<R, RAW> {
    /// Wraps a link.
    pub fn new(link: R) -> Self {
        Self {
            dec: Decoder::new(link),
        }
    }

    /// Reads exactly `out.len()` decoded bytes of the current frame and feeds them to `crc`.
    fn read_exact(
        &mut self,
        out: &mut [u8],
        crc: &mut Digest,
        frame: Option<u32>,
    ) -> Result<(), Fail> {
        let n = self.dec.read_decoded(out).map_err(|e| map_dec(e, frame))?;
        if n < out.len() {
            return Err(rej(frame, ErrorKind::Truncated, 0));
        }
        crc.update(out);
        Ok(())
    }

    /// Reads the CRC and the delimiter that must follow it.
    fn finish(&mut self, crc: Digest, frame: Option<u32>) -> Result<(), Fail> {
        let mut c = [0u8; CRC_LEN];
        let n = self
            .dec
            .read_decoded(&mut c)
            .map_err(|e| map_dec(e, frame))?;
        if n < CRC_LEN {
            return Err(rej(frame, ErrorKind::Truncated, 0));
        }
        if u32::from_le_bytes(c) != crc.finalize() {
            return Err(rej(frame, ErrorKind::Crc, 0));
        }
        let mut extra = [0u8; 1];
        if self
            .dec
            .read_decoded(&mut extra)
            .map_err(|e| map_dec(e, frame))?
            != 0
        {
            return Err(rej(frame, ErrorKind::Overlong, 0));
        }
        Ok(())
    }

    /// Reads the rest of a frame that cannot be stored, checking its CRC: a bad CRC replaces
    /// `why` (the frame was corrupted, not wrong).
    fn drain_checked(&mut self, mut crc: Digest, why: Rejected) -> Fail {
        // The last CRC_LEN decoded bytes are the CRC: keep them in a delay line.
        let mut tail = [0u8; CRC_LEN];
        let mut have = 0usize;
        let mut chunk = [0u8; 64];
        loop {
            let n = match self.dec.read_decoded(&mut chunk) {
                Ok(n) => n,
                Err(e) => return map_dec(e, why.frame),
            };
            for &b in chunk.get(..n).unwrap_or(&[]) {
                if have == CRC_LEN {
                    crc.update(&tail[..1]);
                    tail.rotate_left(1);
                    tail[CRC_LEN - 1] = b;
                } else {
                    tail[have] = b;
                    have += 1;
                }
            }
            if n < chunk.len() {
                break;
            }
        }
        if have < CRC_LEN || u32::from_le_bytes(tail) != crc.finalize() {
            return rej(why.frame, ErrorKind::Crc, 0);
        }
        Fail::Reject(why)
    }

    /// Receives the next request into `bufs`. Empty frames (bare delimiters, used to resync)
    /// are skipped. Only a failing link is an error; every broken frame is `Rejected`.
    pub fn next(
        &mut self,
        bufs: &mut FrameBuffers<'_>,
        img_w: u16,
        img_h: u16,
    ) -> Result<Received, LinkFailed> {
        loop {
            self.dec.begin_frame();
            let mut lp = [0u8; LEN_PREFIX];
            let got = match self.dec.read_decoded(&mut lp) {
                Ok(n) => n,
                // The input ended inside a frame's first bytes (found by `fuzz/`, target
                // frame_decoder): as truncated as a frame cut later; `Closed` comes next call.
                Err(DecodeError::Eof) if self.dec.started() => {
                    return Ok(Received::Rejected(Rejected {
                        frame: None,
                        kind: ErrorKind::Truncated,
                        detail: 0,
                    }))
                }
                Err(DecodeError::Eof) => return Ok(Received::Closed),
                Err(DecodeError::Link(_)) => return Err(LinkFailed),
                Err(DecodeError::Cobs) => {
                    return Ok(Received::Rejected(Rejected {
                        frame: None,
                        kind: ErrorKind::Cobs,
                        detail: 0,
                    }))
                }
            };
            if got == 0 && self.dec.ended() {
                continue;
            }
            let r = if got < LEN_PREFIX {
                Err(rej(None, ErrorKind::Truncated, 0))
            } else {
                self.frame_body(lp, bufs, img_w, img_h)
            };
            return match r {
                Ok(rx) => Ok(rx),
                Err(Fail::Link) => Err(LinkFailed),
                Err(Fail::Eof) => Ok(Received::Rejected(Rejected {
                    frame: None,
                    kind: ErrorKind::Truncated,
                    detail: 0,
                })),
                Err(Fail::Reject(why)) => match self.dec.skip_to_delimiter() {
                    Ok(()) | Err(DecodeError::Eof) => Ok(Received::Rejected(why)),
                    Err(_) => Err(LinkFailed),
                },
            };
        }
    }

    fn frame_body(
        &mut self,
        lp: [u8; LEN_PREFIX],
        bufs: &mut FrameBuffers<'_>,
        img_w: u16,
        img_h: u16,
    ) -> Result<Received, Fail> {
        let mut crc = CRC32.digest();
        crc.update(&lp);
        let hlen = usize::from(u16::from_le_bytes(lp));
        if hlen == 0 || hlen > MAX_HEADER_LEN {
            let why = Rejected {
                frame: None,
                kind: ErrorKind::HeaderLen,
                detail: 0,
            };
            return Err(self.drain_checked(crc, why));
        }
        let mut header = [0u8; MAX_HEADER_LEN];
        let hbuf = header
            .get_mut(..hlen)
            .ok_or(rej(None, ErrorKind::HeaderLen, 0))?;
        self.read_exact(hbuf, &mut crc, None)?;
        let req = match postcard::from_bytes::<Request>(hbuf) {
            Ok(r) => r,
            Err(_) => {
                let why = Rejected {
                    frame: None,
                    kind: ErrorKind::Header,
                    detail: 0,
                };
                return Err(self.drain_checked(crc, why));
            }
        };
        let h = match req {
            Request::Stop => {
                self.finish(crc, None)?;
                return Ok(Received::Stop);
            }
            Request::Frame(h) => h,
        };
        let f = Some(h.frame);
        // Sizes first: nothing is stored unless it fits exactly.
        if h.img_w != img_w || h.img_h != img_h || h.image_bytes() != bufs.image.len() {
            let detail = u32::from(img_w) << 16 | u32::from(img_h);
            let why = Rejected {
                frame: f,
                kind: ErrorKind::ImageSize,
                detail,
            };
            return Err(self.drain_checked(crc, why));
        }
        let cap = match h.depth {
            DepthKind::Sparse => bufs.depth.len(),
            DepthKind::Points { .. } => bufs.points.len(),
        };
        let need = h
            .depth_values()
            .filter(|&n| n <= cap && (h.depth != DepthKind::Sparse || n == cap));
        let Some(need) = need else {
            let detail = u32::try_from(cap).unwrap_or(u32::MAX);
            let why = Rejected {
                frame: f,
                kind: ErrorKind::DepthSize,
                detail,
            };
            return Err(self.drain_checked(crc, why));
        };
        let depth_bytes: &mut [u8] = match h.depth {
            DepthKind::Sparse => bytemuck::cast_slice_mut(&mut *bufs.depth),
            DepthKind::Points { .. } => bytemuck::cast_slice_mut(&mut *bufs.points),
        };
        let elem = match h.depth {
            DepthKind::Sparse => 2,
            DepthKind::Points { .. } => 4,
        };
        let dbuf = depth_bytes
            .get_mut(..need * elem)
            .ok_or(rej(f, ErrorKind::DepthSize, 0))?;
        self.read_exact(bufs.image, &mut crc, f)?;
        self.read_exact(dbuf, &mut crc, f)?;
        self.finish(crc, f)?;
        // Little-endian on the wire: fix the byte order on a big-endian target.
        if cfg!(target_endian = "big") {
            bufs.depth.iter_mut().for_each(|d| *d = u16::from_le(*d));
            bufs.points
                .iter_mut()
                .for_each(|p| *p = f32::from_bits(u32::from_le(p.to_bits())));
        }
        if h.version != VERSION {
            return Err(rej(f, ErrorKind::Version, u32::from(h.version)));
        }
        Ok(Received::Frame(h))
    }
}

fn map_dec<E>(e: DecodeError<E>, frame: Option<u32>) -> Fail {
    match e {
        DecodeError::Link(_) => Fail::Link,
        DecodeError::Eof => Fail::Eof,
        DecodeError::Cobs => rej(frame, ErrorKind::Cobs, 0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcomes<const RAW: usize>(stream: &[u8]) -> Vec<Received> {
        let (mut image, mut depth, mut points) = ([0u8; 3], [0u16; 1], [0f32; 4]);
        let mut rx: Receiver<&[u8], RAW> = Receiver::new(stream);
        let mut out = Vec::new();
        for _ in 0..stream.len() + 2 {
            let mut bufs = FrameBuffers {
                image: &mut image,
                depth: &mut depth,
                points: &mut points,
            };
            let r = rx.next(&mut bufs, 1, 1).unwrap();
            out.push(r);
            if r == Received::Closed {
                break;
            }
        }
        out
    }

    const TRUNCATED: Received = Received::Rejected(Rejected {
        frame: None,
        kind: ErrorKind::Truncated,
        detail: 0,
    });

    /// Regression (fuzz/corpus/frame_decoder/regress-eof-in-first-block): the input ended
    /// after one block code (`0x40`, promising 63 bytes); the receiver said `Closed` and the
    /// cut frame went unreported, while a frame cut after its length prefix was `Truncated`.
    #[test]
    fn end_of_input_inside_the_length_prefix_is_truncated() {
        assert_eq!(outcomes::<64>(&[0x40]), [TRUNCATED, Received::Closed]);
        assert_eq!(outcomes::<1>(&[0x03, 0x11]), [TRUNCATED, Received::Closed]);
        assert_eq!(outcomes::<64>(&[0x01]), [TRUNCATED, Received::Closed]);
        // Cut after the prefix: already truncated before the fix.
        assert_eq!(
            outcomes::<64>(&[0x04, 1, 2, 3]),
            [TRUNCATED, Received::Closed]
        );
        // Bare delimiters and a clean end are not frames.
        assert_eq!(outcomes::<64>(&[0, 0]), [Received::Closed]);
        assert_eq!(outcomes::<64>(&[]), [Received::Closed]);
    }
}
