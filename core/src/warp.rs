//! The inter-frame warp map (docs/contracts.md): nearest-voxel pull of the previous frame's
//! hidden state into the current grid.
//!
//! For every voxel of the current grid at 1:k, its centre ([`Grid::centre`], f32) is moved by
//! `cur_to_prev = T_velo(t-1)^-1 * T_velo(t)` ([`crate::pose::cur_to_prev`]) into the previous
//! frame's LiDAR coordinates, and floored into the previous grid with the voxelizer arithmetic
//! ([`Grid::index_of`]). The map holds that flat index, or [`OUTSIDE`].
//!
//! Arithmetic (bit-exact across targets): the f64 transform is rounded once to a 3x4 f32
//! matrix `M` ([`WarpXform::new`]); each moved coordinate is `((m0 * x + m1 * y) + m2 * z) + m3`
//! in f32, plain multiplies and adds in that order, no FMA.

use crate::grid::Grid;
use crate::pose::Rigid;

/// Warp-map value of a current voxel whose centre falls outside the previous grid.
pub const OUTSIDE: u32 = u32::MAX;

/// Errors of the warp map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WarpError {
    /// The output does not hold one entry per voxel of the grid.
    BadLen {
        /// Required length (voxels of the grid).
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A matrix element is NaN or infinite (row-major index 0..12).
    NonFinite {
        /// Row-major index of the offending element.
        index: usize,
    },
}

/// The current-to-previous transform in its f32 3x4 form, bound to a grid, so the engine can
/// map single voxels on the fly with exactly the arithmetic of [`warp_map`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpXform {
    grid: Grid,
    m: [[f32; 4]; 3],
}

impl WarpXform {
    /// Rounds `cur_to_prev` (f64) to f32 once, for `grid` (the same grid and scale in both
    /// frames).
    pub fn new(grid: &Grid, cur_to_prev: &Rigid) -> WarpXform {
        let a = cur_to_prev.matrix();
        let m = core::array::from_fn(|r| core::array::from_fn(|c| a[r][c] as f32));
        WarpXform { grid: *grid, m }
    }

    /// From a stored f32 3x4 matrix (e.g. computed on the host); rejects non-finite elements.
    pub fn from_matrix(grid: &Grid, m: &[[f32; 4]; 3]) -> Result<WarpXform, WarpError> {
        if let Some(index) = m.iter().flatten().position(|v| !v.is_finite()) {
            return Err(WarpError::NonFinite { index });
        }
        Ok(WarpXform { grid: *grid, m: *m })
    }

    /// The f32 3x4 matrix.
    pub const fn matrix(&self) -> [[f32; 4]; 3] {
        self.m
    }

    /// The grid the transform maps within.
    pub const fn grid(&self) -> Grid {
        self.grid
    }

    /// Moves a point (metres, current frame) into the previous frame, f32 in the documented order.
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let row = |r: &[f32; 4]| r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + r[3];
        [row(&self.m[0]), row(&self.m[1]), row(&self.m[2])]
    }

    /// Previous-grid flat index of current voxel (ix, iy, iz), or `None` when the voxel is out
    /// of range or its moved centre falls outside the previous grid.
    pub fn map_voxel(&self, ix: usize, iy: usize, iz: usize) -> Option<usize> {
        self.grid.flat(ix, iy, iz)?;
        let q = self.apply(self.grid.centre(ix, iy, iz));
        self.grid.flat_of(q)
    }

    /// Like [`WarpXform::map_voxel`] from a current flat index.
    pub fn map_flat(&self, flat: usize) -> Option<usize> {
        let [x, y, z] = self.grid.coords(flat)?;
        self.map_voxel(x, y, z)
    }
}

/// Writes the warp map of `grid` (`grid.len()` entries, flat order: previous-grid flat index
/// or [`OUTSIDE`]) and returns the number of current voxels that land inside.
///
/// The scalar map ([`warp_map_scalar`]); the engine computes its maps through
/// `Kernels::warp_map`, which gives the same bits with each target's vectors.
pub fn warp_map(grid: &Grid, cur_to_prev: &Rigid, out: &mut [u32]) -> Result<usize, WarpError> {
    warp_map_scalar(&WarpXform::new(grid, cur_to_prev), out)
}

