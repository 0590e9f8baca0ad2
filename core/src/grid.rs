//! The SemanticKITTI voxel grid (docs/conventions.md "Grid") at any scale 1:k.
//!
//! The full grid is 256 x 256 x 32 voxels of 0.2 m in the LiDAR frame of the current scan, min
//! corner (0, -25.6, -2.0) m. Scale 1:k is the same box with k-times larger voxels
//! (k in 1, 2, 4, 8, 16). Flat index `(x * Y + y) * Z + z` (z fastest).
//!
//! Point-to-voxel arithmetic reproduces the official SemanticKITTI voxelizer exactly:
//! `floor((p - min) / size)` per axis, every step in f32, with `size = 0.2f32 * k` (exact, as k
//! is a power of two, so at 1:1 it is the division by `0.2f32` of the official code).

/// Edge of a 1:1 voxel, in metres.
pub const VOXEL_M: f32 = 0.2;
/// Min corner of the grid box in the LiDAR frame, in metres (x forward, y left, z up).
pub const ORIGIN_M: [f32; 3] = [0.0, -25.6, -2.0];
/// Dimensions of the 1:1 grid in voxels (x, y, z).
pub const FULL: [usize; 3] = [256, 256, 32];
/// Voxels in the 1:1 grid (2,097,152).
pub const FULL_LEN: usize = FULL[0] * FULL[1] * FULL[2];
/// The scales 1:k the grid supports.
pub const SCALES: [usize; 5] = [1, 2, 4, 8, 16];

/// Errors of grid construction and grid helpers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridError {
    /// The scale is not one of [`SCALES`].
    BadScale(usize),
    /// A caller buffer has the wrong length (`expected` elements, `got` given).
    BadLen {
        /// Required length in elements.
        expected: usize,
        /// Length given.
        got: usize,
    },
}

/// The SemanticKITTI grid box at scale 1:k: dimensions, voxel size and index arithmetic.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    scale: usize,
    dims: [usize; 3],
    size: f32,
}

impl Grid {
    /// The grid at scale 1:`scale`; `scale` must be one of [`SCALES`].
    pub const fn new(scale: usize) -> Result<Grid, GridError> {
        if !matches!(scale, 1 | 2 | 4 | 8 | 16) {
            return Err(GridError::BadScale(scale));
        }
        Ok(Grid {
            scale,
            dims: [FULL[0] / scale, FULL[1] / scale, FULL[2] / scale],
            // Exact: multiplying by a power of two only changes the exponent.
            size: VOXEL_M * scale as f32,
        })
    }

    /// The 1:1 grid (256 x 256 x 32).
    pub const fn full() -> Grid {
        Grid {
            scale: 1,
            dims: FULL,
            size: VOXEL_M,
        }
    }

    /// The scale k of this 1:k grid.
    pub const fn scale(&self) -> usize {
        self.scale
    }

    /// Dimensions in voxels (x, y, z).
    pub const fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Number of voxels.
    pub const fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Always false: every supported grid has voxels (present for API symmetry with `len`).
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Voxel edge in metres (`0.2 * k`, exact in f32).
    pub const fn voxel_m(&self) -> f32 {
        self.size
    }

    /// Min corner of the box in metres ([`ORIGIN_M`]; the same at every scale).
    pub const fn min_m(&self) -> [f32; 3] {
        ORIGIN_M
    }

    /// Flat index `(ix * Y + iy) * Z + iz` of a voxel, or `None` when an index is out of range.
    pub const fn flat(&self, ix: usize, iy: usize, iz: usize) -> Option<usize> {
        let [dx, dy, dz] = self.dims;
        if ix >= dx || iy >= dy || iz >= dz {
            return None;
        }
        Some((ix * dy + iy) * dz + iz)
    }

    /// Voxel indices (x, y, z) of a flat index, or `None` when `flat >= len()`.
    pub const fn coords(&self, flat: usize) -> Option<[usize; 3]> {
        if flat >= self.len() {
            return None;
        }
        let [_, dy, dz] = self.dims;
        Some([flat / (dy * dz), (flat / dz) % dy, flat % dz])
    }

    /// Centre of voxel (ix, iy, iz) in metres: `min + (i + 0.5) * size` per axis in f32
    /// (the sum `i + 0.5` first, then the product, then the add; no FMA).
    ///
    /// Indices are not range checked (a centre outside the box is still well defined); use
    /// [`Grid::flat`] to validate them.
    pub fn centre(&self, ix: usize, iy: usize, iz: usize) -> [f32; 3] {
        let c = |a: usize, i: usize| ORIGIN_M[a] + (i as f32 + 0.5) * self.size;
        [c(0, ix), c(1, iy), c(2, iz)]
    }

