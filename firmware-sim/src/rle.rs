//! Run-length encoding of label volumes (mostly empty space, so long runs of class 0).
//!
//! Format: a sequence of runs, each `value: u8` then `run_len - 1` as an unsigned LEB128
//! varint (7 bits per byte, low bits first, high bit = more bytes follow). Runs are maximal
//! (two consecutive runs never share a value), so the encoding of a volume is unique.

/// Errors of [`decode_into`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RleError {
    /// The runs add up to more labels than the output holds.
    TooLong,
    /// The runs add up to fewer labels than the output holds.
    TooShort,
    /// A varint is cut off or longer than 5 bytes.
    BadVarint,
}

fn varint_len(mut v: u32) -> usize {
    let mut n = 1;
    while v >= 0x80 {
        v >>= 7;
        n += 1;
    }
    n
}

fn varint(mut v: u32, out: &mut [u8; 5]) -> usize {
    let mut n = 0;
    for slot in out.iter_mut() {
        let b = (v & 0x7F) as u8;
        v >>= 7;
        n += 1;
        if v == 0 {
            *slot = b;
            break;
        }
        *slot = b | 0x80;
    }
    n
}

/// Calls `f(value, run_len)` for every maximal run of `labels`.
fn for_each_run<E>(labels: &[u8], mut f: impl FnMut(u8, u32) -> Result<(), E>) -> Result<(), E> {
    let mut it = labels.iter().copied();
    let Some(mut cur) = it.next() else {
        return Ok(());
    };
    let mut run: u32 = 1;
    for v in it {
        if v == cur && run < u32::MAX {
            run += 1;
        } else {
            f(cur, run)?;
            cur = v;
            run = 1;
        }
    }
    f(cur, run)
}

/// Bytes of the encoding of `labels`.
pub fn encoded_len(labels: &[u8]) -> usize {
    let mut n = 0usize;
    let _ = for_each_run::<()>(labels, |_, run| {
        n += 1 + varint_len(run - 1);
        Ok(())
    });
    n
}

/// Encodes `labels`, handing the bytes to `sink` in small pieces.
pub fn encode<E>(labels: &[u8], mut sink: impl FnMut(&[u8]) -> Result<(), E>) -> Result<(), E> {
    for_each_run(labels, |value, run| {
        let mut buf = [0u8; 6];
        buf[0] = value;
        let mut v = [0u8; 5];
        let n = varint(run - 1, &mut v);
        buf[1..1 + n].copy_from_slice(&v[..n]);
        sink(&buf[..1 + n])
    })
}

/// Decodes `rle` into `out`, which must be filled exactly.
pub fn decode_into(rle: &[u8], out: &mut [u8]) -> Result<(), RleError> {
    let mut pos = 0usize;
    let mut it = rle.iter().copied();
    while let Some(value) = it.next() {
        let mut run: u64 = 0;
        let mut shift = 0;
        loop {
            let b = it.next().ok_or(RleError::BadVarint)?;
            run |= u64::from(b & 0x7F) << shift;
            if b & 0x80 == 0 {
                break;
            }
            shift += 7;
            if shift > 28 {
                return Err(RleError::BadVarint);
            }
        }
        let run = usize::try_from(run + 1).map_err(|_| RleError::TooLong)?;
        let end = pos.checked_add(run).ok_or(RleError::TooLong)?;
        out.get_mut(pos..end).ok_or(RleError::TooLong)?.fill(value);
        pos = end;
    }
    if pos == out.len() {
        Ok(())
    } else {
        Err(RleError::TooShort)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn enc(l: &[u8]) -> Vec<u8> {
        let mut v = Vec::new();
        encode::<()>(l, |b| {
            v.extend_from_slice(b);
            Ok(())
        })
        .unwrap();
        assert_eq!(v.len(), encoded_len(l));
        v
    }

    #[test]
    fn known_encoding() {
        assert_eq!(enc(&[]), Vec::<u8>::new());
        assert_eq!(enc(&[3]), [3, 0]);
        assert_eq!(enc(&[0, 0, 0, 5, 5, 0]), [0, 2, 5, 1, 0, 0]);
        // run of 129: run-1 = 128 = 0x80 -> varint 0x80 0x01
        assert_eq!(enc(&[7; 129]), [7, 0x80, 0x01]);
    }

    #[test]
    fn round_trip_and_errors() {
        let mut labels = vec![0u8; 262_144];
        for (i, l) in labels.iter_mut().enumerate() {
            if i % 1000 < 37 {
                *l = (i / 1000 % 20) as u8;
            }
        }
        let e = enc(&labels);
        assert!(e.len() < 2_000, "{}", e.len());
        let mut back = vec![0xAAu8; labels.len()];
        decode_into(&e, &mut back).unwrap();
        assert_eq!(back, labels);
        let mut short = vec![0u8; labels.len() - 1];
        assert_eq!(decode_into(&e, &mut short), Err(RleError::TooLong));
        let mut long = vec![0u8; labels.len() + 1];
        assert_eq!(decode_into(&e, &mut long), Err(RleError::TooShort));
        assert_eq!(
            decode_into(&[1, 0x80], &mut [0u8; 4]),
            Err(RleError::BadVarint)
        );
        assert_eq!(
            decode_into(&[1, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 1], &mut [0u8; 4]),
            Err(RleError::BadVarint)
        );
    }
}
