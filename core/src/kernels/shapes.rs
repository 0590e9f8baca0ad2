//! Checked kernel shapes: validated once, after which the kernels' index arithmetic cannot
//! overflow.
//!
//! A shape is built by a checked constructor (from raw values or from a
//! [`crate::config::ConvSpec`] and the input size); its fields are private so that every shape
//! in existence satisfies the invariants the kernels rely on: all sizes non-zero, output
//! non-empty, every length (`cin * voxels`, `cout * voxels`, weights) and every padded
//! coordinate fits in `usize`.

use super::{KernelError, MAX_K};
use crate::config::{conv_out, ConvSpec, Dims2, Dims3};

/// Geometry of one spatial axis of a conv.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Axis {
    /// Input size.
    pub n_in: usize,
    /// Output size (`conv_out`).
    pub n_out: usize,
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on both sides.
    pub pad: usize,
    /// Dilation.
    pub dil: usize,
}

impl Axis {
    fn new(
        n_in: usize,
        k: usize,
        stride: usize,
        pad: usize,
        dil: usize,
    ) -> Result<Self, KernelError> {
        if k > MAX_K {
            return Err(KernelError::KernelTooLarge);
        }
        if n_in == 0 || k == 0 || stride == 0 || dil == 0 {
            return Err(KernelError::BadShape);
        }
        // The kernels compute `o * stride + kt * dil` (at most `n_in + 2 pad + span`) and
        // `n_in + pad`; conv_out computes `n_in + 2 pad` and `dil (k - 1) + 1`.
        let span = dil
            .checked_mul(k - 1)
            .and_then(|s| s.checked_add(1))
            .ok_or(KernelError::BadShape)?;
        pad.checked_mul(2)
            .and_then(|p| p.checked_add(n_in))
            .and_then(|p| p.checked_add(span))
            .and_then(|p| p.checked_add(stride))
            .ok_or(KernelError::BadShape)?;
        let n_out = conv_out(n_in, k, stride, pad, dil);
        if n_out == 0 {
            return Err(KernelError::BadShape);
        }
        Ok(Axis {
            n_in,
            n_out,
            k,
            stride,
            pad,
            dil,
        })
    }

    /// An axis of size 1 with a 1-tap kernel (the leading axis of a 2D conv).
    const fn trivial() -> Self {
        Axis {
            n_in: 1,
            n_out: 1,
            k: 1,
            stride: 1,
            pad: 0,
            dil: 1,
        }
    }
}

/// One accelerated int8 conv call over a checked geometry: what the SIMD row loops take
/// besides their output.
#[cfg(any(
    target_arch = "x86_64",
    target_arch = "aarch64",
    target_arch = "arm",
    test
))]
#[derive(Clone, Copy)]
pub(crate) struct ConvCall<'a> {
    /// The checked geometry.
    pub g: &'a Geom,
    /// The input, `[cin][...]`.
    pub input: &'a [i8],
    /// The weights and requantization.
    pub p: &'a super::ConvI8<'a>,
    /// The output rows to compute (the others are left as they are).
    pub rows: &'a super::RowWindow,
}

/// A conv as the generic 3-axis loop nest sees it (a 2D conv has a trivial axis 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Geom {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Axes, slowest first (x, y, z for volumes; -, row, col for images).
    pub ax: [Axis; 3],
}

impl Geom {
    fn new(cin: usize, cout: usize, ax: [Axis; 3]) -> Result<Self, KernelError> {
        if cin == 0 || cout == 0 {
            return Err(KernelError::BadShape);
        }
        let g = Geom { cin, cout, ax };
        let prod = |f: fn(&Axis) -> usize| -> Option<usize> {
            ax.iter().try_fold(1usize, |acc, a| acc.checked_mul(f(a)))
        };
        let in_vox = prod(|a| a.n_in).ok_or(KernelError::BadShape)?;
        let out_vox = prod(|a| a.n_out).ok_or(KernelError::BadShape)?;
        let kk = prod(|a| a.k).ok_or(KernelError::BadShape)?;
        in_vox.checked_mul(cin).ok_or(KernelError::BadShape)?;
        out_vox.checked_mul(cout).ok_or(KernelError::BadShape)?;
        kk.checked_mul(cin)
            .and_then(|w| w.checked_mul(cout))
            .ok_or(KernelError::BadShape)?;
        Ok(g)
    }

