//! Geometry against real structure: LiDAR points in `image_2`, the camera FoV of the grid, and
//! the warp map between real consecutive frames (figures compared with REFERENCE.md).
use slcf_core::camera::Camera;
use slcf_core::config::{CROP_H, CROP_W};
use slcf_core::fov::fov_fraction;
use slcf_core::grid::Grid;
use slcf_core::pose::{cur_to_prev, velo_pose, Rigid};
use slcf_core::warp::{warp_map, OUTSIDE};
use slcf_host::kitti::scan::semantic;
use slcf_host::kitti::{Dataset, Sequence};

/// REFERENCE.md: FoV fraction 1:1 / 1:2, frame 1 -> 0 motion (m), 1:2 voxels of frame 1
/// inside frame 0's grid.
const REF: [(&str, f64, f64, f64, f64); 6] = [
    ("00", 0.6740, 0.6741, 0.673, 0.9844),
    ("02", 0.6740, 0.6741, 1.529, 0.9688),
    ("03", 0.6735, 0.6735, 0.954, 0.9630),
    ("05", 0.6778, 0.6778, 0.567, 0.9910),
    ("07", 0.6778, 0.6778, 0.077, 0.9969),
    ("09", 0.6778, 0.6778, 0.282, 0.9898),
];

fn dataset() -> Option<Dataset> {
    let root = slcf_tests::kitti_root()?;
    Some(Dataset::open(&root).unwrap())
}

fn camera(seq: &Sequence) -> Camera {
    let c = seq.calib().unwrap();
    Camera::new(&c.p2(), &c.tr).unwrap()
}

fn velo(seq: &Sequence, poses: &[[f64; 12]], f: usize) -> Rigid {
    let tr = Rigid::from_3x4(&seq.calib().unwrap().tr).unwrap();
    velo_pose(&Rigid::from_3x4(&poses[f]).unwrap(), &tr)
}

#[test]
fn fov_fraction_of_the_04_10_calibration() {
    let Some(ds) = dataset() else { return };
    for (s, ref11, ref12, _, _) in REF {
        let cam = camera(ds.sequence(s).unwrap());
        let f1 = fov_fraction(&cam, &Grid::full());
        let f2 = fov_fraction(&cam, &Grid::new(2).unwrap());
        println!("seq {s}: FoV fraction 1:1 {f1:.4} (REFERENCE {ref11}), 1:2 {f2:.4} (REFERENCE {ref12})");
        assert!(
            (f1 - ref11).abs() < 0.001 && (f2 - ref12).abs() < 0.001,
            "seq {s}"
        );
        if ["05", "07", "09"].contains(&s) {
            assert!((f1 - 0.678).abs() <= 0.005, "seq {s}: {f1}");
        }
    }
}

#[test]
fn road_points_project_into_the_lower_half_of_the_crop() {
    let Some(ds) = dataset() else { return };
    for seq in ds.sequences() {
        let cam = camera(seq);
        let scan = seq.scan(0).unwrap();
        let labels = seq.labels(0, scan.len()).unwrap().unwrap();
        let mut rows = Vec::new();
        let mut cols = Vec::new();
        let mut in_crop = 0usize;
        for (p, &l) in scan.points.iter().zip(&labels) {
            let Some(pr) = cam.project([p[0], p[1], p[2]]) else {
                continue;
            };
            if !(0.0..CROP_W as f32).contains(&pr.u) || !(0.0..CROP_H as f32).contains(&pr.v) {
                continue;
            }
            in_crop += 1;
            if semantic(l) == 40 {
                rows.push(pr.v);
                cols.push(pr.u);
            }
        }
        rows.sort_by(f32::total_cmp);
        cols.sort_by(f32::total_cmp);
        let med_v = rows[rows.len() / 2];
        let med_u = cols[cols.len() / 2];
        println!(
            "seq {}: {in_crop} points in the crop, {} road points, median road pixel (u {med_u:.0}, v {med_v:.0})",
            seq.name(),
            rows.len()
        );
        assert!(rows.len() > 1000, "seq {}", seq.name());
        assert!(
            med_v > CROP_H as f32 / 2.0,
            "seq {}: median road row {med_v}",
            seq.name()
        );
        // The road is ahead, not off to one side.
        assert!(
            (200.0..1020.0).contains(&med_u),
            "seq {}: median road column {med_u}",
            seq.name()
        );
    }
}

#[test]
fn warp_map_on_real_consecutive_frames() {
    let Some(ds) = dataset() else { return };
    for (s, _, _, ref_motion, ref_inside) in REF {
        let seq = ds.sequence(s).unwrap();
        let poses = seq.poses().unwrap();
        let c2p = cur_to_prev(&velo(seq, &poses, 0), &velo(seq, &poses, 1));
        let motion = c2p.translation_norm();
        for k in [1usize, 2] {
            let g = Grid::new(k).unwrap();
            let mut map = vec![0u32; g.len()];
            let inside = warp_map(&g, &c2p, &mut map).unwrap();
            let frac = inside as f64 / g.len() as f64;
            let bad = map
                .iter()
                .filter(|&&m| m != OUTSIDE && m as usize >= g.len())
                .count();
            let counted = map.iter().filter(|&&m| m != OUTSIDE).count();
            println!(
                "seq {s} frame 1 -> 0 at 1:{k}: motion {motion:.3} m (REFERENCE {ref_motion}), \
                 {frac:.4} of voxels inside (REFERENCE 1:2 {ref_inside})"
            );
            assert_eq!(bad, 0, "out-of-bounds warp indices");
            assert_eq!(counted, inside);
            assert!(frac > 0.9, "seq {s}: {frac}");
            if k == 2 {
                assert!(
                    (frac - ref_inside).abs() < 0.002,
                    "seq {s}: {frac} vs {ref_inside}"
                );
            }
        }
        assert!(
            (motion - ref_motion).abs() < 0.001,
            "seq {s}: motion {motion}"
        );
    }
}
