//! `report.json`'s scores against the official SemanticKITTI evaluator's definitions, on a tiny
//! volume whose confusion matrix and scores are worked out by hand here; and the Markdown,
//! terminal and submission writers.
//!
//! The evaluator (`semantic-kitti-api/evaluate_completion.py` + `auxiliary/np_ioueval.py`):
//! raw ids through `remap_lut` (learning_map, every id mapping to 0 except raw 0 becomes 255),
//! evaluated voxels = label != 255 and not invalid, `conf[pred][gt]` summed over scans, then
//! - class IoU = tp / (tp + fp + fn + 1e-15) for all 20 classes, mIoU = mean of classes 1..=19;
//! - precision = sum(conf[1:,1:]) / (sum(conf[1:,:]) + eps), recall = sum(conf[1:,1:]) /
//!   (sum(conf[:,1:]) + eps), eps = float32 epsilon;
//! - completion IoU = sum(conf[1:,1:]) / (sum(conf) - conf[0,0]).

use slcf_core::classes::{voxel_class, NAMES};
use slcf_core::grid::Grid;
use slcf_core::metrics::{accumulate_consistency, ConfusionMatrix, Mask, CLASSES};
use slcf_host::report::{
    submission_path, write_submission, GtKind, LayerSqnr, PrecisionAccumulator, Report, ReportError,
};

/// The tiny case: (ground-truth raw id, invalid, predicted raw id) per voxel.
const VOXELS: [(u16, bool, u16); 16] = [
    (0, false, 0),    // 0: empty / empty                -> conf[0][0]
    (0, false, 10),   // 1: empty, predicted car         -> conf[1][0]
    (10, false, 10),  // 2: car / car                    -> conf[1][1]
    (10, false, 40),  // 3: car, predicted road          -> conf[9][1]
    (40, false, 40),  // 4: road / road                  -> conf[9][9]
    (40, false, 40),  // 5: road / road                  -> conf[9][9]
    (40, false, 0),   // 6: road, predicted empty        -> conf[0][9]
    (252, false, 10), // 7: moving-car (class 1) / car   -> conf[1][1]
    (52, false, 50),  // 8: other-structure -> 255, not evaluated
    (50, true, 0),    // 9: building but invalid, not evaluated
    (70, false, 72),  // 10: vegetation, predicted terrain -> conf[17][15]
    (72, false, 72),  // 11: terrain / terrain           -> conf[17][17]
    (0, true, 0),     // 12: invalid, not evaluated
    (1, false, 10),   // 13: outlier -> 255, not evaluated
    (48, false, 40),  // 14: sidewalk, predicted road    -> conf[9][11]
    (0, false, 0),    // 15: empty / empty               -> conf[0][0]
];

/// The confusion matrix of [`VOXELS`], counted by hand from the comments above.
fn hand_matrix() -> [[u64; CLASSES]; CLASSES] {
    let mut c = [[0u64; CLASSES]; CLASSES];
    c[0][0] = 2;
    c[1][0] = 1;
    c[1][1] = 2;
    c[9][1] = 1;
    c[9][9] = 2;
    c[0][9] = 1;
    c[17][15] = 1;
    c[17][17] = 1;
    c[9][11] = 1;
    c
}

/// Labels as `slcf eval` holds them: the official remap of both volumes, invalid separately.
fn volumes() -> (Vec<u8>, Vec<u8>, Vec<bool>) {
    let gt = VOXELS.iter().map(|v| voxel_class(v.0)).collect();
    let invalid = VOXELS.iter().map(|v| v.1).collect();
    let pred = VOXELS.iter().map(|v| voxel_class(v.2)).collect();
    (pred, gt, invalid)
}

/// The evaluator's scores of [`hand_matrix`], worked out by hand (see the module docs).
struct Hand {
    iou: f64,
    precision: f64,
    recall: f64,
    class_iou: [f64; CLASSES],
    miou: f64,
}