    /// Voxels (pixels) of one input channel.
    pub fn in_vox(&self) -> usize {
        self.ax[0].n_in * self.ax[1].n_in * self.ax[2].n_in
    }

    /// Voxels (pixels) of one output channel.
    pub fn out_vox(&self) -> usize {
        self.ax[0].n_out * self.ax[1].n_out * self.ax[2].n_out
    }

    /// Kernel taps per (output, input) channel pair.
    pub fn kk(&self) -> usize {
        self.ax[0].k * self.ax[1].k * self.ax[2].k
    }

    /// True for a 1x1(x1) conv with stride 1 and no padding: a per-voxel matrix product.
    pub fn is_pointwise(&self) -> bool {
        self.ax
            .iter()
            .all(|a| a.k == 1 && a.stride == 1 && a.pad == 0)
    }
}

/// For one kernel tap along one axis: the outputs `lo..hi` read valid (non-padding) inputs,
/// and output `lo` reads input `start`; output `o` in range reads `start + (o - lo) * stride`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct TapRange {
    /// First output whose input is inside the volume.
    pub lo: usize,
    /// One past the last such output (`lo >= hi`: the tap only ever sees padding).
    pub hi: usize,
    /// Input index read by output `lo`.
    pub start: usize,
}

/// The [`TapRange`] of every tap of one axis, computed once per kernel call.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TapTable {
    taps: [TapRange; MAX_K],
    k: usize,
    stride: usize,
}

impl TapTable {
    /// Tap ranges of a validated axis (no overflow: see [`Axis::new`]).
    pub fn new(a: &Axis) -> Self {
        let mut taps = [TapRange::default(); MAX_K];
        for (kt, t) in taps.iter_mut().enumerate().take(a.k) {
            let off = kt * a.dil; // input index = o * stride + off - pad
            let lo = if off >= a.pad {
                0
            } else {
                (a.pad - off).div_ceil(a.stride.max(1))
            };
            let end = a.n_in + a.pad; // need o * stride + off < end
            let hi = if end <= off {
                0
            } else {
                (end - off).div_ceil(a.stride.max(1)).min(a.n_out)
            };
            let lo = lo.min(hi);
            let start = if lo < hi {
                lo * a.stride + off - a.pad
            } else {
                0
            };
            *t = TapRange { lo, hi, start };
        }
        TapTable {
            taps,
            k: a.k.min(MAX_K),
            stride: a.stride,
        }
    }

    /// The stride of the axis.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// The tap ranges, one per kernel tap.
    pub fn taps(&self) -> &[TapRange] {
        self.taps.get(..self.k).unwrap_or(&[])
    }

    /// The taps valid at output `o`, as `(tap, input index)` pairs written to `list`; returns
    /// how many.
    pub fn valid_at(&self, o: usize, list: &mut [(usize, usize); MAX_K]) -> usize {
        let mut n = 0;
        for (kt, t) in self.taps().iter().enumerate() {
            if t.lo <= o && o < t.hi {
                if let Some(slot) = list.get_mut(n) {
                    *slot = (kt, t.start + (o - t.lo) * self.stride);
                    n += 1;
                }
            }
        }
        n
    }
}

