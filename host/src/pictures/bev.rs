//! Bird's-eye view of a 20-class label volume, in the SemanticKITTI colours.
//!
//! Each (x, y) column is drawn in the colour of its highest voxel with a semantic class
//! (1..=19); a column without one is drawn faint ([`UNKNOWN_RGB`]) when it holds an unknown voxel
//! (255, or any label outside 0..20) and white ([`EMPTY_RGB`]) when it is all empty. A known class
//! wins over an unknown voxel above it: the picture shows what is known. Columns outside the
//! camera FoV (a per-column [`ColumnMask`]) are darkened to [`FOV_SHADE`]/256 of their colour.
//! Orientation: x (forward) up, y (left) left, so the sensor is at the bottom centre.

use super::canvas::{scale_rgb, Canvas, Rgb, WHITE};
use super::PictureError;
use slcf_core::classes::color_rgb;
use slcf_core::config::NUM_CLASSES;
use slcf_core::fov::NO_PIXEL;
use slcf_core::grid::Grid;

/// Colour of an all-empty column.
pub const EMPTY_RGB: Rgb = WHITE;
/// Colour of a column whose only non-empty voxels are unknown: a light grey, drawn faint.
pub const UNKNOWN_RGB: Rgb = [215, 215, 215];
/// Brightness outside the camera FoV, in 1/256 of the colour (about 55 %).
pub const FOV_SHADE: u16 = 140;

/// A flat label volume in SemanticKITTI order (`(x * Y + y) * Z + z`, z fastest) and its shape.
#[derive(Clone, Copy, Debug)]
pub struct Volume<'a> {
    labels: &'a [u8],
    dims: [usize; 3],
}

impl<'a> Volume<'a> {
    /// A volume of `dims` = (X, Y, Z) voxels; errors unless `labels.len() == X * Y * Z > 0`.
    pub fn new(labels: &'a [u8], dims: [usize; 3]) -> Result<Volume<'a>, PictureError> {
        let n = dims
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .unwrap_or(0);
        if n == 0 || labels.len() != n {
            return Err(PictureError::BadLen {
                what: "label volume",
                expected: n,
                got: labels.len(),
            });
        }
        Ok(Volume { labels, dims })
    }

    /// A volume on the SemanticKITTI grid at scale 1:`scale` (256/k x 256/k x 32/k).
    pub fn at_scale(labels: &'a [u8], scale: usize) -> Result<Volume<'a>, PictureError> {
        let g = Grid::new(scale).map_err(|_| PictureError::BadScale(scale))?;
        Volume::new(labels, g.dims())
    }

    /// Dimensions (X, Y, Z).
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// The labels, flat.
    pub fn labels(&self) -> &'a [u8] {
        self.labels
    }

    /// The Z labels of column (x, y), bottom first (empty slice out of range).
    pub fn column_labels(&self, x: usize, y: usize) -> &'a [u8] {
        let [dx, dy, dz] = self.dims;
        if x >= dx || y >= dy {
            return &[];
        }
        let start = (x * dy + y) * dz;
        self.labels.get(start..start + dz).unwrap_or(&[])
    }

    /// What column (x, y) shows from above.
    pub fn column(&self, x: usize, y: usize) -> Column {
        let mut unknown = false;
        for &l in self.column_labels(x, y).iter().rev() {
            match l {
                0 => {}
                c if (c as usize) < NUM_CLASSES => return Column::Class(c),
                _ => unknown = true,
            }
        }
        if unknown {
            Column::Unknown
        } else {
            Column::Empty
        }
    }
}

/// What a column of a label volume shows from above.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Column {
    /// Every voxel is empty (class 0).
    Empty,
    /// No semantic voxel, but at least one unknown (255 or out of range).
    Unknown,
    /// The class (1..=19) of the highest semantic voxel.
    Class(u8),
}

