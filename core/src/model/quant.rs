//! Quantization parameters of an int8 model file (everything that is not a per-channel tensor).
//!
//! Set by the host's quantizer, read by the int8 engine. Real value of an int8 activation
//! `q`: `scale * (q - zero_point)`. The scales are f32 for host-side dequantization and reports
//! only; the int8 engine uses the integer fields (zero points, multipliers, shifts) and never
//! touches a float. Multipliers are Q31 (`m / 2^31`, `0 <= m < 2^31`); a "shift" is a signed
//! right shift (`> 0` divides by `2^shift` with rounding, `< 0` multiplies by `2^-shift`), the
//! convention of the per-channel `L.s` tensors (gemmlowp / TFLite rounding, docs/conventions.md "Numerics").

use core::fmt;

use serde::{Deserialize, Serialize};

/// Smallest requantization shift accepted by the parser.
pub const MIN_SHIFT: i32 = -31;
/// Largest requantization shift accepted by the parser.
pub const MAX_SHIFT: i32 = 31;

/// Activation tensors of the int8 graph that carry a (scale, zero point).
///
/// The shared-scale rules of `docs/contracts.md` are built in: `Lat` is the one quantization of
/// `lat1`, `lat2` and `lat3`; `H2` is both the output of `add2` (`E2 + up(U3)`) and `h2` (the output
/// of `f2`, hence also `h2.init`); `H1` likewise for `add1` and `h1`. `Img` is fixed at
/// scale 1/128, zero point 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum ActId {
    /// The network input image (always scale 1/128, zero point 0).
    Img = 0,
    /// Output of c0.
    C0,
    /// Output of c1.
    C1,
    /// Output of c2.
    C2,
    /// Output of c3.
    C3,
    /// Outputs of lat1, lat2 and lat3 (one shared quantization).
    Lat,
    /// Output of GDP (`G`).
    Gdp,
    /// Output of e1 (before `add1`).
    E1,
    /// Output of d1.
    D1,
    /// Output of e2 (before `add2`).
    E2,
    /// Output of d2.
    D2,
    /// Output of e3.
    E3,
    /// Output of u3 (the `add2` operand, before the x2 upsample, which keeps the quantization).
    U3,
    /// Output of `add2` and the hidden state h2 (output of f2, and `h2.init`).
    H2,
    /// Output of u2 (the `add1` operand).
    U2,
    /// Output of `add1` and the hidden state h1 (output of f1, and `h1.init`).
    H1,
    /// Output of hd.
    Hd,
    /// The class logits of cls (requantized per voxel for the fused argmax, never stored).
    Logits,
}

/// Number of [`ActId`] values.
pub const NUM_ACTS: usize = 18;

/// All activation ids in index order.
pub const ACTS: [ActId; NUM_ACTS] = [
    ActId::Img,
    ActId::C0,
    ActId::C1,
    ActId::C2,
    ActId::C3,
    ActId::Lat,
    ActId::Gdp,
    ActId::E1,
    ActId::D1,
    ActId::E2,
    ActId::D2,
    ActId::E3,
    ActId::U3,
    ActId::H2,
    ActId::U2,
    ActId::H1,
    ActId::Hd,
    ActId::Logits,
];

impl ActId {
    /// Index in [`ACTS`] and in [`QuantParams::act`].
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Lowercase name for reports.
    pub const fn name(self) -> &'static str {
        match self {
            ActId::Img => "img",
            ActId::C0 => "c0",
            ActId::C1 => "c1",
            ActId::C2 => "c2",
            ActId::C3 => "c3",
            ActId::Lat => "lat",
            ActId::Gdp => "gdp",
            ActId::E1 => "e1",
            ActId::D1 => "d1",
            ActId::E2 => "e2",
            ActId::D2 => "d2",
            ActId::E3 => "e3",
            ActId::U3 => "u3",
            ActId::H2 => "h2",
            ActId::U2 => "u2",
            ActId::H1 => "h1",
            ActId::Hd => "hd",
            ActId::Logits => "logits",
        }
    }
}

/// Per-tensor affine quantization of an int8 activation: `real = scale * (q - zero_point)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActQuant {
    /// Real value of one quantization step (finite, > 0). Host-side dequantization only.
    pub scale: f32,
    /// The int8 code of real 0 (in `-128..=127`).
    pub zero_point: i32,
}

impl ActQuant {
    /// The fixed quantization of the input image: scale 1/128, zero point 0.
    pub const IMAGE: ActQuant = ActQuant {
        scale: 1.0 / 128.0,
        zero_point: 0,
    };
}