/// The methods the 2D and 3D conv shapes share: `from_spec`, the channel counts, the kernel
/// size, stride, padding and dilation (the same along every axis: read from axis `$axis` of
/// the geometry, the first real one) and the buffer lengths; `$vox` and `$taps` name the
/// input voxels and the kernel taps in the docs.
macro_rules! conv_shape_common {
    ($shape:ident, $dims:ty, dims $n:literal, axis $axis:literal, $vox:literal, $taps:literal) => {
        impl $shape {
            /// The shape of a layer of the configuration applied to an input of size `input`.
            pub fn from_spec(spec: &ConvSpec, input: $dims) -> Result<Self, KernelError> {
                if spec.dims != $n {
                    return Err(KernelError::WrongDims {
                        expected: $n,
                        got: spec.dims,
                    });
                }
                let (k, s, p, d) = (spec.k, spec.stride, spec.pad, spec.dil);
                Self::new(spec.cin, spec.cout, input, k, s, p, d)
            }

            pub(crate) fn geom(&self) -> &Geom {
                &self.g
            }
            /// Input channels.
            pub fn cin(&self) -> usize {
                self.g.cin
            }
            /// Output channels.
            pub fn cout(&self) -> usize {
                self.g.cout
            }
            /// Kernel size along each axis.
            pub fn k(&self) -> usize {
                self.g.ax[$axis].k
            }
            /// Stride along each axis.
            pub fn stride(&self) -> usize {
                self.g.ax[$axis].stride
            }
            /// Zero padding on each side of each axis.
            pub fn pad(&self) -> usize {
                self.g.ax[$axis].pad
            }
            /// Dilation along each axis.
            pub fn dil(&self) -> usize {
                self.g.ax[$axis].dil
            }
            #[doc = concat!("Input length in elements (`cin * ", $vox, "`).")]
            pub fn input_len(&self) -> usize {
                self.g.cin * self.g.in_vox()
            }
            /// Output length in elements.
            pub fn output_len(&self) -> usize {
                self.g.cout * self.g.out_vox()
            }
            #[doc = concat!("Weights per output channel (`cin * ", $taps, "`).")]
            pub fn weights_per_out(&self) -> usize {
                self.g.cin * self.g.kk()
            }
            #[doc = concat!("Weight length (`cout * cin * ", $taps, "`).")]
            pub fn weight_len(&self) -> usize {
                self.g.cout * self.weights_per_out()
            }
        }
    };
}

/// A checked 3D conv shape over `[c][x][y][z]` volumes with the same kernel size, stride,
/// padding and dilation along x, y and z.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv3dShape {
    g: Geom,
}

impl Conv3dShape {
    /// Checks the parameters and computes the output size with [`conv_out`].
    ///
    /// Errors: [`KernelError::BadShape`] for zero sizes, an empty output or overflow;
    /// [`KernelError::KernelTooLarge`] for `k > MAX_K`.
    pub fn new(
        cin: usize,
        cout: usize,
        input: Dims3,
        k: usize,
        stride: usize,
        pad: usize,
        dil: usize,
    ) -> Result<Self, KernelError> {
        let ax = [
            Axis::new(input.x, k, stride, pad, dil)?,
            Axis::new(input.y, k, stride, pad, dil)?,
            Axis::new(input.z, k, stride, pad, dil)?,
        ];
        Ok(Conv3dShape {
            g: Geom::new(cin, cout, ax)?,
        })
    }

    /// Input grid size.
    pub fn input(&self) -> Dims3 {
        let [x, y, z] = self.g.ax;
        Dims3 {
            x: x.n_in,
            y: y.n_in,
            z: z.n_in,
        }
    }
    /// Output grid size.
    pub fn output(&self) -> Dims3 {
        let [x, y, z] = self.g.ax;
        Dims3 {
            x: x.n_out,
            y: y.n_out,
            z: z.n_out,
        }
    }
}

conv_shape_common!(Conv3dShape, Dims3, dims 3, axis 0, "x * y * z", "k^3");

/// A checked 2D conv shape over `[c][row][col]` images with the same kernel size, stride,
/// padding and dilation along rows and columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    g: Geom,
}

impl Conv2dShape {
    /// Checks the parameters and computes the output size with [`conv_out`].
    ///
    /// Errors as [`Conv3dShape::new`].
    pub fn new(
        cin: usize,
        cout: usize,
        input: Dims2,
        k: usize,
        stride: usize,
        pad: usize,
        dil: usize,
    ) -> Result<Self, KernelError> {
        let ax = [
            Axis::trivial(),
            Axis::new(input.h, k, stride, pad, dil)?,
            Axis::new(input.w, k, stride, pad, dil)?,
        ];
        Ok(Conv2dShape {
            g: Geom::new(cin, cout, ax)?,
        })
    }

    /// Input image size.
    pub fn input(&self) -> Dims2 {
        Dims2 {
            h: self.g.ax[1].n_in,
            w: self.g.ax[2].n_in,
        }
    }
    /// Output image size.
    pub fn output(&self) -> Dims2 {
        Dims2 {
            h: self.g.ax[1].n_out,
            w: self.g.ax[2].n_out,
        }
    }
}

conv_shape_common!(Conv2dShape, Dims2, dims 2, axis 1, "h * w", "k^2");

/// A checked per-voxel (1x1x1) conv shape: `cin -> cout` over `voxels` voxels (the class conv).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PointwiseShape {
    cin: usize,
    cout: usize,
    voxels: usize,
}

