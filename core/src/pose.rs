//! Rigid transforms in f64 for KITTI poses and the LiDAR-camera calibration.
//!
//! KITTI stores `poses.txt` (camera-0 to world) and `Tr` (velodyne to camera 0) as 3x4
//! row-major matrices `[R | t]`. In the LiDAR frame (docs/conventions.md "Poses"):
//! `T_velo(t) = Tr^-1 * Pose(t) * Tr`. Between two frames:
//!
//! - [`cur_to_prev`] `= T_velo(t-1)^-1 * T_velo(t)` moves points of the current frame's LiDAR
//!   coordinates into the previous frame's: the warp pull uses it (for every current voxel,
//!   where was it in the previous volume).
//! - [`prev_to_cur`] `= T_velo(t)^-1 * T_velo(t-1)` moves previous-frame points into the
//!   current frame (the paper's `P_t = T_t^-1 * T_{t-1} * P_{t-1}`; ground-truth accumulation).
//!
//! The algebra is f64 so that chaining poses over a sequence loses nothing that matters; the
//! engine rounds the final transform to f32 once (see `warp`).

/// Largest tolerated deviation of `R^T R` from the identity (per element) in the constructor.
/// KITTI's published matrices are orthonormal to about 1e-6; this rejects non-rigid input,
/// for which the rigid inverse would be silently wrong.
pub const RIGID_TOL: f64 = 1e-3;

/// Errors of pose construction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseError {
    /// A slice did not hold exactly 12 numbers (`got` given).
    BadLen {
        /// Numbers given.
        got: usize,
    },
    /// Element `index` (0..12, row-major 3x4) is NaN or infinite.
    NonFinite {
        /// Row-major index of the offending element.
        index: usize,
    },
    /// The 3x3 part is not a rotation (`R^T R` differs from I by more than [`RIGID_TOL`]).
    NotRigid,
}

/// A rigid transform `[R | t; 0 0 0 1]` as a row-major 4x4 f64 matrix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid {
    m: [[f64; 4]; 4],
}

impl Rigid {
    /// The identity transform.
    pub const fn identity() -> Rigid {
        Rigid {
            m: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        }
    }

    /// From a KITTI 3x4 row-major `[R | t]` (12 numbers, as in `poses.txt` and `Tr`).
    /// Rejects non-finite elements and a non-orthonormal `R`.
    pub fn from_3x4(a: &[f64; 12]) -> Result<Rigid, PoseError> {
        if let Some(index) = a.iter().position(|v| !v.is_finite()) {
            return Err(PoseError::NonFinite { index });
        }
        let mut m = Rigid::identity().m;
        for r in 0..3 {
            for c in 0..4 {
                m[r][c] = a[r * 4 + c];
            }
        }
        for i in 0..3 {
            for j in 0..3 {
                let d: f64 = (0..3).map(|k| m[k][i] * m[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                if d.is_nan() || (d - want).abs() > RIGID_TOL {
                    return Err(PoseError::NotRigid);
                }
            }
        }
        Ok(Rigid { m })
    }

    /// Like [`Rigid::from_3x4`] from a slice that must hold exactly 12 numbers.
    pub fn from_slice(a: &[f64]) -> Result<Rigid, PoseError> {
        let arr: &[f64; 12] = a
            .try_into()
            .map_err(|_| PoseError::BadLen { got: a.len() })?;
        Rigid::from_3x4(arr)
    }

    /// A pure translation by `t` metres.
    pub const fn translation(t: [f64; 3]) -> Rigid {
        let mut r = Rigid::identity();
        r.m[0][3] = t[0];
        r.m[1][3] = t[1];
        r.m[2][3] = t[2];
        r
    }

    /// The row-major 4x4 matrix.
    pub const fn matrix(&self) -> [[f64; 4]; 4] {
        self.m
    }

    /// The top 3x4 rows, row-major (the KITTI text layout).
    pub fn to_3x4(&self) -> [f64; 12] {
        core::array::from_fn(|i| self.m[i / 4][i % 4])
    }

    /// The translation part `t` in metres.
    pub const fn t(&self) -> [f64; 3] {
        [self.m[0][3], self.m[1][3], self.m[2][3]]
    }

    /// Length of the translation in metres (the motion between frames of a relative pose).
    pub fn translation_norm(&self) -> f64 {
        let [x, y, z] = self.t();
        libm::sqrt(x * x + y * y + z * z)
    }

    /// Rotation angle of the rotation part in degrees, `acos((trace(R) - 1) / 2)` in `0..=180`
    /// (the cosine clamped to `-1..=1` so that rounding never gives NaN).
    pub fn rotation_deg(&self) -> f64 {
        let tr = self.m[0][0] + self.m[1][1] + self.m[2][2];
        let c = ((tr - 1.0) * 0.5).clamp(-1.0, 1.0);
        libm::acos(c).to_degrees()
    }

    /// Composition `self * rhs`: apply `rhs` first, then `self`.
    pub fn mul(&self, rhs: &Rigid) -> Rigid {
        let mut m = [[0.0f64; 4]; 4];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                let mut acc = 0.0;
                for k in 0..4 {
                    acc += self.m[r][k] * rhs.m[k][c];
                }
                *v = acc;
            }
        }
        Rigid { m }
    }

