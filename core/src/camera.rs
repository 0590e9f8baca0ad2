//! The left colour camera: projection of LiDAR-frame points by `P2 * Tr` (docs/conventions.md "Camera"),
//! and the crop / image-space pixel rule shared by the FoV tables and the sparse depth.
//!
//! `P2` (3x4) and `Tr` (3x4, velodyne to camera 0) are composed once, in f64, into a 3x4 matrix
//! `M = P2 * [Tr; 0 0 0 1]`, which is then rounded to f32. Projection of a point `X` is
//! `(a, b, w) = M * (x, y, z, 1)`, each row computed in f32 as
//! `((m0 * x + m1 * y) + m2 * z) + m3` — plain multiplies and adds in that fixed order, no FMA
//! (Rust never contracts float expressions), so every target gives the same bits.
//! Then `depth = w` (metres; the third homogeneous coordinate, camera z plus P2's small t_z
//! term), `u = a / w`, `v = b / w` (IEEE division, correctly rounded).
//!
//! Pixel rule: a projection is inside the 1220 x 370 crop iff `depth > 0`, `0 <= u < 1220` and
//! `0 <= v < 370`; its crop pixel is `(floor(v), floor(u))`. In image space (crop / `img_div`)
//! the pixel is `(floor(v) / img_div, floor(u) / img_div)`, and it is outside when that row or
//! column is beyond the image-space size (`CROP / img_div`, floor; only matters for
//! `img_div = 4`, whose image drops the last two crop rows).

use crate::config::{CROP_H, CROP_W};
use crate::pose::{PoseError, Rigid};
use libm::floorf;

/// Errors of camera construction and image-space parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraError {
    /// Element `index` (0..12, row-major 3x4) of `P2` or of the composed matrix is not finite.
    NonFinite {
        /// Row-major index of the offending element.
        index: usize,
    },
    /// `Tr` was rejected by [`Rigid::from_3x4`].
    BadTr(PoseError),
    /// A slice did not hold exactly 12 numbers (`got` given).
    BadLen {
        /// Numbers given.
        got: usize,
    },
    /// `img_div` must be 1, 2 or 4.
    BadImageDiv(usize),
}

/// `P2` of KITTI odometry sequences 04-10 (`calib.txt`, rounded): a real camera for examples,
/// tests and benchmarks that have no dataset at hand.
pub const KITTI_P2: [f64; 12] = [
    707.0912,
    0.0,
    601.8873,
    46.88783,
    0.0,
    707.0912,
    183.1104,
    0.1178601,
    0.0,
    0.0,
    1.0,
    0.006203894,
];

/// `Tr` (LiDAR to camera 0) of KITTI odometry sequences 04-10, rounded.
pub const KITTI_TR: [f64; 12] = [
    -0.001857739,
    -0.9999659,
    -0.008039975,
    -0.004784029,
    -0.006481465,
    0.008051860,
    -0.9999466,
    -0.07337429,
    0.9999773,
    -0.001805528,
    -0.006496203,
    -0.3339968,
];

/// A point projected into the camera image (crop coordinates in pixels, depth in metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// Column coordinate in pixels of the full `image_2` (= crop, the crop is top-left).
    pub u: f32,
    /// Row coordinate in pixels.
    pub v: f32,
    /// Depth in metres: the third homogeneous coordinate of `P2 * Tr * X`, always > 0.
    pub depth_m: f32,
}

/// The composed projection `P2 * Tr` as a 3x4 f32 matrix (LiDAR frame to homogeneous pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    m: [[f32; 4]; 3],
}

impl Camera {
    /// From `P2` (3x4 row-major, 12 numbers of `calib.txt`) and `Tr` (3x4 row-major).
    pub fn new(p2: &[f64; 12], tr: &[f64; 12]) -> Result<Camera, CameraError> {
        let tr = Rigid::from_3x4(tr).map_err(CameraError::BadTr)?;
        Camera::from_rigid(p2, &tr)
    }

    /// Like [`Camera::new`] from slices that must hold 12 numbers each.
    pub fn from_slices(p2: &[f64], tr: &[f64]) -> Result<Camera, CameraError> {
        let p: &[f64; 12] = p2
            .try_into()
            .map_err(|_| CameraError::BadLen { got: p2.len() })?;
        let t: &[f64; 12] = tr
            .try_into()
            .map_err(|_| CameraError::BadLen { got: tr.len() })?;
        Camera::new(p, t)
    }

