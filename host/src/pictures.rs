//! Pictures (PNG) of predictions, ground truth, inputs and quantization figures.
//!
//! People look before they read: `slcf eval` / `slcf demo` write, per frame, a bird's-eye view
//! of prediction, ground truth and the int8-vs-f32 differences ([`panel`], in the SemanticKITTI
//! colours, outside of the camera FoV shaded, unknown voxels faint), the input image with the
//! sparse LiDAR depth overlaid ([`depth_overlay`]), and per model a per-layer SQNR bar chart
//! ([`sqnr_chart`]); the trainer reuses [`training_curves`].
//!
//! Everything draws into a [`Canvas`] (RGB8) with integer arithmetic and an embedded 8x8 bitmap
//! font, then [`Canvas::save_png`]: the same inputs give the same bytes on every machine.
//!
//! Orientation of every bird's-eye view: looking down, x (forward) points up the image and
//! y (left) points left, so the LiDAR sits at the bottom centre.
//!
//! ```
//! use slcf_host::pictures::{bird_eye_view, column_mask_pixels, ColumnMask, Volume};
//!
//! let labels = vec![0u8; 16 * 16 * 2]; // a 1:16 volume
//! let pix = vec![u32::MAX; labels.len()]; // voxel-to-pixel table: nothing in the FoV
//! let cols = column_mask_pixels(&pix, [16, 16, 2])?;
//! let fov = ColumnMask::new(&cols, [16, 16])?;
//! let bev = bird_eye_view(&Volume::at_scale(&labels, 16)?, Some(&fov), 16)?;
//! assert_eq!((bev.width(), bev.height()), (256, 256));
//! // bev.save_png(path)?;
//! # Ok::<(), slcf_host::pictures::PictureError>(())
//! ```

mod bev;
mod canvas;
mod chart;
mod overlay;
mod panel;

pub use bev::{
    bird_eye_view, column_mask, column_mask_pixels, Column, ColumnMask, Volume, EMPTY_RGB,
    FOV_SHADE, UNKNOWN_RGB,
};
pub use canvas::{mix_rgb, scale_rgb, Canvas, Rgb, BLACK, GLYPH, MAX_SIDE, WHITE};
pub use chart::{agreement_chart, sqnr_chart, training_curves, Series, SQNR_BAR_RGB};
pub use overlay::{depth_color, depth_overlay, OverlayOptions};
pub use panel::{panel, PanelInput, PanelStats, DIFF_RGB};

use std::path::PathBuf;

/// Errors of the picture writers: bad input sizes, and file or encoder failures with the path.
#[derive(Debug, thiserror::Error)]
pub enum PictureError {
    /// An input does not have the length its dimensions imply.
    #[error("{what}: {got} values, expected {expected}")]
    BadLen {
        /// Which input.
        what: &'static str,
        /// Required number of values.
        expected: usize,
        /// Number given.
        got: usize,
    },
    /// Two inputs that must describe the same grid do not.
    #[error("{what}: dimensions {got:?} differ from {expected:?}")]
    BadDims {
        /// Which input.
        what: &'static str,
        /// Dimensions required.
        expected: [usize; 3],
        /// Dimensions given.
        got: [usize; 3],
    },
    /// A picture side would be 0 or larger than [`MAX_SIDE`].
    #[error("picture size {w}x{h} is outside 1..={max} pixels a side", max = MAX_SIDE)]
    BadSize {
        /// Width asked for.
        w: usize,
        /// Height asked for.
        h: usize,
    },
    /// A grid scale that the SemanticKITTI grid does not have.
    #[error("grid scale 1:{0} is not one of 1, 2, 4, 8, 16")]
    BadScale(usize),
    /// An input value that cannot be drawn (named, with the reason).
    #[error("{what}: {why}")]
    BadInput {
        /// Which input.
        what: &'static str,
        /// Why it cannot be drawn.
        why: String,
    },
    /// Creating or writing the PNG file failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The PNG encoder failed.
    #[error("encoding {path}: {source}")]
    Png {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        source: png::EncodingError,
    },
}
