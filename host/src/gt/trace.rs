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

/// Per-sensor cache value of a voxel not resolved yet.
const UNKNOWN: i32 = -2;
/// Occlusion value of a voxel seen from the sensor.
const FREE: i32 = -1;

#[inline]
fn flat(i: usize, j: usize, k: usize) -> usize {
    (i * NY + j) * NZ + k
}

/// The official generator's voxel index `i + j * X + k * X * Y` (x fastest), which its
/// occlusion values hold; only its order matters (see [`compute_invalid_with`]).
#[inline]
fn official_index(i: usize, j: usize, k: usize) -> i32 {
    (i + j * NX + k * NX * NY) as i32
}

/// Centre of voxel `i` along `axis`, the official way: `f32(f64(min + i * size) + 0.5 * size)`.
fn centre(axis: usize, i: usize) -> f32 {
    let base = ORIGIN_M[axis] + i as f32 * VOXEL_M;
    (f64::from(base) + 0.5 * f64::from(VOXEL_M)) as f32
}

struct Tracer<'a> {
    occupied: &'a [u8],
    cache: Vec<i32>,
    traversed: Vec<usize>,
    sensor: [f32; 3],
    sensor_voxel: [i64; 3],
}

impl<'a> Tracer<'a> {
    fn new(occupied: &'a [u8], sensor: [f32; 3]) -> Tracer<'a> {
        // The sensor's voxel, truncated toward zero like the official `position2voxel`.
        let sv = |a: usize| ((sensor[a] - ORIGIN_M[a]) / VOXEL_M) as i64;
        Tracer {
            occupied,
            cache: vec![UNKNOWN; occupied.len()],
            traversed: Vec::with_capacity(NX + NY + NZ),
            sensor,
            sensor_voxel: [sv(0), sv(1), sv(2)],
        }
    }

    fn is_occupied(&self, idx: usize) -> bool {
        self.occupied.get(idx).is_some_and(|&o| o != 0)
    }

    /// Walks from voxel (i, j, k) to the sensor: the official index of the first occupied voxel
    /// met (the start voxel itself when it is occupied), or [`FREE`]. Caches the result for
    /// every voxel passed.
    fn walk(&mut self, i: usize, j: usize, k: usize) -> i32 {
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
                break FREE;
            }
            let (pi, pj, pk) = (pos[0] as usize, pos[1] as usize, pos[2] as usize);
            let idx = flat(pi, pj, pk);
            if self.is_occupied(idx) {
                break official_index(pi, pj, pk);
            }
            self.traversed.push(idx);
            let code = (usize::from(next[0] < next[1]) << 2)
                | (usize::from(next[0] < next[2]) << 1)
                | usize::from(next[1] < next[2]);
            let a = AXIS[code];
            pos[a] += step[a];
            next[a] += delta[a];
            if pos[a] == out[a] || pos == self.sensor_voxel {
                break FREE;
            }
        };
        for &t in &self.traversed {
            if let Some(c) = self.cache.get_mut(t) {
                *c = result;
            }
        }
        result
    }

    /// The occlusion value of voxel (i, j, k) for this sensor, from the cache or a walk.
    fn occluded_by(&mut self, i: usize, j: usize, k: usize) -> i32 {
        let idx = flat(i, j, k);
        match self.cache.get(idx).copied() {
            Some(UNKNOWN) | None => {
                let v = self.walk(i, j, k);
                if let Some(c) = self.cache.get_mut(idx) {
                    *c = v;
                }
                v
            }
            Some(v) => v,
        }
    }
}

/// One pass over the grid for one sensor in the official shell order: for every voxel not
/// `skip`ped, `apply(flat, occlusion value)`.
fn pass(
    occupied: &[u8],
    sensor: [f32; 3],
    skip: impl Fn(usize) -> bool,
    mut apply: impl FnMut(usize, i32),
) {
    let mut t = Tracer::new(occupied, sensor);
    let mut visit = |t: &mut Tracer, i: usize, j: usize, k: usize| {
        let idx = flat(i, j, k);
        if !skip(idx) {
            let v = t.occluded_by(i, j, k);
            apply(idx, v);
        }
    };
    let shells = NX.min(NY.div_ceil(2));
    for o in 0..shells {
        let i = NX - o - 1;
        for j in 0..NY {
            for k in 0..NZ {
                visit(&mut t, i, j, k);
            }
        }
        for j in [o, NY - o - 1] {
            for i in 0..NX - o - 1 {
                for k in 0..NZ {
                    visit(&mut t, i, j, k);
                }
            }
        }
    }
}

/// Occlusion of every voxel seen from one sensor: the official index of the occupied voxel
/// that hides it (its own index for an occupied voxel), or -1 when it is seen.
pub fn occlusion(occupied: &[u8], sensor: [f32; 3]) -> Vec<i32> {
    let mut occl = vec![FREE; occupied.len()];
    if occupied.len() == NX * NY * NZ {
        pass(
            occupied,
            sensor,
            |_| false,
            |idx, v| {
                if let Some(o) = occl.get_mut(idx) {
                    *o = v;
                }
            },
        );
    }
    occl
}