impl PointwiseShape {
    /// Errors: [`KernelError::BadShape`] for a zero size or a length overflowing `usize`.
    pub fn new(cin: usize, cout: usize, voxels: usize) -> Result<Self, KernelError> {
        if cin == 0 || cout == 0 || voxels == 0 {
            return Err(KernelError::BadShape);
        }
        cin.checked_mul(voxels).ok_or(KernelError::BadShape)?;
        cout.checked_mul(voxels).ok_or(KernelError::BadShape)?;
        cout.checked_mul(cin).ok_or(KernelError::BadShape)?;
        Ok(PointwiseShape { cin, cout, voxels })
    }
    /// Input channels.
    pub fn cin(&self) -> usize {
        self.cin
    }
    /// Output channels (classes for the class conv).
    pub fn cout(&self) -> usize {
        self.cout
    }
    /// Voxels per channel.
    pub fn voxels(&self) -> usize {
        self.voxels
    }
}

/// A checked concat-by-fusion 1x1x1 conv shape: `concat(a, b) -> cout` over `voxels` voxels,
/// `a` with `ca` channels (weight columns `0..ca`), `b` with `cb` (columns `ca..ca + cb`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FusionShape {
    ca: usize,
    cb: usize,
    cout: usize,
    voxels: usize,
}

