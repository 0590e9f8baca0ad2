//! Visibility of voxels from sensor positions, as the official SemanticKITTI generator computes
//! its `.invalid` files (jbehley/voxelizer, `VoxelGrid::updateOcclusions` / `updateInvalid`).
//!
//! A voxel is *invalid* when it is not occupied and, from every sensor position, the segment from
//! the voxel's centre to the sensor meets an occupied voxel before it leaves the grid or reaches
//! the sensor's voxel. The segment is walked voxel by voxel with a 3D DDA (Amanatides-Woo).
//!
//! Speed, and how it relates to tracing every voxel separately: per sensor, voxels are visited in
//! the official order (shells from the outer x face and the two y faces inwards) and the result
//! of one walk is given to every voxel the walk passed through (they are on the same line to the
//! sensor, a few centimetres off their own centre-to-sensor line). Voxels already visible from an
//! earlier sensor are not walked again (early exit). This is the official generator's own
//! scheme, so it reproduces its decisions, including its approximation; exact per-voxel tracing
//! differs from it on a thin set of voxels at occlusion borders. Each voxel is walked at most
//! once per sensor and most are resolved by the walks of outer voxels: about a second per
//! sensor in a release build.
//!
//! Arithmetic follows the official code: f32 positions, voxel centre
//! `f32(f64(min + i * 0.2) + 0.1)`, the sensor's voxel by truncation toward zero, crossing
//! parameters `±0.1 / dir` (f64, stored as f32) and `±0.2 / dir` (f32), ties between axes broken
//! as the official lookup table does, and its exit rule (leaving through index 0 when stepping
//! down counts as leaving the grid). Like the official walk, it stops at the sensor only on
//! entering the sensor's voxel: a walk that misses that voxel by rounding (a sensor exactly on a
//! voxel face) goes on past the sensor. The first sensor (the frame's own, at the origin) sits
//! on the x = 0 face, where every walk ends by leaving the grid.
use slcf_core::grid::{FULL, ORIGIN_M, VOXEL_M};

const NX: usize = FULL[0];
const NY: usize = FULL[1];
const NZ: usize = FULL[2];

/// Result of walking from a voxel towards a sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Walk {
    /// Reached the sensor's voxel or left the grid without meeting an occupied voxel.
    Visible,
    /// Met an occupied voxel first.
    Occluded,
}

/// Per-sensor cache states.
const UNKNOWN: u8 = 0;
const SEEN: u8 = 1;
const HIDDEN: u8 = 2;

#[inline]
fn flat(i: usize, j: usize, k: usize) -> usize {
    (i * NY + j) * NZ + k
}

/// Centre of voxel `i` along `axis`, the official way: `f32(f64(min + i * size) + 0.5 * size)`.
fn centre(axis: usize, i: usize) -> f32 {
    let base = ORIGIN_M[axis] + i as f32 * VOXEL_M;
    (f64::from(base) + 0.5 * f64::from(VOXEL_M)) as f32
}

struct Tracer<'a> {
    occupied: &'a [u8],
    cache: Vec<u8>,
    traversed: Vec<usize>,
    sensor: [f32; 3],
    sensor_voxel: [i64; 3],
}

impl Tracer<'_> {
    fn is_occupied(&self, idx: usize) -> bool {
        self.occupied.get(idx).is_some_and(|&o| o != 0)
    }

    /// Walks from voxel (i, j, k) to the sensor, caching the result for every voxel passed.
    fn walk(&mut self, i: usize, j: usize, k: usize) -> Walk {
        let start = [centre(0, i), centre(1, j), centre(2, k)];
        let half = 0.5 * f64::from(VOXEL_M);
        let size = [NX as i64, NY as i64, NZ as i64];
        let mut pos = [i as i64, j as i64, k as i64];
        let mut next = [0f32; 3];
        let mut delta = [0f32; 3];
        let mut step = [0i64; 3];
        let mut out = [0i64; 3];
        for a in 0..3 {
            let dir = self.sensor[a] - start[a];
            if dir < 0.0 {
                next[a] = (-half / f64::from(dir)) as f32;
                delta[a] = -VOXEL_M / dir;
                step[a] = -1;
                out[a] = 0;
            } else {
                next[a] = (half / f64::from(dir)) as f32;
                delta[a] = VOXEL_M / dir;
                step[a] = 1;
                out[a] = size[a];
            }
        }
        // Axis to step for the 3-bit comparison code (t0<t1, t0<t2, t1<t2), official table.
        const AXIS: [usize; 8] = [2, 1, 2, 1, 2, 2, 0, 0];
        self.traversed.clear();
        let result = loop {
            if pos.iter().zip(size.iter()).any(|(&p, &s)| p < 0 || p >= s) {
                break Walk::Visible;
            }
            let idx = flat(pos[0] as usize, pos[1] as usize, pos[2] as usize);
            if self.is_occupied(idx) {
                break Walk::Occluded;
            }
            self.traversed.push(idx);
            let code = (usize::from(next[0] < next[1]) << 2)
                | (usize::from(next[0] < next[2]) << 1)
                | usize::from(next[1] < next[2]);
            let a = AXIS[code];
            pos[a] += step[a];
            next[a] += delta[a];
            if pos[a] == out[a] || pos == self.sensor_voxel {
                break Walk::Visible;
            }
        };
        let mark = if result == Walk::Visible { SEEN } else { HIDDEN };
        for &t in &self.traversed {
            if let Some(c) = self.cache.get_mut(t) {
                *c = mark;
            }
        }
        result
    }

    /// Resolves voxel (i, j, k) for the current sensor and records it in `visible`.
    fn visit(&mut self, i: usize, j: usize, k: usize, visible: &mut [u8]) {
        let idx = flat(i, j, k);
        if visible.get(idx).is_some_and(|&v| v != 0) {
            return;
        }
        let state = match self.cache.get(idx).copied().unwrap_or(UNKNOWN) {
            UNKNOWN => match self.walk(i, j, k) {
                // An occupied start voxel is "occluded by itself": never visible, never invalid.
                Walk::Visible => SEEN,
                Walk::Occluded => HIDDEN,
            },
            s => s,
        };
        if let Some(c) = self.cache.get_mut(idx) {
            *c = state;
        }
        if state == SEEN && !self.is_occupied(idx) {
            if let Some(v) = visible.get_mut(idx) {
                *v = 1;
            }
        }
    }
}