/// The official generator's occlusion fill (`VoxelGrid::insertOcclusionLabels`): a voxel that
/// is not occupied becomes occupied when, going up its column, the voxels above it are empty and
/// hidden (`occl >= 0`) up to an occupied voxel (always when the voxel right above is occupied).
/// Returns the filled occupancy and, per voxel, the flat index whose labels it takes (itself
/// when unchanged).
pub fn fill_below(occupied: &[u8], occl: &[i32]) -> (Vec<u8>, Vec<u32>) {
    let mut filled = occupied.to_vec();
    let mut source: Vec<u32> = (0..occupied.len() as u32).collect();
    if occupied.len() != NX * NY * NZ || occl.len() != occupied.len() {
        return (filled, source);
    }
    let occ = |idx: usize| occupied.get(idx).is_some_and(|&o| o != 0);
    let hidden = |idx: usize| occl.get(idx).is_some_and(|&o| o > FREE);
    for i in 0..NX {
        for j in 0..NY {
            for k in 0..NZ {
                let idx = flat(i, j, k);
                if occ(idx) {
                    continue;
                }
                let mut n = k + 1;
                while n < NZ && hidden(flat(i, j, n)) && !occ(flat(i, j, n)) {
                    n += 1;
                }
                if n < NZ && occ(flat(i, j, n)) {
                    if let (Some(f), Some(s)) = (filled.get_mut(idx), source.get_mut(idx)) {
                        *f = 1;
                        *s = flat(i, j, n) as u32;
                    }
                }
            }
        }
    }
    (filled, source)
}

/// The computed `.invalid` (1 = invalid) of the 1:1 grid, without the occlusion fill: voxels
/// not occupied and hidden from every one of `sensors` (metres, grid's LiDAR frame).
pub fn compute_invalid(occupied: &[u8], sensors: &[[f32; 3]]) -> Vec<u8> {
    compute_invalid_with(occupied, sensors, false)
}

/// The computed `.invalid` (1 = invalid), as the official generator does it:
///
/// 1. occlusion from `sensors[0]` (the frame's own sensor, the origin) through `occupied`;
/// 2. with `fill`, the occlusion fill ([`fill_below`]) makes more voxels occupied;
/// 3. for every further sensor, voxels not yet seen take the minimum of their occlusion value
///    and the one from that sensor through the (filled) occupancy;
/// 4. a voxel is invalid when its value is an occluder's index other than its own.
///
/// Without the fill this is exactly "not occupied and hidden from every sensor". With it, the
/// official generator's minimum over voxel indices has a side effect that is reproduced here: a
/// filled voxel hidden from the origin by a voxel of smaller official index (x fastest, z
/// slowest: one lower in the column of view) stays invalid.
pub fn compute_invalid_with(occupied: &[u8], sensors: &[[f32; 3]], fill: bool) -> Vec<u8> {
    let n = NX * NY * NZ;
    if occupied.len() != n {
        return vec![0; occupied.len()];
    }
    let Some((&first, rest)) = sensors.split_first() else {
        // No sensor: nothing is seen; only occupied voxels are valid.
        return occupied.iter().map(|&o| u8::from(o == 0)).collect();
    };
    let occl = occlusion(occupied, first);
    let mut inv = occl.clone();
    let filled;
    let occ: &[u8] = if fill {
        filled = fill_below(occupied, &occl).0;
        &filled
    } else {
        occupied
    };
    for &s in rest {
        let skip_src = inv.clone();
        pass(
            occ,
            s,
            |idx| skip_src.get(idx) == Some(&FREE),
            |idx, v| {
                if let Some(x) = inv.get_mut(idx) {
                    *x = (*x).min(v);
                }
            },
        );
    }
    let mut out = vec![0u8; n];
    for i in 0..NX {
        for j in 0..NY {
            for k in 0..NZ {
                let idx = flat(i, j, k);
                if let (Some(o), Some(&v)) = (out.get_mut(idx), inv.get(idx)) {
                    *o = u8::from(v > FREE && v != official_index(i, j, k));
                }
            }
        }
    }
    out
}

/// Marks in `visible` (flat order, 0/1) every voxel that is not occupied and is seen from
/// `sensor` through `occupied` (the frame's own sensor: the `.occluded` complement).
pub fn mark_visible(occupied: &[u8], sensor: [f32; 3], visible: &mut [u8]) {
    for (v, &o) in visible.iter_mut().zip(&occlusion(occupied, sensor)) {
        if o == FREE {
            *v = 1;
        }
    }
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
        let inv = compute_invalid_with(&occ, &[[0.0, 0.0, 0.0], [10.0, 1.0, 0.5]], true);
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
        assert_eq!(
            inv[idx(100, 128, 10)],
            0,
            "occupied voxels are never invalid"
        );
        assert_eq!(inv[idx(110, 20, 10)], 0, "beside the wall");
        // A second sensor past the wall (x = 30 m) sees behind it. (Off voxel boundaries: the
        // official walk only stops in the sensor's voxel, see the module docs.)
        let inv2 = compute_invalid(&occ, &[[0.0, 0.0, 0.0], [30.05, 0.03, 0.07]]);
        assert_eq!(inv2[idx(110, 128, 10)], 0);
        assert!(inv2.iter().filter(|&&v| v != 0).count() < inv.iter().filter(|&&v| v != 0).count());
    }
}
