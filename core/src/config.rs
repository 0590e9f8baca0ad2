//! The network configuration (SLCF-S, SLCF-T) and the layer list derived from it.
//!
//! This module is the contract between the engine (`graph`), the model file (`model`), the
//! memory plan (`plan`), the trainer and the quantizer on the host: one configuration, one layer
//! list, every implementation reads shapes from here. The configuration is data: it travels
//! inside the model file (see `model`).
//!
//! The graph (docs/conventions.md "Network"), with `L1 = 1:l1_scale`, `L2 = 1:(2*l1_scale)`,
//! `L3 = 1:(4*l1_scale)`:
//!
//! ```text
//! image (3 x img_h x img_w, the 1220x370 crop, optionally downsampled by img_div)
//!  c0..c3  conv3x3 s2 p1 + ReLU           3 -> enc[0] -> enc[1] -> enc[2] -> enc[3]
//!  lat1    conv1x1 on c1 (stride 4)        enc[1] -> lat          (no ReLU)
//!  lat2    conv1x1 on c2 (stride 8)        enc[2] -> lat          (no ReLU)
//!  lat3    conv1x1 on c3 (stride 16)       enc[3] -> lat          (no ReLU)
//!  GDP     sum_s lat_s[pixel(v)/s] * w(v)   -> ch[0] = lat at L1
//!  e1      conv3^3 p1 + ReLU               ch0 -> ch0   L1
//!  d1      conv3^3 s2 p1 + ReLU            ch0 -> ch1   L1 -> L2
//!  e2      conv3^3 p1 + ReLU               ch1 -> ch1   L2
//!  d2      conv3^3 s2 p1 + ReLU            ch1 -> ch2   L2 -> L3
//!  e3      conv3^3 dil2 p2 + ReLU          ch2 -> ch2   L3
//!  u3      conv3^3 p1 + ReLU, nearest x2   ch2 -> ch1   L3 -> L2
//!  f2      conv1^3 + ReLU on concat(up(u3) + e2, warp(h2))   2*ch1 -> ch1 = new h2
//!  u2      conv3^3 p1 + ReLU, nearest x2   ch1 -> ch0   L2 -> L1   (input: new h2)
//!  f1      conv1^3 + ReLU on concat(up(u2) + e1, warp(h1))   2*ch0 -> ch0 = new h1
//!  hd      conv3^3 p1 + ReLU               ch0 -> ch0   L1
//!  cls     conv1^3 + argmax                ch0 -> classes L1 (logits never stored)
//! ```
//!
//! In the concatenations the fused (added) tensor comes first, the warped hidden state second:
//! input channels `0..c` of `f2`/`f1` weights see `up + e`, channels `c..2c` see `warp(h)`.
//!
//! Weight layout of every conv (f32 reference, and the int8 file): `[cout][cin][k...]`, i.e.
//! `[cout][cin][kh][kw]` for 2D and `[cout][cin][kx][ky][kz]` for 3D, matching the volume layout
//! (x, y, z with z fastest). Activation layout in the reference kernels: channel-major planes,
//! `[c][x][y][z]` for volumes and `[c][row][col]` for images.

use serde::{Deserialize, Serialize};

/// Number of SemanticKITTI classes predicted (0 = empty, 1..=19 semantic).
pub const NUM_CLASSES: usize = 20;

/// Width of the camera crop the network sees, in pixels (top-left crop of `image_2`).
pub const CROP_W: usize = 1220;
/// Height of the camera crop the network sees, in pixels.
pub const CROP_H: usize = 370;

/// Numeric precision of a model file and of the engine that runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Precision {
    /// f32 weights and activations: the core's float reference path.
    F32,
    /// f16 storage of weights and activations, f32 arithmetic.
    F16,
    /// int8 weights (per-channel symmetric) and activations (per-tensor, zero point), i32 accumulate.
    Int8,
}

