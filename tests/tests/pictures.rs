//! Renders every picture of `slcf_host::pictures` to a temporary folder, reads the PNGs back
//! and checks their sizes and the colours at known positions; plus the depth overlay of a real
//! kitti-mini frame when the data is present.

use slcf_core::camera::Camera;
use slcf_core::classes::color_rgb;
use slcf_core::config::{CROP_H, CROP_W};
use slcf_core::sparse_depth::{depth_to_m, project_scan};
use slcf_host::kitti::image::read_png;
use slcf_host::kitti::{Dataset, RgbImage};
use slcf_host::pictures::{
    agreement_chart, bird_eye_view, depth_color, depth_overlay, mix_rgb, panel, scale_rgb,
    sqnr_chart, training_curves, Canvas, ColumnMask, OverlayOptions, PanelInput, Rgb, Series,
    Volume, DIFF_RGB, EMPTY_RGB, FOV_SHADE, SQNR_BAR_RGB, UNKNOWN_RGB,
};
use std::path::Path;

const ROAD: u8 = 9;
const CAR: u8 = 1;

/// Saves `c` to `path`, and also into `$SLCF_PICTURES_DIR` when set (to look at them), then
/// reads the file back and checks it is the canvas.
fn save_and_read(c: &Canvas, path: &Path) -> RgbImage {
    c.save_png(path).unwrap();
    if let (Some(keep), Some(name)) = (std::env::var_os("SLCF_PICTURES_DIR"), path.file_name()) {
        std::fs::create_dir_all(&keep).unwrap();
        c.save_png(&Path::new(&keep).join(name)).unwrap();
    }
    let img = read_png(path).unwrap();
    assert_eq!(
        (img.width, img.height),
        (c.width(), c.height()),
        "{}",
        path.display()
    );
    assert_eq!(img.rgb, c.data(), "PNG round trip of {}", path.display());
    img
}

fn px(img: &RgbImage, x: usize, y: usize) -> Rgb {
    let i = (y * img.width + x) * 3;
    [img.rgb[i], img.rgb[i + 1], img.rgb[i + 2]]
}

/// A 1:16 volume (16 x 16 x 2): road at column (x=3, y=5), car over road at (x=10, y=10),
/// an unknown-only column at (x=0, y=0).
fn scene() -> Vec<u8> {
    let (dy, dz) = (16, 2);
    let mut v = vec![0u8; 16 * 16 * 2];
    let at = |x: usize, y: usize, z: usize| (x * dy + y) * dz + z;
    v[at(3, 5, 0)] = ROAD;
    v[at(10, 10, 0)] = ROAD;
    v[at(10, 10, 1)] = CAR;
    v[at(0, 0, 1)] = 255;
    v
}

/// Pixel (col, row) of the centre of column (x, y) in a bird's-eye view of 16 x 16 columns at
/// `p` pixels each: x up, y left.
fn centre(x: usize, y: usize, p: usize) -> (usize, usize) {
    ((15 - y) * p + p / 2, (15 - x) * p + p / 2)
}