    /// Voxel indices of a point in metres (LiDAR frame), the official voxelizer's arithmetic:
    /// `floor((p - min) / size)` per axis in f32; `None` unless `0 <= idx < dim` on every axis
    /// (NaN and infinite coordinates are outside).
    pub fn index_of(&self, p: [f32; 3]) -> Option<[usize; 3]> {
        let mut out = [0usize; 3];
        for a in 0..3 {
            let t = (p[a] - ORIGIN_M[a]) / self.size;
            // floor(t) is in 0..dim exactly when t is in [0, dim) (dim is an integer, exact in
            // f32; `!(t >= 0)` also rejects NaN), and then floor(t) is t truncated toward
            // zero: the cast gives the floor without a `floorf` call (the warp map's hot path).
            if !(t >= 0.0 && t < self.dims[a] as f32) {
                return None;
            }
            out[a] = t as usize;
        }
        Some(out)
    }

    /// Flat index of the voxel containing point `p` (see [`Grid::index_of`]).
    pub fn flat_of(&self, p: [f32; 3]) -> Option<usize> {
        let [ix, iy, iz] = self.index_of(p)?;
        self.flat(ix, iy, iz)
    }

    /// Maps voxel indices of the 1:1 grid to the voxel of this 1:k grid containing it
    /// (`i / k` per axis); `None` when the 1:1 index is out of range.
    pub const fn from_full(&self, idx: [usize; 3]) -> Option<[usize; 3]> {
        if idx[0] >= FULL[0] || idx[1] >= FULL[1] || idx[2] >= FULL[2] {
            return None;
        }
        let k = self.scale;
        Some([idx[0] / k, idx[1] / k, idx[2] / k])
    }

    /// Maps a 1:1 flat index to the flat index of the containing voxel of this 1:k grid.
    pub const fn flat_from_full(&self, full_flat: usize) -> Option<usize> {
        let Some(i) = Grid::full().coords(full_flat) else {
            return None;
        };
        let Some(d) = self.from_full(i) else {
            return None;
        };
        self.flat(d[0], d[1], d[2])
    }
}

