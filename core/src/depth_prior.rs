//! The dense depth prior of GDP: completion of the sparse LiDAR depth.
//!
//! Depth everywhere is `u16` in 1/256 m (`DEPTH_UNITS_PER_M`, docs/contracts.md), 0 = no depth,
//! at image-space resolution `w x h`, row-major (`row * w + col`).
//!
//! # Completion ([`complete`])
//!
//! A classical, learning-free completion in the spirit of IP-Basic (Ku, Harakeh, Waslander,
//! "In Defense of Classical Image Processing: Fast Depth Completion on the CPU", CRV 2018),
//! integer-only, so that every target produces the same bits:
//!
//! 1. **invert**: `v = 65535 - d` for `d > 0` (depths are clamped to 65534), 0 stays "empty";
//!    in inverted space a max filter lets the *nearest* return win, which is what occlusion
//!    needs (the LiDAR sits above the camera: far returns leak between near ones), and 0 is the
//!    neutral element;
//! 2. **dilate** with a small diamond (default radius 1);
//! 3. **close** (dilate then erode, default 9x9) to fill the gaps between LiDAR rows (a few
//!    pixels apart) and columns without growing the covered area;
//! 4. **fill** still-empty pixels with a square dilation (default 7x7);
//! 5. **extend** every column's topmost value up to row 0 (the LiDAR sees nothing above about
//!    +2 degrees: sky, tree tops and facades take the value of the highest return below them);
//! 6. **large fill** of still-empty pixels with a large square dilation (default 31x31);
//! 7. **re-insert** the measured LiDAR values (a measured pixel is never overruled by a
//!    dilated neighbour);
//! 8. optional **median** 5x5 over valid pixels (removes dilation artefacts at depth edges);
//! 9. optional **blur** 5x5 binomial over valid pixels (normalised by the weights used);
//! 10. **invert back**.
//!
//! Kernel sizes and switches are in [`Params`]. The defaults were tuned on kitti-mini by the
//! error at held-out LiDAR pixels (`tests/tests/depth_prior_real.rs`; 24 frames of the six
//! sequences, pixels within 40 m): MAE 0.332 m, 94.8 % within 1 m at the full crop; with the
//! smaller kernels of [`Params::for_image_width`], 0.346 m at half and 0.330 m at quarter
//! resolution. The median and the blur
//! of IP-Basic made that error slightly worse here (MAE 0.336 m and 0.374 m) and cost most of
//! the run time, so they are off by default; GDP's Gaussian (sigma 3.2 m) does not need a
//! smoother prior.
//!
//! Memory: the output plane and one scratch plane of the same size (`Depth` and `DepthTmp` of
//! the arena); no other buffer but row buffers on the stack (under 16 KiB: two 4 KiB rows
//! of the doubling row pass, one of the vector fill; see `morph`).

mod morph;
mod smooth;

/// Tunable steps of [`complete_with`]; [`Params::default`] is the tuned full-crop setting that
/// [`complete`] uses. Radii are in pixels of the image the depth is given at.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Params {
    /// Radius of the first diamond dilation (|dx| + |dy| <= r); 0 skips it.
    pub diamond_r: u8,
    /// Half-width of the closing rectangle; 0 with `close_ry == 0` skips the closing.
    pub close_rx: u8,
    /// Half-height of the closing rectangle (the LiDAR rows are further apart than its columns).
    pub close_ry: u8,
    /// Half-size of the first empty-pixel fill; 0 skips it.
    pub fill_r: u8,
    /// Copy every column's topmost value up to row 0.
    pub extend_top: bool,
    /// Half-size of the large empty-pixel fill; 0 skips it.
    pub large_fill_r: u8,
    /// Re-insert the LiDAR values after the morphology (a measured pixel is never replaced by a
    /// dilated neighbour).
    pub keep_input: bool,
    /// Apply the 5x5 median.
    pub median: bool,
    /// Apply the 5x5 binomial blur.
    pub blur: bool,
}

impl Default for Params {
    /// The tuned setting for the full 1220x370 crop (see the module docs).
    fn default() -> Self {
        Params {
            diamond_r: 1,
            close_rx: 4,
            close_ry: 4,
            fill_r: 3,
            extend_top: true,
            large_fill_r: 15,
            keep_input: true,
            median: false,
            blur: false,
        }
    }
}