/// Integer parameters of an int8 element-wise add `out = a + up(b)` (TFLite `ADD` style).
///
/// `a' = requant((a - zp_a) << left_shift, a_mult, a_shift)`, `b'` likewise, then
/// `out = requant(a' + b', out_mult, out_shift) + zp_out`, clamped to int8. The zero points come
/// from the activations: for `add2`, `a` = [`ActId::E2`], `b` = [`ActId::U3`], out = [`ActId::H2`];
/// for `add1`, `a` = [`ActId::E1`], `b` = [`ActId::U2`], out = [`ActId::H1`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct AddParams {
    /// Left shift applied to both zero-point-corrected inputs first (0..=20; TFLite uses 20).
    pub left_shift: i32,
    /// Q31 multiplier of input `a`.
    pub a_mult: i32,
    /// Signed right shift of input `a`.
    pub a_shift: i32,
    /// Q31 multiplier of input `b`.
    pub b_mult: i32,
    /// Signed right shift of input `b`.
    pub b_shift: i32,
    /// Q31 multiplier of the sum.
    pub out_mult: i32,
    /// Signed right shift of the sum.
    pub out_shift: i32,
}

/// Integer parameters of the fixed-point GDP.
///
/// For a voxel `v` with depth `d_v` and a pixel with depth prior `d_p` (both in 1/256 m), the
/// weight is `lut[|d_v - d_p| >> lut_shift]` (0 beyond the end of `gdp.lut`), or `no_prior_q15`
/// when the pixel has no prior. The output is
/// `requant(sum_s (lat_s - zp_lat) * w, mult, shift) + zp_gdp`, clamped to int8.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct GdpParams {
    /// log2 of the depth units per LUT entry; must equal [`crate::gdp::LUT_SHIFT`], the shift
    /// the kernels index the table with.
    pub lut_shift: u8,
    /// Weight of pixels without a depth prior in Q0.15 ([`crate::gdp::Q15_ONE`] = 32767 = 1.0;
    /// at most that).
    pub no_prior_q15: u16,
    /// Q31 multiplier from the Q0.15-weighted lateral sum to the [`ActId::Gdp`] quantization.
    pub mult: i32,
    /// Signed right shift paired with `mult`.
    pub shift: i32,
}

/// Every quantization parameter of an int8 file besides the per-channel tensors.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuantParams {
    /// Activation quantizations, indexed by [`ActId::index`].
    pub act: [ActQuant; NUM_ACTS],
    /// `add2`: `E2 += up2(U3)`.
    pub add2: AddParams,
    /// `add1`: `E1 += up2(U2)`.
    pub add1: AddParams,
    /// The fixed-point GDP.
    pub gdp: GdpParams,
}

/// A quantization parameter outside its valid range (reported by the parser).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QuantField {
    /// Scale of an activation (not finite or not positive).
    Scale(ActId),
    /// Zero point of an activation (outside -128..=127).
    ZeroPoint(ActId),
    /// The image quantization differs from scale 1/128, zero point 0.
    Image,
    /// A field of `add2` (name of the field).
    Add2(&'static str),
    /// A field of `add1` (name of the field).
    Add1(&'static str),
    /// A field of the GDP parameters (name of the field).
    Gdp(&'static str),
}

impl fmt::Display for QuantField {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            QuantField::Scale(a) => write!(f, "act[{}].scale", a.name()),
            QuantField::ZeroPoint(a) => write!(f, "act[{}].zero_point", a.name()),
            QuantField::Image => f.write_str("act[img] (must be 1/128, 0)"),
            QuantField::Add2(n) => write!(f, "add2.{n}"),
            QuantField::Add1(n) => write!(f, "add1.{n}"),
            QuantField::Gdp(n) => write!(f, "gdp.{n}"),
        }
    }
}

/// True when `m` is a valid Q31 multiplier (non-negative; i32 cannot exceed `2^31 - 1`).
pub const fn mult_ok(m: i32) -> bool {
    m >= 0
}

/// True when `s` is a valid signed right shift.
pub const fn shift_ok(s: i32) -> bool {
    s >= MIN_SHIFT && s <= MAX_SHIFT
}