#[test]
fn bird_eye_view_colours_orientation_and_fov_shading() {
    let dir = tempfile::tempdir().unwrap();
    let labels = scene();
    let vol = Volume::at_scale(&labels, 16).unwrap();
    // FoV: every column with x >= 2 (the near two rows are outside).
    let fov_cols: Vec<bool> = (0..16 * 16).map(|i| i / 16 >= 2).collect();
    let fov = ColumnMask::new(&fov_cols, [16, 16]).unwrap();
    let c = bird_eye_view(&vol, Some(&fov), 4).unwrap();
    let img = save_and_read(&c, &dir.path().join("bev.png"));
    assert_eq!((img.width, img.height), (64, 64));

    let (cx, cy) = centre(3, 5, 4);
    assert_eq!(
        px(&img, cx, cy),
        color_rgb(ROAD),
        "a single road column shows the road colour"
    );
    let (cx, cy) = centre(10, 10, 4);
    assert_eq!(
        px(&img, cx, cy),
        color_rgb(CAR),
        "the highest class of a column wins"
    );
    let (cx, cy) = centre(0, 0, 4);
    assert_eq!(
        px(&img, cx, cy),
        scale_rgb(UNKNOWN_RGB, FOV_SHADE),
        "unknown, outside the FoV"
    );
    let (cx, cy) = centre(1, 8, 4);
    assert_eq!(
        px(&img, cx, cy),
        scale_rgb(EMPTY_RGB, FOV_SHADE),
        "empty, outside the FoV"
    );
    let (cx, cy) = centre(8, 8, 4);
    assert_eq!(px(&img, cx, cy), EMPTY_RGB, "empty, in the FoV");
    // Without a mask nothing is shaded: the unknown column is the faint grey.
    let c = bird_eye_view(&vol, None, 4).unwrap();
    let (cx, cy) = centre(0, 0, 4);
    assert_eq!(c.get(cx, cy), Some(UNKNOWN_RGB));
    // Deterministic: the same input encodes to the same bytes.
    assert_eq!(
        c.encode_png().unwrap(),
        bird_eye_view(&vol, None, 4).unwrap().encode_png().unwrap()
    );
}

#[test]
fn panel_shows_prediction_truth_and_differences() {
    let dir = tempfile::tempdir().unwrap();
    let gt_fine = {
        // Ground truth at 1:8 (32 x 32 x 4): road everywhere on the ground.
        let mut v = vec![0u8; 32 * 32 * 4];
        for c in v.chunks_mut(4) {
            c[0] = ROAD;
        }
        v
    };
    let f32_pred = scene();
    let mut int8_pred = scene();
    // int8 misses the car: the column (10, 10) differs.
    int8_pred[(10 * 16 + 10) * 2 + 1] = 0;
    let input = PanelInput {
        prediction: Volume::at_scale(&int8_pred, 16).unwrap(),
        ground_truth: Volume::at_scale(&gt_fine, 8).unwrap(),
        reference: Some(Volume::at_scale(&f32_pred, 16).unwrap()),
        fov: None,
        titles: ["int8", "ground truth (accumulated-GT)", "int8 vs f32"],
        side: 64,
    };
    let (c, stats) = panel(&input).unwrap();
    assert_eq!((stats.differing_columns, stats.differing_voxels), (1, 1));
    let img = save_and_read(&c, &dir.path().join("panel.png"));
    // Layout: 8 px gaps, a 24 px title strip (two lines), three 64 px views; legend below.
    assert_eq!(img.width, 3 * 64 + 4 * 8);
    assert!(img.height > 8 + 24 + 64 + 8, "{}", img.height);
    let view_x = |k: usize| 8 + k * (64 + 8);
    let top = 8 + 24;
    let at = |k: usize, x: usize, y: usize| {
        let (cx, cy) = centre(x, y, 4);
        px(&img, view_x(k) + cx, top + cy)
    };
    assert_eq!(
        at(0, 10, 10),
        color_rgb(ROAD),
        "int8 sees road under the missed car"
    );
    assert_eq!(
        at(1, 10, 10),
        color_rgb(ROAD),
        "ground truth at 1:8 drawn at the same size"
    );
    assert_eq!(at(1, 0, 0), color_rgb(ROAD));
    assert_eq!(
        at(2, 10, 10),
        DIFF_RGB,
        "the differing column is highlighted"
    );
    assert_ne!(at(2, 3, 5), DIFF_RGB, "agreeing columns are not");
    assert_eq!(
        at(2, 8, 8),
        EMPTY_RGB,
        "an agreeing empty column stays white when faded"
    );
    assert_eq!(
        at(2, 3, 5),
        mix_rgb(color_rgb(ROAD), [255, 255, 255], 190),
        "agreeing road, faded"
    );
    // Titles are drawn: dark pixels in the title strip of every view.
    for k in 0..3 {
        let dark =
            (view_x(k)..view_x(k) + 64).any(|x| (8..16).any(|y| px(&img, x, y) == [0, 0, 0]));
        assert!(dark, "title of view {k}");
    }
}