/// Checks that `out` has one entry per voxel of `x`'s grid.
fn check_len(x: &WarpXform, out: &[u32]) -> Result<(), WarpError> {
    let n = x.grid.len();
    if out.len() != n {
        return Err(WarpError::BadLen {
            expected: n,
            got: out.len(),
        });
    }
    Ok(())
}

/// The warp map of a prepared [`WarpXform`], voxel by voxel: the reference every vector map
/// is tested against (`Kernels::warp_map`'s default).
pub fn warp_map_scalar(x: &WarpXform, out: &mut [u32]) -> Result<usize, WarpError> {
    check_len(x, out)?;
    Ok(map_scalar(x, out))
}

/// [`warp_map_scalar`] 4 voxels of a z row at a time ([`map_vector`]; the NEON kernels'
/// `Kernels::warp_map`), voxel by voxel for grids whose rows it does not take.
#[cfg(any(target_arch = "aarch64", test))]
pub fn warp_map_neon(x: &WarpXform, out: &mut [u32]) -> Result<usize, WarpError> {
    check_len(x, out)?;
    Ok(map_vector(x, out).unwrap_or_else(|| map_scalar(x, out)))
}

/// The voxel-by-voxel map (`out.len()` checked by the caller): the scalar twin of
/// [`map_vector`].
fn map_scalar(x: &WarpXform, out: &mut [u32]) -> usize {
    let [dx, dy, dz] = x.grid.dims();
    let mut cells = out.iter_mut();
    let mut inside = 0usize;
    for ix in 0..dx {
        for iy in 0..dy {
            for iz in 0..dz {
                let Some(o) = cells.next() else {
                    return inside;
                };
                *o = match x.map_voxel(ix, iy, iz).and_then(|f| u32::try_from(f).ok()) {
                    Some(f) => {
                        inside += 1;
                        f
                    }
                    None => OUTSIDE,
                };
            }
        }
    }
    inside
}

/// Longest z row the vector map takes (the 1:1 grid's 32).
#[cfg(any(target_arch = "aarch64", test))]
const MAX_Z: usize = 32;

/// The map 4 voxels of a z row at a time (NEON on aarch64, the lane emulation in tests), with
/// exactly [`WarpXform::map_voxel`]'s f32 operations per lane: the centre's x and y terms
/// `m0 * x + m1 * y` once per row (the same two products and sum), then per lane
/// `(.. + m2 * z) + m3`, `(q - min) / size`, the range test and the truncation of
/// [`Grid::index_of`], and the flat index. `None` (nothing written) for rows that are not a
/// multiple of 4 long or longer than [`MAX_Z`]; `out` has `grid.len()` entries.
#[cfg(any(target_arch = "aarch64", test))]
fn map_vector(x: &WarpXform, out: &mut [u32]) -> Option<usize> {
    use crate::kernels::neon::lanes as l;
    let g = x.grid;
    let [dx, dy, dz] = g.dims();
    if dz == 0 || !dz.is_multiple_of(4) || dz > MAX_Z || out.len() != dx * dy * dz {
        return None;
    }
    let m = x.m;
    let mut cz = [0f32; MAX_Z];
    for (iz, c) in cz.iter_mut().enumerate().take(dz) {
        *c = g.centre(0, 0, iz)[2];
    }
    let min = g.min_m();
    let size = l::fsplat(g.voxel_m());
    let dims = [dx, dy, dz];
    let dims_f = dims.map(|d| l::fsplat(d as f32));
    let (m2, m3, o) = (
        m.map(|r| l::fsplat(r[2])),
        m.map(|r| l::fsplat(r[3])),
        min.map(l::fsplat),
    );
    let outside = l::usplat(OUTSIDE);
    let mut inside = l::usplat(0);
    for (row, o_row) in out.chunks_exact_mut(dz).enumerate() {
        let c = g.centre(row / dy, row % dy, 0);
        let base = m.map(|r| l::fsplat(r[0] * c[0] + r[1] * c[1]));
        for (o4, z4) in o_row.chunks_exact_mut(4).zip(cz.chunks_exact(4)) {
            let (Ok(o4), Ok(z4)) = (<&mut [u32; 4]>::try_from(o4), <&[f32; 4]>::try_from(z4))
            else {
                continue;
            };
            let z = l::fld(z4);
            let mut mask = l::usplat(u32::MAX);
            let mut flat = l::usplat(0);
            for a in 0..3 {
                let q = l::fadd(l::fmul_add(m2[a], z, base[a]), m3[a]);
                let t = l::fsub_div(q, o[a], size);
                mask = l::uand(mask, l::in_range(t, dims_f[a]));
                flat = l::umul_add(flat, dims[a] as u32, l::to_u32(t));
            }
            l::ust(o4, l::select(mask, flat, outside));
            inside = l::count(inside, mask);
        }
    }
    Some(l::usum(inside) as usize)
}

