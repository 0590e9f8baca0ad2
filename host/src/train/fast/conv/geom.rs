//! The geometry of one convolution ([`ConvGeom`]) and of the network's layers
//! ([`layer_geom`]).

/// Shape and geometry of one convolution, per axis `[x, y, z]` (a 2D conv: `z` size 1, kernel
/// 1, stride 1, padding 0, dilation 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Input extent per axis (voxels / pixels).
    pub inp: [usize; 3],
    /// Output extent per axis.
    pub out: [usize; 3],
    /// Kernel extent per axis.
    pub k: [usize; 3],
    /// Stride per axis.
    pub stride: [usize; 3],
    /// Zero padding per axis (both sides).
    pub pad: [usize; 3],
    /// Dilation per axis.
    pub dil: [usize; 3],
}

/// Why a [`ConvGeom`] cannot be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GeomError {
    /// A size, kernel extent, stride or dilation is 0.
    Zero,
    /// The dilated kernel is larger than the padded input along this axis.
    KernelTooLarge(usize),
}

impl ConvGeom {
    /// The geometry of a conv with these input extents, kernel, stride, padding and dilation;
    /// the output extents follow (`(in + 2 pad - dil (k - 1) - 1) / stride + 1`, as burn).
    pub fn new(
        cin: usize,
        cout: usize,
        inp: [usize; 3],
        k: [usize; 3],
        stride: [usize; 3],
        pad: [usize; 3],
        dil: [usize; 3],
    ) -> Result<Self, GeomError> {
        if cin == 0 || cout == 0 {
            return Err(GeomError::Zero);
        }
        let mut out = [0; 3];
        for a in 0..3 {
            if inp[a] == 0 || k[a] == 0 || stride[a] == 0 || dil[a] == 0 {
                return Err(GeomError::Zero);
            }
            let span = dil[a] * (k[a] - 1) + 1;
            let padded = inp[a] + 2 * pad[a];
            if span > padded {
                return Err(GeomError::KernelTooLarge(a));
            }
            out[a] = (padded - span) / stride[a] + 1;
        }
        Ok(ConvGeom {
            cin,
            cout,
            inp,
            out,
            k,
            stride,
            pad,
            dil,
        })
    }

    /// Kernel taps (`kx * ky * kz`).
    pub fn taps(&self) -> usize {
        self.k.iter().product()
    }

    /// Input positions (`x * y * z`).
    pub fn in_len(&self) -> usize {
        self.inp.iter().product()
    }

    /// Output positions.
    pub fn out_len(&self) -> usize {
        self.out.iter().product()
    }

    /// Weights (`cout * cin * taps`).
    pub fn weight_len(&self) -> usize {
        self.cout * self.cin * self.taps()
    }

    /// Multiply-accumulates of one forward pass.
    pub fn macs(&self) -> u64 {
        (self.out_len() * self.weight_len()) as u64
    }

    /// 1x1x1, stride 1, no padding: the columns are the input itself.
    pub fn is_pointwise(&self) -> bool {
        self.k == [1; 3] && self.stride == [1; 3] && self.pad == [0; 3]
    }
}

/// The geometry of layer `id` of `cfg` as the fast ops run it (a 2D layer as `[1, h, w]`).
pub fn layer_geom(
    cfg: &slcf_core::config::Config,
    id: slcf_core::config::LayerId,
) -> Result<ConvGeom, GeomError> {
    use slcf_core::config::LayerId as L;
    let spec = cfg.conv(id);
    let g3 = |level: usize| {
        let d = cfg.grid(level);
        [d.x, d.y, d.z]
    };
    let two = |d: slcf_core::config::Dims2| [1, d.h, d.w];
    let inp = match id {
        L::C0 => two(cfg.image()),
        L::C1 => two(cfg.enc_dims(0)),
        L::C2 => two(cfg.enc_dims(1)),
        L::C3 => two(cfg.enc_dims(2)),
        L::Lat1 => two(cfg.lateral_dims(0)),
        L::Lat2 => two(cfg.lateral_dims(1)),
        L::Lat3 => two(cfg.lateral_dims(2)),
        L::E1 | L::D1 | L::F1 | L::Hd | L::Cls => g3(0),
        L::E2 | L::D2 | L::F2 | L::U2 => g3(1),
        L::E3 | L::U3 => g3(2),
    };
    let (k, s, p, d) = (spec.k, spec.stride, spec.pad, spec.dil);
    if spec.dims == 2 {
        ConvGeom::new(
            spec.cin,
            spec.cout,
            inp,
            [1, k, k],
            [1, s, s],
            [0, p, p],
            [1, d, d],
        )
    } else {
        ConvGeom::new(spec.cin, spec.cout, inp, [k; 3], [s; 3], [p; 3], [d; 3])
    }
}