#[test]
fn depth_overlay_colours_points_by_depth() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (40usize, 20usize);
    let rgb: Vec<u8> = (0..w * h)
        .flat_map(|i| [(i % 256) as u8, 100, 50])
        .collect();
    let mut depth = vec![0u16; w * h];
    depth[5 * w + 10] = 3 * 256; // 3 m at (10, 5)
    depth[12 * w + 30] = 45 * 256; // 45 m at (30, 12)
    let c = depth_overlay(&rgb, w, h, &depth, &OverlayOptions::default()).unwrap();
    let img = save_and_read(&c, &dir.path().join("overlay.png"));
    assert_eq!(img.width, w);
    assert!(img.height > h, "colour bar below the image");
    let near = px(&img, 10, 5);
    let far = px(&img, 30, 12);
    assert_eq!(near, depth_color(3.0, 50.0));
    assert_eq!(far, depth_color(45.0, 50.0));
    assert!(near[0] > 200 && near[2] < 50, "near is red: {near:?}");
    assert!(far[2] > 200 && far[0] < 50, "far is blue: {far:?}");
    // Radius 1: the 3x3 square around the point, the image elsewhere.
    assert_eq!(px(&img, 11, 6), near);
    assert_eq!(px(&img, 0, 0), [0, 100, 50]);
}

/// Bar lengths in pixels, one per bar, top to bottom: the count of bar-coloured pixels on the
/// first row of each run of rows that hold any.
fn bar_lengths(img: &RgbImage) -> Vec<usize> {
    let per_row: Vec<usize> = (0..img.height)
        .map(|y| {
            (0..img.width)
                .filter(|&x| px(img, x, y) == SQNR_BAR_RGB)
                .count()
        })
        .collect();
    (0..per_row.len())
        .filter(|&y| per_row[y] > 0 && (y == 0 || per_row[y - 1] == 0))
        .map(|y| per_row[y])
        .collect()
}

#[test]
fn sqnr_chart_has_a_bar_per_layer() {
    let dir = tempfile::tempdir().unwrap();
    let layers = [("c0", 42.0), ("e1", 30.5), ("cls", 18.0)];
    let c = sqnr_chart("int8 SQNR vs f32", &layers).unwrap();
    let img = save_and_read(&c, &dir.path().join("sqnr.png"));
    let lengths = bar_lengths(&img);
    assert_eq!(lengths.len(), 3, "{lengths:?}");
    assert!(
        lengths[0] > lengths[1] && lengths[1] > lengths[2],
        "{lengths:?}"
    );
    // Lengths proportional to dB (axis from 0): 42 / 18 within a pixel or two.
    let ratio = lengths[0] as f64 / lengths[2] as f64;
    assert!((ratio - 42.0 / 18.0).abs() < 0.05, "{ratio}");
}

/// Bars on the fixed 0-100 % axis: lengths proportional to the value, none for an empty bin.
#[test]
fn agreement_chart_draws_percentages_on_a_fixed_axis() {
    let dir = tempfile::tempdir().unwrap();
    let rows = [
        ("0-0.25 (4.2 %)", 50.0),
        ("empty", f64::NAN),
        (">=2 (70 %)", 100.0),
    ];
    let c = agreement_chart("int8 by margin", &rows).unwrap();
    let img = save_and_read(&c, &dir.path().join("margin.png"));
    let lengths = bar_lengths(&img);
    assert_eq!(lengths.len(), 2, "no bar for the empty bin: {lengths:?}");
    let ratio = lengths[1] as f64 / lengths[0] as f64;
    assert!((ratio - 2.0).abs() < 0.02, "{ratio}");
    // A chart whose values are all small keeps the 0-100 axis: the same 50 % bar length.
    let c2 = agreement_chart("t", &[("a", 50.0), ("b", 1.0)]).unwrap();
    let img2 = save_and_read(&c2, &dir.path().join("m2.png"));
    assert_eq!(bar_lengths(&img2).first(), lengths.first());
    assert!(agreement_chart::<&str>("t", &[]).is_err());
}