#[cfg(test)]
// Tests fail by panicking; unwrap on known-good fixtures is the point there.
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::pose::{cur_to_prev, velo_pose};

    #[test]
    fn identity_warp_is_identity_map() {
        // Under Miri the 1:8 grid (4096 voxels); 1:4 takes minutes there.
        let g = Grid::new(if cfg!(miri) { 8 } else { 4 }).unwrap();
        let mut out = vec![0u32; g.len()];
        let n = warp_map(&g, &Rigid::identity(), &mut out).unwrap();
        assert_eq!(n, g.len());
        assert!(out.iter().enumerate().all(|(i, &v)| v as usize == i));
    }

    #[test]
    fn one_voxel_translation_shifts_every_index_by_one() {
        // Under Miri only the 1:8 grid (the finer ones take minutes to hours there).
        let scales: &[usize] = if cfg!(miri) { &[8] } else { &[2, 4, 8] };
        for &k in scales {
            let g = Grid::new(k).unwrap();
            let s = g.voxel_m() as f64;
            let [dx, dy, dz] = g.dims();
            // The ego moved 1 voxel forward: a current voxel x was at x + 1 in the previous grid.
            let t = Rigid::translation([s, 0.0, 0.0]);
            let mut out = vec![0u32; g.len()];
            let n = warp_map(&g, &t, &mut out).unwrap();
            assert_eq!(n, (dx - 1) * dy * dz, "k={k}");
            for (f, &got) in out.iter().enumerate() {
                let [x, y, z] = g.coords(f).unwrap();
                let want = g.flat(x + 1, y, z).map_or(OUTSIDE, |v| v as u32);
                assert_eq!(got, want, "k={k} {x} {y} {z}");
            }
            // One voxel to the right (-y) and one down (-z).
            let t = Rigid::translation([0.0, -s, -s]);
            let n = warp_map(&g, &t, &mut out).unwrap();
            assert_eq!(n, dx * (dy - 1) * (dz - 1));
            for (f, &got) in out.iter().enumerate() {
                let [x, y, z] = g.coords(f).unwrap();
                let want = match (y.checked_sub(1), z.checked_sub(1)) {
                    (Some(y1), Some(z1)) => g.flat(x, y1, z1).unwrap() as u32,
                    _ => OUTSIDE,
                };
                assert_eq!(got, want);
            }
        }
    }

    #[test]
    fn map_voxel_matches_map_and_bad_len() {
        let g = Grid::new(8).unwrap();
        // A small yaw plus forward motion, through the velo-pose path.
        let a: f64 = 0.05;
        let pose1 = Rigid::from_3x4(&[
            a.cos(),
            0.0,
            a.sin(),
            0.3,
            0.0,
            1.0,
            0.0,
            0.0,
            -a.sin(),
            0.0,
            a.cos(),
            1.2,
        ])
        .unwrap();
        let tr = Rigid::from_3x4(&[0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0])
            .unwrap();
        let c2p = cur_to_prev(&velo_pose(&Rigid::identity(), &tr), &velo_pose(&pose1, &tr));
        let x = WarpXform::new(&g, &c2p);
        let mut out = vec![0u32; g.len()];
        let n = warp_map_scalar(&x, &mut out).unwrap();
        assert!(n > g.len() * 9 / 10 && n < g.len(), "{n}");
        for (f, &got) in out.iter().enumerate() {
            assert_eq!(x.map_flat(f).map_or(OUTSIDE, |v| v as u32), got);
        }
        assert_eq!(x.map_voxel(32, 0, 0), None);
        assert_eq!(
            warp_map(&g, &c2p, &mut out[..5]),
            Err(WarpError::BadLen {
                expected: g.len(),
                got: 5
            })
        );
        let mut m = x.matrix();
        m[1][2] = f32::NAN;
        assert_eq!(
            WarpXform::from_matrix(&g, &m),
            Err(WarpError::NonFinite { index: 6 })
        );
    }

    /// REFERENCE.md, sequence 09: frame 1 -> 0 motion 0.282 m, and 0.9898 of frame 1's 1:2
    /// voxels land inside frame 0's grid.
    #[test]
    // Reads /work/shared (Miri isolates the host) and warps the 1:2 grid (hours interpreted).
    #[cfg_attr(miri, ignore)]
    fn real_seq09_warp_coverage() {
        let root = std::path::Path::new("/work/shared/kitti-mini/dataset/sequences/09");
        let (Ok(calib), Ok(poses)) = (
            std::fs::read_to_string(root.join("calib.txt")),
            std::fs::read_to_string(root.join("poses.txt")),
        ) else {
            crate::test_skip(&format!("{} not present", root.display()));
            return;
        };
        let nums =
            |l: &str| -> Vec<f64> { l.split_whitespace().map(|s| s.parse().unwrap()).collect() };
        let tr_line = calib.lines().find(|l| l.starts_with("Tr:")).unwrap();
        let tr = Rigid::from_slice(&nums(&tr_line[3..])).unwrap();
        let mut lines = poses.lines();
        let p0 = Rigid::from_slice(&nums(lines.next().unwrap())).unwrap();
        let p1 = Rigid::from_slice(&nums(lines.next().unwrap())).unwrap();
        let c2p = cur_to_prev(&velo_pose(&p0, &tr), &velo_pose(&p1, &tr));
        let motion = c2p.translation_norm();
        assert!((motion - 0.282).abs() < 0.0005, "{motion}");
        let g = Grid::new(2).unwrap();
        let mut out = vec![0u32; g.len()];
        let n = warp_map(&g, &c2p, &mut out).unwrap();
        let frac = n as f64 / g.len() as f64;
        eprintln!("seq 09 frame 1 -> 0: motion {motion:.4} m, 1:2 inside fraction {frac:.5}");
        assert!((frac - 0.9898).abs() < 0.0005, "{frac}");
    }
    #[test]
    // Warps the 1:2 and 1:4 grids (minutes interpreted).
    #[cfg_attr(miri, ignore)]
    fn vector_map_matches_the_scalar_map() {
        let a: f64 = 0.031;
        let motions = [
            Rigid::identity(),
            Rigid::translation([0.2831, -0.0412, 0.0137]),
            Rigid::from_3x4(&[
                a.cos(),
                -a.sin(),
                0.0,
                1.7,
                a.sin(),
                a.cos(),
                0.0,
                -0.4,
                0.0,
                0.0,
                1.0,
                0.05,
            ])
            .unwrap(),
            Rigid::translation([-60.0, 3.0, 1.0]),
        ];
        for k in [1, 2, 4, 8] {
            let g = Grid::new(k).unwrap();
            for t in &motions {
                let x = WarpXform::new(&g, t);
                let mut want = vec![7u32; g.len()];
                let n_want = map_scalar(&x, &mut want);
                let mut got = vec![9u32; g.len()];
                let n_got = map_vector(&x, &mut got).unwrap();
                assert_eq!(n_got, n_want, "scale {k}");
                assert!(got == want, "scale {k}");
            }
        }
        // Rows of 2 (the 1:16 grid) are not taken.
        let g = Grid::new(16).unwrap();
        let mut out = vec![0u32; g.len()];
        assert_eq!(
            map_vector(&WarpXform::new(&g, &Rigid::identity()), &mut out),
            None
        );
    }
}
