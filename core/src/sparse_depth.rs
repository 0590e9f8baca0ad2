//! Sparse LiDAR depth in image space: every scan point projected by `P2 * Tr` into the crop
//! (divided by `img_div`), nearest point per pixel, as u16 depth in 1/256 m (0 = no depth).
//!
//! The depth unit is shared by the sparse depth, the dense depth prior and the voxel-depth
//! table (docs/contracts.md): [`DEPTH_UNITS_PER_M`] = 256, resolution 3.9 mm, max 255.99 m.

use crate::camera::{Camera, CameraError, ImageSpace};

/// Depth units per metre: depth codes are `round(metres * 256)`.
pub const DEPTH_UNITS_PER_M: u32 = 256;
/// Depth code meaning "no depth".
pub const NO_DEPTH: u16 = 0;

/// Metres to depth code: `round(m * 256)` (half away from zero), saturating at `u16::MAX`;
/// non-positive and NaN depths give 0 (no depth). Note that depths below 1/512 m round to 0.
pub fn depth_from_m(m: f32) -> u16 {
    if m.is_nan() || m <= 0.0 {
        return 0;
    }
    let x = libm::roundf(m * DEPTH_UNITS_PER_M as f32);
    if x >= u16::MAX as f32 {
        u16::MAX
    } else {
        x as u16
    }
}

/// Depth code to metres (`code / 256`, exact in f32).
pub fn depth_to_m(code: u16) -> f32 {
    code as f32 / DEPTH_UNITS_PER_M as f32
}

/// Errors of the sparse-depth projection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SparseDepthError {
    /// The point slice length is not a multiple of 4 (x, y, z, remission).
    BadPointsLen {
        /// Length given (f32 values).
        got: usize,
    },
    /// The output slice does not hold `img_h * img_w` pixels.
    BadOutLen {
        /// Required length in pixels.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// `img_div` is not 1, 2 or 4.
    Camera(CameraError),
}

/// What happened to the points of one scan.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SparseStats {
    /// Points that landed on an image-space pixel (whether or not a nearer point won it).
    pub projected: usize,
    /// Points with a NaN or infinite coordinate, skipped.
    pub nonfinite: usize,
    /// Finite points behind the camera (depth <= 0) or outside the crop, skipped.
    pub outside: usize,
}

/// Projects a scan (`points`: x y z remission per point, LiDAR frame, metres) into image space
/// and writes the nearest depth per pixel into `out` (`img_h * img_w`, row-major, cleared to 0
/// first). Depth codes of projected points are at least 1, so a point always marks its pixel.
pub fn project_scan(
    cam: &Camera,
    points: &[f32],
    img_div: usize,
    out: &mut [u16],
) -> Result<SparseStats, SparseDepthError> {
    let space = ImageSpace::new(img_div).map_err(SparseDepthError::Camera)?;
    if !points.chunks_exact(4).remainder().is_empty() {
        return Err(SparseDepthError::BadPointsLen { got: points.len() });
    }
    if out.len() != space.len() {
        return Err(SparseDepthError::BadOutLen {
            expected: space.len(),
            got: out.len(),
        });
    }
    out.fill(NO_DEPTH);
    let mut st = SparseStats::default();
    for pt in points.chunks_exact(4) {
        let p = [pt[0], pt[1], pt[2]];
        if !p.iter().all(|v| v.is_finite()) {
            st.nonfinite += 1;
            continue;
        }
        let Some(idx) = cam.project(p).and_then(|pr| {
            let i = space.pixel_index(&pr)?;
            Some((i, pr.depth_m))
        }) else {
            st.outside += 1;
            continue;
        };
        let (i, d) = idx;
        let code = depth_from_m(d).max(1);
        if let Some(o) = out.get_mut(i) {
            if *o == NO_DEPTH || code < *o {
                *o = code;
            }
            st.projected += 1;
        }
    }
    Ok(st)
}

#[cfg(test)]
// Tests fail by panicking; unwrap on known-good fixtures is the point there.
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::camera::tests::simple;

    #[test]
    fn depth_code_conversions() {
        assert_eq!(depth_from_m(1.0), 256);
        assert_eq!(depth_from_m(10.5), 2688);
        assert_eq!(depth_from_m(1.0 / 512.0), 1); // half rounds away from zero
        assert_eq!(depth_from_m(0.001), 0);
        assert_eq!(depth_from_m(0.0), 0);
        assert_eq!(depth_from_m(-3.0), 0);
        assert_eq!(depth_from_m(f32::NAN), 0);
        assert_eq!(depth_from_m(255.99), 65533);
        assert_eq!(depth_from_m(300.0), u16::MAX);
        assert_eq!(depth_from_m(f32::INFINITY), u16::MAX);
        assert_eq!(depth_to_m(2688), 10.5);
        for c in [1u16, 7, 256, 4000, 65535] {
            assert_eq!(depth_from_m(depth_to_m(c)), c);
        }
    }

    #[test]
    fn nearest_wins_and_nan_is_counted() {
        let cam = simple();
        #[rustfmt::skip]
        let pts = [
            20.0, 0.0, 0.0, 0.5,       // (180, 600) at 20 m
            10.0, 0.0, 0.0, 0.5,       // same pixel, nearer: wins
            30.0, 0.0, 0.0, 0.5,       // same pixel, farther: loses
            f32::NAN, 0.0, 0.0, 0.0,   // non-finite
            5.0, f32::INFINITY, 0.0, 0.0,
            -5.0, 0.0, 0.0, 0.0,       // behind
            10.0, 20.0, 0.0, 0.0,      // u = 600 - 1000 < 0: outside the crop
            10.0, -2.0, 1.0, 0.1,      // (130, 700) at 10 m
        ];
        let mut out = [7u16; 1220 * 370];
        let st = project_scan(&cam, &pts, 1, &mut out).unwrap();
        assert_eq!(
            st,
            SparseStats {
                projected: 4,
                nonfinite: 2,
                outside: 2
            }
        );
        assert_eq!(out[180 * 1220 + 600], 2560);
        assert_eq!(out[130 * 1220 + 700], 2560);
        // Every other pixel is 0, as one slice comparison (a memcmp: counting the 451400
        // pixels one by one takes minutes under Miri).
        let mut want = vec![0u16; 1220 * 370];
        want[180 * 1220 + 600] = 2560;
        want[130 * 1220 + 700] = 2560;
        assert!(out[..] == want[..]);

        let mut half = [0u16; 610 * 185];
        let st2 = project_scan(&cam, &pts, 2, &mut half).unwrap();
        assert_eq!(st2, st);
        assert_eq!(half[90 * 610 + 300], 2560);
        assert_eq!(half[65 * 610 + 350], 2560);
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let cam = simple();
        let mut out = [0u16; 10];
        assert_eq!(
            project_scan(&cam, &[0.0; 4], 1, &mut out),
            Err(SparseDepthError::BadOutLen {
                expected: 1220 * 370,
                got: 10
            })
        );
        let mut out = [0u16; 305 * 92];
        assert_eq!(
            project_scan(&cam, &[0.0; 5], 4, &mut out),
            Err(SparseDepthError::BadPointsLen { got: 5 })
        );
        assert_eq!(
            project_scan(&cam, &[0.0; 4], 3, &mut out),
            Err(SparseDepthError::Camera(CameraError::BadImageDiv(3)))
        );
        assert_eq!(
            project_scan(&cam, &[], 4, &mut out),
            Ok(SparseStats::default())
        );
    }
}
