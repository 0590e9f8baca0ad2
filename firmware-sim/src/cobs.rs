//! Streaming COBS (Consistent Overhead Byte Stuffing) framing over `embedded-io`.
//!
//! A frame is a sequence of blocks `code, data[code - 1]` followed by the delimiter `0x00`;
//! between two blocks a zero is implied unless the first block's code is `0xFF`. The decoder
//! here never holds a whole frame: [`Decoder::read_decoded`] copies decoded bytes straight into
//! the caller's slice, so a megabyte image lands in its static buffer with only `RAW` bytes of
//! link buffering. The encoder holds one block (254 bytes).

use embedded_io::{Read, Write};

/// Errors of the decoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError<E> {
    /// The link failed.
    Link(E),
    /// The link closed (end of input).
    Eof,
    /// The delimiter appeared inside a block: the frame is malformed (and has ended).
    Cobs,
}

/// Streaming COBS decoder over a byte link, with a `RAW`-byte read buffer.
pub struct Decoder<R, const RAW: usize> {
    inner: R,
    raw: [u8; RAW],
    pos: usize,
    len: usize,
    /// Data bytes left in the current block.
    remaining: u8,
    /// The current block's code is below 0xFF: a zero follows it if another block comes.
    zero_after: bool,
    /// A block has been started in this frame.
    started: bool,
    /// The delimiter of this frame has been consumed.
    ended: bool,
}

impl<R: Read, const RAW: usize> Decoder<R, RAW> {
    /// Wraps a link.
    pub fn new(inner: R) -> Self {
        Self {
            inner,
            raw: [0; RAW],
            pos: 0,
            len: 0,
            remaining: 0,
            zero_after: false,
            started: false,
            ended: false,
        }
    }

    /// Starts decoding the next frame (forgets the state of the previous one).
    pub fn begin_frame(&mut self) {
        self.remaining = 0;
        self.zero_after = false;
        self.started = false;
        self.ended = false;
    }

    /// True once the delimiter of the current frame has been consumed.
    pub fn ended(&self) -> bool {
        self.ended
    }

    /// True once a raw byte of the current frame has been consumed (its first block code):
    /// an end of input from here on is inside a frame, not between frames.
    pub fn started(&self) -> bool {
        self.started
    }

    fn refill(&mut self) -> Result<(), DecodeError<R::Error>> {
        if self.pos < self.len {
            return Ok(());
        }
        let n = self.inner.read(&mut self.raw).map_err(DecodeError::Link)?;
        if n == 0 {
            return Err(DecodeError::Eof);
        }
        self.pos = 0;
        self.len = n.min(RAW);
        Ok(())
    }

    fn next_raw(&mut self) -> Result<u8, DecodeError<R::Error>> {
        self.refill()?;
        let b = self.raw.get(self.pos).copied().ok_or(DecodeError::Eof)?;
        self.pos += 1;
        Ok(b)
    }

    /// Fills `out` with decoded bytes of the current frame. Returns how many were written;
    /// fewer than `out.len()` only when the frame ended (then [`Self::ended`] is true).
    pub fn read_decoded(&mut self, out: &mut [u8]) -> Result<usize, DecodeError<R::Error>> {
        let mut n = 0;
        while n < out.len() && !self.ended {
            if self.remaining > 0 {
                self.refill()?;
                let avail = self.len - self.pos;
                let take = usize::from(self.remaining).min(avail).min(out.len() - n);
                let src = self
                    .raw
                    .get(self.pos..self.pos + take)
                    .ok_or(DecodeError::Eof)?;
                if let Some(z) = src.iter().position(|&b| b == 0) {
                    // The delimiter came early: the frame ends here, malformed.
                    self.pos += z + 1;
                    self.ended = true;
                    return Err(DecodeError::Cobs);
                }
                let dst = out.get_mut(n..n + take).ok_or(DecodeError::Eof)?;
                dst.copy_from_slice(src);
                n += take;
                self.pos += take;
                // `take <= remaining <= 254`, so the cast is lossless.
                self.remaining -= take as u8;
            } else {
                let code = self.next_raw()?;
                if code == 0 {
                    self.ended = true;
                    break;
                }
                let zero = self.started && self.zero_after;
                self.started = true;
                self.zero_after = code < 0xFF;
                self.remaining = code - 1;
                if zero {
                    if let Some(b) = out.get_mut(n) {
                        *b = 0;
                        n += 1;
                    }
                }
            }
        }
        Ok(n)
    }

    /// Discards raw bytes up to and including the next delimiter (resynchronization after an
    /// error). Does nothing if the current frame has already ended.
    pub fn skip_to_delimiter(&mut self) -> Result<(), DecodeError<R::Error>> {
        while !self.ended {
            self.refill()?;
            let buf = self.raw.get(self.pos..self.len).ok_or(DecodeError::Eof)?;
            match buf.iter().position(|&b| b == 0) {
                Some(z) => {
                    self.pos += z + 1;
                    self.ended = true;
                }
                None => self.pos = self.len,
            }
        }
        Ok(())
    }
}

