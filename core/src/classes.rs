//! SemanticKITTI classes: the 20 learning classes, `learning_map` / `learning_map_inv` of
//! `semantic-kitti.yaml`, the voxel label rule and the benchmark colours.
//!
//! Voxel rule (docs/conventions.md "Classes"): raw id 0 stays class 0 (empty); every other raw id that
//! `learning_map` sends to 0 (outlier, other-structure, other-object, unknown ids) becomes
//! [`IGNORE`] (255).

use crate::config::NUM_CLASSES;

/// Label of voxels that are not evaluated (unknown raw ids, `.invalid` voxels).
pub const IGNORE: u8 = 255;

/// Class names, index = class id (0 = empty / unlabeled, 1..=19 semantic).
pub const NAMES: [&str; NUM_CLASSES] = [
    "empty",
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
];

/// Name of a class id (`"ignored"` for [`IGNORE`], `"invalid"` for other out-of-range ids).
pub fn name(class: u8) -> &'static str {
    match NAMES.get(class as usize) {
        Some(n) => n,
        None if class == IGNORE => "ignored",
        None => "invalid",
    }
}

/// SemanticKITTI `learning_map`: raw semantic id (lower 16 bits of a `.label` entry) to class.
/// Ids not listed in `semantic-kitti.yaml` map to 0.
pub const fn learning_map(raw: u16) -> u8 {
    match raw {
        10 | 252 => 1,                       // car, moving-car
        11 => 2,                             // bicycle
        15 => 3,                             // motorcycle
        18 | 258 => 4,                       // truck, moving-truck
        13 | 16 | 20 | 256 | 257 | 259 => 5, // bus, on-rails, other-vehicle and moving ones
        30 | 254 => 6,                       // person, moving-person
        31 | 253 => 7,                       // bicyclist, moving-bicyclist
        32 | 255 => 8,                       // motorcyclist, moving-motorcyclist
        40 | 60 => 9,                        // road, lane-marking
        44 => 10,                            // parking
        48 => 11,                            // sidewalk
        49 => 12,                            // other-ground
        50 => 13,                            // building
        51 => 14,                            // fence
        70 => 15,                            // vegetation
        71 => 16,                            // trunk
        72 => 17,                            // terrain
        80 => 18,                            // pole
        81 => 19,                            // traffic-sign
        _ => 0, // unlabeled 0, outlier 1, other-structure 52, other-object 99, unknown ids
    }
}

/// Voxel label of a raw id: 0 for raw 0 (empty), [`IGNORE`] for any other id mapping to 0,
/// else [`learning_map`].
pub const fn voxel_class(raw: u16) -> u8 {
    if raw == 0 {
        return 0;
    }
    match learning_map(raw) {
        0 => IGNORE,
        c => c,
    }
}

/// SemanticKITTI `learning_map_inv`: class to its representative raw id (0 for ids >= 20).
pub const fn learning_map_inv(class: u8) -> u16 {
    match class {
        1 => 10,
        2 => 11,
        3 => 15,
        4 => 18,
        5 => 20,
        6 => 30,
        7 => 31,
        8 => 32,
        9 => 40,
        10 => 44,
        11 => 48,
        12 => 49,
        13 => 50,
        14 => 51,
        15 => 70,
        16 => 71,
        17 => 72,
        18 => 80,
        19 => 81,
        _ => 0,
    }
}

/// Benchmark colour of each class in RGB: `semantic-kitti.yaml`'s `color_map` (BGR) of
/// `learning_map_inv(class)`, channels swapped.
pub const COLORS_RGB: [[u8; 3]; NUM_CLASSES] = [
    [0, 0, 0],       // empty
    [100, 150, 245], // car
    [100, 230, 245], // bicycle
    [30, 60, 150],   // motorcycle
    [80, 30, 180],   // truck
    [0, 0, 255],     // other-vehicle
    [255, 30, 30],   // person
    [255, 40, 200],  // bicyclist
    [150, 30, 90],   // motorcyclist
    [255, 0, 255],   // road
    [255, 150, 255], // parking
    [75, 0, 75],     // sidewalk
    [175, 0, 75],    // other-ground
    [255, 200, 0],   // building
    [255, 120, 50],  // fence
    [0, 175, 0],     // vegetation
    [135, 60, 0],    // trunk
    [150, 240, 80],  // terrain
    [255, 240, 150], // pole
    [255, 0, 0],     // traffic-sign
];

/// Colour used for [`IGNORE`] and out-of-range labels in pictures (mid grey).
pub const IGNORE_RGB: [u8; 3] = [128, 128, 128];

/// RGB colour of a label (class colour, or [`IGNORE_RGB`] outside 0..20).
pub fn color_rgb(class: u8) -> [u8; 3] {
    COLORS_RGB
        .get(class as usize)
        .copied()
        .unwrap_or(IGNORE_RGB)
}