/// Nearest upsampling of per-voxel values from a 1:k grid to a finer 1:j grid (`j` divides `k`):
/// every fine voxel takes the value of the coarse voxel containing it. Used to bring L1 labels
/// to 1:1 for SemanticKITTI evaluation.
pub fn upsample_nearest<T: Copy>(
    coarse: &Grid,
    src: &[T],
    fine: &Grid,
    dst: &mut [T],
) -> Result<(), GridError> {
    // Both scales are validated powers of two, so `fine <= coarse` means `fine` divides it.
    if fine.scale > coarse.scale {
        return Err(GridError::BadScale(fine.scale));
    }
    if src.len() != coarse.len() {
        return Err(GridError::BadLen {
            expected: coarse.len(),
            got: src.len(),
        });
    }
    if dst.len() != fine.len() {
        return Err(GridError::BadLen {
            expected: fine.len(),
            got: dst.len(),
        });
    }
    let r = coarse.scale / fine.scale;
    let [fx, fy, fz] = fine.dims;
    let mut out = dst.iter_mut();
    for ix in 0..fx {
        for iy in 0..fy {
            for iz in 0..fz {
                let v = coarse.flat(ix / r, iy / r, iz / r).and_then(|c| src.get(c));
                if let (Some(o), Some(&v)) = (out.next(), v) {
                    *o = v;
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
// Tests fail by panicking; unwrap on known-good fixtures is the point there.
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn dims_and_sizes_at_every_scale() {
        for &k in &SCALES {
            let g = Grid::new(k).unwrap();
            assert_eq!(g.dims(), [256 / k, 256 / k, 32 / k]);
            assert_eq!(g.len(), FULL_LEN / (k * k * k));
            assert_eq!(g.voxel_m(), (0.2f64 * k as f64) as f32);
        }
        assert_eq!(Grid::new(3), Err(GridError::BadScale(3)));
        assert_eq!(Grid::new(0), Err(GridError::BadScale(0)));
        assert_eq!(Grid::new(32), Err(GridError::BadScale(32)));
        assert_eq!(Grid::full(), Grid::new(1).unwrap());
    }

    #[test]
    fn flat_coords_centre_round_trip() {
        // Under Miri a coarser sample of x and y (every z still): 61k voxels take minutes there.
        let (sx, sy) = if cfg!(miri) { (61, 47) } else { (7, 5) };
        for &k in &[1usize, 2, 4, 8] {
            let g = Grid::new(k).unwrap();
            let [dx, dy, dz] = g.dims();
            for ix in (0..dx).step_by(sx) {
                for iy in (0..dy).step_by(sy) {
                    for iz in 0..dz {
                        let f = g.flat(ix, iy, iz).unwrap();
                        assert_eq!(f, (ix * dy + iy) * dz + iz);
                        assert_eq!(g.coords(f), Some([ix, iy, iz]));
                        let c = g.centre(ix, iy, iz);
                        assert_eq!(g.index_of(c), Some([ix, iy, iz]), "k={k} {ix} {iy} {iz}");
                    }
                }
            }
            assert_eq!(g.flat(dx, 0, 0), None);
            assert_eq!(g.flat(0, dy, 0), None);
            assert_eq!(g.flat(0, 0, dz), None);
            assert_eq!(g.coords(g.len()), None);
            assert_eq!(g.coords(g.len() - 1), Some([dx - 1, dy - 1, dz - 1]));
        }
    }

    #[test]
    fn known_point_voxel() {
        let g = Grid::full();
        // (10.05, 0.05, 0.05): x (10.05)/0.2 = 50.25 -> 50; y 25.65/0.2 -> 128; z 2.05/0.2 -> 10.
        assert_eq!(g.index_of([10.05, 0.05, 0.05]), Some([50, 128, 10]));
        assert_eq!(
            g.flat_of([10.05, 0.05, 0.05]),
            Some((50 * 256 + 128) * 32 + 10)
        );
        let g2 = Grid::new(2).unwrap();
        assert_eq!(g2.index_of([10.05, 0.05, 0.05]), Some([25, 64, 5]));
        // Box edges: min corner inside, max corner outside, NaN/inf outside.
        assert_eq!(g.index_of([0.0, -25.6, -2.0]), Some([0, 0, 0]));
        assert_eq!(g.index_of([51.2, 0.0, 0.0]), None);
        assert_eq!(g.index_of([-0.01, 0.0, 0.0]), None);
        assert_eq!(g.index_of([1.0, 25.6, 0.0]), None);
        assert_eq!(g.index_of([1.0, 0.0, 4.4]), None);
        assert_eq!(g.index_of([f32::NAN, 0.0, 0.0]), None);
        assert_eq!(g.index_of([1.0, f32::INFINITY, 0.0]), None);
        assert_eq!(g.centre(0, 0, 0), [0.1, -25.5, -1.9]);
    }

    #[test]
    fn index_of_is_the_f32_formula() {
        // Compare against the formula written out in f32 on awkward values near boundaries.
        let g = Grid::full();
        for i in 0..2000 {
            let x = i as f32 * 0.0256 - 0.3;
            let p = [x, x - 25.6, x * 0.1 - 2.0];
            let want: Option<[usize; 3]> = (|| {
                let mut o = [0; 3];
                for a in 0..3 {
                    let f = ((p[a] - ORIGIN_M[a]) / 0.2f32).floor();
                    if f < 0.0 || f >= FULL[a] as f32 {
                        return None;
                    }
                    o[a] = f as usize;
                }
                Some(o)
            })();
            assert_eq!(g.index_of(p), want, "{p:?}");
        }
    }

    #[test]
    fn index_of_equals_the_floorf_form_at_edges() {
        use libm::floorf;
        // The previous implementation, `floorf` then the range check, as the oracle.
        let oracle = |g: &Grid, p: [f32; 3]| -> Option<[usize; 3]> {
            let mut o = [0; 3];
            for a in 0..3 {
                let f = floorf((p[a] - ORIGIN_M[a]) / g.size);
                if !(f >= 0.0 && f < g.dims()[a] as f32) {
                    return None;
                }
                o[a] = f as usize;
            }
            Some(o)
        };
        for scale in [1, 2, 4, 8] {
            let g = Grid::new(scale).unwrap();
            let mut vals = vec![f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, 0.0];
            for (&origin, dim) in ORIGIN_M.iter().zip(g.dims()) {
                for k in [0usize, 1, dim - 1, dim, dim + 1] {
                    let edge = origin + k as f32 * g.size;
                    let mut v = edge;
                    for _ in 0..3 {
                        v = v.next_down();
                    }
                    for _ in 0..7 {
                        vals.push(v);
                        v = v.next_up();
                    }
                }
            }
            for &x in &vals {
                for &y in &vals {
                    for &z in &vals {
                        let p = [x, y, z];
                        assert_eq!(g.index_of(p), oracle(&g, p), "scale {scale} {p:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn downsample_and_upsample() {
        let g4 = Grid::new(4).unwrap();
        assert_eq!(g4.from_full([255, 0, 31]), Some([63, 0, 7]));
        assert_eq!(g4.from_full([256, 0, 0]), None);
        let f = Grid::full().flat(9, 13, 5).unwrap();
        assert_eq!(g4.flat_from_full(f), g4.flat(2, 3, 1));
        // A 1:1 point's 1:1 voxel downsampled equals the 1:4 voxel of the point.
        let p = [12.345, -3.21, 0.77];
        assert_eq!(
            g4.from_full(Grid::full().index_of(p).unwrap()),
            g4.index_of(p)
        );

        let g8 = Grid::new(8).unwrap();
        let src: [u8; 32 * 32 * 4] = core::array::from_fn(|i| (i % 251) as u8);
        let mut dst = [0u8; 64 * 64 * 8];
        upsample_nearest(&g8, &src, &g4, &mut dst).unwrap();
        assert_eq!(
            dst[g4.flat(5, 7, 3).unwrap()],
            src[g8.flat(2, 3, 1).unwrap()]
        );
        assert_eq!(
            upsample_nearest(&g8, &src, &g4, &mut dst[1..]),
            Err(GridError::BadLen {
                expected: 64 * 64 * 8,
                got: 64 * 64 * 8 - 1
            })
        );
        assert_eq!(
            upsample_nearest(&g4, &dst, &g8, &mut [0u8; 32 * 32 * 4]),
            Err(GridError::BadScale(8))
        );
    }
}