/// How the first frame of a sequence initializes the recurrent hidden states.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum InitState {
    /// A learned value per channel and voxel (h1: ch0 x L1, h2: ch1 x L2).
    Full,
    /// A learned value per channel, broadcast over the grid.
    PerChannel,
}

/// The full network configuration; everything a shape depends on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Downsampling of the 1220x370 crop before the network (1 = full crop, 2 = half).
    pub img_div: u8,
    /// Scale of the finest 3D grid L1 relative to the 256x256x32 SemanticKITTI grid (2 or 4).
    pub l1_scale: u8,
    /// Output channels of the four 2D encoder convs c0..c3.
    pub enc: [u16; 4],
    /// Channels of the three lateral 1x1 convs (= GDP output channels = `ch[0]`).
    pub lat: u16,
    /// Channels at L1, L2, L3.
    pub ch: [u16; 3],
    /// Number of predicted classes (20 for SemanticKITTI).
    pub classes: u16,
    /// GDP Gaussian width in metres.
    pub sigma_m: f32,
    /// GDP weight for pixels without a depth prior (the reference code uses 1.0).
    pub no_prior_weight: f32,
    /// Learned initial hidden state variant.
    pub init: InitState,
    /// Numeric precision of the weights and the engine.
    pub precision: Precision,
}

/// SLCF-S, the default configuration (docs/conventions.md "Network"), int8.
pub const SLCF_S: Config = Config {
    img_div: 1,
    l1_scale: 2,
    enc: [16, 24, 32, 32],
    lat: 8,
    ch: [8, 16, 32],
    classes: NUM_CLASSES as u16,
    sigma_m: 3.2,
    no_prior_weight: 1.0,
    init: InitState::Full,
    precision: Precision::Int8,
};

/// SLCF-T, the Cortex-M7 configuration: L1 = 1:4, channels halved, half-resolution image.
pub const SLCF_T: Config = Config {
    img_div: 2,
    l1_scale: 4,
    enc: [8, 12, 16, 16],
    lat: 4,
    ch: [4, 8, 16],
    classes: NUM_CLASSES as u16,
    sigma_m: 3.2,
    no_prior_weight: 1.0,
    init: InitState::PerChannel,
    precision: Precision::Int8,
};

/// The smallest valid configuration (1:8 grid, quarter-size image, 2 channels, 3 classes,
/// per-channel initial states, int8): every stage of the network at the least cost, for tests
/// and fuzzing (variants change a field or two by struct update).
pub const TINY: Config = Config {
    img_div: 4,
    l1_scale: 8,
    enc: [2, 2, 2, 2],
    lat: 2,
    ch: [2, 2, 2],
    classes: 3,
    sigma_m: 3.2,
    no_prior_weight: 1.0,
    init: InitState::PerChannel,
    precision: Precision::Int8,
};

/// [`TINY`], for the tests that Miri interprets (`cfg!(miri)`): SLCF-T's tensors and grids take
/// minutes there.
#[cfg(test)]
pub(crate) const MIRI_TINY: Config = TINY;

/// Errors of a configuration that cannot describe a valid network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigError {
    /// `l1_scale` must be 1, 2, 4 or 8 so that L3 still divides the grid.
    BadScale,
    /// `img_div` must be 1, 2 or 4.
    BadImageDiv,
    /// A channel count is 0 or above 256, or `lat != ch[0]`.
    BadChannels,
    /// `classes` must be 2..=255 (labels are u8, 255 is "ignore").
    BadClasses,
    /// `sigma_m` must be finite and positive, `no_prior_weight` finite in 0..=1.
    BadGdp,
}

/// Spatial dimensions of a 3D grid level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims3 {
    /// Voxels along x (forward).
    pub x: usize,
    /// Voxels along y (left).
    pub y: usize,
    /// Voxels along z (up).
    pub z: usize,
}