fn hand_scores() -> Hand {
    let eps = f32::EPSILON as f64;
    let mut class_iou = [0.0; CLASSES];
    // empty: tp 2, fp 1 (conf[0][9]), fn 1 (conf[1][0]).
    class_iou[0] = 2.0 / (4.0 + 1e-15);
    // car: tp 2, fp 1 (conf[1][0]), fn 1 (conf[9][1]).
    class_iou[1] = 2.0 / (4.0 + 1e-15);
    // road: tp 2, fp 2 (conf[9][1], conf[9][11]), fn 1 (conf[0][9]).
    class_iou[9] = 2.0 / (5.0 + 1e-15);
    // sidewalk: tp 0, fn 1; vegetation: tp 0, fn 1 -> 0.
    // terrain: tp 1, fp 1 (conf[17][15]), fn 0.
    class_iou[17] = 1.0 / (2.0 + 1e-15);
    // Every other class: 0 / (0 + 1e-15) = 0, and it counts in the mean.
    // np.mean over classes 1..=19 (19 values, pairwise sum: eight partial sums r_j = a_j + a_{j+8},
    // combined ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then a_16, a_17, a_18 added):
    // car is a_0, road a_8 (both in r0), terrain a_16.
    let miou = ((class_iou[1] + class_iou[9]) + class_iou[17]) / 19.0;
    // Occupied: sum(conf[1:,1:]) = 2 + 1 + 2 + 1 + 1 + 1 = 8; sum(conf[1:,:]) = 8 + conf[1][0] = 9;
    // sum(conf[:,1:]) = 8 + conf[0][9] = 9; sum(conf) - conf[0][0] = 12 - 2 = 10.
    Hand {
        iou: 8.0 / 10.0,
        precision: 8.0 / (9.0 + eps),
        recall: 8.0 / (9.0 + eps),
        class_iou,
        miou,
    }
}

/// The f64 parsed back from JSON equals `want` to within the parser's rounding (2 ulps).
fn close(got: f64, want: f64, what: &str) {
    assert!(
        (got - want).abs() <= 2.0 * f64::EPSILON * want.abs(),
        "{what}: {got} vs {want}"
    );
}

/// Adds frame `000000` (`pred` against `gt`, scored in `fov`, `invalid` excluded, timed
/// `time_ms`) to `acc`.
fn add_first(
    acc: &mut PrecisionAccumulator,
    (pred, gt, invalid): (&[u8], &[u8], &[bool]),
    fov: &[bool],
    time_ms: Option<f64>,
) {
    acc.add_frame(
        "000000",
        pred,
        gt,
        Mask::Include(fov),
        &[Mask::Exclude(invalid)],
        time_ms,
    )
    .unwrap();
}

fn report_of(pred: &[u8], gt: &[u8], invalid: &[bool]) -> Report {
    let mut acc = PrecisionAccumulator::new("int8");
    let fov = vec![true; pred.len()];
    add_first(&mut acc, (pred, gt, invalid), &fov, Some(12.0));
    let mut r = Report::new("09", "model.slcf", GtKind::Official, 1);
    r.precisions.push(acc.finish(vec![LayerSqnr {
        layer: "e1".into(),
        db: 35.25,
    }]));
    r
}

#[test]
fn confusion_matrix_matches_hand_count() {
    let (pred, gt, invalid) = volumes();
    let mut cm = ConfusionMatrix::new();
    let n = cm
        .accumulate(&pred, &gt, &[Mask::Exclude(&invalid)])
        .unwrap();
    assert_eq!(n, 12);
    assert_eq!(cm.counts(), &hand_matrix());
}

#[test]
fn report_json_scores_equal_the_official_formulas() {
    let (pred, gt, invalid) = volumes();
    let want = hand_scores();
    let report = report_of(&pred, &gt, &invalid);

    // In memory: bit for bit.
    let p = &report.precisions[0];
    for s in [&p.full, &p.fov, &p.frames[0].full] {
        assert_eq!(s.iou, want.iou);
        assert_eq!(s.precision, want.precision);
        assert_eq!(s.recall, want.recall);
        assert_eq!(s.miou, want.miou);
        assert_eq!(s.class_iou.as_slice(), &want.class_iou[1..]);
        assert_eq!(s.voxels, 12);
    }
    // The variant over present classes: car, road, sidewalk, vegetation, terrain.
    assert_eq!(p.full.present_classes, 5);
    let present = (want.class_iou[1] + want.class_iou[9] + want.class_iou[17]) / 5.0;
    assert!((p.full.miou_present - present).abs() < 1e-15);
    assert_eq!(
        p.full.confusion.as_ref().map(|c| *c.counts()),
        Some(hand_matrix())
    );

    // In report.json as written and read back by any JSON reader.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("report.json");
    report.write_json(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["gt"], "official");
    let full = &v["precisions"][0]["full"];
    close(full["iou"].as_f64().unwrap(), want.iou, "iou");
    close(full["miou"].as_f64().unwrap(), want.miou, "miou");
    close(
        full["precision"].as_f64().unwrap(),
        want.precision,
        "precision",
    );
    close(full["recall"].as_f64().unwrap(), want.recall, "recall");
    let classes = full["class_iou"].as_array().unwrap();
    assert_eq!(classes.len(), 19);
    for (k, c) in classes.iter().enumerate() {
        close(c.as_f64().unwrap(), want.class_iou[k + 1], NAMES[k + 1]);
    }
    assert_eq!(v["class_names"].as_array().unwrap().len(), 19);
    assert_eq!(v["class_names"][8], "road");
    // The typed reader gets the same report back.
    let back = Report::read_json(&path).unwrap();
    assert_eq!(
        back.precisions[0].full.confusion,
        report.precisions[0].full.confusion
    );
    assert_eq!(back.gt, GtKind::Official);
}