/// Errors of the slice helpers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClassesError {
    /// The output does not hold one label per input id.
    BadLen {
        /// Required length (input ids).
        expected: usize,
        /// Length given.
        got: usize,
    },
}

/// Maps raw voxel ids to voxel labels: `dst[i] = voxel_class(src[i])`.
pub fn voxel_classes(src: &[u16], dst: &mut [u8]) -> Result<(), ClassesError> {
    if src.len() != dst.len() {
        return Err(ClassesError::BadLen {
            expected: src.len(),
            got: dst.len(),
        });
    }
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = voxel_class(s);
    }
    Ok(())
}

#[cfg(test)]
// Tests fail by panicking; unwrap on known-good fixtures is the point there.
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    /// `color_map` of semantic-kitti.yaml (BGR) for the raw ids of `learning_map_inv`.
    const BGR: [(u16, [u8; 3]); 20] = [
        (0, [0, 0, 0]),
        (10, [245, 150, 100]),
        (11, [245, 230, 100]),
        (15, [150, 60, 30]),
        (18, [180, 30, 80]),
        (20, [255, 0, 0]),
        (30, [30, 30, 255]),
        (31, [200, 40, 255]),
        (32, [90, 30, 150]),
        (40, [255, 0, 255]),
        (44, [255, 150, 255]),
        (48, [75, 0, 75]),
        (49, [75, 0, 175]),
        (50, [0, 200, 255]),
        (51, [50, 120, 255]),
        (70, [0, 175, 0]),
        (71, [0, 60, 135]),
        (72, [80, 240, 150]),
        (80, [150, 240, 255]),
        (81, [0, 0, 255]),
    ];

    #[test]
    fn inverse_map_round_trips() {
        for c in 0..NUM_CLASSES as u8 {
            assert_eq!(learning_map(learning_map_inv(c)), c, "class {c}");
        }
        assert_eq!(learning_map_inv(20), 0);
        assert_eq!(learning_map_inv(IGNORE), 0);
    }

    #[test]
    fn learning_map_table() {
        let listed: [(u16, u8); 34] = [
            (0, 0),
            (1, 0),
            (10, 1),
            (11, 2),
            (13, 5),
            (15, 3),
            (16, 5),
            (18, 4),
            (20, 5),
            (30, 6),
            (31, 7),
            (32, 8),
            (40, 9),
            (44, 10),
            (48, 11),
            (49, 12),
            (50, 13),
            (51, 14),
            (52, 0),
            (60, 9),
            (70, 15),
            (71, 16),
            (72, 17),
            (80, 18),
            (81, 19),
            (99, 0),
            (252, 1),
            (253, 7),
            (254, 6),
            (255, 8),
            (256, 5),
            (257, 5),
            (258, 4),
            (259, 5),
        ];
        // Under Miri (minutes for all 65536 codes): every code up to 300, where all the listed
        // ones are, then every 257th.
        let (dense, step) = if cfg!(miri) { (300, 257) } else { (0, 1) };
        for raw in (0..dense).chain((dense..=u16::MAX).step_by(step)) {
            let want = listed
                .iter()
                .find(|(r, _)| *r == raw)
                .map_or(0, |(_, c)| *c);
            assert_eq!(learning_map(raw), want, "raw {raw}");
        }
    }

    #[test]
    fn voxel_rule() {
        assert_eq!(voxel_class(0), 0);
        assert_eq!(voxel_class(1), IGNORE);
        assert_eq!(voxel_class(52), IGNORE);
        assert_eq!(voxel_class(99), IGNORE);
        assert_eq!(voxel_class(7), IGNORE);
        assert_eq!(voxel_class(10), 1);
        assert_eq!(voxel_class(252), 1);
        assert_eq!(voxel_class(81), 19);
        let mut d = [0u8; 3];
        voxel_classes(&[0, 40, 99], &mut d).unwrap();
        assert_eq!(d, [0, 9, IGNORE]);
        assert_eq!(
            voxel_classes(&[0, 40], &mut d),
            Err(ClassesError::BadLen {
                expected: 2,
                got: 3
            })
        );
    }

    #[test]
    fn colours_are_bgr_swapped() {
        for c in 0..NUM_CLASSES as u8 {
            let raw = learning_map_inv(c);
            let (_, bgr) = BGR.iter().find(|(r, _)| *r == raw).unwrap();
            assert_eq!(
                COLORS_RGB[c as usize],
                [bgr[2], bgr[1], bgr[0]],
                "class {c}"
            );
        }
        assert_eq!(color_rgb(1), [100, 150, 245]);
        assert_eq!(color_rgb(IGNORE), IGNORE_RGB);
        assert_eq!(name(15), "vegetation");
        assert_eq!(name(IGNORE), "ignored");
        assert_eq!(name(20), "invalid");
    }
}