impl Dims3 {
    /// Number of voxels.
    pub const fn len(&self) -> usize {
        self.x * self.y * self.z
    }
    /// True when the grid has no voxel.
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Spatial dimensions of a 2D feature map (rows, columns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims2 {
    /// Rows (image height).
    pub h: usize,
    /// Columns (image width).
    pub w: usize,
}

impl Dims2 {
    /// Number of pixels.
    pub const fn len(&self) -> usize {
        self.h * self.w
    }
    /// True when the map has no pixel.
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Output size of a conv along one axis: `(n + 2p - d(k-1) - 1) / s + 1`.
pub const fn conv_out(n: usize, k: usize, stride: usize, pad: usize, dil: usize) -> usize {
    let span = dil * (k - 1) + 1;
    if n + 2 * pad < span {
        0
    } else {
        (n + 2 * pad - span) / stride + 1
    }
}

/// Every weight-bearing layer of the graph, in execution order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum LayerId {
    /// 2D conv 3x3 s2, image -> `enc[0]`.
    C0 = 0,
    /// 2D conv 3x3 s2, `enc[0]` -> `enc[1]` (stride 4 features).
    C1,
    /// 2D conv 3x3 s2, `enc[1]` -> `enc[2]` (stride 8).
    C2,
    /// 2D conv 3x3 s2, `enc[2]` -> `enc[3]` (stride 16).
    C3,
    /// Lateral 1x1 on C1's output.
    Lat1,
    /// Lateral 1x1 on C2's output.
    Lat2,
    /// Lateral 1x1 on C3's output.
    Lat3,
    /// 3D encoder at L1.
    E1,
    /// Strided 3D conv L1 -> L2.
    D1,
    /// 3D encoder at L2.
    E2,
    /// Strided 3D conv L2 -> L3.
    D2,
    /// Dilated 3D conv at L3.
    E3,
    /// 3D conv at L3 before the x2 upsample to L2.
    U3,
    /// Fusion 1x1 at L2 producing the new h2.
    F2,
    /// 3D conv at L2 before the x2 upsample to L1.
    U2,
    /// Fusion 1x1 at L1 producing the new h1.
    F1,
    /// 3D head conv at L1.
    Hd,
    /// Class 1x1 conv (argmax fused).
    Cls,
}

/// All layers in execution order.
pub const LAYERS: [LayerId; 18] = [
    LayerId::C0,
    LayerId::C1,
    LayerId::C2,
    LayerId::C3,
    LayerId::Lat1,
    LayerId::Lat2,
    LayerId::Lat3,
    LayerId::E1,
    LayerId::D1,
    LayerId::E2,
    LayerId::D2,
    LayerId::E3,
    LayerId::U3,
    LayerId::F2,
    LayerId::U2,
    LayerId::F1,
    LayerId::Hd,
    LayerId::Cls,
];

impl LayerId {
    /// Short lowercase name used in reports, tensor tables and the trainer ("c0", "e1", ...).
    pub const fn name(self) -> &'static str {
        match self {
            LayerId::C0 => "c0",
            LayerId::C1 => "c1",
            LayerId::C2 => "c2",
            LayerId::C3 => "c3",
            LayerId::Lat1 => "lat1",
            LayerId::Lat2 => "lat2",
            LayerId::Lat3 => "lat3",
            LayerId::E1 => "e1",
            LayerId::D1 => "d1",
            LayerId::E2 => "e2",
            LayerId::D2 => "d2",
            LayerId::E3 => "e3",
            LayerId::U3 => "u3",
            LayerId::F2 => "f2",
            LayerId::U2 => "u2",
            LayerId::F1 => "f1",
            LayerId::Hd => "hd",
            LayerId::Cls => "cls",
        }
    }

    /// Index in [`LAYERS`].
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The `N` layers of [`LAYERS`] from `self` on, in execution order (a named run of the
    /// network, such as the 3D encoder, written once). `N` past the last layer fails to
    /// compile in a `const` and panics elsewhere.
    pub const fn run<const N: usize>(self) -> [LayerId; N] {
        let mut out = [self; N];
        let mut i = 0;
        while i < N {
            out[i] = LAYERS[self.index() + i];
            i += 1;
        }
        out
    }
}

#[allow(clippy::too_many_arguments)]
const fn spec(
    dims: u8,
    cin: u16,
    cout: u16,
    k: usize,
    stride: usize,
    pad: usize,
    dil: usize,
    relu: bool,
) -> ConvSpec {
    ConvSpec {
        dims,
        cin: cin as usize,
        cout: cout as usize,
        k,
        stride,
        pad,
        dil,
        relu,
    }
}

/// Shape and hyper-parameters of one conv layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvSpec {
    /// 2 for image convs, 3 for volume convs.
    pub dims: u8,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size along every axis (1 or 3).
    pub k: usize,
    /// Stride along every axis.
    pub stride: usize,
    /// Zero padding along every axis.
    pub pad: usize,
    /// Dilation along every axis.
    pub dil: usize,
    /// ReLU in the epilogue.
    pub relu: bool,
}

impl ConvSpec {
    /// Number of weights: `cout * cin * k^dims`.
    pub const fn weight_len(&self) -> usize {
        let mut kk = 1;
        let mut i = 0;
        while i < self.dims {
            kk *= self.k;
            i += 1;
        }
        self.cout * self.cin * kk
    }
    /// Weights per output channel: `cin * k^dims`.
    pub const fn weights_per_out(&self) -> usize {
        self.weight_len() / self.cout
    }
}

impl Config {
    /// True when a model of configuration `self` runs on an engine built for `built`: the two
    /// are equal except, possibly, in what the engine reads from the model file at run time
    /// and that changes neither the graph nor the arena plan — the initial-state variant
    /// ([`InitState`]: only the length of the `init` tensors) and the GDP's `sigma_m` and
    /// `no_prior_weight` (the f32 engine computes the GDP weight from the file's own
    /// configuration, the int8 engine reads the file's `gdp.lut` table; docs/contracts.md).
    /// Firmware compiled for one configuration accepts models of any of these variants.
    pub fn runs_on(&self, built: &Config) -> bool {
        let mut c = *self;
        c.init = built.init;
        c.sigma_m = built.sigma_m;
        c.no_prior_weight = built.no_prior_weight;
        c == *built
    }