#[test]
fn training_curves_plot_each_series() {
    let dir = tempfile::tempdir().unwrap();
    let loss: Vec<(f64, f64)> = (0..50)
        .map(|s| (s as f64 * 10.0, 3.0 / (1.0 + s as f64)))
        .collect();
    let miou: Vec<(f64, f64)> = (0..5).map(|s| (s as f64 * 100.0, 2.0 * s as f64)).collect();
    let red = [220, 20, 20];
    let blue = [20, 20, 220];
    let c = training_curves(
        "SLCF-S training",
        &[
            Series {
                name: "loss",
                points: &loss,
                color: red,
            },
            Series {
                name: "mIoU %",
                points: &miou,
                color: blue,
            },
        ],
    )
    .unwrap();
    let img = save_and_read(&c, &dir.path().join("curves.png"));
    let count = |col: Rgb| img.rgb.chunks(3).filter(|p| *p == col).count();
    assert!(count(red) > 200, "loss curve drawn");
    assert!(count(blue) > 200, "mIoU curve drawn");
    // The loss panel is above the mIoU panel.
    let rows_of = |col: Rgb| {
        (0..img.height)
            .filter(|&y| (0..img.width).any(|x| px(&img, x, y) == col))
            .collect::<Vec<_>>()
    };
    assert!(rows_of(red).iter().max() < rows_of(blue).iter().min());
}

/// The depth overlay of a real frame: kitti-mini sequence 09, frame 0, the network crop.
#[test]
fn real_frame_depth_overlay() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let ds = Dataset::open(&root).unwrap();
    let seq = ds.sequence("09").unwrap();
    let calib = seq.calib().unwrap();
    let cam = Camera::new(&calib.p2(), &calib.tr).unwrap();
    let img = seq.image(0).unwrap().crop_top_left(CROP_W, CROP_H).unwrap();
    let scan = seq.scan(0).unwrap();
    let flat: Vec<f32> = scan.points.iter().flatten().copied().collect();
    let mut depth = vec![0u16; CROP_W * CROP_H];
    let stats = project_scan(&cam, &flat, 1, &mut depth).unwrap();
    assert!(stats.projected > 10_000, "{stats:?}");
    let c = depth_overlay(&img.rgb, CROP_W, CROP_H, &depth, &OverlayOptions::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = save_and_read(&c, &dir.path().join("overlay_09_000000.png"));
    assert_eq!(out.width, CROP_W);
    // The nearest point is drawn last: its pixel has its colour.
    let (i, &d) = depth
        .iter()
        .enumerate()
        .filter(|(_, &d)| d != 0)
        .min_by_key(|(i, &d)| (d, *i))
        .unwrap();
    assert_eq!(
        px(&out, i % CROP_W, i / CROP_W),
        depth_color(depth_to_m(d), 50.0)
    );
    // Pixels far from any point keep the camera image.
    let untouched = (0..CROP_W * CROP_H)
        .filter(|&k| {
            let (x, y) = (k % CROP_W, k / CROP_W);
            (y.saturating_sub(1)..=(y + 1).min(CROP_H - 1)).all(|yy| {
                (x.saturating_sub(1)..=(x + 1).min(CROP_W - 1))
                    .all(|xx| depth[yy * CROP_W + xx] == 0)
            })
        })
        .take(1000)
        .all(|k| {
            px(&out, k % CROP_W, k / CROP_W)
                == [img.rgb[3 * k], img.rgb[3 * k + 1], img.rgb[3 * k + 2]]
        });
    assert!(untouched);
}