    /// Rigid inverse `[R^T | -R^T t]`.
    pub fn inverse(&self) -> Rigid {
        let s = &self.m;
        let mut m = Rigid::identity().m;
        for (r, row) in m.iter_mut().take(3).enumerate() {
            // Row r of R^T is column r of R.
            let rt = [s[0][r], s[1][r], s[2][r]];
            row[0] = rt[0];
            row[1] = rt[1];
            row[2] = rt[2];
            row[3] = -(rt[0] * s[0][3] + rt[1] * s[1][3] + rt[2] * s[2][3]);
        }
        Rigid { m }
    }

    /// Applies the transform to a point in metres: `R p + t` (f64).
    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        core::array::from_fn(|r| {
            self.m[r][0] * p[0] + self.m[r][1] * p[1] + self.m[r][2] * p[2] + self.m[r][3]
        })
    }

    /// Applies the transform to an f32 point: widened to f64, transformed, rounded to f32.
    /// This is how the ground-truth builder moves LiDAR points (f64 transform, then the f32
    /// voxelizer arithmetic of `grid`).
    pub fn transform_point_f32(&self, p: [f32; 3]) -> [f32; 3] {
        let q = self.transform_point([p[0] as f64, p[1] as f64, p[2] as f64]);
        [q[0] as f32, q[1] as f32, q[2] as f32]
    }

    /// Largest absolute element difference to `other` (for tests and consistency checks).
    pub fn max_abs_diff(&self, other: &Rigid) -> f64 {
        let mut d = 0.0f64;
        for r in 0..4 {
            for c in 0..4 {
                d = d.max((self.m[r][c] - other.m[r][c]).abs());
            }
        }
        d
    }
}

/// A camera-0 pose (`poses.txt`) expressed in the LiDAR frame: `Tr^-1 * Pose * Tr`.
pub fn velo_pose(pose_cam: &Rigid, tr: &Rigid) -> Rigid {
    tr.inverse().mul(pose_cam).mul(tr)
}

/// `prev^-1 * cur`: moves points from the current LiDAR frame into the previous one
/// (`T_velo(t-1)^-1 * T_velo(t)`, used by the warp pull).
pub fn cur_to_prev(prev_velo: &Rigid, cur_velo: &Rigid) -> Rigid {
    prev_velo.inverse().mul(cur_velo)
}

/// `cur^-1 * prev`: moves points from the previous LiDAR frame into the current one
/// (`T_velo(t)^-1 * T_velo(t-1)`, docs/conventions.md "Poses").
pub fn prev_to_cur(prev_velo: &Rigid, cur_velo: &Rigid) -> Rigid {
    cur_velo.inverse().mul(prev_velo)
}