    /// From `P2` and an already validated `Tr`. The product is computed in f64
    /// (`sum_k P2[r][k] * Tr[k][c]`, k = 0..4 in order) and rounded to f32 once.
    pub fn from_rigid(p2: &[f64; 12], tr: &Rigid) -> Result<Camera, CameraError> {
        if let Some(index) = p2.iter().position(|v| !v.is_finite()) {
            return Err(CameraError::NonFinite { index });
        }
        let t = tr.matrix();
        let mut m = [[0.0f32; 4]; 3];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                let mut acc = 0.0f64;
                for (k, tk) in t.iter().enumerate() {
                    acc += p2[r * 4 + k] * tk[c];
                }
                *v = acc as f32;
            }
        }
        Camera::from_matrix(&m)
    }

    /// From a stored composed matrix (3x4 f32, row-major rows), e.g. read from a model file.
    pub fn from_matrix(m: &[[f32; 4]; 3]) -> Result<Camera, CameraError> {
        for (i, v) in m.iter().flatten().enumerate() {
            if !v.is_finite() {
                return Err(CameraError::NonFinite { index: i });
            }
        }
        Ok(Camera { m: *m })
    }

    /// The composed 3x4 f32 matrix `P2 * Tr`.
    pub const fn matrix(&self) -> [[f32; 4]; 3] {
        self.m
    }

    /// The homogeneous image coordinates `(a, b, w) = M * (x, y, z, 1)`, each row as
    /// `((m0 * x + m1 * y) + m2 * z) + m3` in f32.
    pub fn homogeneous(&self, p: [f32; 3]) -> [f32; 3] {
        let row = |r: &[f32; 4]| r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + r[3];
        [row(&self.m[0]), row(&self.m[1]), row(&self.m[2])]
    }

    /// Projects a LiDAR-frame point (metres); `None` when it is not in front of the camera
    /// (`depth <= 0`, or any coordinate non-finite).
    pub fn project(&self, p_velo: [f32; 3]) -> Option<Projection> {
        let [a, b, w] = self.homogeneous(p_velo);
        // `!(w > 0)` also rejects NaN.
        if !(w > 0.0 && w.is_finite()) {
            return None;
        }
        let (u, v) = (a / w, b / w);
        if !(u.is_finite() && v.is_finite()) {
            return None;
        }
        Some(Projection { u, v, depth_m: w })
    }
}

/// The network's image space: the 1220 x 370 crop divided by `img_div` (floor).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageSpace {
    div: usize,
    w: usize,
    h: usize,
}

impl ImageSpace {
    /// Image space for `img_div` in 1, 2, 4 (as `Config::img_div`).
    pub const fn new(img_div: usize) -> Result<ImageSpace, CameraError> {
        if !matches!(img_div, 1 | 2 | 4) {
            return Err(CameraError::BadImageDiv(img_div));
        }
        Ok(ImageSpace {
            div: img_div,
            w: CROP_W / img_div,
            h: CROP_H / img_div,
        })
    }

    /// The divisor `img_div`.
    pub const fn div(&self) -> usize {
        self.div
    }

    /// Width in pixels (`1220 / img_div`).
    pub const fn w(&self) -> usize {
        self.w
    }

    /// Height in pixels (`370 / img_div`, floor).
    pub const fn h(&self) -> usize {
        self.h
    }

    /// Number of pixels `h * w`.
    pub const fn len(&self) -> usize {
        self.w * self.h
    }

    /// Always false (every image space has pixels; present for API symmetry with `len`).
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Image-space `(row, col)` of a projection, or `None` outside the crop (see module docs).
    pub fn pixel(&self, p: &Projection) -> Option<(usize, usize)> {
        let inside = p.depth_m > 0.0
            && p.u >= 0.0
            && p.u < CROP_W as f32
            && p.v >= 0.0
            && p.v < CROP_H as f32;
        if !inside {
            return None;
        }
        let col = floorf(p.u) as usize / self.div;
        let row = floorf(p.v) as usize / self.div;
        if row >= self.h || col >= self.w {
            return None;
        }
        Some((row, col))
    }

    /// Image-space pixel index `row * w + col` of a projection, or `None` outside the crop.
    pub fn pixel_index(&self, p: &Projection) -> Option<usize> {
        let (r, c) = self.pixel(p)?;
        Some(r * self.w + c)
    }
}

