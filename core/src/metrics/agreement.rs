//! Label agreement of a prediction with a reference prediction (int8 or f16 against f32).
//!
//! Accumulate a [`ConfusionMatrix`] with the reference in the ground-truth position
//! (`cm.accumulate(int8, f32, masks)`, e.g. with `Mask::Include(fov)` for the FoV figure), then
//! read the agreement off it: over all counted voxels (the trace), over the voxels the reference
//! calls occupied (classes 1..=19: both must give the *same* class, not merely both occupied),
//! and per reference class.

use super::{ConfusionMatrix, CLASSES};
use serde::{Deserialize, Serialize};

/// Agreement counts of a prediction against a reference, from `conf[pred][reference]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Agreement {
    /// Voxels compared.
    pub voxels: u64,
    /// Voxels with the same label in both.
    pub agree: u64,
    /// Voxels the reference labels occupied (1..=19).
    pub occupied: u64,
    /// Of those, voxels the prediction labels with the same class.
    pub occupied_agree: u64,
    /// Voxels per reference class.
    pub class_voxels: [u64; CLASSES],
    /// Voxels per reference class with the same predicted class.
    pub class_agree: [u64; CLASSES],
}

impl Agreement {
    /// The agreement counts of `cm[pred][reference]`.
    pub fn from_confusion(cm: &ConfusionMatrix) -> Agreement {
        let mut class_voxels = [0u64; CLASSES];
        let mut class_agree = [0u64; CLASSES];
        for (c, (v, a)) in class_voxels
            .iter_mut()
            .zip(class_agree.iter_mut())
            .enumerate()
        {
            *a = cm.tp(c);
            *v = cm.tp(c).saturating_add(cm.fn_(c));
        }
        let sum = |s: &[u64]| s.iter().fold(0u64, |a, &b| a.saturating_add(b));
        let voxels = sum(&class_voxels);
        let agree = sum(&class_agree);
        let occupied = sum(class_voxels.get(1..).unwrap_or(&[]));
        let occupied_agree = sum(class_agree.get(1..).unwrap_or(&[]));
        Agreement {
            voxels,
            agree,
            occupied,
            occupied_agree,
            class_voxels,
            class_agree,
        }
    }

    /// Fraction of voxels with equal labels (0..=1), `None` when nothing was compared.
    pub fn fraction(&self) -> Option<f64> {
        ratio(self.agree, self.voxels)
    }

    /// Fraction of reference-occupied voxels with the same class, `None` when there are none.
    pub fn occupied_fraction(&self) -> Option<f64> {
        ratio(self.occupied_agree, self.occupied)
    }

    /// Fraction of reference-class-`c` voxels with the same class, `None` when there are none.
    pub fn class_fraction(&self, c: usize) -> Option<f64> {
        ratio(
            self.class_agree.get(c).copied()?,
            self.class_voxels.get(c).copied()?,
        )
    }
}

fn ratio(a: u64, b: u64) -> Option<f64> {
    if b == 0 {
        None
    } else {
        Some(a as f64 / b as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::super::Mask;
    use super::*;

    #[test]
    fn hand_counted_agreement() {
        let reference = [0u8, 0, 9, 9, 9, 1, 1, 0];
        let int8 = [0u8, 9, 9, 9, 10, 1, 0, 0];
        let mut cm = ConfusionMatrix::new();
        cm.accumulate(&int8, &reference, &[]).unwrap();
        let a = Agreement::from_confusion(&cm);
        assert_eq!((a.voxels, a.agree), (8, 5));
        assert_eq!((a.occupied, a.occupied_agree), (5, 3));
        assert_eq!(a.fraction(), Some(5.0 / 8.0));
        assert_eq!(a.occupied_fraction(), Some(3.0 / 5.0));
        assert_eq!(a.class_fraction(9), Some(2.0 / 3.0));
        assert_eq!(a.class_fraction(1), Some(0.5));
        assert_eq!(a.class_fraction(0), Some(2.0 / 3.0));
        assert_eq!(a.class_fraction(5), None);
        assert_eq!(a.class_fraction(99), None);
        // Restricted to a mask (a FoV): voxels 2..=4 only.
        let fov = [false, false, true, true, true, false, false, false];
        let mut cm = ConfusionMatrix::new();
        cm.accumulate(&int8, &reference, &[Mask::Include(&fov)])
            .unwrap();
        let f = Agreement::from_confusion(&cm);
        assert_eq!(f.fraction(), Some(2.0 / 3.0));
    }

    #[test]
    fn nothing_compared() {
        let a = Agreement::from_confusion(&ConfusionMatrix::new());
        assert_eq!((a.fraction(), a.occupied_fraction()), (None, None));
    }
}