#[test]
fn fov_region_is_scored_on_its_voxels_only() {
    let (pred, gt, invalid) = volumes();
    let fov: Vec<bool> = (0..pred.len()).map(|i| i < 8).collect();
    let mut acc = PrecisionAccumulator::new("f32");
    add_first(&mut acc, (&pred, &gt, &invalid), &fov, None);
    let r = acc.finish(vec![]);
    // Voxels 0..8: conf[0][0] 1, conf[1][0] 1, conf[1][1] 2, conf[9][1] 1, conf[9][9] 2, conf[0][9] 1.
    // Occupied tp 5; completion denominator 8 - 1 = 7. car 2/(4), road: tp 2, fp 1, fn 1 -> 2/(4).
    assert_eq!(r.fov.voxels, 8);
    assert_eq!(r.fov.iou, 5.0 / 7.0);
    assert_eq!(r.fov.class_iou[0], 2.0 / (4.0 + 1e-15));
    assert_eq!(r.fov.class_iou[8], 2.0 / (4.0 + 1e-15));
    assert_eq!(r.fov.miou, (r.fov.class_iou[0] + r.fov.class_iou[8]) / 19.0);
    assert_eq!(r.full.voxels, 12);
}

#[test]
fn consistency_and_agreement_reach_the_report() {
    let (pred, gt, invalid) = volumes();
    let mut acc = PrecisionAccumulator::new("int8");
    let fov = vec![true; pred.len()];
    add_first(&mut acc, (&pred, &gt, &invalid), &fov, Some(1.0));
    // Frame 1 = frame 0 shifted by one voxel: warp[i] = i - 1, the first voxel outside.
    let warp: Vec<u32> = (0..pred.len() as u32)
        .map(|i| i.checked_sub(1).unwrap_or(u32::MAX))
        .collect();
    let shifted: Vec<u8> = (0..pred.len()).map(|i| pred[i.saturating_sub(1)]).collect();
    let mut cm = ConfusionMatrix::new();
    let n = accumulate_consistency(&mut cm, &shifted, &pred, &warp, &[]).unwrap();
    assert_eq!(n, 15);
    acc.add_consistency(&cm, "overlap");
    // Agreement with an f32 prediction that differs in one occupied voxel (voxel 2: car -> road).
    let mut f32_pred = pred.clone();
    f32_pred[2] = 9;
    let mut all = ConfusionMatrix::new();
    all.accumulate(&pred, &f32_pred, &[]).unwrap();
    acc.add_agreement("f32", &all, &all);
    let r = acc.finish(vec![]);
    let c = r.consistency.as_ref().unwrap();
    assert_eq!(
        (c.pairs, c.scores.iou),
        (1, 1.0),
        "a pure shift is perfectly consistent"
    );
    let a = r.agreement.as_ref().unwrap();
    assert_eq!(a.all, Some(15.0 / 16.0));
    // f32 calls voxels 1, 2, 3, 4, 5, 7, 8, 10, 11, 13, 14 occupied (11); int8 differs on one.
    assert_eq!(a.occupied, Some(10.0 / 11.0));
    assert_eq!(a.class_fov[9], Some(4.0 / 5.0));
}

