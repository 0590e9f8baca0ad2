//! Sending answers: postcard header, optional payload, CRC-32, COBS-framed, streamed to the
//! link without a message buffer (the run-length-encoded labels are produced on the fly).

use crate::cobs::Encoder;
use crate::rle;
use crate::wire::{Answer, ResultMsg, CRC32, MAX_HEADER_LEN};
use embedded_io::Write;

/// Errors of the sender.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SendError<E> {
    /// The link failed.
    Link(E),
    /// The header did not serialize into [`MAX_HEADER_LEN`] bytes (a bug, not an input error).
    Header,
}

/// Answer sender over a byte link.
pub struct Sender<W> {
    enc: Encoder<W>,
}

impl<W: Write> Sender<W> {
    /// Wraps a link.
    pub fn new(link: W) -> Self {
        Self {
            enc: Encoder::new(link),
        }
    }

    /// The wrapped link.
    pub fn link_mut(&mut self) -> &mut W {
        self.enc.inner_mut()
    }

    fn frame(
        &mut self,
        answer: &Answer,
        payload: impl FnOnce(&mut Encoder<W>, &mut crc::Digest<'static, u32>) -> Result<(), W::Error>,
    ) -> Result<(), SendError<W::Error>> {
        let mut hbuf = [0u8; MAX_HEADER_LEN];
        let hlen = postcard::to_slice(answer, &mut hbuf)
            .map_err(|_| SendError::Header)?
            .len();
        let hdr = hbuf.get(..hlen).ok_or(SendError::Header)?;
        let lp = u16::try_from(hlen)
            .map_err(|_| SendError::Header)?
            .to_le_bytes();
        let mut crc = CRC32.digest();
        crc.update(&lp);
        crc.update(hdr);
        self.enc.write(&lp).map_err(SendError::Link)?;
        self.enc.write(hdr).map_err(SendError::Link)?;
        payload(&mut self.enc, &mut crc).map_err(SendError::Link)?;
        self.enc
            .write(&crc.finalize().to_le_bytes())
            .map_err(SendError::Link)?;
        self.enc.finish().map_err(SendError::Link)
    }

    /// Sends an answer without payload.
    pub fn send(&mut self, answer: &Answer) -> Result<(), SendError<W::Error>> {
        self.frame(answer, |_, _| Ok(()))
    }

    /// Sends a result with its labels; fills in `n_labels`, `rle_len` and `labels_crc`.
    pub fn send_result(
        &mut self,
        mut msg: ResultMsg,
        labels: &[u8],
    ) -> Result<(), SendError<W::Error>> {
        msg.n_labels = u32::try_from(labels.len()).map_err(|_| SendError::Header)?;
        msg.rle_len = u32::try_from(rle::encoded_len(labels)).map_err(|_| SendError::Header)?;
        msg.labels_crc = CRC32.checksum(labels);
        self.frame(&Answer::Result(msg), |enc, crc| {
            rle::encode(labels, |b| {
                crc.update(b);
                enc.write(b)
            })
        })
    }
}
