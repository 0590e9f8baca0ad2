//! The camera field of view over a voxel grid, and the voxel-to-pixel / voxel-depth tables
//! GDP reads (docs/contracts.md).
//!
//! A voxel is in the FoV iff its centre ([`Grid::centre`]) projects by `P2 * Tr`
//! ([`Camera::project`]) with depth > 0 inside the 1220 x 370 crop: `0 <= u < 1220`,
//! `0 <= v < 370`, crop pixel `(floor(v), floor(u))`. In image space (crop / `img_div`) the
//! pixel index is `(floor(v) / img_div) * (1220 / img_div) + floor(u) / img_div`
//! ([`ImageSpace::pixel_index`]).

pub use crate::sparse_depth::DEPTH_UNITS_PER_M;

use crate::camera::{Camera, CameraError, ImageSpace, Projection};
use crate::grid::Grid;
use crate::sparse_depth::depth_from_m;

/// Voxel-to-pixel table value of a voxel outside the FoV.
pub const NO_PIXEL: u32 = u32::MAX;
/// Largest voxel-depth code (`u16::MAX - 1`; in-FoV voxels saturate here, never reach 0).
pub const MAX_VOXEL_DEPTH: u16 = u16::MAX - 1;

/// Errors of the FoV tables.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FovError {
    /// The voxel-to-pixel table does not hold one entry per voxel.
    BadPixLen {
        /// Required length (voxels of the grid).
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// The voxel-depth table does not hold one entry per voxel.
    BadDepthLen {
        /// Required length (voxels of the grid).
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// `img_div` is not 1, 2 or 4.
    Camera(CameraError),
}

/// Depth code of an in-FoV voxel: `round(depth * 256)` clamped to `1..=MAX_VOXEL_DEPTH`.
pub fn voxel_depth_code(p: &Projection) -> u16 {
    depth_from_m(p.depth_m).clamp(1, MAX_VOXEL_DEPTH)
}

/// Image-space pixel index and depth code of one voxel's centre, or `None` outside the FoV.
/// This is the per-voxel form of [`voxel_pixel_table`] (same arithmetic, same bits).
pub fn voxel_pixel(
    cam: &Camera,
    grid: &Grid,
    space: &ImageSpace,
    ix: usize,
    iy: usize,
    iz: usize,
) -> Option<(u32, u16)> {
    grid.flat(ix, iy, iz)?;
    let pr = cam.project(grid.centre(ix, iy, iz))?;
    let pix = space.pixel_index(&pr)?;
    Some((u32::try_from(pix).ok()?, voxel_depth_code(&pr)))
}

/// Fills the voxel-to-pixel table `pix` (image-space pixel index or [`NO_PIXEL`]) and the
/// voxel-depth table `depth` (depth code, 0 outside the FoV) of `grid`, both in flat-index
/// order and `grid.len()` long. Returns the number of voxels in the FoV.
pub fn voxel_pixel_table(
    cam: &Camera,
    grid: &Grid,
    img_div: usize,
    pix: &mut [u32],
    depth: &mut [u16],
) -> Result<usize, FovError> {
    let space = ImageSpace::new(img_div).map_err(FovError::Camera)?;
    let n = grid.len();
    if pix.len() != n {
        return Err(FovError::BadPixLen {
            expected: n,
            got: pix.len(),
        });
    }
    if depth.len() != n {
        return Err(FovError::BadDepthLen {
            expected: n,
            got: depth.len(),
        });
    }
    let [dx, dy, dz] = grid.dims();
    let mut cells = pix.iter_mut().zip(depth.iter_mut());
    let mut inside = 0usize;
    for ix in 0..dx {
        for iy in 0..dy {
            for iz in 0..dz {
                let Some((p, d)) = cells.next() else {
                    return Ok(inside);
                };
                match voxel_pixel(cam, grid, &space, ix, iy, iz) {
                    Some((pi, di)) => {
                        *p = pi;
                        *d = di;
                        inside += 1;
                    }
                    None => {
                        *p = NO_PIXEL;
                        *d = 0;
                    }
                }
            }
        }
    }
    Ok(inside)
}

/// Number of voxels of `grid` in the FoV of the full-resolution crop (no tables needed).
pub fn fov_count(cam: &Camera, grid: &Grid) -> usize {
    let space = ImageSpace::new(1);
    let Ok(space) = space else {
        return 0;
    };
    let [dx, dy, dz] = grid.dims();
    let mut n = 0usize;
    for ix in 0..dx {
        for iy in 0..dy {
            for iz in 0..dz {
                if voxel_pixel(cam, grid, &space, ix, iy, iz).is_some() {
                    n += 1;
                }
            }
        }
    }
    n
}

/// Fraction of the voxels of `grid` in the FoV of the crop (REFERENCE.md: about 0.674-0.678
/// on KITTI odometry calibrations).
pub fn fov_fraction(cam: &Camera, grid: &Grid) -> f64 {
    fov_count(cam, grid) as f64 / grid.len() as f64
}

#[cfg(test)]
// Tests fail by panicking; unwrap on known-good fixtures is the point there.
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::camera::tests::{simple, P2_09, TR_09};

    /// Parses `P2:` and `Tr:` of a KITTI calib.txt.
    fn parse_calib(text: &str) -> ([f64; 12], [f64; 12]) {
        let get = |key: &str| -> [f64; 12] {
            let line = text.lines().find(|l| l.starts_with(key)).unwrap();
            let v: Vec<f64> = line[key.len()..]
                .split_whitespace()
                .map(|s| s.parse().unwrap())
                .collect();
            v.try_into().unwrap()
        };
        (get("P2:"), get("Tr:"))
    }

    #[test]
    fn table_matches_per_voxel_and_units() {
        let cam = simple();
        // Under Miri the 1:16 grid (512 voxels; 1:8 takes most of a minute there).
        let g = Grid::new(if cfg!(miri) { 16 } else { 8 }).unwrap();
        let mut pix = vec![0u32; g.len()];
        let mut dep = vec![7u16; g.len()];
        let n = voxel_pixel_table(&cam, &g, 2, &mut pix, &mut dep).unwrap();
        assert!(n > 0 && n < g.len());
        assert_eq!(pix.iter().filter(|&&p| p != NO_PIXEL).count(), n);
        let space = ImageSpace::new(2).unwrap();
        for f in 0..g.len() {
            let [x, y, z] = g.coords(f).unwrap();
            let c = g.centre(x, y, z);
            match cam
                .project(c)
                .and_then(|p| space.pixel(&p).map(|rc| (rc, p)))
            {
                Some(((r, col), p)) => {
                    assert_eq!(pix[f], (r * 610 + col) as u32);
                    assert_eq!(dep[f], depth_from_m(p.depth_m));
                    assert!(dep[f] > 0);
                    // With the simple camera, depth is the LiDAR x coordinate.
                    assert_eq!(p.depth_m, c[0]);
                }
                None => {
                    assert_eq!(pix[f], NO_PIXEL);
                    assert_eq!(dep[f], 0);
                }
            }
        }
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let cam = simple();
        let g = Grid::new(16).unwrap();
        let mut pix = vec![0u32; g.len()];
        let mut dep = vec![0u16; g.len()];
        assert_eq!(
            voxel_pixel_table(&cam, &g, 1, &mut pix[1..], &mut dep),
            Err(FovError::BadPixLen {
                expected: g.len(),
                got: g.len() - 1
            })
        );
        assert_eq!(
            voxel_pixel_table(&cam, &g, 1, &mut pix, &mut dep[..3]),
            Err(FovError::BadDepthLen {
                expected: g.len(),
                got: 3
            })
        );
        assert_eq!(
            voxel_pixel_table(&cam, &g, 5, &mut pix, &mut dep),
            Err(FovError::Camera(CameraError::BadImageDiv(5)))
        );
    }

    #[test]
    fn depth_codes_saturate_and_stay_nonzero() {
        let pr = |d| Projection {
            u: 1.0,
            v: 1.0,
            depth_m: d,
        };
        assert_eq!(voxel_depth_code(&pr(1e-6)), 1);
        assert_eq!(voxel_depth_code(&pr(1000.0)), MAX_VOXEL_DEPTH);
        assert_eq!(voxel_depth_code(&pr(2.0)), 512);
    }

    #[test]
    // Projects all 262144 voxels of the 1:2 grid (hours interpreted); the same projection code
    // runs under Miri in table_matches_per_voxel_and_units on the 1:8 grid.
    #[cfg_attr(miri, ignore)]
    fn seq09_fov_fraction_matches_reference() {
        // The constants in camera::tests are sequence 09's calibration.
        let cam = Camera::new(&P2_09, &TR_09).unwrap();
        // REFERENCE.md gives 0.6778 at 1:2 (and 1:1, checked from the file below); our
        // convention is the reference's, so we hold it to its printed precision.
        let f2 = fov_fraction(&cam, &Grid::new(2).unwrap());
        assert!((f2 - 0.6778).abs() < 0.0005, "1:2 {f2}");
    }

    #[test]
    // Reads /work/shared (Miri isolates the host) and projects the full 1:1 grid.
    #[cfg_attr(miri, ignore)]
    fn real_calib_file_fov_fraction() {
        let path = std::path::Path::new("/work/shared/kitti-mini/dataset/sequences/09/calib.txt");
        let Ok(text) = std::fs::read_to_string(path) else {
            crate::test_skip(&format!("{} not present", path.display()));
            return;
        };
        let (p2, tr) = parse_calib(&text);
        assert_eq!((p2, tr), (P2_09, TR_09));
        let cam = Camera::new(&p2, &tr).unwrap();
        let g = Grid::full();
        let mut pix = vec![0u32; g.len()];
        let mut dep = vec![0u16; g.len()];
        let n = voxel_pixel_table(&cam, &g, 1, &mut pix, &mut dep).unwrap();
        let f = n as f64 / g.len() as f64;
        eprintln!("seq 09 FoV fraction 1:1 = {f:.5} ({n} voxels)");
        assert!((f - 0.6778).abs() < 0.0005, "{f}");
        assert_eq!(n, fov_count(&cam, &g));
    }
}