#[test]
fn markdown_and_terminal_tables_name_every_class_and_the_gt_kind() {
    let (pred, gt, invalid) = volumes();
    let mut report = report_of(&pred, &gt, &invalid);
    report.gt = GtKind::Accumulated;
    let mut f32r = report.precisions[0].clone();
    f32r.precision = "f32".into();
    f32r.sqnr.clear();
    report.precisions.insert(0, f32r);
    let dir = tempfile::tempdir().unwrap();
    let (json, md_path, table) = report.write_all(&dir.path().join("out")).unwrap();
    assert!(json.is_file());
    let md = std::fs::read_to_string(&md_path).unwrap();
    for name in &NAMES[1..] {
        assert!(
            md.contains(&format!("| {name} |")) || md.contains(&format!("| {name}\n")),
            "{name} in report.md"
        );
        assert!(table.contains(*name), "{name} in the terminal table");
    }
    assert!(md.contains("accumulated-GT") && table.contains("accumulated-GT"));
    assert!(!md.contains("| official"), "never labelled official");
    // Table I layout: a header row with IoU, mIoU and the 19 classes, then one row per precision.
    let header = format!("| precision | IoU | mIoU | {} |", NAMES[1..].join(" | "));
    let at = md.find(&header).expect("Table I header");
    let rows: Vec<&str> = md[at..]
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .collect();
    assert_eq!(rows.len(), 2);
    assert!(rows[0].starts_with("| f32 | 80.00 | "), "{}", rows[0]);
    assert!(rows[1].starts_with("| int8 | 80.00 | "), "{}", rows[1]);
    assert_eq!(rows[0].matches('|').count(), 23);
    // mIoU as a percentage with two decimals: 1.4 / 19 = 7.37 %.
    assert!(rows[0].contains("| 7.37 |"), "{}", rows[0]);
    assert!(
        md.contains("| e1 | 35.2 |") || md.contains("| e1 | 35.3 |"),
        "SQNR table"
    );
    let first = table.lines().find(|l| l.starts_with("f32")).unwrap();
    assert!(first.contains("80.00"), "{first}");
}

#[test]
fn submission_files_have_the_official_size_and_raw_ids() {
    let dir = tempfile::tempdir().unwrap();
    // A 1:2 prediction (L1, 128 x 128 x 16): road everywhere on the ground, one car voxel.
    let l1 = Grid::new(2).unwrap();
    let mut labels = vec![0u8; l1.len()];
    for x in 0..128 {
        for y in 0..128 {
            labels[l1.flat(x, y, 0).unwrap()] = 9;
        }
    }
    labels[l1.flat(10, 20, 3).unwrap()] = 1;
    let path = write_submission(dir.path(), "int8", "09", "000005", &labels, 2).unwrap();
    assert_eq!(
        path,
        dir.path()
            .join("int8/sequences/09/predictions/000005.label")
    );
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(bytes.len(), 256 * 256 * 32 * 2, "4 MiB of uint16");
    let raw = |x: usize, y: usize, z: usize| {
        let i = Grid::full().flat(x, y, z).unwrap();
        u16::from_le_bytes([bytes[2 * i], bytes[2 * i + 1]])
    };
    // Nearest x2: L1 voxel (10, 20, 3) covers 1:1 voxels (20..22, 40..42, 6..8).
    for (x, y, z) in [(20, 40, 6), (21, 41, 7), (20, 41, 6)] {
        assert_eq!(raw(x, y, z), 10, "car raw id at ({x}, {y}, {z})");
    }
    assert_eq!(raw(22, 40, 6), 0);
    assert_eq!(raw(0, 0, 0), 40, "road raw id");
    assert_eq!(raw(255, 255, 1), 40);
    assert_eq!(raw(255, 255, 2), 0, "empty raw id");
    // The evaluator's remap of the file gives the classes back.
    let back: Vec<u8> = bytes
        .chunks(2)
        .map(|b| voxel_class(u16::from_le_bytes([b[0], b[1]])))
        .collect();
    assert_eq!(back.iter().filter(|&&c| c == 1).count(), 8);
    assert_eq!(back.iter().filter(|&&c| c == 9).count(), 256 * 256 * 2);

    // A 1:1 volume is written as is; bad inputs are typed errors.
    let full = vec![19u8; Grid::full().len()];
    let p = write_submission(dir.path(), "f32", "09", "000000", &full, 1).unwrap();
    assert_eq!(std::fs::read(&p).unwrap()[..4], [81, 0, 81, 0]);
    let mut bad = full.clone();
    bad[77] = 255;
    assert!(matches!(
        write_submission(dir.path(), "f32", "09", "000001", &bad, 1),
        Err(ReportError::BadLabel {
            index: 77,
            label: 255
        })
    ));
    assert!(matches!(
        write_submission(dir.path(), "f32", "09", "000001", &full, 2),
        Err(ReportError::BadVolume { .. })
    ));
    assert!(matches!(
        write_submission(dir.path(), "f32", "09", "000001", &full, 3),
        Err(ReportError::BadVolume { .. })
    ));
    assert!(submission_path(dir.path(), "f32/..", "09", "000001").is_err());
}