/// Marks in `visible` (1:1 grid, flat order, 0/1) every voxel seen from `sensor` (metres, in the
/// grid's LiDAR frame) through `occupied`; voxels already marked are skipped.
pub fn mark_visible(occupied: &[u8], sensor: [f32; 3], visible: &mut [u8]) {
    let n = NX * NY * NZ;
    if occupied.len() != n || visible.len() != n {
        return;
    }
    // The sensor's voxel, truncated toward zero like the official `position2voxel`.
    let sv = |a: usize| ((sensor[a] - ORIGIN_M[a]) / VOXEL_M) as i64;
    let mut t = Tracer {
        occupied,
        cache: vec![UNKNOWN; n],
        traversed: Vec::with_capacity(NX + NY + NZ),
        sensor,
        sensor_voxel: [sv(0), sv(1), sv(2)],
    };
    let shells = NX.min(NY.div_ceil(2));
    for o in 0..shells {
        let i = NX - o - 1;
        for j in 0..NY {
            for k in 0..NZ {
                t.visit(i, j, k, visible);
            }
        }
        for j in [o, NY - o - 1] {
            for i in 0..NX - o - 1 {
                for k in 0..NZ {
                    t.visit(i, j, k, visible);
                }
            }
        }
    }
}

/// The computed `.invalid` of the 1:1 grid (flat order, 1 = invalid): voxels not occupied and
/// not visible from any of `sensors` (metres, in the grid's LiDAR frame).
pub fn compute_invalid(occupied: &[u8], sensors: &[[f32; 3]]) -> Vec<u8> {
    let n = NX * NY * NZ;
    let mut visible = vec![0u8; n];
    for &s in sensors {
        mark_visible(occupied, s, &mut visible);
    }
    occupied
        .iter()
        .zip(&visible)
        .map(|(&o, &v)| u8::from(o == 0 && v == 0))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn idx(i: usize, j: usize, k: usize) -> usize {
        flat(i, j, k)
    }

    #[test]
    fn empty_grid_is_all_visible() {
        let occ = vec![0u8; NX * NY * NZ];
        let inv = compute_invalid(&occ, &[[0.0, 0.0, 0.0]]);
        assert_eq!(inv.iter().filter(|&&v| v != 0).count(), 0);
    }

    #[test]
    fn a_wall_hides_what_is_behind_it_from_one_sensor_not_two() {
        // A wall at x = 100 (20 m), y 118..138, z 0..32, sensor at the origin.
        let mut occ = vec![0u8; NX * NY * NZ];
        for j in 118..138 {
            for k in 0..NZ {
                occ[idx(100, j, k)] = 1;
            }
        }
        let inv = compute_invalid(&occ, &[[0.0, 0.0, 0.0]]);
        assert_eq!(inv[idx(110, 128, 10)], 1, "behind the wall");
        assert_eq!(inv[idx(90, 128, 10)], 0, "in front of the wall");
        assert_eq!(inv[idx(100, 128, 10)], 0, "occupied voxels are never invalid");
        assert_eq!(inv[idx(110, 20, 10)], 0, "beside the wall");
        // A second sensor past the wall (x = 30 m) sees behind it. (Off voxel boundaries: the
        // official walk only stops in the sensor's voxel, see the module docs.)
        let inv2 = compute_invalid(&occ, &[[0.0, 0.0, 0.0], [30.05, 0.03, 0.07]]);
        assert_eq!(inv2[idx(110, 128, 10)], 0);
        assert!(inv2.iter().filter(|&&v| v != 0).count() < inv.iter().filter(|&&v| v != 0).count());
    }
}