impl Column {
    /// The column's colour inside the FoV.
    pub fn color(self) -> Rgb {
        match self {
            Column::Empty => EMPTY_RGB,
            Column::Unknown => UNKNOWN_RGB,
            Column::Class(c) => color_rgb(c),
        }
    }
}

/// A per-column boolean mask (e.g. "in the camera FoV"), index `x * Y + y`, at any resolution:
/// it is sampled at each pixel's position, so a 1:1 mask can shade a 1:2 picture.
#[derive(Clone, Copy, Debug)]
pub struct ColumnMask<'a> {
    mask: &'a [bool],
    dims: [usize; 2],
}

impl<'a> ColumnMask<'a> {
    /// A mask of `dims` = (X, Y) columns; errors unless `mask.len() == X * Y > 0`.
    pub fn new(mask: &'a [bool], dims: [usize; 2]) -> Result<ColumnMask<'a>, PictureError> {
        let n = dims[0].checked_mul(dims[1]).unwrap_or(0);
        if n == 0 || mask.len() != n {
            return Err(PictureError::BadLen {
                what: "column mask",
                expected: n,
                got: mask.len(),
            });
        }
        Ok(ColumnMask { mask, dims })
    }

    /// The value at fractional position (`fx`/`den`, `fy`/`den`) of the box (0 <= f < den).
    fn sample(&self, fx: usize, fy: usize, den: [usize; 2]) -> bool {
        let x = fx * self.dims[0] / den[0].max(1);
        let y = fy * self.dims[1] / den[1].max(1);
        self.mask
            .get(x * self.dims[1] + y)
            .copied()
            .unwrap_or(false)
    }
}

/// Per-column mask of a per-voxel mask: a column is set when any of its voxels is.
pub fn column_mask(voxel_mask: &[bool], dims: [usize; 3]) -> Result<Vec<bool>, PictureError> {
    let n = dims
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .unwrap_or(0);
    if n == 0 || voxel_mask.len() != n {
        return Err(PictureError::BadLen {
            what: "voxel mask",
            expected: n,
            got: voxel_mask.len(),
        });
    }
    Ok(voxel_mask
        .chunks(dims[2])
        .map(|c| c.iter().any(|&b| b))
        .collect())
}

/// Per-column FoV mask of a voxel-to-pixel table (`core::fov`): a column is in the FoV when any
/// of its voxels has a pixel (entry != `NO_PIXEL`).
pub fn column_mask_pixels(pix: &[u32], dims: [usize; 3]) -> Result<Vec<bool>, PictureError> {
    let inside: Vec<bool> = pix.iter().map(|&p| p != NO_PIXEL).collect();
    column_mask(&inside, dims)
}

/// Colour of column (x, y) of `vol` seen at pixel position (`fx`, `fy`) of a `den`-sized
/// picture grid, shaded when `fov` says the position is outside the FoV.
pub(crate) fn shaded(
    c: Rgb,
    fov: Option<&ColumnMask<'_>>,
    fx: usize,
    fy: usize,
    den: [usize; 2],
) -> Rgb {
    match fov {
        Some(m) if !m.sample(fx, fy, den) => scale_rgb(c, FOV_SHADE),
        _ => c,
    }
}

/// Renders `colour(x, y)` for every column of an X x Y grid at `px` pixels per column, with
/// the FoV shading; the shared loop of all bird's-eye pictures.
pub(crate) fn render_columns(
    dims: [usize; 2],
    px: usize,
    fov: Option<&ColumnMask<'_>>,
    mut colour: impl FnMut(usize, usize) -> Rgb,
) -> Result<Canvas, PictureError> {
    let [dx, dy] = dims;
    let px = px.max(1);
    let (w, h) = (dy.saturating_mul(px), dx.saturating_mul(px));
    let mut canvas = Canvas::new(w, h, EMPTY_RGB)?;
    for row in 0..h {
        // Picture row 0 is the far end: x = X - 1. Position along x counted from the sensor.
        let fx = h - 1 - row;
        let x = fx / px;
        for col in 0..w {
            let fy = w - 1 - col;
            let y = fy / px;
            let c = shaded(colour(x, y), fov, fx, fy, [h, w]);
            canvas.put(col as i64, row as i64, c);
        }
    }
    Ok(canvas)
}

/// Bird's-eye view of `vol` at `px` pixels per voxel column (Y*px wide, X*px high), outside of
/// `fov` darkened. A 1:1 volume at `px` = 1 is 256 x 256 pixels; pass `px` = k at scale 1:k for
/// pictures of the same size.
pub fn bird_eye_view(
    vol: &Volume<'_>,
    fov: Option<&ColumnMask<'_>>,
    px: usize,
) -> Result<Canvas, PictureError> {
    let [dx, dy, _] = vol.dims();
    render_columns([dx, dy], px, fov, |x, y| vol.column(x, y).color())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn column_rules() {
        // 1 x 4 x 3 volume: columns (0,0) road on the ground with car above, (0,1) unknown only,
        // (0,2) empty, (0,3) unknown above terrain.
        #[rustfmt::skip]
        let labels = [9, 1, 0,   255, 0, 0,   0, 0, 0,   17, 255, 255];
        let v = Volume::new(&labels, [1, 4, 3]).unwrap();
        assert_eq!(v.column(0, 0), Column::Class(1));
        assert_eq!(v.column(0, 1), Column::Unknown);
        assert_eq!(v.column(0, 2), Column::Empty);
        assert_eq!(v.column(0, 3), Column::Class(17));
        assert_eq!(v.column(5, 0), Column::Empty);
        assert!(Volume::new(&labels, [1, 4, 2]).is_err());
        assert!(Volume::at_scale(&labels, 3).is_err());
    }

    #[test]
    fn orientation_x_up_y_left() {
        // 2 x 2 x 1: (x=0,y=0) road, (x=1,y=1) car.
        let labels = [9, 0, 0, 1];
        let v = Volume::new(&labels, [2, 2, 1]).unwrap();
        let c = bird_eye_view(&v, None, 1).unwrap();
        // x = 0 is the bottom row, y = 0 the right column.
        assert_eq!(c.get(1, 1), Some(color_rgb(9)));
        assert_eq!(c.get(0, 0), Some(color_rgb(1)));
        assert_eq!(c.get(0, 1), Some(EMPTY_RGB));
    }

    #[test]
    fn fov_mask_shades_at_pixel_resolution() {
        let labels = [9u8; 4];
        let v = Volume::new(&labels, [2, 2, 1]).unwrap();
        // A 4 x 4 mask: only x >= 2 (the far half) is in the FoV.
        let mut m = vec![false; 16];
        for x in 2..4 {
            for y in 0..4 {
                m[x * 4 + y] = true;
            }
        }
        let fov = ColumnMask::new(&m, [4, 4]).unwrap();
        let c = bird_eye_view(&v, Some(&fov), 2).unwrap();
        assert_eq!((c.width(), c.height()), (4, 4));
        assert_eq!(c.get(0, 0), Some(color_rgb(9)));
        assert_eq!(c.get(0, 3), Some(scale_rgb(color_rgb(9), FOV_SHADE)));
        assert!(ColumnMask::new(&m, [4, 3]).is_err());
    }

    #[test]
    fn column_masks_from_voxels() {
        let vm = [false, true, false, false];
        assert_eq!(column_mask(&vm, [1, 2, 2]).unwrap(), vec![true, false]);
        let pix = [NO_PIXEL, NO_PIXEL, 5, NO_PIXEL];
        assert_eq!(
            column_mask_pixels(&pix, [2, 1, 2]).unwrap(),
            vec![false, true]
        );
        assert!(column_mask(&vm, [1, 1, 2]).is_err());
    }
}