    /// Checks that the configuration describes a buildable network.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !matches!(self.l1_scale, 1 | 2 | 4 | 8) {
            return Err(ConfigError::BadScale);
        }
        if !matches!(self.img_div, 1 | 2 | 4) {
            return Err(ConfigError::BadImageDiv);
        }
        let ok = |c: u16| (1..=256).contains(&c);
        if !self.enc.iter().all(|&c| ok(c))
            || !self.ch.iter().all(|&c| ok(c))
            || !ok(self.lat)
            || self.lat != self.ch[0]
        {
            return Err(ConfigError::BadChannels);
        }
        if !(2..=255).contains(&self.classes) {
            return Err(ConfigError::BadClasses);
        }
        let sigma_ok = self.sigma_m.is_finite() && self.sigma_m > 0.0;
        let weight_ok =
            self.no_prior_weight.is_finite() && (0.0..=1.0).contains(&self.no_prior_weight);
        if !sigma_ok || !weight_ok {
            return Err(ConfigError::BadGdp);
        }
        Ok(())
    }

    /// Network input image size (the crop divided by `img_div`).
    pub const fn image(&self) -> Dims2 {
        Dims2 {
            h: CROP_H / self.img_div as usize,
            w: CROP_W / self.img_div as usize,
        }
    }

    /// Output size of encoder conv `i` (0..4): four stride-2 3x3 convs with padding 1.
    pub const fn enc_dims(&self, i: usize) -> Dims2 {
        let mut d = self.image();
        let mut j = 0;
        while j <= i {
            d = Dims2 {
                h: conv_out(d.h, 3, 2, 1, 1),
                w: conv_out(d.w, 3, 2, 1, 1),
            };
            j += 1;
        }
        d
    }

    /// Stride (in network-input pixels) of lateral `s` (0..3 for lat1..lat3): 4, 8, 16.
    pub const fn lateral_stride(s: usize) -> usize {
        4 << s
    }

    /// Feature-map size of lateral `s` (0..3), equal to encoder output `s + 1`.
    pub const fn lateral_dims(&self, s: usize) -> Dims2 {
        self.enc_dims(s + 1)
    }

    /// Grid level `level` (0 = L1, 1 = L2, 2 = L3) dimensions.
    pub const fn grid(&self, level: usize) -> Dims3 {
        let k = (self.l1_scale as usize) << level;
        Dims3 {
            x: 256 / k,
            y: 256 / k,
            z: 32 / k,
        }
    }

    /// Scale 1:k of grid level `level` relative to the 256x256x32 grid.
    pub const fn grid_scale(&self, level: usize) -> usize {
        (self.l1_scale as usize) << level
    }

    /// Shape of a layer.
    pub const fn conv(&self, id: LayerId) -> ConvSpec {
        let e = &self.enc;
        let c = &self.ch;
        match id {
            LayerId::C0 => spec(2, 3, e[0], 3, 2, 1, 1, true),
            LayerId::C1 => spec(2, e[0], e[1], 3, 2, 1, 1, true),
            LayerId::C2 => spec(2, e[1], e[2], 3, 2, 1, 1, true),
            LayerId::C3 => spec(2, e[2], e[3], 3, 2, 1, 1, true),
            LayerId::Lat1 => spec(2, e[1], self.lat, 1, 1, 0, 1, false),
            LayerId::Lat2 => spec(2, e[2], self.lat, 1, 1, 0, 1, false),
            LayerId::Lat3 => spec(2, e[3], self.lat, 1, 1, 0, 1, false),
            LayerId::E1 => spec(3, c[0], c[0], 3, 1, 1, 1, true),
            LayerId::D1 => spec(3, c[0], c[1], 3, 2, 1, 1, true),
            LayerId::E2 => spec(3, c[1], c[1], 3, 1, 1, 1, true),
            LayerId::D2 => spec(3, c[1], c[2], 3, 2, 1, 1, true),
            LayerId::E3 => spec(3, c[2], c[2], 3, 1, 2, 2, true),
            LayerId::U3 => spec(3, c[2], c[1], 3, 1, 1, 1, true),
            LayerId::F2 => spec(3, 2 * c[1], c[1], 1, 1, 0, 1, true),
            LayerId::U2 => spec(3, c[1], c[0], 3, 1, 1, 1, true),
            LayerId::F1 => spec(3, 2 * c[0], c[0], 1, 1, 0, 1, true),
            LayerId::Hd => spec(3, c[0], c[0], 3, 1, 1, 1, true),
            LayerId::Cls => spec(3, c[0], self.classes, 1, 1, 0, 1, false),
        }
    }

    /// Multiply-accumulates of one layer for one frame (for GMAC/s reports).
    pub const fn layer_macs(&self, id: LayerId) -> u64 {
        let s = self.conv(id);
        let out_len = match id {
            LayerId::C0 => self.enc_dims(0).len(),
            LayerId::C1 => self.enc_dims(1).len(),
            LayerId::C2 => self.enc_dims(2).len(),
            LayerId::C3 => self.enc_dims(3).len(),
            LayerId::Lat1 => self.lateral_dims(0).len(),
            LayerId::Lat2 => self.lateral_dims(1).len(),
            LayerId::Lat3 => self.lateral_dims(2).len(),
            LayerId::E1 | LayerId::F1 | LayerId::Hd | LayerId::Cls => self.grid(0).len(),
            LayerId::D1 | LayerId::E2 | LayerId::F2 => self.grid(1).len(),
            LayerId::U2 => self.grid(1).len(),
            LayerId::D2 | LayerId::E3 | LayerId::U3 => self.grid(2).len(),
        };
        (out_len * s.weight_len()) as u64
    }

    /// Total multiply-accumulates of the convs of one frame.
    pub const fn frame_macs(&self) -> u64 {
        let mut t = 0;
        let mut i = 0;
        while i < LAYERS.len() {
            t += self.layer_macs(LAYERS[i]);
            i += 1;
        }
        t
    }

    /// Number of learned parameters of the convs (weights + biases), without the initial state.
    pub const fn conv_params(&self) -> usize {
        let mut t = 0;
        let mut i = 0;
        while i < LAYERS.len() {
            let s = self.conv(LAYERS[i]);
            t += s.weight_len() + s.cout;
            i += 1;
        }
        t
    }

    /// Length (values) of the learned initial state of h1 (`level` 0) or h2 (`level` 1).
    pub const fn init_len(&self, level: usize) -> usize {
        let c = self.ch[level] as usize;
        match self.init {
            InitState::Full => c * self.grid(level).len(),
            InitState::PerChannel => c,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_on_ignores_only_the_init_variant_and_the_gdp_parameters() {
        let per_channel = Config {
            init: InitState::PerChannel,
            ..SLCF_S
        };
        assert!(per_channel.runs_on(&SLCF_S) && SLCF_S.runs_on(&per_channel));
        let sharp = Config {
            sigma_m: 1.0,
            no_prior_weight: 0.5,
            ..per_channel
        };
        assert!(sharp.runs_on(&SLCF_S) && SLCF_S.runs_on(&sharp));
        assert!(!SLCF_T.runs_on(&SLCF_S));
        let f32_s = Config {
            precision: Precision::F32,
            ..SLCF_S
        };
        assert!(!f32_s.runs_on(&SLCF_S));
    }

    #[test]
    fn slcf_s_matches_design_table() {
        let c = SLCF_S;
        c.validate().unwrap();
        assert_eq!(
            c.grid(0),
            Dims3 {
                x: 128,
                y: 128,
                z: 16
            }
        );
        assert_eq!(c.grid(1), Dims3 { x: 64, y: 64, z: 8 });
        assert_eq!(c.grid(2), Dims3 { x: 32, y: 32, z: 4 });
        assert_eq!(c.enc_dims(0), Dims2 { h: 185, w: 610 });
        assert_eq!(c.enc_dims(3), Dims2 { h: 24, w: 77 });
        let mmac = |id| c.layer_macs(id) / 1_000_000;
        assert_eq!(mmac(LayerId::E1), 452);
        assert_eq!(mmac(LayerId::D1), 113);
        assert_eq!(mmac(LayerId::Cls), 41);
        let total = c.frame_macs() as f64 / 1e9;
        assert!((1.8..2.0).contains(&total), "{total}");
        let p = c.conv_params();
        assert!((90_000..100_000).contains(&p), "{p}");
    }

    #[test]
    fn slcf_t_is_valid_and_small() {
        SLCF_T.validate().unwrap();
        assert_eq!(SLCF_T.grid(0), Dims3 { x: 64, y: 64, z: 8 });
        assert_eq!(SLCF_T.grid(2), Dims3 { x: 16, y: 16, z: 2 });
        assert_eq!(SLCF_T.image(), Dims2 { h: 185, w: 610 });
    }

    #[test]
    fn invalid_configs_are_rejected() {
        let mut c = SLCF_S;
        c.l1_scale = 3;
        assert_eq!(c.validate(), Err(ConfigError::BadScale));
        let mut c = SLCF_S;
        c.lat = 4;
        assert_eq!(c.validate(), Err(ConfigError::BadChannels));
        let mut c = SLCF_S;
        c.sigma_m = f32::NAN;
        assert_eq!(c.validate(), Err(ConfigError::BadGdp));
    }
}
