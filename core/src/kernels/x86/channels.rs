//! The channel sources of the x86 per-voxel kernels (1x1x1 convs, the fusion conv, the class
//! conv), shared by both instruction-set levels: dense rows, gathered rows (the warped hidden
//! state) as runs of slice copies, and broadcast constants.

use super::super::{FusionInput, OUTSIDE};

/// One input channel of a per-voxel kernel.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Chan<'a> {
    /// A dense row of `voxels` values.
    Dense(&'a [i8]),
    /// `src[map[v]]`, or the zero point where `map[v] == OUTSIDE` (a real zero).
    Gather(&'a [i8], &'a [u32]),
    /// One value for every voxel.
    Const(i8),
    /// No such channel (beyond `cin`; its weights are 0).
    None,
}

/// The input channels of a per-voxel kernel: `a` (`ca` dense channels) followed by the
/// second input of a fusion conv.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Channels<'a> {
    /// First input, `[ca][voxels]`.
    pub a: &'a [i8],
    /// Its channel count.
    pub ca: usize,
    /// Second input (`cb` channels), if any.
    pub b: Option<FusionInput<'a, i8>>,
    /// Its channel count.
    pub cb: usize,
    /// Voxels per channel.
    pub voxels: usize,
}

impl<'a> Channels<'a> {
    /// Channel `c` of the concatenation.
    pub fn chan(&self, c: usize) -> Chan<'a> {
        let v = self.voxels;
        if c < self.ca {
            return self
                .a
                .get(c * v..(c + 1) * v)
                .map_or(Chan::None, Chan::Dense);
        }
        let j = c - self.ca;
        if j >= self.cb {
            return Chan::None;
        }
        match self.b {
            Some(FusionInput::Dense(t)) => {
                t.get(j * v..(j + 1) * v).map_or(Chan::None, Chan::Dense)
            }
            Some(FusionInput::Gather { src, map }) => src
                .get(j * v..(j + 1) * v)
                .map_or(Chan::None, |s| Chan::Gather(s, map)),
            Some(FusionInput::Broadcast(vals)) => {
                vals.get(j).map_or(Chan::None, |&x| Chan::Const(x))
            }
            None => Chan::None,
        }
    }

    /// Total channels.
    pub fn cin(&self) -> usize {
        self.ca + self.cb
    }
}

/// Fills `row` with voxels `v0..v0 + row.len()` of a non-dense channel (`zp` for padding and
/// [`OUTSIDE`]). Contiguous runs of the gather map are copied as slices.
pub(crate) fn fill_row(ch: Chan<'_>, v0: usize, zp: i8, row: &mut [i8]) {
    match ch {
        Chan::Dense(s) => {
            let n = row.len();
            match s.get(v0..v0 + n) {
                Some(src) => row.copy_from_slice(src),
                None => row.fill(zp),
            }
        }
        Chan::Gather(src, map) => {
            let mut runs = Runs::new();
            runs.scan(map.get(v0..v0 + row.len()).unwrap_or(&[]));
            runs.fill(src, zp, row);
        }
        Chan::Const(x) => row.fill(x),
        Chan::None => row.fill(zp),
    }
}

/// Most runs of a gather-map chunk.
pub(crate) const MAX_RUNS: usize = 128;

/// A gather-map chunk as runs of consecutive source voxels (or of [`OUTSIDE`]): a warp maps
/// rows of voxels to rows, so one scan of the map serves every channel with slice copies.
#[derive(Clone, Debug)]
pub(crate) struct Runs {
    /// `(first output voxel, length, first source voxel or OUTSIDE)`.
    runs: [(u32, u32, u32); MAX_RUNS],
    n: usize,
    /// Voxels covered.
    len: usize,
}

impl Runs {
    /// No runs.
    pub fn new() -> Self {
        Runs {
            runs: [(0, 0, 0); MAX_RUNS],
            n: 0,
            len: 0,
        }
    }

    /// Splits `map` (at most [`MAX_RUNS`] entries) into runs.
    pub fn scan(&mut self, map: &[u32]) {
        self.n = 0;
        self.len = map.len().min(MAX_RUNS);
        let mut v = 0;
        while v < self.len {
            let first = map.get(v).copied().unwrap_or(OUTSIDE);
            let mut len = 1;
            while v + len < self.len {
                let expect = if first == OUTSIDE {
                    OUTSIDE
                } else {
                    first.wrapping_add(len as u32)
                };
                if map.get(v + len) != Some(&expect) {
                    break;
                }
                len += 1;
            }
            if let Some(r) = self.runs.get_mut(self.n) {
                *r = (v as u32, len as u32, first);
                self.n += 1;
            }
            v += len;
        }
    }

    /// The runs: `(first output voxel, length, first source voxel or OUTSIDE)`.
    pub fn iter(&self) -> impl Iterator<Item = (usize, usize, u32)> + '_ {
        self.runs
            .get(..self.n)
            .unwrap_or(&[])
            .iter()
            .map(|&(s, l, f)| (s as usize, l as usize, f))
    }

    /// `row[v] = src[map[v]]` (or `zp` for OUTSIDE / out of range) from the scanned runs.
    pub fn fill(&self, src: &[i8], zp: i8, row: &mut [i8]) {
        for &(start, len, first) in self.runs.get(..self.n).unwrap_or(&[]) {
            let (start, len) = (start as usize, len as usize);
            let Some(dst) = row.get_mut(start..start + len) else {
                continue;
            };
            let s = first as usize;
            match src.get(s..s.saturating_add(len)) {
                Some(from) if first != OUTSIDE => dst.copy_from_slice(from),
                _ => {
                    for (k, d) in dst.iter_mut().enumerate() {
                        *d = if first == OUTSIDE {
                            zp
                        } else {
                            src.get(s + k).copied().unwrap_or(zp)
                        };
                    }
                }
            }
        }
    }
}