impl AddParams {
    fn validate(&self) -> Result<(), &'static str> {
        if !(0..=20).contains(&self.left_shift) {
            return Err("left_shift");
        }
        let pairs = [
            ("a_mult", "a_shift", self.a_mult, self.a_shift),
            ("b_mult", "b_shift", self.b_mult, self.b_shift),
            ("out_mult", "out_shift", self.out_mult, self.out_shift),
        ];
        for (mn, sn, m, s) in pairs {
            if !mult_ok(m) {
                return Err(mn);
            }
            if !shift_ok(s) {
                return Err(sn);
            }
        }
        Ok(())
    }
}

impl QuantParams {
    /// Quantization of one activation.
    pub fn get(&self, a: ActId) -> ActQuant {
        // ActId indices are 0..NUM_ACTS by construction; the fallback is unreachable.
        self.act.get(a.index()).copied().unwrap_or(ActQuant::IMAGE)
    }

    /// Checks every field's range (done by the model-file parser).
    pub fn validate(&self) -> Result<(), QuantField> {
        for (a, q) in ACTS.iter().zip(self.act.iter()) {
            if !(q.scale.is_finite() && q.scale > 0.0) {
                return Err(QuantField::Scale(*a));
            }
            if !(-128..=127).contains(&q.zero_point) {
                return Err(QuantField::ZeroPoint(*a));
            }
        }
        if self.get(ActId::Img) != ActQuant::IMAGE {
            return Err(QuantField::Image);
        }
        self.add2.validate().map_err(QuantField::Add2)?;
        self.add1.validate().map_err(QuantField::Add1)?;
        let g = &self.gdp;
        if u32::from(g.lut_shift) != crate::gdp::LUT_SHIFT {
            return Err(QuantField::Gdp("lut_shift"));
        }
        if g.no_prior_q15 > crate::gdp::Q15_ONE {
            return Err(QuantField::Gdp("no_prior_q15"));
        }
        if !mult_ok(g.mult) {
            return Err(QuantField::Gdp("mult"));
        }
        if !shift_ok(g.shift) {
            return Err(QuantField::Gdp("shift"));
        }
        Ok(())
    }

    /// Neutral parameters (every scale 1/128, zero point 0, unit multipliers `2^30` with shift
    /// -1): a valid placeholder for tests and for files whose weights are not yet calibrated.
    pub const fn neutral() -> QuantParams {
        let a = ActQuant::IMAGE;
        let add = AddParams {
            left_shift: 0,
            a_mult: 1 << 30,
            a_shift: -1,
            b_mult: 1 << 30,
            b_shift: -1,
            out_mult: 1 << 30,
            out_shift: -1,
        };
        QuantParams {
            act: [a; NUM_ACTS],
            add2: add,
            add1: add,
            gdp: GdpParams {
                lut_shift: crate::gdp::LUT_SHIFT as u8,
                no_prior_q15: crate::gdp::Q15_ONE,
                mult: 1 << 30,
                shift: 14,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn act_indices_are_dense() {
        for (i, a) in ACTS.iter().enumerate() {
            assert_eq!(a.index(), i);
        }
    }

    #[test]
    fn validation_catches_each_field() {
        let ok = QuantParams::neutral();
        assert_eq!(ok.validate(), Ok(()));
        let mut q = ok;
        q.act[ActId::E1.index()].scale = f32::NAN;
        assert_eq!(q.validate(), Err(QuantField::Scale(ActId::E1)));
        let mut q = ok;
        q.act[ActId::Hd.index()].zero_point = 128;
        assert_eq!(q.validate(), Err(QuantField::ZeroPoint(ActId::Hd)));
        let mut q = ok;
        q.act[ActId::Img.index()].zero_point = 3;
        assert_eq!(q.validate(), Err(QuantField::Image));
        let mut q = ok;
        q.add2.b_shift = 40;
        assert_eq!(q.validate(), Err(QuantField::Add2("b_shift")));
        let mut q = ok;
        q.add1.out_mult = -1;
        assert_eq!(q.validate(), Err(QuantField::Add1("out_mult")));
        let mut q = ok;
        q.gdp.lut_shift = 16;
        assert_eq!(q.validate(), Err(QuantField::Gdp("lut_shift")));
        // The kernels index the table with LUT_SHIFT: any other value is rejected.
        let mut q = ok;
        q.gdp.lut_shift = crate::gdp::LUT_SHIFT as u8 + 1;
        assert_eq!(q.validate(), Err(QuantField::Gdp("lut_shift")));
        let mut q = ok;
        q.gdp.no_prior_q15 = crate::gdp::Q15_ONE + 1;
        assert_eq!(q.validate(), Err(QuantField::Gdp("no_prior_q15")));
    }
}