/// Streaming COBS encoder over a byte link (one frame at a time).
pub struct Encoder<W> {
    inner: W,
    block: [u8; 254],
    n: usize,
}

impl<W: Write> Encoder<W> {
    /// Wraps a link.
    pub fn new(inner: W) -> Self {
        Self {
            inner,
            block: [0; 254],
            n: 0,
        }
    }

    /// The wrapped link.
    pub fn inner_mut(&mut self) -> &mut W {
        &mut self.inner
    }

    fn emit(&mut self, code: u8) -> Result<(), W::Error> {
        self.inner.write_all(&[code])?;
        let data = self.block.get(..self.n).unwrap_or(&[]);
        self.inner.write_all(data)?;
        self.n = 0;
        Ok(())
    }

    /// Appends decoded bytes to the current frame.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), W::Error> {
        for &b in bytes {
            if b == 0 {
                // `n <= 253` here, so `n + 1` fits a code byte.
                self.emit(self.n as u8 + 1)?;
            } else {
                if let Some(slot) = self.block.get_mut(self.n) {
                    *slot = b;
                    self.n += 1;
                }
                if self.n == 254 {
                    self.emit(0xFF)?;
                }
            }
        }
        Ok(())
    }

    /// Ends the current frame (last block and the delimiter) and flushes the link.
    pub fn finish(&mut self) -> Result<(), W::Error> {
        self.emit(self.n as u8 + 1)?;
        self.inner.write_all(&[0])?;
        self.inner.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encode(msg: &[u8]) -> Vec<u8> {
        let mut e = Encoder::new(Vec::new());
        e.write(msg).unwrap();
        e.finish().unwrap();
        e.inner
    }

    fn decode_all<const RAW: usize>(raw: &[u8], max: usize) -> Vec<Result<Vec<u8>, String>> {
        let mut d: Decoder<&[u8], RAW> = Decoder::new(raw);
        let mut out = Vec::new();
        loop {
            d.begin_frame();
            let mut buf = vec![0u8; max];
            match d.read_decoded(&mut buf) {
                Ok(n) => {
                    assert!(d.ended(), "frame longer than {max}");
                    buf.truncate(n);
                    out.push(Ok(buf));
                }
                Err(DecodeError::Eof) => return out,
                Err(e) => {
                    out.push(Err(format!("{e:?}")));
                    d.skip_to_delimiter().unwrap();
                }
            }
        }
    }

    #[test]
    fn known_vectors() {
        assert_eq!(encode(&[]), [1, 0]);
        assert_eq!(encode(&[0]), [1, 1, 0]);
        assert_eq!(encode(&[0, 0]), [1, 1, 1, 0]);
        assert_eq!(encode(&[0x11, 0x22, 0, 0x33]), [3, 0x11, 0x22, 2, 0x33, 0]);
        let long: Vec<u8> = (1..=254).collect();
        let mut want = vec![0xFF];
        want.extend_from_slice(&long);
        want.extend_from_slice(&[1, 0]);
        assert_eq!(encode(&long), want);
    }

    #[test]
    fn round_trip_all_shapes_and_read_sizes() {
        let mut msgs: Vec<Vec<u8>> = vec![vec![], vec![0], vec![0xFF; 254], vec![7; 255]];
        let mut x = 12345u32;
        for len in [1usize, 2, 253, 254, 255, 256, 508, 509, 1000, 70_000] {
            let m: Vec<u8> = (0..len)
                .map(|_| {
                    x = x.wrapping_mul(1103515245).wrapping_add(12345);
                    // zeros ~1/8 of the time, and runs without zeros
                    if (x >> 16).is_multiple_of(8) {
                        0
                    } else {
                        (x >> 8) as u8 | 1
                    }
                })
                .collect();
            msgs.push(m);
        }
        let mut stream = Vec::new();
        for m in &msgs {
            stream.extend(encode(m));
        }
        let a = decode_all::<1>(&stream, 80_000);
        let b = decode_all::<4096>(&stream, 80_000);
        let want: Vec<_> = msgs.iter().cloned().map(Ok).collect();
        assert_eq!(a, want);
        assert_eq!(b, want);
    }

    #[test]
    fn early_delimiter_is_an_error_and_resyncs() {
        let mut stream = vec![5, 1, 2, 0];
        stream.extend(encode(&[9, 9]));
        let r = decode_all::<16>(&stream, 100);
        assert_eq!(r, vec![Err("Cobs".to_string()), Ok(vec![9, 9])]);
    }

    #[test]
    fn short_output_stops_mid_frame_and_continues() {
        let msg: Vec<u8> = (0..600u32).map(|i| (i % 7) as u8).collect();
        let raw = encode(&msg);
        let mut d: Decoder<&[u8], 64> = Decoder::new(&raw[..]);
        d.begin_frame();
        let mut got = Vec::new();
        let mut chunk = [0u8; 33];
        loop {
            let n = d.read_decoded(&mut chunk).unwrap();
            got.extend_from_slice(&chunk[..n]);
            if n < chunk.len() {
                break;
            }
        }
        assert!(d.ended());
        assert_eq!(got, msg);
    }
}