#[cfg(test)]
// Tests fail by panicking; unwrap on known-good fixtures is the point there.
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn rotation_angle_of_known_rotations() {
        assert_eq!(Rigid::identity().rotation_deg(), 0.0);
        let r = synth(30f64.to_radians(), 0.0, [1.0, 2.0, 3.0]);
        assert!((r.rotation_deg() - 30.0).abs() < 1e-9);
        let r = synth(0.0, 170f64.to_radians(), [0.0; 3]);
        assert!((r.rotation_deg() - 170.0).abs() < 1e-9);
    }

    /// A rotation about z by `a` radians then about x by `b`, with translation `t`.
    fn synth(a: f64, b: f64, t: [f64; 3]) -> Rigid {
        let (sa, ca) = (a.sin(), a.cos());
        let (sb, cb) = (b.sin(), b.cos());
        let rz = [[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]];
        let rx = [[1.0, 0.0, 0.0], [0.0, cb, -sb], [0.0, sb, cb]];
        let mut v = [0.0; 12];
        for r in 0..3 {
            for c in 0..3 {
                v[r * 4 + c] = (0..3).map(|k| rx[r][k] * rz[k][c]).sum();
            }
            v[r * 4 + 3] = t[r];
        }
        Rigid::from_3x4(&v).unwrap()
    }

    /// The KITTI velodyne-to-camera style Tr: x_cam = -y_velo, y_cam = -z_velo, z_cam = x_velo.
    fn kitti_like_tr() -> Rigid {
        Rigid::from_3x4(&[
            0.0, -1.0, 0.0, -0.004, 0.0, 0.0, -1.0, -0.076, 1.0, 0.0, 0.0, -0.27,
        ])
        .unwrap()
    }

    #[test]
    fn inverse_times_pose_is_identity() {
        let p = synth(0.7, -0.3, [3.0, -1.5, 10.0]);
        assert!(p.inverse().mul(&p).max_abs_diff(&Rigid::identity()) < 1e-12);
        assert!(p.mul(&p.inverse()).max_abs_diff(&Rigid::identity()) < 1e-12);
        assert!(p.mul(&Rigid::identity()).max_abs_diff(&p) == 0.0);
        let q = p.transform_point([1.0, 2.0, 3.0]);
        let back = p.inverse().transform_point(q);
        for a in 0..3 {
            assert!((back[a] - [1.0, 2.0, 3.0][a]).abs() < 1e-12);
        }
    }

    #[test]
    fn composition_order() {
        let a = Rigid::translation([1.0, 0.0, 0.0]);
        let b = synth(core::f64::consts::FRAC_PI_2, 0.0, [0.0, 0.0, 0.0]);
        // (a * b) p = a(b(p)): rotate (1,0,0) to (0,1,0), then shift x by 1.
        let q = a.mul(&b).transform_point([1.0, 0.0, 0.0]);
        assert!((q[0] - 1.0).abs() < 1e-12 && (q[1] - 1.0).abs() < 1e-12 && q[2].abs() < 1e-12);
    }

    #[test]
    fn velo_pose_formula_on_synthetic_tr() {
        let tr = kitti_like_tr();
        // The camera moves 2 m forward (camera z) between frames: the LiDAR sees it as +2 m x.
        let pose0 = Rigid::identity();
        let pose1 = Rigid::translation([0.0, 0.0, 2.0]);
        let v0 = velo_pose(&pose0, &tr);
        let v1 = velo_pose(&pose1, &tr);
        assert!(v0.max_abs_diff(&Rigid::identity()) < 1e-12);
        let want = Rigid::translation([2.0, 0.0, 0.0]);
        assert!(v1.max_abs_diff(&want) < 1e-12, "{v1:?}");
        // Explicit formula: Tr^-1 * Pose * Tr.
        let p = synth(0.2, 0.1, [0.5, -0.2, 3.0]);
        let f = tr.inverse().mul(&p).mul(&tr);
        assert_eq!(velo_pose(&p, &tr), f);
        // A static point 10 m ahead in frame 1 was 12 m ahead in frame 0.
        let c2p = cur_to_prev(&v0, &v1);
        let q = c2p.transform_point([10.0, 0.0, 0.0]);
        assert!((q[0] - 12.0).abs() < 1e-12);
        let p2c = prev_to_cur(&v0, &v1);
        assert!(p2c.mul(&c2p).max_abs_diff(&Rigid::identity()) < 1e-12);
        assert!((p2c.transform_point([12.0, 0.0, 0.0])[0] - 10.0).abs() < 1e-12);
        assert!((c2p.translation_norm() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn constructor_validates() {
        let mut v = Rigid::identity().to_3x4();
        v[5] = f64::NAN;
        assert_eq!(Rigid::from_3x4(&v), Err(PoseError::NonFinite { index: 5 }));
        v[5] = 1.0;
        v[11] = f64::INFINITY;
        assert_eq!(Rigid::from_3x4(&v), Err(PoseError::NonFinite { index: 11 }));
        v[11] = 0.0;
        v[0] = 2.0;
        assert_eq!(Rigid::from_3x4(&v), Err(PoseError::NotRigid));
        assert_eq!(
            Rigid::from_slice(&[0.0; 11]),
            Err(PoseError::BadLen { got: 11 })
        );
        let t = kitti_like_tr();
        assert_eq!(Rigid::from_slice(&t.to_3x4()), Ok(t));
        assert_eq!(
            t.transform_point_f32([1.0, 2.0, 3.0]),
            [-2.004, -3.076, 0.73]
        );
    }
}