impl Params {
    /// The tuned setting for an image-space width: the full 1220-pixel crop ([`Params::default`]),
    /// the half crop (610, `img_div = 2`: no diamond, 5x7 closing, 5x5 fill, 17x17 large fill)
    /// or the quarter crop (305, `img_div = 4`: 3x5 closing, 3x3 fill, 9x9 large fill). The
    /// LiDAR pattern is denser in pixels at lower resolution, so the kernels shrink with it.
    /// Widths in between take the nearer setting.
    pub fn for_image_width(w: usize) -> Params {
        let full = Params::default();
        if w >= 915 {
            full
        } else if w >= 458 {
            Params {
                diamond_r: 0,
                close_rx: 2,
                close_ry: 3,
                fill_r: 2,
                large_fill_r: 8,
                ..full
            }
        } else {
            Params {
                diamond_r: 0,
                close_rx: 1,
                close_ry: 2,
                fill_r: 1,
                large_fill_r: 4,
                ..full
            }
        }
    }
}

/// Largest plane [`complete`] accepts (`2^23` pixels, e.g. 4096 x 2048); keeps
/// every fixed-point sum in range.
pub const MAX_PIXELS: usize = 1 << 23;

/// Errors of the depth-prior functions (all are size or content problems of the inputs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthError {
    /// `w` or `h` is zero, or `w * h` overflows.
    BadDims,
    /// More than [`MAX_PIXELS`] pixels.
    TooLarge {
        /// `w * h`.
        pixels: usize,
    },
    /// An input plane does not have `w * h` elements.
    BadInput {
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The output plane does not have `w * h` elements.
    BadOutput {
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The scratch plane does not have `w * h` elements.
    BadScratch {
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
}

/// What [`complete`] did, for logs and tests.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stats {
    /// Non-zero pixels of the sparse input.
    pub input_valid: u32,
    /// Non-zero pixels of the completed output.
    pub output_valid: u32,
}

/// `w * h`, checked.
pub(crate) fn check_len(w: usize, h: usize) -> Result<usize, DepthError> {
    if w == 0 || h == 0 {
        return Err(DepthError::BadDims);
    }
    w.checked_mul(h).ok_or(DepthError::BadDims)
}

/// Inverted depth: near = large, 0 = empty (an involution on `0..=65534`; 65535 is clamped).
#[inline]
fn invert(d: u16) -> u16 {
    if d == 0 {
        0
    } else {
        u16::MAX - d.min(u16::MAX - 1)
    }
}

/// Dense depth (1/256 m) from the sparse LiDAR depth `sparse` (1/256 m, 0 = none) of a
/// `w x h` image, written to `out`; `scratch` is clobbered. [`complete_with`] with the tuned
/// setting for the width, [`Params::for_image_width`]; see the module docs for the steps.
pub fn complete(
    sparse: &[u16],
    w: usize,
    h: usize,
    out: &mut [u16],
    scratch: &mut [u16],
) -> Result<Stats, DepthError> {
    complete_with(&Params::for_image_width(w), sparse, w, h, out, scratch)
}

/// [`complete`] with explicit [`Params`].
///
/// Pixels that no step reaches (only possible when whole columns and their neighbourhood have
/// no LiDAR return) stay 0, "no depth". Deterministic integer arithmetic.
pub fn complete_with(
    p: &Params,
    sparse: &[u16],
    w: usize,
    h: usize,
    out: &mut [u16],
    scratch: &mut [u16],
) -> Result<Stats, DepthError> {
    let len = check_len(w, h)?;
    if len > MAX_PIXELS {
        return Err(DepthError::TooLarge { pixels: len });
    }
    if sparse.len() != len {
        return Err(DepthError::BadInput {
            expected: len,
            got: sparse.len(),
        });
    }
    if out.len() != len {
        return Err(DepthError::BadOutput {
            expected: len,
            got: out.len(),
        });
    }
    if scratch.len() != len {
        return Err(DepthError::BadScratch {
            expected: len,
            got: scratch.len(),
        });
    }
    // The working plane alternates between `out` and `scratch`; `s` holds it between steps.
    let (o, s) = (out, scratch);
    let mut input_valid = 0u32;
    for (sv, &d) in s.iter_mut().zip(sparse.iter()) {
        *sv = invert(d);
        input_valid += u32::from(d != 0);
    }
    if p.diamond_r > 0 {
        morph::diamond_max(s, o, w, usize::from(p.diamond_r));
        morph::copy(s, o);
    }
    if p.close_rx > 0 || p.close_ry > 0 {
        let (rx, ry) = (usize::from(p.close_rx), usize::from(p.close_ry));
        morph::rect(s, o, w, rx, ry, morph::Max);
        morph::rect(s, o, w, rx, ry, morph::Min);
    }
    if p.fill_r > 0 {
        morph::fill_empty_square_max(s, o, w, usize::from(p.fill_r));
    }
    if p.extend_top {
        extend_top(s, w);
    }
    if p.large_fill_r > 0 {
        morph::fill_empty_square_max(s, o, w, usize::from(p.large_fill_r));
    }
    if p.keep_input {
        for (sv, &d) in s.iter_mut().zip(sparse.iter()) {
            if d != 0 {
                *sv = invert(d);
            }
        }
    }
    if p.median {
        smooth::median5(s, o, w);
        morph::copy(s, o);
    }
    if p.blur {
        smooth::blur5(s, o, w);
        morph::copy(s, o);
    }
    let mut output_valid = 0u32;
    for (ov, &v) in o.iter_mut().zip(s.iter()) {
        *ov = invert(v);
        output_valid += u32::from(v != 0);
    }
    Ok(Stats {
        input_valid,
        output_valid,
    })
}

/// Copies every column's topmost non-empty value into the empty pixels above it.
fn extend_top(img: &mut [u16], w: usize) {
    for x in 0..w {
        let top = img.iter().skip(x).step_by(w).position(|&v| v != 0);
        let Some(top) = top else { continue };
        let Some(&v) = img.get(top * w + x) else {
            continue;
        };
        for p in img.iter_mut().skip(x).step_by(w).take(top) {
            *p = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(sparse: &[u16], w: usize, h: usize) -> (Vec<u16>, Stats) {
        let mut out = vec![0; w * h];
        let mut scratch = vec![0; w * h];
        let st = complete(sparse, w, h, &mut out, &mut scratch).unwrap();
        (out, st)
    }

    #[test]
    fn invert_is_an_involution() {
        for d in [1u16, 2, 255, 256, 40000, 65533, 65534] {
            assert_eq!(invert(invert(d)), d);
        }
        assert_eq!(invert(0), 0);
        assert_eq!(invert(65535), 1);
    }

    #[test]
    fn constant_scan_lines_give_a_constant_dense_map() {
        let (w, h) = (40, 30);
        let mut sparse = vec![0u16; w * h];
        for y in (10..h).step_by(3) {
            for x in (0..w).step_by(2) {
                sparse[y * w + x] = 2560; // 10 m
            }
        }
        let (out, st) = run(&sparse, w, h);
        assert!(out.iter().all(|&d| d == 2560), "{out:?}");
        assert_eq!(st.output_valid as usize, w * h);
        assert_eq!(
            st.input_valid,
            sparse.iter().filter(|&&d| d != 0).count() as u32
        );
    }

    /// A far wall (30 m) with a near box (5 m) in columns 20..30, `w x h` pixels, seen by LiDAR
    /// every 2nd column and every 3rd row (depth codes, 0 = no return).
    fn wall_and_box(w: usize, h: usize) -> Vec<u16> {
        let mut sparse = vec![0u16; w * h];
        for y in (1..h).step_by(3) {
            for x in (0..w).step_by(2) {
                sparse[y * w + x] = if (20..30).contains(&x) {
                    5 * 256
                } else {
                    30 * 256
                };
            }
        }
        sparse
    }

    #[test]
    fn near_object_wins_and_keeps_its_edge() {
        // A far wall (30 m) with a near box (5 m) in columns 20..30; LiDAR every 2nd column and
        // every 3rd row. The completion must keep the box near and the wall far away from the edge.
        let (w, h) = (60, 40);
        let sparse = wall_and_box(w, h);
        let (out, _) = run(&sparse, w, h);
        for y in 5..h - 5 {
            assert_eq!(out[y * w + 25], 5 * 256, "box centre row {y}");
            assert_eq!(out[y * w + 10], 30 * 256, "wall row {y}");
            assert_eq!(out[y * w + 45], 30 * 256, "wall row {y}");
        }
    }

    #[test]
    fn top_rows_take_the_topmost_value_of_their_column() {
        let (w, h) = (50, 40);
        let mut sparse = vec![0u16; w * h];
        for y in (20..h).step_by(2) {
            for x in 0..w {
                sparse[y * w + x] = 256 * (10 + (x as u16 / 10));
            }
        }
        let (out, _) = run(&sparse, w, h);
        for x in [5, 15, 25, 35, 45] {
            assert_eq!(out[x], sparse[20 * w + x], "column {x}");
        }
    }

    #[test]
    fn deterministic_and_empty_input_stays_empty() {
        let (w, h) = (33, 17);
        let (out, st) = run(&vec![0; w * h], w, h);
        assert!(out.iter().all(|&d| d == 0));
        assert_eq!(
            st,
            Stats {
                input_valid: 0,
                output_valid: 0
            }
        );
        let sparse: Vec<u16> = (0..w * h)
            .map(|i| {
                if i % 7 == 0 {
                    (i as u16).wrapping_mul(977)
                } else {
                    0
                }
            })
            .collect();
        assert_eq!(run(&sparse, w, h), run(&sparse, w, h));
    }

    #[test]
    // Eight full pipelines over 60x40, four with the 32-lane median (a quarter of an hour
    // interpreted); under Miri median5/blur5 run in smooth's tests and the default pipeline
    // in the other tests here.
    #[cfg_attr(miri, ignore)]
    fn every_step_keeps_a_two_depth_scene_and_is_deterministic() {
        // Wall at 30 m, box at 5 m; each optional step on its own and all together keep the box
        // near and the wall far away from the edge.
        let (w, h) = (60, 40);
        let sparse = wall_and_box(w, h);
        let all = Params {
            median: true,
            blur: true,
            ..Params::default()
        };
        for p in [
            Params::default(),
            Params {
                median: true,
                ..Params::default()
            },
            Params {
                blur: true,
                ..Params::default()
            },
            all,
        ] {
            let mut out = vec![0; w * h];
            let mut scratch = vec![0; w * h];
            complete_with(&p, &sparse, w, h, &mut out, &mut scratch).unwrap();
            let again = out.clone();
            complete_with(&p, &sparse, w, h, &mut out, &mut scratch).unwrap();
            assert_eq!(out, again, "{p:?}");
            for y in 5..h - 5 {
                assert_eq!(out[y * w + 25], 5 * 256, "{p:?} box row {y}");
                assert_eq!(out[y * w + 10], 30 * 256, "{p:?} wall row {y}");
            }
        }
    }

    #[test]
    fn bad_sizes_are_errors() {
        let mut a = vec![0u16; 12];
        let mut b = vec![0u16; 12];
        let s = vec![0u16; 12];
        assert_eq!(
            complete(&s, 0, 12, &mut a, &mut b),
            Err(DepthError::BadDims)
        );
        assert_eq!(
            complete(&s, 4, 4, &mut a, &mut b),
            Err(DepthError::BadInput {
                expected: 16,
                got: 12
            })
        );
        assert_eq!(
            complete(&s, 4, 3, &mut a[..11], &mut b),
            Err(DepthError::BadOutput {
                expected: 12,
                got: 11
            })
        );
        assert_eq!(
            complete(&s, 4, 3, &mut a, &mut b[..2]),
            Err(DepthError::BadScratch {
                expected: 12,
                got: 2
            })
        );
        assert_eq!(
            complete(&s, usize::MAX, 2, &mut a, &mut b),
            Err(DepthError::BadDims)
        );
        assert_eq!(
            complete(&s, 1 << 12, 1 << 12, &mut a, &mut b),
            Err(DepthError::TooLarge { pixels: 1 << 24 })
        );
    }
}