#[cfg(test)]
// Tests fail by panicking; unwrap on known-good fixtures is the point there.
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests {
    use super::*;

    /// Sequence 09's P2 (KITTI odometry calib.txt).
    pub(crate) const P2_09: [f64; 12] = [
        7.070912e+02,
        0.0,
        6.018873e+02,
        4.688783e+01,
        0.0,
        7.070912e+02,
        1.831104e+02,
        1.178601e-01,
        0.0,
        0.0,
        1.0,
        6.203223e-03,
    ];
    /// Sequence 09's Tr (KITTI odometry calib, drives 04-10).
    pub(crate) const TR_09: [f64; 12] = [
        -1.857739385241e-03,
        -9.999659513510e-01,
        -8.039975204516e-03,
        -4.784029760483e-03,
        -6.481465826011e-03,
        8.051860151134e-03,
        -9.999466081774e-01,
        -7.337429464231e-02,
        9.999773098287e-01,
        -1.805528627661e-03,
        -6.496203536139e-03,
        -3.339968064433e-01,
    ];

    /// A pinhole camera (f = 500 px, principal point (600, 180)) in the KITTI axes, shared
    /// by the camera, FoV and sparse-depth tests.
    pub(crate) fn simple() -> Camera {
        // P2 = [f 0 cx 0; 0 f cy 0; 0 0 1 0], Tr = KITTI axes (x_cam=-y, y_cam=-z, z_cam=x).
        let p2 = [
            500.0, 0.0, 600.0, 0.0, 0.0, 500.0, 180.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let tr = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        Camera::new(&p2, &tr).unwrap()
    }

    #[test]
    fn point_on_optical_axis_projects_to_principal_point() {
        let cam = simple();
        let p = cam.project([10.0, 0.0, 0.0]).unwrap();
        assert_eq!(
            p,
            Projection {
                u: 600.0,
                v: 180.0,
                depth_m: 10.0
            }
        );
        // 1 m left (+y) at 10 m moves 50 px to smaller u; 1 m up (+z) to smaller v.
        let q = cam.project([10.0, 1.0, 1.0]).unwrap();
        assert_eq!((q.u, q.v), (550.0, 130.0));
        assert_eq!(cam.project([-1.0, 0.0, 0.0]), None);
        assert_eq!(cam.project([0.0, 0.0, 0.0]), None);
        assert_eq!(cam.project([f32::NAN, 0.0, 0.0]), None);
    }

    #[test]
    fn composition_matches_explicit_product() {
        let cam = Camera::new(&P2_09, &TR_09).unwrap();
        let x = [12.5f64, -3.25, 0.5];
        let trp: [f64; 3] = core::array::from_fn(|r| {
            TR_09[r * 4] * x[0]
                + TR_09[r * 4 + 1] * x[1]
                + TR_09[r * 4 + 2] * x[2]
                + TR_09[r * 4 + 3]
        });
        let h: [f64; 3] = core::array::from_fn(|r| {
            P2_09[r * 4] * trp[0]
                + P2_09[r * 4 + 1] * trp[1]
                + P2_09[r * 4 + 2] * trp[2]
                + P2_09[r * 4 + 3]
        });
        let p = cam.project([12.5, -3.25, 0.5]).unwrap();
        assert!((p.depth_m as f64 - h[2]).abs() < 1e-4, "{p:?} {h:?}");
        assert!((p.u as f64 - h[0] / h[2]).abs() < 1e-3);
        assert!((p.v as f64 - h[1] / h[2]).abs() < 1e-3);
        // The arithmetic order is the documented one, bit for bit.
        let m = cam.matrix();
        let q = [12.5f32, -3.25, 0.5];
        let w = ((m[2][0] * q[0] + m[2][1] * q[1]) + m[2][2] * q[2]) + m[2][3];
        assert_eq!(p.depth_m.to_bits(), w.to_bits());
    }

    #[test]
    fn constructor_and_image_space_validate() {
        let mut p2 = P2_09;
        p2[3] = f64::NAN;
        assert_eq!(
            Camera::new(&p2, &TR_09),
            Err(CameraError::NonFinite { index: 3 })
        );
        assert!(matches!(
            Camera::new(&P2_09, &[0.0; 12]),
            Err(CameraError::BadTr(_))
        ));
        assert_eq!(
            Camera::from_slices(&P2_09[..11], &TR_09),
            Err(CameraError::BadLen { got: 11 })
        );
        assert_eq!(ImageSpace::new(3), Err(CameraError::BadImageDiv(3)));
        let s4 = ImageSpace::new(4).unwrap();
        assert_eq!((s4.w(), s4.h()), (305, 92));
        let s2 = ImageSpace::new(2).unwrap();
        assert_eq!((s2.w(), s2.h(), s2.len()), (610, 185, 610 * 185));
    }

    #[test]
    fn pixel_rule() {
        let s1 = ImageSpace::new(1).unwrap();
        let s2 = ImageSpace::new(2).unwrap();
        let s4 = ImageSpace::new(4).unwrap();
        let pr = |u, v| Projection { u, v, depth_m: 5.0 };
        assert_eq!(s1.pixel(&pr(0.0, 0.0)), Some((0, 0)));
        assert_eq!(s1.pixel(&pr(1219.99, 369.99)), Some((369, 1219)));
        assert_eq!(
            s1.pixel_index(&pr(1219.99, 369.99)),
            Some(369 * 1220 + 1219)
        );
        assert_eq!(s1.pixel(&pr(1220.0, 10.0)), None);
        assert_eq!(s1.pixel(&pr(10.0, 370.0)), None);
        assert_eq!(s1.pixel(&pr(-0.001, 10.0)), None);
        assert_eq!(s1.pixel(&pr(f32::NAN, 10.0)), None);
        assert_eq!(s2.pixel(&pr(1219.5, 369.5)), Some((184, 609)));
        assert_eq!(s2.pixel_index(&pr(3.0, 5.0)), Some(2 * 610 + 1));
        assert_eq!(s4.pixel(&pr(100.0, 367.9)), Some((91, 25)));
        assert_eq!(s4.pixel(&pr(100.0, 368.0)), None);
        assert_eq!(
            s1.pixel(&Projection {
                u: 1.0,
                v: 1.0,
                depth_m: 0.0
            }),
            None
        );
    }
}