impl FusionShape {
    /// Errors: [`KernelError::BadShape`] for a zero size or a length overflowing `usize`.
    pub fn new(ca: usize, cb: usize, cout: usize, voxels: usize) -> Result<Self, KernelError> {
        if ca == 0 || cb == 0 {
            return Err(KernelError::BadShape);
        }
        let cin = ca.checked_add(cb).ok_or(KernelError::BadShape)?;
        PointwiseShape::new(cin, cout, voxels)?;
        Ok(FusionShape {
            ca,
            cb,
            cout,
            voxels,
        })
    }
    /// Channels of the first input.
    pub fn ca(&self) -> usize {
        self.ca
    }
    /// Channels of the second input.
    pub fn cb(&self) -> usize {
        self.cb
    }
    /// Output channels.
    pub fn cout(&self) -> usize {
        self.cout
    }
    /// Voxels per channel.
    pub fn voxels(&self) -> usize {
        self.voxels
    }
    /// Weight length `cout * (ca + cb)`.
    pub fn weight_len(&self) -> usize {
        self.cout * (self.ca + self.cb)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::config::{LayerId, LAYERS, SLCF_S, SLCF_T};

    #[test]
    fn output_dims_follow_conv_out() {
        let s = Conv3dShape::new(
            8,
            16,
            Dims3 {
                x: 128,
                y: 128,
                z: 16,
            },
            3,
            2,
            1,
            1,
        )
        .unwrap();
        assert_eq!(s.output(), Dims3 { x: 64, y: 64, z: 8 });
        assert_eq!(s.weight_len(), 16 * 8 * 27);
        assert_eq!(s.input_len(), 8 * 128 * 128 * 16);
        let s = Conv3dShape::new(4, 4, Dims3 { x: 7, y: 5, z: 3 }, 3, 1, 2, 2).unwrap();
        assert_eq!(s.output(), Dims3 { x: 7, y: 5, z: 3 });
        let s = Conv2dShape::new(3, 16, Dims2 { h: 370, w: 1220 }, 3, 2, 1, 1).unwrap();
        assert_eq!(s.output(), Dims2 { h: 185, w: 610 });
        assert_eq!(s.weights_per_out(), 27);
    }

    #[test]
    fn bad_shapes_are_rejected() {
        let d = Dims3 { x: 4, y: 4, z: 4 };
        let z = Dims3 { x: 4, y: 0, z: 4 };
        let huge = Dims3 {
            x: usize::MAX / 4,
            y: 8,
            z: 1,
        };
        // (cin, cout, input, k, stride, pad, dil) and the error.
        let bad = [
            ((0, 1, d, 3, 1, 1, 1), KernelError::BadShape),
            ((1, 0, d, 3, 1, 1, 1), KernelError::BadShape),
            ((1, 1, d, 0, 1, 1, 1), KernelError::BadShape),
            ((1, 1, d, 3, 0, 1, 1), KernelError::BadShape),
            ((1, 1, d, 3, 1, 1, 0), KernelError::BadShape),
            ((1, 1, d, 8, 1, 1, 1), KernelError::KernelTooLarge),
            // Kernel span 5 > 4: empty output.
            ((1, 1, d, 3, 1, 0, 2), KernelError::BadShape),
            ((1, 1, z, 1, 1, 0, 1), KernelError::BadShape),
            ((1, 1, d, 3, 1, usize::MAX / 2, 1), KernelError::BadShape),
            ((1, 1, huge, 1, 1, 0, 1), KernelError::BadShape),
        ];
        for ((cin, cout, input, k, st, pad, dil), e) in bad {
            assert_eq!(
                Conv3dShape::new(cin, cout, input, k, st, pad, dil),
                Err(e),
                "{cin} {cout} {input:?} k {k} s {st} p {pad} d {dil}"
            );
        }
        assert_eq!(PointwiseShape::new(2, 3, 0), Err(KernelError::BadShape));
        assert_eq!(
            PointwiseShape::new(2, usize::MAX, 3),
            Err(KernelError::BadShape)
        );
        assert_eq!(FusionShape::new(0, 3, 3, 3), Err(KernelError::BadShape));
        assert_eq!(
            FusionShape::new(usize::MAX, 3, 3, 3),
            Err(KernelError::BadShape)
        );
    }

    #[test]
    fn every_layer_of_both_configs_has_a_shape() {
        for cfg in [SLCF_S, SLCF_T] {
            for id in LAYERS {
                let spec = cfg.conv(id);
                if spec.dims == 2 {
                    let input = match id {
                        LayerId::C0 => cfg.image(),
                        LayerId::C1 => cfg.enc_dims(0),
                        LayerId::C2 | LayerId::Lat1 => cfg.enc_dims(1),
                        LayerId::C3 | LayerId::Lat2 => cfg.enc_dims(2),
                        _ => cfg.enc_dims(3),
                    };
                    let s = Conv2dShape::from_spec(&spec, input).unwrap();
                    assert_eq!(s.weight_len(), spec.weight_len());
                    assert_eq!(
                        Conv3dShape::from_spec(&spec, Dims3 { x: 4, y: 4, z: 4 }),
                        Err(KernelError::WrongDims {
                            expected: 3,
                            got: 2
                        })
                    );
                } else {
                    let input = match id {
                        LayerId::E1 | LayerId::D1 | LayerId::F1 | LayerId::Hd | LayerId::Cls => {
                            cfg.grid(0)
                        }
                        LayerId::E2 | LayerId::D2 | LayerId::F2 | LayerId::U2 => cfg.grid(1),
                        _ => cfg.grid(2),
                    };
                    let s = Conv3dShape::from_spec(&spec, input).unwrap();
                    assert_eq!(s.weight_len(), spec.weight_len());
                    let expect = match id {
                        LayerId::D1 => cfg.grid(1),
                        LayerId::D2 => cfg.grid(2),
                        _ => input,
                    };
                    assert_eq!(s.output(), expect, "{}", id.name());
                    assert_eq!(
                        Conv2dShape::from_spec(&spec, Dims2 { h: 4, w: 4 }),
                        Err(KernelError::WrongDims {
                            expected: 2,
                            got: 3
                        })
                    );
                }
            }
        }
    }

    #[test]
    fn tap_table_matches_brute_force() {
        for n in 1..12 {
            for k in 1..=4 {
                for s in 1..=3 {
                    for p in 0..=3 {
                        for d in 1..=3 {
                            let Ok(a) = Axis::new(n, k, s, p, d) else {
                                continue;
                            };
                            let t = TapTable::new(&a);
                            let mut list = [(0, 0); MAX_K];
                            for o in 0..a.n_out {
                                let cnt = t.valid_at(o, &mut list);
                                let mut expect = [(0, 0); MAX_K];
                                let mut e = 0;
                                for kt in 0..k {
                                    let i = (o * s + kt * d) as isize - p as isize;
                                    if i >= 0 && (i as usize) < n {
                                        expect[e] = (kt, i as usize);
                                        e += 1;
                                    }
                                }
                                assert_eq!(
                                    &list[..cnt],
                                    &expect[..e],
                                    "n{n} k{k} s{s} p{p} d{d} o{o}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}
